"""The optional report sections of `pkmerror analyze`: tolerance allocation and Sobol' indices.

One small study (100 workspace poses, coarse workspace search, few Monte-Carlo samples) runs both
sections; its numbers are checked against independent computations written out here: the RMS
terminal error from the error model and the allocated tolerances, the cheapest uniform scaling in
closed form, and the Sobol' closed form E_jk^2 sigma_k^2 / sum_k E_jk^2 sigma_k^2 of a linear output.
"""

import json
import struct

import numpy as np
import pandas as pd
import pytest
import xarray as xr

import pkmerror as pe
from pkmerror.cli.app import run as cli_run

SMALL = dict(slices=3, rays=16, grid_step_deg=10.0)
SPEC = {"linear_rms_mm": 0.01, "angular_rms_rad": 1e-4}
SOBOL = {"samples": 2048, "poses": 8}
SECTION_FIGURES = ("allocate_tolerances", "sobol_errors", "sobol_groups")


@pytest.fixture(scope="module")
def sections_run(head, tmp_path_factory):
    import pkmerror.report.figures as report_figures

    out = tmp_path_factory.mktemp("sections")
    workspace = pe.reachable_workspace(head).poses
    poses = workspace[np.unique(np.round(np.linspace(0, len(workspace) - 1, 100)).astype(int))]
    with pytest.MonkeyPatch.context() as mp:
        # The core's figures are test_study's business; drawing one keeps this run short.
        mp.setattr(report_figures, "FIGURES", {"exact_check": report_figures.exact_figure})
        ds = pe.Study(head, workspace=SMALL).run(samples=2000, mc_poses=4, exact_poses=1, poses=poses,
                                                 sections=[("allocate", SPEC), ("sobol", SOBOL)],
                                                 progress=False, out=out)
    return ds, out, poses


def _coefficients(head, z, psi, theta):
    """[E | E_q] (P, 6, 71) of model 4 and its labels, straight from the error model."""
    em = pe.ErrorModel(head, 4)
    E = np.concatenate([em.error_coefficients(z, psi, theta), em.offset_coefficients(z, psi, theta)], axis=-1)
    return E, list(em.labels) + list(em.offset_labels)


def _rms(E, tolerances):
    """RMS linear (mm) and angular (rad) error of o' per pose: sqrt(sum_k (t_k/6)^2 |E[rows, k]|^2)."""
    var = (E * (np.asarray(tolerances) / 6.0)) ** 2
    return np.sqrt(var[:, :3].sum((1, 2))), np.sqrt(var[:, 3:].sum((1, 2)))


def _is_png(path):
    data = path.read_bytes()
    return data[:8] == b"\x89PNG\r\n\x1a\n" and min(struct.unpack(">II", data[16:24])) > 100


def test_report_folder_has_the_sections(sections_run):
    ds, out, _ = sections_run
    for name in SECTION_FIGURES:
        assert _is_png(out / "figures" / f"{name}.png"), name
    for name in ("allocate_tolerances", "allocate_binding", "sobol_errors", "sobol_groups"):
        assert (out / "tables" / f"{name}.csv").is_file(), name
    page = (out / "report.html").read_text()
    for anchor in ("section-allocate", "section-sobol", *(f"fig-{n}" for n in SECTION_FIGURES),
                   "table-allocate_tolerances", "table-sobol_errors"):
        assert f'id="{anchor}"' in page, anchor
    assert "Tolerance allocation (accuracy synthesis)" in page and "saving vs uniform scaling" in page
    table = pd.read_csv(out / "tables" / "allocate_tolerances.csv", index_col=0)
    assert list(table.index[:3]) == ["dx_1_0", "dy_1_0", "dz_1_0"] and list(table.index[-3:]) == ["dq_1", "dq_2", "dq_3"]
    settings = json.loads(ds.attrs["settings_json"])
    assert settings["sections"] == ["allocate", "sobol"]
    assert settings["section_params"]["allocate"]["linear_rms_mm"] == SPEC["linear_rms_mm"]
    assert settings["section_params"]["sobol"] == SOBOL


