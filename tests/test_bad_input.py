"""Catalogue of bad input through the command line: exit status 2, one line naming the field.

What is an error and what is a result (documented in ``pkmerror/cli/sweep.py``):

* an **error** (exit 2, ``pkmerror: error: <field>: ...`` on one line, never a traceback):
  a malformed preset, override, tolerance file, option or pose file; NaN / inf anywhere; a
  batch in which no pose is reachable; a resume with other settings;
* a **result** (exit 0): an unreachable, singular or out-of-limits pose -- ``pkmerror ik`` answers
  "feasible no: <reason>", and in a batch (``pkmerror mc``) such poses are flagged per pose
  (``valid`` / ``feasible`` mask and ``reason``), NaN only in their own rows, the others exact.

The hypothesis fuzz of the TOML loader lives in tests/test_fuzz_presets.py.
"""

import copy
import math
import tomllib
from importlib import resources

import numpy as np
import pytest
import tomli_w
import xarray as xr

import pkmerror as pe
from pkmerror.cli import run
from pkmerror.model import ErrorModel

BASE = tomllib.loads((resources.files("pkmerror") / "presets" / "2pru-1prs.toml").read_text())
#: reachable, on a singular surface of J (checked in test_singular_pose_is_flagged)
SINGULAR_POSE = (723.1342143376942, -0.6750127449975497, 0.9319376056751882)
UNREACHABLE_DEG = (520.0, 0.0, 154.7)      # limb 3 cannot span ra - rb cos(theta) > a


def _preset(tmp_path, name, mutate):
    data = copy.deepcopy(BASE)
    mutate(data)
    path = tmp_path / f"{name}.toml"
    path.write_bytes(tomli_w.dumps(data).encode())
    return str(path)


def _expect_error(capsys, argv, field):
    code = run(argv)
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert code == 2, (argv, captured.out, captured.err)
    assert len(lines) == 1 and lines[0].startswith("pkmerror: error: "), captured.err
    assert "Traceback" not in captured.err
    assert field in lines[0], (field, lines[0])
    return lines[0]


PRESETS = {
    # name: (mutation of the preset document, field the message must name)
    "missing key": (lambda d: d["geometry"].pop("a"), "geometry.a: missing"),
    "missing section": (lambda d: d.pop("limits"), "limits: missing section"),
    "wrong type": (lambda d: d["geometry"].update(ra="big"), "geometry.ra: must be a number"),
    "negative length": (lambda d: d["geometry"].update(rb=-150.0), "geometry.rb: must be > 0"),
    "zero length": (lambda d: d["geometry"].update(a=0.0), "geometry.a: must be > 0"),
    "link cannot reach": (lambda d: d["geometry"].update(a=100.0), "geometry.a: link length 100 mm cannot reach"),
    "NaN": (lambda d: d["geometry"].update(ra=math.nan), "geometry.ra: must be finite"),
    "inf": (lambda d: d["geometry"].update(a=math.inf), "geometry.a: must be finite"),
    "inverted stroke": (lambda d: d["geometry"].update(stroke=[300.0, 0.0]), "geometry.stroke"),
    "unknown joint": (lambda d: d["limbs"][0].update(joints="PRX"), "limbs[1].joints: unknown joint type"),
    "zero axis": (lambda d: d["limbs"][2].update(revolute_axis=[0, 0, 0]), "limbs[3].revolute_axis"),
    "unknown field": (lambda d: d["geometry"].update(foo=1.0), "geometry.foo: unknown field"),
    "bad orientation": (lambda d: d["geometry"].update(orientation="xyz"), "geometry.orientation"),
    "negative limit": (lambda d: d["limits"].update(revolute=-1.0), "limits.revolute"),
    "unknown wrench": (lambda d: d["models"].update({"1": ["C9", "F2", "F3"]}), "models.1"),
    "no limbs": (lambda d: d.update(limbs=[]), "limbs"),
    "negative tolerance": (lambda d: d["tolerances"].update(position=-1.0), "tolerances.position"),
    "unknown error label": (lambda d: d["tolerances"].setdefault("errors", {}).update(dx_9_0=0.01),
                            "tolerances.errors.dx_9_0"),
}


