"""Accuracy along a tool path: masking of unreachable / singular points (flag, never NaN in the CSV),
the analytic numbers against sampling and rigid-body kinematics, and the tool-tip conversion."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.stats import chi2

import pkmerror as pe
from pkmerror.screw import rotation_exp
from pkmerror.toolpath import (P9973_CHI2, P9973_FACTOR, _tool_point_map, error_covariance, path_accuracy,
                               poses_from_tool, read_toolpath, write_path_csv)


def singular_pose(head):
    """A pose where the full J (all five constraint wrenches + actuation) loses rank: a root of
    det(J) of model 3 that model 4 shares (found by bracketing, psi = 51 deg, z = 600 mm)."""
    em3 = pe.ErrorModel(head, model=3)

    def det(theta):
        return np.linalg.det(em3.jacobian(head.inverse_kinematics(600.0, np.radians(51.0), theta)))

    theta = brentq(det, np.radians(-60.0), np.radians(-50.0), xtol=1e-15)
    return 600.0, np.radians(51.0), theta


def test_singular_pose_is_singular(head):
    pose = singular_pose(head)
    J = pe.ErrorModel(head, model=4).jacobian(head.inverse_kinematics(*pose))
    s = np.linalg.svd(J, compute_uv=False)
    assert s[-1] / s[0] < 1e-12


@pytest.fixture(scope="module")
def bad_path():
    head = pe.load_mechanism("2pru-1prs")
    zs, psis, thetas = singular_pose(head)
    z = np.array([head.z_home, 540.0, 520.0, zs, 560.0])
    psi = np.array([0.0, 0.2, np.radians(80.0), psis, -0.1])
    theta = np.array([0.0, -0.1, np.radians(60.0), thetas, 0.3])
    return head, path_accuracy(head, z, psi, theta, spec_linear=0.1, spec_angular=6e-4)


def test_unreachable_and_singular_points_are_flagged(bad_path):
    head, ds = bad_path
    assert list(ds.valid.values) == [True, True, False, False, True]
    assert "unreachable" in ds.flag.values[2] and "unreachable" in ds.reason.values[2]
    assert "near-singular" in ds.flag.values[3]
    assert ds.condition.values[3] > 1e12
    numbers = ["rms_linear", "rms_angular", "p9973_linear", "p9973_angular", "limb_linear", "limb_angular"]
    for name in numbers:
        values = ds[name].values
        assert np.all(np.isfinite(values[ds.valid.values])), name
        assert np.all(np.isnan(values[~ds.valid.values])), name
    assert not ds.exceeds_linear.values[~ds.valid.values].any()


def test_csv_has_no_nan(bad_path, tmp_path):
    head, ds = bad_path
    path = write_path_csv(ds, tmp_path / "out.csv")
    text = path.read_text()
    assert "nan" not in text.lower() and "inf" not in text.lower()
    rows = list(csv.DictReader(path.open()))
    assert len(rows) == 5
    assert rows[2]["rms_linear_mm"] == "" and rows[3]["p9973_angular_rad"] == ""
    assert rows[3]["condition"] == "" or float(rows[3]["condition"]) > 1e12
    assert rows[2]["valid"] == "0" and "unreachable" in rows[2]["flag"]
    assert float(rows[0]["rms_linear_mm"]) > 0 and rows[0]["flag"] == ""
    assert float(rows[1]["psi_deg"]) == pytest.approx(np.degrees(0.2))


def test_rms_and_p9973_against_sampling(head, rng):
    """Sampled source errors (sigma = T/6) and offsets through E: the RMS, each limb's part and the
    99.73 % bound agree with the analytic values."""
    pose = (560.0, -0.2, 0.25)
    ds = path_accuracy(head, *[[v] for v in pose])
    em = pe.ErrorModel(head, model=4)
    c = em.evaluate(head.inverse_kinematics(*pose))
    n = 200_000
    eps = head.tolerances.sample(em.labels, n, rng)
    dq = head.tolerances.sample(em.offset_labels, n, rng)
    t = eps @ c.E.T + dq @ c.Eq.T
    lin, ang = np.linalg.norm(t[:, :3], axis=1), np.linalg.norm(t[:, 3:], axis=1)
    assert np.sqrt(np.mean(lin**2)) == pytest.approx(float(ds.rms_linear[0]), rel=0.01)
    assert np.sqrt(np.mean(ang**2)) == pytest.approx(float(ds.rms_angular[0]), rel=0.01)
    # The 99.73 % value bounds the norm with probability >= 0.9973 (the largest ellipsoid semi-axis).
    assert np.mean(lin > float(ds.p9973_linear[0])) <= 0.0027 + 0.0005
    assert np.mean(ang > float(ds.p9973_angular[0])) <= 0.0027 + 0.0005
    assert P9973_CHI2 == pytest.approx(chi2.ppf(0.9973, 3), rel=1e-9)
    # Limb 1's coupled part: only limb 1's errors and dq_1.
    limb1 = np.array([label.endswith(("_1_0", "_1_1", "_1_2", "_1_3", "_1_4")) for label in em.labels])
    t1 = eps[:, limb1] @ c.E[:, limb1].T + dq[:, :1] @ c.Eq[:, :1].T
    assert np.sqrt(np.mean(np.sum(t1[:, :3] ** 2, axis=1))) == pytest.approx(float(ds.limb_linear[0, 0]), rel=0.01)
    # The limbs' independent parts add up in squares to the total.
    np.testing.assert_allclose((ds.limb_linear**2).sum("limb"), ds.rms_linear**2, rtol=1e-12)
    np.testing.assert_allclose((ds.limb_angular**2).sum("limb"), ds.rms_angular**2, rtol=1e-12)


def test_isotropic_p9973_is_the_chi_square_radius():
    """For an isotropic covariance the bound is the exact 99.73 % quantile of the norm."""
    from pkmerror.toolpath import _p9973

    sigma = 0.004
    assert _p9973(np.eye(3) * sigma**2) == pytest.approx(sigma * np.sqrt(chi2.ppf(0.9973, 3)))
    assert P9973_FACTOR == pytest.approx(3.7625, abs=1e-4)


def test_tool_tip_error_is_the_rigid_body_motion(head, rng):
    """Errors at the tip o' + L w: a small platform twist moves the tip by dp + dphi x (L w)."""
    L = 120.0
    em = pe.ErrorModel(head, model=4)
    kin = head.inverse_kinematics(530.0, 0.15, -0.2)
    c = em.evaluate(kin)
    eps = head.tolerances.sample(em.labels, 1, rng)[0] * 1e-3
    twist = c.E @ eps                                             # dx..dg of o'
    dphi, dp = twist[3:], twist[:3]
    p, R = kin.position, kin.rotation
    tip = p + L * R[:, 2]
    moved = (p + dp) + rotation_exp(dphi) @ (R[:, 2] * L)
    E_tip = _tool_point_map(c.E, R, L)
    np.testing.assert_allclose(E_tip[:3] @ eps, moved - tip, atol=1e-12)
    # The tip's covariance is that of the rigid-body map [I, -[L w]x] of o's; the angular part is unchanged.
    total0 = error_covariance(head, c)[0]
    totalL = error_covariance(head, c, rotation=R, tool_length=L)[0]
    lever = L * R[:, 2]
    T = np.hstack([np.eye(3), -np.array([[0, -lever[2], lever[1]], [lever[2], 0, -lever[0]], [-lever[1], lever[0], 0]])])
    np.testing.assert_allclose(totalL[:3, :3], T @ total0 @ T.T, rtol=1e-10, atol=1e-18)
    np.testing.assert_allclose(totalL[3:, 3:], total0[3:, 3:])