def test_sections_reload_and_redraw_from_the_file(sections_run):
    ds, out, _ = sections_run
    back = pe.open_result(out)
    xr.testing.assert_identical(back, ds)
    drawn = pe.study.figures(back, list(SECTION_FIGURES))
    assert set(drawn) == set(SECTION_FIGURES)
    labels = [t.get_text() for t in drawn["allocate_tolerances"][0].axes[0].get_xticklabels()]
    assert labels[0] == "dx_1_0" and "dq_3" in labels
    assert drawn["allocate_tolerances"][0].axes[0].get_yscale() == "log"


def test_allocation_meets_the_spec_at_every_stored_pose(sections_run, head):
    ds, _, poses = sections_run
    np.testing.assert_array_equal(np.c_[ds.z, ds.psi, ds.theta], poses)
    E, labels = _coefficients(head, *poses.T)
    assert list(ds["allocated"].values) == labels
    allocated = ds["allocate_tolerance"].sel(allocated=labels).values
    linear, angular = _rms(E, allocated)
    s_lin, s_ang = SPEC["linear_rms_mm"], SPEC["angular_rms_rad"]
    assert np.all(linear <= s_lin * (1 + 1e-9)) and np.all(angular <= s_ang * (1 + 1e-9))
    # An optimum binds: the worst pose sits on the spec, and the stored binding poses are on it.
    assert max(linear.max() / s_lin, angular.max() / s_ang) == pytest.approx(1.0, abs=1e-7)
    for pose, quantity in zip(ds["allocate_binding_pose"].values, ds["allocate_binding_quantity"].values):
        rms, spec = (linear, s_lin) if quantity == "linear" else (angular, s_ang)
        assert rms[pose] == pytest.approx(spec, rel=1e-6)
    np.testing.assert_allclose(ds["allocate_rms_linear"], linear, rtol=1e-10)
    np.testing.assert_allclose(ds["allocate_rms_angular"], angular, rtol=1e-10)
    # Cheaper than the cheapest uniform scaling of the preset, which has a closed form (RMS ~ t).
    preset = head.tolerances.vector(labels)
    np.testing.assert_allclose(ds["allocate_preset_tolerance"].sel(allocated=labels), preset, rtol=1e-12)
    preset_lin, preset_ang = _rms(E, preset)
    factor = min((s_lin / preset_lin).min(), (s_ang / preset_ang).min())
    uniform_cost = np.sum(1.0 / (factor * preset))
    assert ds.attrs["allocate_uniform_factor"] == pytest.approx(factor, rel=1e-12)
    assert ds.attrs["allocate_uniform_cost"] == pytest.approx(uniform_cost, rel=1e-12)
    cost = np.sum(1.0 / allocated)
    assert ds.attrs["allocate_cost"] == pytest.approx(cost, rel=1e-12)
    assert cost < 0.9 * uniform_cost
    assert ds.attrs["allocate_saving"] == pytest.approx(1 - cost / uniform_cost, rel=1e-12)


