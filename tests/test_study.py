"""The whole study (pkmerror.study), its report folder and `pkmerror analyze`.

Numbers are checked against independent routes: the spec's reference values (another
implementation), direct ErrorModel evaluations with the closed forms written out here, the
mirror symmetry of limbs 1 and 2, and the Monte Carlo against the exact RMS.
"""

import json
import math
import struct
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import xarray as xr

import pkmerror as pe
from pkmerror.cli.app import run as cli_run
from pkmerror.report.figures import FIGURES
from pkmerror.study import STAGES, figures, head_from_result, redraw, summary_text

from _reference import REFERENCE
#: a coarse workspace (3 slices, 16 rays, 10 deg grid) so the whole study runs in seconds
SMALL = dict(slices=3, rays=16, grid_step_deg=10.0)
SAMPLES = 4000


@pytest.fixture(scope="module")
def study_run(head, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    study = pe.Study(head, workspace=SMALL)
    ds = study.run(samples=SAMPLES, seed=3, mc_poses=6, exact_poses=2, out=out, progress=False)
    return ds, out, study


def _png_size(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path.name} is not a PNG"
    return struct.unpack(">II", data[16:24])


def test_folder_has_every_output(study_run):
    ds, out, _ = study_run
    for name in ("results.nc", "report.html", "run.json"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0
    pngs = {p.stem for p in (out / "figures").glob("*.png")}
    assert pngs == set(FIGURES)
    for png in (out / "figures").glob("*.png"):
        width, height = _png_size(png)
        assert width > 100 and height > 100
    csvs = {p.stem for p in (out / "tables").glob("*.csv")}
    assert {"summary", "parameters", "table4_sensitivity", "identifiability", "volumetric_sensitivity",
            "table8_limb_deviation", "table9_terminal_deviation", "montecarlo_check", "exact_check",
            "timings"} <= csvs
    table8 = pd.read_csv(out / "tables" / "table8_limb_deviation.csv", index_col=0)
    assert list(table8.index) == [1, 2, 3]
    np.testing.assert_allclose(table8["rho_l mean %"].values, 100 * ds["rho_l"].mean("pose").values)
    assert list(table8["paper rho_l mean %"]) == [56.6, 56.6, 43.2]


def test_run_json(study_run, head):
    ds, out, study = study_run
    record = json.loads((out / "run.json").read_text())
    assert record["pkmerror_version"] == pe.__version__
    assert record["preset"] == head.name and record["preset_hash"] == head.preset_hash()
    assert record["seed"] == 3 and record["samples"] == SAMPLES and record["mc_poses"] == 6
    assert set(record["timings_s"]) == set(STAGES)
    assert record["wall_time_s"] >= sum(record["timings_s"].values()) - 1e-6


def test_open_result_is_identical(study_run):
    ds, out, _ = study_run
    back = pe.open_result(out / "results.nc")
    xr.testing.assert_identical(back, ds)
    assert back.attrs == ds.attrs
    # the folder works as well as the file
    xr.testing.assert_identical(pe.open_result(out), ds)


def test_result_carries_the_head(study_run, head):
    ds, _, _ = study_run
    again = head_from_result(ds)
    assert again.preset_hash() == head.preset_hash()
    assert again.tolerances.to_dict() == head.tolerances.to_dict()
    assert ds["error"].attrs and list(ds["error"].values) == list(pe.source_errors(head))
    assert ds["eta_l"].attrs["units"] == "mm" and ds["eta_a"].attrs["units"] == "rad"
    assert ds["z"].attrs["units"] == "mm" and ds["psi"].attrs["units"] == "rad"


def test_figures_redraw_from_the_file_alone(study_run):
    _, out, _ = study_run
    fig = redraw(out / "results.nc", "exact_check")
    assert fig.axes
    drawn = figures(pe.open_result(out), ["workspace", "fig6_etac_l"])
    assert set(drawn) == {"workspace", "fig6_etac_l"}
    with pytest.raises(pe.InputError):
        redraw(out, "no_such_figure")


def _sigma(head, labels):
    # sigma = T / 6 from the tolerance kinds of the spec (model.md §9), written out independently
    t = head.tolerances
    return np.array([(t.position_mm if lbl[:2] in ("dx", "dy", "dz") else t.orientation_rad) / 6 for lbl in labels])


def test_coupled_indices_match_a_direct_error_model(study_run, head):
    """etac (Eq. 18) at a pose from ErrorModel.error_coefficients and the closed-form RMS written here."""
    ds, _, _ = study_run
    labels = pe.source_errors(head)
    sigma = _sigma(head, labels)
    sigma_q = head.tolerances.actuator_offset_mm / 6
    limb_of = np.array([int(lbl.split("_")[1]) for lbl in labels])
    for k in (0, ds.sizes["pose"] // 2, ds.sizes["pose"] - 1):
        z, psi, theta = (float(ds[c][k]) for c in ("z", "psi", "theta"))
        em = pe.ErrorModel(head, model=4)
        E, Eq = em.error_coefficients(z, psi, theta), em.offset_coefficients(z, psi, theta)
        for i in (1, 2, 3):
            cols = limb_of == i
            lin = np.sum(sigma[cols] ** 2 * np.sum(E[:3, cols] ** 2, axis=0)) + sigma_q**2 * np.sum(Eq[:3, i - 1] ** 2)
            ang = np.sum(sigma[cols] ** 2 * np.sum(E[3:, cols] ** 2, axis=0)) + sigma_q**2 * np.sum(Eq[3:, i - 1] ** 2)
            assert float(ds["etac_l"].sel(limb=i)[k]) == pytest.approx(math.sqrt(lin), rel=1e-10)
            assert float(ds["etac_a"].sel(limb=i)[k]) == pytest.approx(math.sqrt(ang), rel=1e-10)


def test_volumetric_sensitivity_is_the_workspace_mean_of_E(study_run, head):
    ds, _, _ = study_run
    for model in (1, 4):
        E = pe.ErrorModel(head, model=model).error_coefficients(ds["z"].values, ds["psi"].values, ds["theta"].values)
        np.testing.assert_allclose(ds["mu_p"].sel(model=model).values, np.linalg.norm(E[:, :3], axis=1).mean(0),
                                   rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(ds["mu_o"].sel(model=model).values, np.linalg.norm(E[:, 3:], axis=1).mean(0),
                                   rtol=1e-10, atol=1e-16)


def test_zero_sensitivity_sets_are_the_spec_ones(study_run):
    ds, _, _ = study_run
    expected = {1: {"dy_1_0", "dy_1_1", "dz_1_2", "dz_1_3", "da_2_2"},
                2: {"dy_2_0", "dy_2_1", "dz_2_2", "dz_2_3", "da_1_2"},
                3: {"da_1_2", "da_2_2"}, 4: set()}
    labels = ds["error"].values.astype(str)
    for model, zero in expected.items():
        assert set(labels[ds["zero_sensitivity"].sel(model=model).values.astype(bool)]) == zero


def test_limbs_1_and_2_mirror_about_psi_zero(study_run):
    """x -> -x maps limb 1 onto limb 2 and (psi, theta) onto (-psi, theta) (spec model.md §1)."""
    ds, _, _ = study_run
    key = {(round(float(z), 6), round(float(p), 9), round(float(t), 9)): k
           for k, (z, p, t) in enumerate(zip(ds["z"].values, ds["psi"].values, ds["theta"].values))}
    pairs = [(k, key[(zz, -pp, tt)]) for (zz, pp, tt), k in key.items() if (zz, -pp, tt) in key]
    assert len(pairs) > 20
    a, b = np.array(pairs).T
    for name in ("eta_l", "etac_l", "etac_a", "rho_l"):
        np.testing.assert_allclose(ds[name].sel(limb=1).values[a], ds[name].sel(limb=2).values[b], rtol=1e-9)
        np.testing.assert_allclose(ds[name].sel(limb=3).values[a], ds[name].sel(limb=3).values[b], rtol=1e-9)


def test_montecarlo_agrees_with_the_exact_rms(study_run):
    ds, _, _ = study_run
    index = ds["mc_pose_index"].values
    assert index.size == 6 and len(set(ds["pose_slice"].values[index])) == 3   # spread over every slice
    for name in ("eta_l", "etac_l", "etac_a", "platform_l"):
        exact = ds[name].isel(pose=index).values
        # sample RMS of 4000 normal draws: relative error ~ 1 / sqrt(2 * 4000) = 1.1 %
        np.testing.assert_allclose(ds[f"{name}_mc_rms"].values, exact, rtol=0.06)
        # the paper's mean norm is below the RMS: 0.7-1 for 3-vectors of any covariance
        ratio = ds[f"{name}_mc"].values / exact
        assert np.all((ratio > 0.7) & (ratio < 1.0))


def test_reference_values_of_the_spec(head):
    """Study on the spec's five reference poses against the independent implementation's indices."""
    ref = json.loads(REFERENCE.read_text())
    poses = np.array(ref["poses"])
    ds = pe.Study(head, models=(4,), workspace=dict(slices=1, rays=8, grid_step_deg=45.0)).run(
        poses=poses, method="analytic", exact_poses=0, progress=False)
    expected = ref["propagation_indices_analytic_model4_paper68_defaults"]
    for name in ("eta_l", "eta_a", "etac_l", "etac_a"):
        np.testing.assert_allclose(ds[name].values, np.array(expected[name]), rtol=1e-8)
    np.testing.assert_allclose(ds["q"].values, np.array(ref["inverse_kinematics"]["q"]), rtol=0, atol=1e-9)
    assert "mc_pose" not in ds.dims


def test_summary_text_lists_ours_beside_the_paper(study_run):
    ds, _, study = study_run
    text = summary_text(ds, study.timings)
    assert "rho_l mean, limb 1 (%)" in text and "56.6" in text and "47.7" in text
    assert f"{100 * float(ds['rho_l_terminal'].mean()):.2f}" in text
    assert "report" in text.splitlines()[-1]


def test_report_escapes_preset_text(study_run):
    from pkmerror.report import build_tables, render_report

    ds, _, _ = study_run
    hostile = ds.copy()
    hostile.attrs = dict(ds.attrs, head_description='<script>alert("x")</script> & co')
    page = render_report(hostile, {}, {}, build_tables(hostile))
    assert "<script>" not in page
    assert "&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt; &amp; co" in page


def test_bad_inputs_are_one_line_errors(head):
    study = pe.Study(head, workspace=SMALL)
    with pytest.raises(pe.InputError, match="samples"):
        study.run(samples=0, progress=False)
    with pytest.raises(pe.InputError, match="method"):
        study.run(method="exactly", progress=False)
    with pytest.raises(pe.InputError, match="section"):
        study.run(sections=("no-such-section",), progress=False)
    with pytest.raises(pe.InputError, match="models"):
        pe.Study(head, models=(7,))
    with pytest.raises(pe.InputError, match="couple_scale"):
        pe.Study(head, couple_scale=-1.0)
    with pytest.raises(pe.InputError, match="infeasible"):
        study.run(poses=[[head.z_home, 1.2, 0.0]], progress=False)


def _cli(argv, capsys):
    code = cli_run(argv)
    captured = capsys.readouterr()
    return code, captured.err.strip().splitlines()


@pytest.mark.parametrize("argv, field", [
    (["analyze", "--mechanism", "no-such-head", "--out", "{tmp}"], "mechanism"),
    (["analyze", "--mechanism", "{bad_toml}", "--out", "{tmp}"], "geometry.ra"),
    (["analyze", "--set", "ra=-5", "--out", "{tmp}"], "ra"),
    (["analyze", "--samples", "0", "--out", "{tmp}"], "--samples"),
    (["analyze", "--couple-scale", "nan", "--out", "{tmp}"], "--couple-scale"),
])
def test_cli_bad_input_exits_2_with_one_line(argv, field, tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    text = (Path(pe.__file__).parent / "presets" / "2pru-1prs.toml").read_text()
    bad.write_text(text.replace("ra = 300.0", "ra = -300.0"))
    argv = [a.format(tmp=tmp_path / "out", bad_toml=bad) for a in argv]
    code, lines = _cli(argv, capsys)
    assert code == 2
    assert len(lines) == 1 and lines[0].startswith("pkmerror: error:") and field in lines[0]
    assert not (tmp_path / "out" / "results.nc").exists()


def test_montecarlo_on_an_executor_gives_the_same_numbers(head):
    parallel = pytest.importorskip("pkmerror.parallel")
    poses = np.array(json.loads(REFERENCE.read_text())["poses"])
    study = pe.Study(head, models=(4,), workspace=dict(slices=1, rays=8, grid_step_deg=45.0))
    kwargs = dict(poses=poses, samples=3000, seed=5, mc_poses=5, exact_poses=0, progress=False)
    serial = study.run(**kwargs)
    spread = study.run(executor=parallel.Executor("serial"), **kwargs)
    mc = [v for v in serial.data_vars if "_mc" in v]
    assert len(mc) > 10
    xr.testing.assert_equal(serial[mc], spread[mc])   # bit for bit; attrs differ only in timings


def test_cli_parallel_options(tmp_path, capsys):
    import importlib.util

    if importlib.util.find_spec("pkmerror.parallel") is None:
        code, lines = _cli(["analyze", "--workers", "2", "--out", str(tmp_path)], capsys)
        assert code == 2 and len(lines) == 1 and "not available yet" in lines[0]
    code, lines = _cli(["analyze", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1", "--out", str(tmp_path)],
                       capsys)
    assert code == 2 and len(lines) == 1 and "not both" in lines[0]
    code, lines = _cli(["analyze", "--workers", "0", "--out", str(tmp_path)], capsys)
    assert code == 2 and len(lines) == 1 and "--workers" in lines[0]


def test_full_workspace_means_match_the_spec(head):
    """Default workspace, model 4, L = 1 mm: the spec's workspace means of rho (reference implementation)."""
    ds = pe.Study(head, models=(4,)).run(method="analytic", exact_poses=0, progress=False)
    assert ds.sizes["pose"] == 13534
    assert ds.attrs["workspace_volume"] == pytest.approx(331.2, abs=0.05)
    rho_l = 100 * ds["rho_l"].mean("pose").values
    rho_a = 100 * ds["rho_a"].mean("pose").values
    np.testing.assert_allclose(rho_l, [59.7, 59.7, 46.3], atol=0.06)
    np.testing.assert_allclose(rho_a, [9.3, 9.3, 3.7], atol=0.06)
    assert 100 * float(ds["rho_l_terminal"].mean()) == pytest.approx(55.4, abs=0.06)
    assert 100 * float(ds["rho_a_terminal"].mean()) == pytest.approx(7.3, abs=0.06)


def test_optional_section_hook(head, tmp_path, monkeypatch):
    """A section contributed by another module: computed once, merged, rendered, its table written."""
    import pkmerror.report.figures as report_figures
    import pkmerror.study as study_module

    seen = {}

    def compute(context):
        seen["models"] = sorted(context.coefficients)
        seen["E"] = context.coefficients[4].E.shape
        return xr.Dataset({"demo_max_dz": ("pose", np.abs(context.coefficients[4].E[:, 2]).max(axis=-1),
                                           {"units": "mm per unit error"})})

    section = study_module.Section(
        name="demo", title="Demo <section>", compute=compute,
        render=lambda ds: f"<p>max {float(ds['demo_max_dz'].max()):.3f}</p>",
        tables=lambda ds: {"demo_table": (pd.DataFrame({"max": [float(ds["demo_max_dz"].max())]}), "demo")})
    monkeypatch.setattr(study_module, "optional_sections", lambda: {"demo": section})
    monkeypatch.setattr(report_figures, "FIGURES", {"exact_check": report_figures.exact_figure})
    ds = pe.Study(head, workspace=SMALL).run(samples=200, mc_poses=2, exact_poses=1, sections=("demo",),
                                             out=tmp_path, progress=False)
    assert seen == {"models": [1, 2, 3, 4], "E": (ds.sizes["pose"], 6, 68)}
    assert "demo_max_dz" in ds and json.loads(ds.attrs["settings_json"])["sections"] == ["demo"]
    page = (tmp_path / "report.html").read_text()
    assert 'id="section-demo"' in page and "Demo &lt;section&gt;" in page and "<p>max " in page
    assert (tmp_path / "tables" / "demo_table.csv").is_file()
    xr.testing.assert_identical(pe.open_result(tmp_path), ds)
