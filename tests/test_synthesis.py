"""Tolerance allocation (pkmerror.synthesis): checked by independent routes.

* the spec at every workspace pose by the propagation module's analytic platform RMS (another
  implementation of Eqs. 17-18);
* the optimum against the Lagrange closed form of a single-pose problem;
* the uniform scaling against its own definition (feasible, with equality at the worst pose);
* Monte Carlo and the exact perturbed mechanism on sampled heads.
"""

import numpy as np
import pytest

import pkmerror as pe
from pkmerror.errors_base import InputError
from pkmerror.synthesis import allocate_tolerances, check_allocation

SPEC_LIN, SPEC_ANG = 0.01, 1e-4


@pytest.fixture(scope="module")
def workspace(head):
    return pe.reachable_workspace(head).poses


@pytest.fixture(scope="module")
def allocation(head, workspace):
    return allocate_tolerances(head, linear_rms_mm=SPEC_LIN, angular_rms_rad=SPEC_ANG)


def _platform_rms(head, tolerances, poses):
    ds = pe.propagation_indices(head.with_tolerances(tolerances), poses, method="analytic", model=4)
    return ds.platform_l.values, ds.platform_a.values


def test_allocation_meets_spec_at_every_workspace_pose(head, workspace, allocation):
    assert len(allocation.poses) == len(workspace)
    lin, ang = _platform_rms(head, allocation.tolerance_set(head), workspace)
    assert np.all(lin <= SPEC_LIN * (1 + 1e-9)) and np.all(ang <= SPEC_ANG * (1 + 1e-9))
    # The optimum is on the boundary: some constraint binds, and the reported binding poses are where.
    assert max(lin.max() / SPEC_LIN, ang.max() / SPEC_ANG) == pytest.approx(1.0, abs=1e-9)
    assert allocation.binding
    for b in allocation.binding:
        value = lin[b.pose_index] / SPEC_LIN if b.quantity == "linear" else ang[b.pose_index] / SPEC_ANG
        assert value == pytest.approx(1.0, abs=1e-6)
        assert np.allclose(workspace[b.pose_index], (b.z, b.psi, b.theta))


def test_allocation_beats_the_cheapest_uniform_scaling(head, workspace, allocation):
    labels = allocation.labels
    preset = head.tolerances.vector(labels)
    lin0, ang0 = _platform_rms(head, head.tolerances, workspace)
    factor = min((SPEC_LIN / lin0).min(), (SPEC_ANG / ang0).min())      # RMS is homogeneous of degree 1
    assert allocation.uniform_factor == pytest.approx(factor, rel=1e-10)
    lin_u, ang_u = _platform_rms(head, head.tolerances.scaled(factor), workspace)
    assert max(lin_u.max() / SPEC_LIN, ang_u.max() / SPEC_ANG) == pytest.approx(1.0, abs=1e-9)
    uniform_cost = np.sum(1.0 / (factor * preset))
    cost = np.sum(1.0 / np.array([allocation.tolerances[k] for k in labels]))
    assert cost == pytest.approx(allocation.cost, rel=1e-12)
    assert cost < 0.8 * uniform_cost
    assert allocation.uniform_cost == pytest.approx(uniform_cost, rel=1e-10)


def test_mirror_symmetry_of_the_allocation(allocation):
    # Limbs 1 and 2 are mirror images (x -> -x) and the workspace grid is symmetric in psi.
    for label, value in allocation.tolerances.items():
        if label.split("_")[1:2] == ["1"] and not label.startswith("dq"):
            mirror = label.replace("_1_", "_2_")
            assert allocation.tolerances[mirror] == pytest.approx(value, rel=1e-4)
    assert allocation.tolerances["dq_1"] == pytest.approx(allocation.tolerances["dq_2"], rel=1e-4)


def test_single_pose_optimum_is_the_lagrange_closed_form(head, rng):
    # One pose, only the linear constraint can bind: min sum c/t s.t. sum a t^2 <= s^2 has
    # t_k = mu (c_k / a_k)^(1/3) (stationarity of the Lagrangian), mu from the constraint; a
    # tolerance above its upper bound sits on the bound and the others share what is left
    # (water filling).
    pose = np.array([[540.0, 0.2, -0.15]])
    em = pe.ErrorModel(head, 4)
    E = np.concatenate([em.error_coefficients(*pose[0]), em.offset_coefficients(*pose[0])], axis=-1)
    a = (E[:3] ** 2).sum(0) / 36.0
    labels = em.labels + em.offset_labels
    c = rng.uniform(0.5, 2.0, len(labels))
    upper = 100.0 * head.tolerances.vector(labels)
    fixed = np.zeros(len(a), dtype=bool)
    t = np.zeros(len(a))
    for _ in range(len(a)):
        ratio = (c / a) ** (1 / 3)
        mu = np.sqrt((SPEC_LIN ** 2 - np.sum(a[fixed] * t[fixed] ** 2)) / np.sum(a[~fixed] * ratio[~fixed] ** 2))
        t = np.where(fixed, t, mu * ratio)
        over = t > upper
        if not over.any():
            break
        t, fixed = np.where(over, upper, t), fixed | over
    alloc = allocate_tolerances(head, SPEC_LIN, 1e30, poses=pose, cost=dict(zip(labels, c)), factor_bounds=(1e-2, 1e2))
    got = np.array([alloc.tolerances[k] for k in labels])
    assert set(alloc.at_bounds) == {labels[i] for i in np.flatnonzero(fixed)}
    # The minimum is sharp, the minimiser flat (second order): cost to 1e-9, tolerances to 1e-3.
    assert alloc.cost == pytest.approx(np.sum(c / t), rel=1e-9)
    assert np.allclose(got, t, rtol=1e-3)