@pytest.mark.parametrize("case", sorted(PRESETS))
def test_malformed_preset(tmp_path, capsys, case):
    mutate, field = PRESETS[case]
    _expect_error(capsys, ["ik", "520", "0", "0", "--mechanism", _preset(tmp_path, case.replace(" ", "_"), mutate)],
                  field)


def test_preset_files_and_overrides(tmp_path, capsys):
    syntax = tmp_path / "syntax.toml"
    syntax.write_text("schema = 1\n[geometry\nra = 1\n")
    not_toml = tmp_path / "head.py"
    not_toml.write_text("ra = 1\n")
    cases = [
        (["--mechanism", str(syntax)], "not valid TOML"),
        (["--mechanism", str(tmp_path / "missing.toml")], "mechanism: no such preset or file"),
        (["--mechanism", str(not_toml)], "is not a .toml file"),
        (["--mechanism", "no-such-head"], "mechanism: unknown preset"),
        (["--set", "ra=abc"], "--set ra"),
        (["--set", "a"], "--set a: must be KEY=VALUE"),
        (["--set", "nosuch=1"], "override nosuch: unknown field"),
        (["--set", "a=nan"], "geometry.a: must be finite"),
        (["--set", "a=100"], "geometry.a"),
        (["--set", "stroke=[0, 0]"], "geometry.stroke"),
    ]
    for extra, field in cases:
        _expect_error(capsys, ["ik", "520", "0", "0", *extra], field)


TOLERANCE_FILES = {
    "unknown error label": ("[tolerances.errors]\ndx_9_0 = 0.01\n", "tolerances.errors.dx_9_0"),
    "unknown offset label": ("[tolerances.errors]\ndq_4 = 0.01\n", "tolerances.errors.dq_4"),
    "negative": ("[tolerances]\nposition = -0.01\n", "tolerances.position"),
    "NaN": ("[tolerances]\norientation = nan\n", "tolerances.orientation"),
    "inf": ("[tolerances]\nactuator_offset = inf\n", "tolerances.actuator_offset"),
    "wrong type": ("[tolerances]\nposition = '0.02'\n", "tolerances.position"),
    "unknown kind": ("[tolerances]\nwidth = 0.01\n", "tolerances.width: unknown field"),
    "unknown section": ("[foo]\nx = 1\n[tolerances]\n", "foo: unknown section"),
    "missing section": ("[units]\ntolerance_angle = 'deg'\n", "tolerances: missing section"),
    "bad angle unit": ("[units]\ntolerance_angle = 'grad'\n[tolerances]\n", "units.tolerance_angle"),
    "not TOML": ("[tolerances\n", "not valid TOML"),
}


@pytest.mark.parametrize("case", sorted(TOLERANCE_FILES))
def test_malformed_tolerance_file(tmp_path, capsys, case):
    text, field = TOLERANCE_FILES[case]
    path = tmp_path / "tolerances.toml"
    path.write_text(text)
    _expect_error(capsys, ["ik", "520", "0", "0", "--tolerances", str(path)], field)


def test_tolerance_file_paths(tmp_path, capsys):
    other = tmp_path / "tolerances.txt"
    other.write_text("[tolerances]\n")
    _expect_error(capsys, ["ik", "520", "0", "0", "--tolerances", str(other)], "not a .toml file")
    _expect_error(capsys, ["ik", "520", "0", "0", "--tolerances", str(tmp_path / "none.toml")], "no such file")


def test_tolerance_for_a_limb_that_does_not_exist(tmp_path, capsys):
    path = tmp_path / "tolerances.toml"
    path.write_text("[tolerances.limb.5]\nposition = 0.01\n")
    _expect_error(capsys, ["ik", "520", "0", "0", "--tolerances", str(path)], "tolerances.limb.5")


def test_pose_arguments(capsys):
    _expect_error(capsys, ["ik", "nan", "0", "0"], "Z")
    _expect_error(capsys, ["ik", "520", "inf", "0"], "PSI")
    _expect_error(capsys, ["ik", "520", "0"], "THETA")
    _expect_error(capsys, ["ik", "520", "zero", "0"], "PSI")