@pytest.mark.parametrize("preset", ["2pru-1prs", "3prs"])
def test_poses_from_tool_round_trip(preset, rng):
    head = pe.load_mechanism(preset)
    n = 20
    z = rng.uniform(460.0, 600.0, n)
    psi = rng.uniform(-0.4, 0.4, n)
    theta = rng.uniform(-0.4, 0.4, n)
    L = 90.0
    kin = head.inverse_kinematics(z, psi, theta)
    w = kin.rotation[..., :, 2]
    shift = rng.uniform(-50.0, 50.0, (n, 2))                      # what the external x-y axes add
    tip = kin.position + L * w + np.concatenate([shift, np.zeros((n, 1))], axis=1)
    z2, psi2, theta2, external, solved = poses_from_tool(head, tip, 3.0 * w, L)
    assert solved.all()
    np.testing.assert_allclose(z2, z, atol=1e-8)
    np.testing.assert_allclose(psi2, psi, atol=1e-10)
    np.testing.assert_allclose(theta2, theta, atol=1e-10)
    np.testing.assert_allclose(external, shift, atol=1e-8)
    if preset == "2pru-1prs":  # closed form of the "yx" head
        np.testing.assert_allclose(psi2, np.arctan2(w[:, 0], w[:, 2]), atol=1e-12)
        np.testing.assert_allclose(theta2, -np.arcsin(w[:, 1]), atol=1e-12)