def test_sobol_first_order_of_a_linear_output_is_the_closed_form(sections_run, head):
    ds, _, poses = sections_run
    index = ds["sobol_pose_index"].values
    assert index.size == SOBOL["poses"]
    E, labels = _coefficients(head, *poses[index].T)
    assert list(ds["sobol_input"].values) == labels
    sigma = head.tolerances.sigma(labels)
    groups = {"sobol_limb": lambda lbl: f"limb_{lbl.split('_')[1]}",
              "sobol_kind": lambda lbl: "actuator_offset" if lbl.startswith("dq") else
              "orientation" if lbl[:2] in ("da", "db", "dg") else "position"}
    for row, output in enumerate(("dx", "dy", "dz", "da", "db", "dg")):
        part = (E[:, row, :] * sigma) ** 2
        closed = part / part.sum(-1, keepdims=True)                               # (P, 71)
        got = ds["sobol_S1"].sel(sobol_output=output).values
        conf = ds["sobol_S1_conf"].sel(sobol_output=output).values
        gap = np.abs(got - closed)
        assert np.mean(gap <= conf) >= 0.9, output         # a 95 % interval, 8 x 71 estimates
        assert np.all(gap <= 3.0 * conf + 1e-12), output
        # A linear output of independent errors has no interactions: ST is the same closed form.
        assert np.all(np.abs(ds["sobol_ST"].sel(sobol_output=output).values - closed) <= 0.06), output
        np.testing.assert_allclose(ds["sobol_S1_mean"].sel(sobol_output=output), got.mean(0), rtol=1e-12)
        for dim, key in groups.items():
            names = list(ds[dim].values)
            closed_group = np.stack([closed[:, [key(lbl) == g for lbl in labels]].sum(-1) for g in names], -1)
            got_group = ds[f"{dim}_S1"].sel(sobol_output=output).values
            conf_group = ds[f"{dim}_S1_conf"].sel(sobol_output=output).values
            assert np.all(np.abs(got_group - closed_group) <= 3.0 * conf_group + 1e-12), (output, dim)
    # The norms are not linear: interactions (ST > S1) carry most of their variance.
    linear = ds["sobol_ST_mean"].sel(sobol_output="linear").sum() - ds["sobol_S1_mean"].sel(sobol_output="linear").sum()
    assert float(linear) > 0.5


def test_volumetric_indices_beside_sobol_are_eq16_over_the_study_poses(sections_run, head):
    ds, _, poses = sections_run
    E, labels = _coefficients(head, *poses.T)
    np.testing.assert_allclose(ds["sobol_mu_p"].sel(sobol_input=labels), np.linalg.norm(E[:, :3], axis=1).mean(0),
                               rtol=1e-10)
    np.testing.assert_allclose(ds["sobol_mu_o"].sel(sobol_input=labels), np.linalg.norm(E[:, 3:], axis=1).mean(0),
                               rtol=1e-10, atol=1e-15)


def test_section_parameters_are_checked_before_any_stage(head):
    study = pe.Study(head, models=(4,), workspace=SMALL)
    for sections, match in ((("allocate",), "needs the spec"),
                            ([("allocate", {"linear_rms_mm": 0.01, "angular_rms_rad": -1.0})], "angular_rms_rad"),
                            ([("allocate", {**SPEC, "budget": 3})], "unknown parameter budget"),
                            ([("sobol", {"samples": 1000})], "power of two"),
                            ([("sobol", {"samples": 512}), ("sobol", {"samples": 1024})], "different params"),
                            ([("sobol", [512])], "params must be a dict")):
        with pytest.raises(pe.InputError, match=match):
            study.run(sections=sections, progress=False)


def _cli(argv, capsys):
    code = cli_run(argv)
    return code, capsys.readouterr().err.strip().splitlines()


@pytest.mark.parametrize("argv, field", [
    (["--allocate", "nonsense"], "--allocate"),
    (["--allocate", "0.01"], "--allocate"),
    (["--allocate", "0.01,-1e-4"], "ANGULAR_RAD"),
    (["--allocate", "nan,1e-4"], "LINEAR_MM"),
    (["--allocate", "0,1e-4"], "LINEAR_MM"),
    (["--section", "allocate"], "needs the spec"),
    (["--sobol-samples", "512"], "needs --sobol"),
    (["--sobol", "--sobol-samples", "100"], "power of two"),
])
def test_cli_bad_section_input_exits_2_with_one_line(argv, field, tmp_path, capsys):
    code, lines = _cli(["analyze", *argv, "--out", str(tmp_path / "out"), "--no-progress"], capsys)
    assert code == 2
    assert len(lines) == 1 and lines[0].startswith("pkmerror: error:") and field in lines[0]
    assert not (tmp_path / "out" / "results.nc").exists()