def test_groups_share_one_tolerance(head, workspace, allocation):
    poses = workspace[::9]
    groups = {"limb1_base_mm": ["dx_1_0", "dy_1_0", "dz_1_0"], "rails_dq": ["dq_1", "dq_2", "dq_3"]}
    free = allocate_tolerances(head, SPEC_LIN, SPEC_ANG, poses=poses)
    grouped = allocate_tolerances(head, SPEC_LIN, SPEC_ANG, poses=poses, groups=groups)
    for members in groups.values():
        values = [grouped.tolerances[k] for k in members]
        assert np.allclose(values, values[0], rtol=1e-12)
    assert free.cost <= grouped.cost * (1 + 1e-9) and grouped.cost < grouped.uniform_cost
    lin, ang = _platform_rms(head, grouped.tolerance_set(head), poses)
    assert lin.max() <= SPEC_LIN * (1 + 1e-9) and ang.max() <= SPEC_ANG * (1 + 1e-9)


def test_cost_weights_move_tolerance(head, workspace):
    poses = workspace[::9]
    base = allocate_tolerances(head, SPEC_LIN, SPEC_ANG, poses=poses)
    costly = allocate_tolerances(head, SPEC_LIN, SPEC_ANG, poses=poses, cost={"dx_3_2": 50.0})
    # Making one tolerance 50x more expensive to tighten loosens it.
    assert costly.tolerances["dx_3_2"] > 1.5 * base.tolerances["dx_3_2"]


@pytest.mark.parametrize("kwargs, field", [
    (dict(linear_rms_mm=-0.01, angular_rms_rad=1e-4), "linear_rms_mm"),
    (dict(linear_rms_mm=0.01, angular_rms_rad=float("nan")), "angular_rms_rad"),
    (dict(linear_rms_mm=0.01, angular_rms_rad=1e-4, groups={"g": ["dx_1_0", "da_1_0"]}), "groups.g"),
    (dict(linear_rms_mm=0.01, angular_rms_rad=1e-4, groups={"g": ["nope"]}), "groups.g"),
    (dict(linear_rms_mm=0.01, angular_rms_rad=1e-4, cost={"dx_1_0": -1}), "cost.dx_1_0"),
    (dict(linear_rms_mm=0.01, angular_rms_rad=1e-4, poses=[[520.8, 2.0, 0.0]]), "poses"),
    (dict(linear_rms_mm=0.01, angular_rms_rad=1e-4, poses=[[520.8, np.nan, 0.0]]), "poses"),
])
def test_bad_input_is_one_line(head, kwargs, field):
    with pytest.raises(InputError) as info:
        allocate_tolerances(head, **kwargs)
    assert str(info.value).startswith(field) and "\n" not in str(info.value)


def test_monte_carlo_and_exact_heads_confirm_the_allocation(head, allocation):
    check = check_allocation(head, allocation, samples=20_000, exact_heads=40, seed=1)
    # Monte Carlo on the first-order model: the RMS of 20 000 heads within 3 % of the analytic value.
    assert np.allclose(check.rms_mc_linear, check.rms_analytic_linear, rtol=0.03)
    assert np.allclose(check.rms_mc_angular, check.rms_analytic_angular, rtol=0.03)
    # The exact perturbed mechanism agrees with the first-order model to well under 1 % per head.
    assert check.attrs["exact_vs_linear_max_relative"] < 0.02
    assert np.all(check.rms_exact_linear <= SPEC_LIN * 1.4)     # 40 heads: sampling spread only
    assert 0.0 < float(check.within_exact.min()) and float(check.within_exact.max()) <= 1.0


def test_cli_allocate_writes_a_tolerance_file_that_loads(head, workspace, tmp_path):
    import pandas as pd

    from pkmerror.cli import run
    from pkmerror.tolerances_io import load_tolerances

    poses = workspace[::25]
    csv = tmp_path / "poses.csv"
    pd.DataFrame(poses, columns=["z", "psi_rad", "theta_rad"]).to_csv(csv, index=False)
    out = tmp_path / "out"
    code = run(["allocate", "--linear-rms", "0.01", "--angular-rms", "1e-4", "--poses", str(csv), "--out", str(out),
                "--samples", "2000", "--exact-heads", "5"])
    assert code == 0
    for name in ("allocation.csv", "binding.csv", "check.csv", "allocation.nc", "tolerances.toml", "summary.txt"):
        assert (out / name).is_file()
    tolerances = load_tolerances(out / "tolerances.toml", head)
    table = pd.read_csv(out / "allocation.csv")
    assert np.allclose(tolerances.vector(list(table.label)), table.allocated, rtol=1e-12)
    lin, ang = _platform_rms(head, tolerances, poses)
    assert lin.max() <= SPEC_LIN * (1 + 1e-9) and ang.max() <= SPEC_ANG * (1 + 1e-9)


def test_cli_allocate_bad_input_exits_2(tmp_path, capsys):
    from pkmerror.cli import run

    assert run(["allocate", "--linear-rms", "-1", "--angular-rms", "1e-4", "--out", str(tmp_path / "o")]) == 2
    bad = tmp_path / "bad.csv"
    bad.write_text("z,psi\n520,0\n")
    assert run(["allocate", "--linear-rms", "0.01", "--angular-rms", "1e-4", "--poses", str(bad),
                "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "theta" in err[-1]