def test_read_toolpath_layouts_and_errors(head, tmp_path):
    p = tmp_path / "deg.csv"
    p.write_text("# comment\nz, psi, theta\n520, 10, -5\n540, -20, 0\n")
    tp = read_toolpath(p, head)
    np.testing.assert_allclose(tp.psi, np.radians([10.0, -20.0]))
    np.testing.assert_allclose(tp.theta, np.radians([-5.0, 0.0]))
    p.write_text("z,psi_rad,theta_rad\n520,0.1,-0.05\n")
    np.testing.assert_allclose(read_toolpath(p, head).psi, [0.1])
    p.write_text("x,y,z,ax,ay,az\n0,0,650,0,0,2\n")
    tp = read_toolpath(p, head, tool_length=100.0)
    assert tp.source == "tool" and tp.z[0] == pytest.approx(550.0) and tp.solved.all()
    p.write_text("a,b\n1,2\n")
    with pytest.raises(pe.InputError, match="needs columns"):
        read_toolpath(p, head)
    p.write_text("z,psi,theta\n520,0,0\n520,nan,0\n")
    with pytest.raises(pe.InputError, match="row 2, column psi"):
        read_toolpath(p, head)
    p.write_text("x,y,z,ax,ay,az\n0,0,650,0,0,0\n")
    with pytest.raises(pe.InputError, match="zero length"):
        read_toolpath(p, head)
    with pytest.raises(pe.InputError, match="no such file"):
        read_toolpath(tmp_path / "missing.csv", head)


def test_spec_flags(head):
    ds = path_accuracy(head, [520.0, 540.0], [0.0, 0.35], [0.0, 0.3], spec_linear=0.07)
    over = ds.p9973_linear.values > 0.07
    assert over[1] and not over[0]
    np.testing.assert_array_equal(ds.exceeds_linear.values, over)
    assert ds.flag.values[1].endswith("exceeds linear spec") and not ds.exceeds_angular.any()
    with pytest.raises(pe.InputError, match="spec-linear"):
        path_accuracy(head, [520.0], [0.0], [0.0], spec_linear=-1.0)


def test_cli_path(tmp_path):
    from pkmerror.cli import run
    import xarray as xr

    p = tmp_path / "path.csv"
    p.write_text("z,psi,theta\n520,0,0\n540,-10,5\n520,80,60\n")
    out = tmp_path / "out"
    assert run(["path", str(p), "--out", str(out), "--spec-linear", "0.06", "--spec-angular", "3e-4"]) == 0
    for name in ("path_accuracy.csv", "path_accuracy.png", "path_accuracy.nc"):
        assert (out / name).stat().st_size > 0
    assert "nan" not in (out / "path_accuracy.csv").read_text().lower()
    ds = xr.open_dataset(out / "path_accuracy.nc")
    assert list(ds.valid.values) == [True, True, False]
    assert ds.rms_linear.attrs["units"] == "mm"
    assert run(["path", str(tmp_path / "none.csv"), "--out", str(out)]) == 2
    assert run(["path", str(p), "--out", str(out), "--spec-linear", "-1"]) == 2


def test_limb_contributions_match_the_propagation_module(head):
    """The coupled limb parts are Eq. 18's coupled indices (another developer's module, if present)."""
    pytest.importorskip("pkmerror.propagation", reason="pkmerror.propagation not in this tree yet")
    poses = np.array([[540.0, 0.3, -0.2], [520.0, -0.1, 0.25]])
    ix = pe.propagation_indices(head, poses, method="analytic", model=4)
    ds = path_accuracy(head, poses[:, 0], poses[:, 1], poses[:, 2])
    np.testing.assert_allclose(ds.limb_linear.values, ix.etac_l.transpose("pose", "limb").values, rtol=1e-10)
    np.testing.assert_allclose(ds.limb_angular.values, ix.etac_a.transpose("pose", "limb").values, rtol=1e-10)