def test_unreachable_and_out_of_limits_poses_are_results(capsys):
    assert run(["ik", *map(str, UNREACHABLE_DEG)]) == 0
    assert "feasible    no: unreachable" in capsys.readouterr().out
    assert run(["ik", "520", "0", "60"]) == 0
    out = capsys.readouterr().out
    assert "feasible    no: " in out and "passive joint limit" in out


def _poses_file(path, rows, header="z,psi,theta"):
    path.write_text(header + "\n" + "\n".join(",".join(str(v) for v in row) for row in rows) + "\n")
    return str(path)


def test_batch_flags_unreachable_and_singular_poses(tmp_path, capsys, head):
    good = [(520.0, 0.0, 0.0), (540.0, 10.0, -5.0), (500.0, -12.0, 8.0)]
    singular_deg = (SINGULAR_POSE[0], math.degrees(SINGULAR_POSE[1]), math.degrees(SINGULAR_POSE[2]))
    csv = _poses_file(tmp_path / "poses.csv", [good[0], UNREACHABLE_DEG, good[1], singular_deg, good[2]])
    out = tmp_path / "mc"
    code = run(["mc", "--out", str(out), "--poses", csv, "--samples", "600"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "flagged     2 pose(s) without an error model" in captured.out
    ds = xr.open_dataset(out / "montecarlo.nc")
    assert ds["valid"].values.tolist() == [True, False, True, False, True]
    assert ds["reason"].values[1].startswith("unreachable") and "singular" in ds["reason"].values[3]
    for name in ("eta_l", "etac_a", "platform_l", "rho_l_terminal"):
        values = ds[name].values
        assert np.isnan(values[[1, 3]]).all() and np.isfinite(values[[0, 2, 4]]).all(), name
    # the valid poses' numbers are those of the valid poses alone (no poisoning, no shift)
    good_rad = np.array(good)
    good_rad[:, 1:] = np.radians(good_rad[:, 1:])
    alone = pe.propagation_indices(head, good_rad, method="montecarlo", samples=600, seed=0)
    assert np.array_equal(ds["platform_l"].values[[0, 2, 4]], alone["platform_l"].values)
    ds.close()


def test_batch_errors(tmp_path, capsys):
    unreachable = _poses_file(tmp_path / "unreachable.csv", [UNREACHABLE_DEG, (520.0, 0.0, 170.0)])
    _expect_error(capsys, ["mc", "--out", str(tmp_path / "a"), "--poses", unreachable, "--samples", "10"],
                  "poses: none of the 2 poses")
    nan = _poses_file(tmp_path / "nan.csv", [(520.0, 0.0, 0.0), (520.0, "nan", 0.0)])
    _expect_error(capsys, ["mc", "--out", str(tmp_path / "b"), "--poses", nan, "--samples", "10"],
                  "row 2, column psi")
    text = _poses_file(tmp_path / "text.csv", [(520.0, 0.0, "flat")])
    _expect_error(capsys, ["mc", "--out", str(tmp_path / "c"), "--poses", text, "--samples", "10"], "column theta")
    columns = _poses_file(tmp_path / "columns.csv", [(520.0, 0.0)], header="z,psi")
    _expect_error(capsys, ["mc", "--out", str(tmp_path / "d"), "--poses", columns, "--samples", "10"],
                  "needs columns z, psi, theta")
    _expect_error(capsys, ["mc", "--out", str(tmp_path / "e"), "--poses", str(tmp_path / "none.csv")], "no such file")
    _expect_error(capsys, ["mc", "--out", str(tmp_path / "f"), "--samples", "0"], "--samples")
    _expect_error(capsys, ["mc", "--out", str(tmp_path / "f"), "--seed", "-1"], "--seed")
    _expect_error(capsys, ["mc", "--out", str(tmp_path / "f"), "--workers", "0"], "--workers")
    _expect_error(capsys, ["mc", "--out", str(tmp_path / "f"), "--workers", "2", "--scheduler", "tcp://x:1"],
                  "--workers and --scheduler")
    _expect_error(capsys, ["mc", "--out", str(tmp_path / "g"), "--resume"], "nothing to resume")
    (tmp_path / "file").write_text("x")
    _expect_error(capsys, ["mc", "--out", str(tmp_path / "file"), "--samples", "10"], "--out")


def test_sweep_errors(tmp_path, capsys):
    out = str(tmp_path / "s")
    for argv, field in (
        (["--param", "ra"], "--param ra: must be NAME=START:STOP:STEP"),
        (["--param", "=1:2:1"], "field name is empty"),
        (["--param", "ra=abc"], "--param ra"),
        (["--param", "ra=320:280:5"], "--param ra"),
        (["--param", "ra=1:2:1", "--param", "ra=3:4:1"], "given twice"),
        (["--param", "nosuch=1:2:1"], "params.nosuch: not a field"),
        (["--param", "geometry=1"], "params.geometry: not a field"),
        (["--tolerance-scale", "0:1:0.5"], "tolerance_scale"),
        ([], "give at least one --param"),
        (["--param", "ra=300", "--workers", "2", "--scheduler", "tcp://x:1"], "--workers and --scheduler"),
        (["--param", "ra=300", "--set", "ra=310"], "params.ra: also given"),
        (["--param", "ra=300", "--mechanism", "nohead"], "mechanism: unknown preset"),
    ):
        _expect_error(capsys, ["sweep", "--out", out, *argv], field)


def test_singular_pose_is_flagged_and_propagation_refuses_bad_batches(head):
    # independent check that the pose is singular: the smallest singular value of J vanishes
    kin = head.inverse_kinematics(*SINGULAR_POSE)
    sv = np.linalg.svd(ErrorModel(head, 4).jacobian(kin), compute_uv=False)
    assert sv[-1] / sv[0] < 1e-12 and kin.discriminant.min() > 0
    poses = np.array([(520.0, 0.0, 0.0), SINGULAR_POSE, (540.0, 0.1, -0.1)])
    c = ErrorModel(head, 4).evaluate(head.inverse_kinematics(poses[:, 0], poses[:, 1], poses[:, 2]))
    assert c.valid.tolist() == [True, False, True]
    assert np.isnan(c.E[1]).all() and np.isfinite(c.E[[0, 2]]).all()       # NaN only at the flagged pose
    alone = ErrorModel(head, 4).evaluate(head.inverse_kinematics(poses[[0, 2], 0], poses[[0, 2], 1], poses[[0, 2], 2]))
    assert np.array_equal(c.E[[0, 2]], alone.E)
    # propagation_indices flags such a pose (valid / reason, NaN in its own rows only)
    good = pe.propagation_indices(head, poses[[0, 2]], method="analytic")
    for bad, why in ((SINGULAR_POSE, "singular"), ((520.0, 0.0, math.radians(154.7)), "unreachable")):
        ds = pe.propagation_indices(head, np.vstack([poses[[0, 2]], bad]), method="analytic")
        assert ds["valid"].values.tolist() == [True, True, False] and ds["reason"].values[2] == why
        assert np.isnan(ds["etac_l"].values[2]).all()
        np.testing.assert_array_equal(ds["etac_l"].values[:2], good["etac_l"].values)


def test_pose_files_use_one_unit_rule(tmp_path):
    # psi, theta in degrees in every command; psi_rad, theta_rad in radians; never both
    from pkmerror.errors_base import InputError
    from pkmerror.posefile import read_poses_csv

    (tmp_path / "deg.csv").write_text("z,psi,theta\n520,10,-5\n")
    (tmp_path / "rad.csv").write_text("z,psi_rad,theta_rad\n520,0.17453292519943295,-0.08726646259971647\n")
    (tmp_path / "both.csv").write_text("z,psi,theta_rad\n520,10,0.1\n")
    deg, _ = read_poses_csv(tmp_path / "deg.csv", "--poses")
    rad, _ = read_poses_csv(tmp_path / "rad.csv", "--poses")
    np.testing.assert_allclose(deg, rad, atol=1e-15)
    with pytest.raises(InputError, match="both deg and rad"):
        read_poses_csv(tmp_path / "both.csv", "--poses")


def test_uncreatable_output_directory_is_one_line(capsys):
    from pkmerror.cli import run

    assert run(["workspace", "--out", "/dev/null/x"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0]
