"""Error propagation indices (model.md §9): closed forms, Monte Carlo, symmetries, reproducibility.

Every check is against an independent route: the spec's reference values, finite differences of
the exact perturbed limb chain, the label-by-label sum over E, closed forms of the normal
distribution, the mirror symmetry of the head, and a naive Monte Carlo written out here.
"""

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import pkmerror as pe
from pkmerror import propagation as pr
from pkmerror.errors_base import InputError, PresetError
from pkmerror.tolerances import Tolerances, parse_tolerances, tolerance_table

from _reference import REFERENCE


@pytest.fixture(scope="module")
def grid(head):
    """A small grid symmetric in psi: 3 heights x 5 x 5 (psi, theta) nodes, all feasible."""
    z = head.z_home + np.array([-40.0, 0.0, 40.0])
    angles = np.radians([-16.0, -8.0, 0.0, 8.0, 16.0])
    Z, P, T = np.meshgrid(z, angles, angles, indexing="ij")
    poses = np.column_stack([Z.ravel(), P.ravel(), T.ravel()])
    assert np.all(head.inverse_kinematics(*poses.T).feasible)
    return poses


@pytest.fixture(scope="module")
def grid_analytic(head, grid):
    return pe.propagation_indices(head, grid, method="analytic")


@pytest.fixture(scope="module")
def few(head):
    """Three feasible poses and their maps."""
    poses = np.array([[head.z_home, 0.0, 0.0], [head.z_home + 50, 0.3, -0.2], [head.z_home - 60, -0.35, 0.25]])
    em = pe.ErrorModel(head, 4)
    kin = head.inverse_kinematics(*poses.T)
    c = em.evaluate(kin)
    return poses, em, kin, c, pr.propagation_maps(em, kin, c.E, c.Eq)


def _mirror_index(poses):
    """Index of the pose (z, -psi, theta) for every pose of a psi-symmetric grid."""
    key = {tuple(np.round(p, 9)): i for i, p in enumerate(poses)}
    return np.array([key[tuple(np.round([p[0], -p[1], p[2]], 9))] for p in poses])


# ------------------------------------------------------------------------------------------------
# Analytic indices
# ------------------------------------------------------------------------------------------------
def test_analytic_indices_match_spec_reference_values(head):
    ref = json.loads(REFERENCE.read_text())
    values = ref["propagation_indices_analytic_model4_paper68_defaults"]
    ds = pe.propagation_indices(head, np.array(ref["poses"]), method="analytic", model=4)
    for name in ("eta_l", "eta_a", "etac_l", "etac_a"):
        np.testing.assert_allclose(ds[name].values, np.array(values[name]), rtol=1e-9, atol=0, err_msg=name)
    assert ds["eta_l"].attrs["units"] == "mm" and ds["eta_a"].attrs["units"] == "rad"


def test_individual_limb_map_is_the_exact_open_chain_derivative(head, few):
    """Columns of the individual-limb map = central differences of the exact perturbed chain (Eq. 6)."""
    from pkmerror.chains import chain_transform, joint_values
    from pkmerror.kinematics import limb_chains
    from pkmerror.screw import pose_difference

    poses, em, kin, c, maps = few
    body = {"da": 0, "db": 1, "dg": 2, "dx": 3, "dy": 4, "dz": 5}
    h = 1e-4   # central differences: truncation ~h^2/6, rounding ~1e-13 mm / h
    for k, chain in enumerate(limb_chains(head)):
        frames = kin.frames[k][1]
        values = joint_values(chain, frames)
        nominal = chain_transform(chain, values)
        columns = []
        for label in (maps.variables[j] for j in maps.limb_variables[k]):
            def perturbed(step):
                v = values.copy()
                errors = np.zeros((chain.n_slots, 6))
                if label.startswith("dq_"):
                    v[0] += step
                elif label.startswith("dth_"):
                    v[1 + chain.passive.index(label.split("_")[2])] += step
                else:
                    comp, _, slot = label.split("_")
                    errors[int(slot), body[comp]] = step
                return pose_difference(chain_transform(chain, v, errors), nominal)
            twist = (perturbed(h) - perturbed(-h)) / (2 * h)       # (dphi; dp of o')
            columns.append(np.concatenate([twist[3:], twist[:3]]))  # rows dx..dg
        expected = np.array(columns).T * maps.sigma[maps.limb_variables[k]]
        np.testing.assert_allclose(maps.individual[k][1], expected, rtol=0, atol=1e-8 * np.abs(expected).max())


def test_coupled_index_is_the_label_by_label_sum_over_E(head, few):
    poses, em, kin, c, maps = few
    tol = head.tolerances
    values = pr.analytic_indices(maps)
    for limb in (1, 2, 3):
        cols = [n for n, lbl in enumerate(em.labels) if lbl.split("_")[1] == str(limb)]
        sig = np.array([tol.of(em.labels[n]) for n in cols]) / 6
        sq = tol.actuator_offset_mm / 6
        offset = c.Eq[:, :, limb - 1]
        lin = np.sqrt(np.sum(sig**2 * c.E[:, :3, cols] ** 2, axis=(1, 2)) + sq**2 * np.sum(offset[:, :3] ** 2, -1))
        ang = np.sqrt(np.sum(sig**2 * c.E[:, 3:, cols] ** 2, axis=(1, 2)) + sq**2 * np.sum(offset[:, 3:] ** 2, -1))
        np.testing.assert_allclose(values["etac_l"][:, limb - 1], lin, rtol=1e-12)
        np.testing.assert_allclose(values["etac_a"][:, limb - 1], ang, rtol=1e-12)
    # the full platform error: trace of E Sigma E^T
    sigma = tol.sigma(em.labels)
    cov = pr.platform_covariance(c.E, c.Eq, sigma, tol.actuator_offset_mm / 6)
    np.testing.assert_allclose(values["platform_l"], np.sqrt(np.trace(cov[:, :3, :3], axis1=1, axis2=2)), rtol=1e-12)
    np.testing.assert_allclose(values["platform_a"], np.sqrt(np.trace(cov[:, 3:, 3:], axis1=1, axis2=2)), rtol=1e-12)


def test_single_error_closed_form(head, few):
    """Only dx_1_0 (a translation of limb 1's base frame) toleranced: eta_l,1 = T/6 exactly."""
    poses, em, kin, c, _ = few
    zero = Tolerances(0.0, 0.0, 0.0, 0.0).with_overrides({"dx_1_0": 0.06})
    maps = pr.propagation_maps(em, kin, c.E, c.Eq, zero)
    values = pr.analytic_indices(maps)
    np.testing.assert_allclose(values["eta_l"][:, 0], 0.01, rtol=1e-14)
    np.testing.assert_array_equal(values["eta_l"][:, 1:], 0.0)
    np.testing.assert_array_equal(values["eta_a"], 0.0)
    n = em.labels.index("dx_1_0")
    np.testing.assert_allclose(values["etac_l"][:, 0], 0.01 * np.linalg.norm(c.E[:, :3, n], axis=-1), rtol=1e-12)


def test_per_limb_tolerances_and_homogeneity(head, few):
    poses, em, kin, c, maps = few
    base = pr.analytic_indices(maps)
    doubled = pr.analytic_indices(pr.propagation_maps(em, kin, c.E, c.Eq, head.tolerances.scaled(2.0)))
    for name in ("eta_l", "eta_a", "etac_l", "etac_a", "platform_l"):
        np.testing.assert_allclose(doubled[name], 2 * base[name], rtol=1e-13)
    limb3 = head.tolerances.with_limb(3, position=0.0, orientation=0.0, actuator_offset=0.0, passive_joint=0.0)
    values = pr.analytic_indices(pr.propagation_maps(em, kin, c.E, c.Eq, limb3))
    np.testing.assert_array_equal(values["eta_l"][:, 2], 0.0)
    np.testing.assert_array_equal(values["etac_a"][:, 2], 0.0)
    np.testing.assert_allclose(values["eta_l"][:, :2], base["eta_l"][:, :2], rtol=1e-14)


def test_individual_angular_index_is_pose_independent(head, rng):
    poses = np.column_stack([head.z_home + rng.uniform(-120, 120, 60), rng.uniform(-0.4, 0.4, 60),
                             rng.uniform(-0.4, 0.4, 60)])
    poses = poses[head.inverse_kinematics(*poses.T).feasible]
    assert len(poses) > 20
    eta_a = pe.propagation_indices(head, poses)["eta_a"].values
    np.testing.assert_allclose(eta_a, np.broadcast_to(eta_a[0], eta_a.shape), rtol=1e-12, atol=0)


def test_individual_linear_index_grows_with_z(head):
    z = head.z_home + np.linspace(-120, 120, 7)
    eta_l = pe.propagation_indices(head, np.column_stack([z, 0 * z, 0 * z]))["eta_l"].values
    assert np.all(np.diff(eta_l, axis=0) > 0)


def test_relative_deviations_follow_eqs_19_20(grid_analytic):
    ds = grid_analytic
    np.testing.assert_allclose(ds["rho_l"], 1 - ds["etac_l"] / ds["eta_l"], rtol=1e-13)
    sums = ds["eta_a"].sum("limb")
    np.testing.assert_allclose(ds["rho_a_terminal"], (sums - ds["etac_a"].sum("limb")) / sums, rtol=1e-13)
    np.testing.assert_allclose(ds["rho_l_platform"], 1 - ds["platform_l"] / ds["eta_l"].sum("limb"), rtol=1e-13)
    # compensation: every limb's coupled linear error is below its open-chain error here
    assert np.all(ds["rho_l"].values > 0)


def test_limbs_1_2_mirror_and_limb_3_symmetric_about_psi(grid, grid_analytic):
    ds = grid_analytic
    mirror = _mirror_index(grid)
    for name in ("eta_l", "etac_l", "etac_a", "rho_l", "rho_a"):
        v = ds[name].values
        np.testing.assert_allclose(v[:, 0], v[mirror, 1], rtol=1e-9, err_msg=name)
        np.testing.assert_allclose(v[:, 2], v[mirror, 2], rtol=1e-9, err_msg=name)
    for name in ("eta_l_total", "etac_l_total", "platform_l", "platform_a"):
        np.testing.assert_allclose(ds[name].values, ds[name].values[mirror], rtol=1e-9, err_msg=name)


def test_gaussian_mean_norm_closed_forms():
    # chi with 1, 2, 3 degrees of freedom, scaled
    np.testing.assert_allclose(pr.gaussian_mean_norm(np.diag([4.0, 0, 0])), 2 * math.sqrt(2 / math.pi), rtol=1e-13)
    np.testing.assert_allclose(pr.gaussian_mean_norm(np.diag([1.0, 1.0, 0])), math.sqrt(math.pi / 2), rtol=1e-13)
    np.testing.assert_allclose(pr.gaussian_mean_norm(9e-6 * np.eye(3)), 3e-3 * 2 * math.sqrt(2 / math.pi), rtol=1e-13)
    assert pr.gaussian_mean_norm(np.zeros((3, 3))) == 0.0
    # an anisotropic spectrum against a dense plain trapezoid rule in u = log s
    eig = np.array([1.0, 1e-3, 1e-6])
    u = np.arange(-80.0, 80.0, 0.005)
    log_p = -0.5 * np.sum(np.log1p(2 * np.exp(u)[:, None] * eig / eig.sum()), axis=-1)
    dense = math.sqrt(eig.sum()) * 0.005 * np.sum(-np.expm1(log_p) * np.exp(-0.5 * u)) / (2 * math.sqrt(math.pi))
    np.testing.assert_allclose(pr.gaussian_mean_norm(np.diag(eig)), dense, rtol=1e-10)


# ------------------------------------------------------------------------------------------------
# Monte Carlo
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def monte_carlo(few):
    return pr.monte_carlo_indices(few[4], samples=20_000, seed=11)


def test_monte_carlo_rms_and_mean_agree_with_the_exact_values(few, monte_carlo):
    """RMS^2 within 4.5 standard errors (Var |x|^2 = 2 tr C^2 for a normal x); means likewise."""
    maps = few[4]
    exact = pr.analytic_indices(maps)
    n = 20_000
    for k in range(maps.n_limbs):
        for base, scaled in (("eta", maps.individual[k]), ("etac", maps.coupled[k])):
            for part, rows in (("l", slice(0, 3)), ("a", slice(3, 6))):
                a = scaled[:, rows]
                cov = a @ np.swapaxes(a, -1, -2)
                se_square = np.sqrt(2 * np.trace(cov @ cov, axis1=1, axis2=2) / n)
                name = f"{base}_{part}"
                mc_square = monte_carlo[name + "_rms"][:, k] ** 2
                assert np.all(np.abs(mc_square - exact[name][:, k] ** 2) < 4.5 * se_square), name
                assert np.all(np.abs(monte_carlo[name][:, k] - exact[name + "_mean"][:, k])
                              < 4.5 * monte_carlo[name + "_sem"][:, k]), name
    ratio = monte_carlo["etac_l"] / monte_carlo["etac_l_rms"]
    assert np.all((ratio > 0.78) & (ratio < 0.95))   # between 1-D sqrt(2/pi) and isotropic 3-D 0.92


def test_monte_carlo_equals_a_naive_sampling_of_the_same_errors(head, few, monte_carlo):
    """The accumulated norms equal a direct evaluation t = E eps + Eq dq on sample_errors' draws."""
    poses, em, kin, c, maps = few
    x = pr.sample_errors(maps.variables, head.tolerances, 20_000, seed=11)     # (N, n_var), mm / rad
    n_err = len(em.labels)
    eps, dq = x[:, :n_err], x[:, n_err:n_err + 3]
    platform = np.einsum("pij,nj->pni", c.E, eps) + np.einsum("pij,nj->pni", c.Eq, dq)   # (P, N, 6)
    np.testing.assert_allclose(monte_carlo["platform_l"], np.linalg.norm(platform[..., :3], axis=-1).mean(-1),
                               rtol=1e-11)
    limb2 = [n for n, lbl in enumerate(em.labels) if lbl.split("_")[1] == "2"]
    coupled = np.einsum("pij,nj->pni", c.E[:, :, limb2], eps[:, limb2]) + c.Eq[:, None, :, 1] * dq[None, :, 1, None]
    np.testing.assert_allclose(monte_carlo["etac_a"][:, 1], np.linalg.norm(coupled[..., 3:], axis=-1).mean(-1),
                               rtol=1e-11)


def test_same_seed_same_numbers_other_seed_other_numbers(few):
    maps = few[4].take(slice(0, 2))
    a = pr.monte_carlo_indices(maps, samples=5000, seed=3)
    b = pr.monte_carlo_indices(maps, samples=5000, seed=3)
    c = pr.monte_carlo_indices(maps, samples=5000, seed=4)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name])
    assert not np.array_equal(a["eta_l"], c["eta_l"])


def test_results_independent_of_the_pose_chunking(head, grid):
    """Bit-identical for any chunk size and for any subset of poses (common random numbers)."""
    poses = grid[::5]
    ref = pe.propagation_indices(head, poses, method="montecarlo", samples=5000, seed=2, chunk_poses=len(poses))
    for chunk in (1, 4):
        other = pe.propagation_indices(head, poses, method="montecarlo", samples=5000, seed=2, chunk_poses=chunk)
        for name in ("eta_l", "etac_a", "platform_l", "rho_l_terminal"):
            np.testing.assert_array_equal(other[name].values, ref[name].values)
    part = pe.propagation_indices(head, poses[3:7], method="montecarlo", samples=5000, seed=2)
    np.testing.assert_array_equal(part["etac_l"].values, ref["etac_l"].values[3:7])


@settings(max_examples=12, deadline=None)
@given(chunk=st.integers(1, 4), workers=st.integers(1, 3), samples=st.integers(1, 2 * 4096 + 5))
def test_chunking_and_threads_never_change_the_numbers(few, chunk, workers, samples):
    maps = few[4]
    ref = pr.monte_carlo_indices(maps, samples, seed=7, chunk_poses=maps.n_poses)
    other = pr.monte_carlo_indices(maps, samples, seed=7, chunk_poses=chunk, workers=workers)
    for name in ref:
        np.testing.assert_array_equal(other[name], ref[name], err_msg=name)


@settings(max_examples=15, deadline=None)
@given(st.lists(st.floats(0.0, 10.0), min_size=4, max_size=4))
def test_mean_square_index_is_additive_over_tolerance_kinds(few, factors):
    """eta^2 = sum over kinds of T_kind^2 eta_kind^2 (independent errors, RMS exactly additive)."""
    poses, em, kin, c, _ = few
    base = Tolerances(0.02, 1e-4, 0.01, 3e-4)
    kinds = [Tolerances(0.02, 0, 0, 0), Tolerances(0, 1e-4, 0, 0), Tolerances(0, 0, 0.01, 0), Tolerances(0, 0, 0, 3e-4)]
    scaled = Tolerances(*(f * v for f, v in zip(factors, (0.02, 1e-4, 0.01, 3e-4))))
    total = pr.analytic_indices(pr.propagation_maps(em, kin, c.E, c.Eq, scaled))
    parts = [pr.analytic_indices(pr.propagation_maps(em, kin, c.E, c.Eq, t)) for t in kinds]
    for name in ("eta_l", "eta_a", "etac_l", "etac_a", "platform_l"):
        expected = sum(f**2 * p[name] ** 2 for f, p in zip(factors, parts))
        np.testing.assert_allclose(total[name] ** 2, expected, rtol=1e-12, atol=1e-30)
    assert base.of("dth_1_R") == 3e-4


def test_fewer_samples_are_a_prefix_of_more(head):
    labels = ("dx_1_0", "da_1_0", "dq_1")
    small = pr.sample_errors(labels, head.tolerances, pr.SAMPLE_BLOCK + 10, seed=9)
    large = pr.sample_errors(labels, head.tolerances, 3 * pr.SAMPLE_BLOCK, seed=9)
    np.testing.assert_array_equal(small, large[: len(small)])
    # the block stream is SeedSequence(seed).spawn(...)[block]
    child = np.random.SeedSequence(9).spawn(2)[1]
    z = np.random.Generator(np.random.PCG64(child)).standard_normal((5, 3))
    np.testing.assert_array_equal(large[pr.SAMPLE_BLOCK:pr.SAMPLE_BLOCK + 5], z * head.tolerances.sigma(labels))


def test_truncated_sampling_stays_within_half_the_tolerance(head, few):
    tol = head.tolerances.with_truncation(True).with_overrides({"dx_1_0": 0.05})
    labels = ("dx_1_0", "dy_2_1", "da_3_0", "dq_2", "dth_3_S1")
    x = pr.sample_errors(labels, tol, 50_000, seed=1)
    half = tol.vector(labels) / 2
    assert np.all(np.abs(x) <= half)
    assert np.all(np.abs(x).max(axis=0) > 0.97 * half)          # the tails are reached
    np.testing.assert_allclose(x.std(axis=0) / (half / 3), math.sqrt(pr.TRUNCATED_VARIANCE), rtol=0.02)
    # the analytic RMS with truncation is exact: compare with the truncated Monte Carlo
    maps = few[4].take(slice(0, 1))
    mc = pr.monte_carlo_indices(maps, samples=20_000, seed=5, truncate=True)
    exact = pr.analytic_indices(maps, truncate=True)
    np.testing.assert_allclose(mc["platform_l_rms"], exact["platform_l"], rtol=0.02)


# ------------------------------------------------------------------------------------------------
# Dataset, tables, figures, validation, CLI
# ------------------------------------------------------------------------------------------------
def test_dataset_is_labelled_and_round_trips(tmp_path, head, few):
    ds = pe.propagation_indices(head, few[0], method="both", samples=3000, seed=1)
    assert dict(ds.sizes) == {"estimator": 2, "pose": 3, "limb": 3}
    assert list(ds["limb"].values) == [1, 2, 3]
    assert ds["z"].attrs["units"] == "mm" and ds["rho_l"].attrs["units"] == "1"
    for name in ds.data_vars:
        if name in ("valid", "reason"):
            continue
        assert "units" in ds[name].attrs, name
        assert np.all(np.isfinite(ds[name].values)), name
    assert ds["feasible"].values.all()
    an = ds.sel(estimator="analytic")
    np.testing.assert_array_equal(an["eta_l"], an["eta_l_rms"])
    path = tmp_path / "p.nc"
    ds.to_netcdf(path)
    import xarray as xr

    back = xr.open_dataset(path)
    np.testing.assert_array_equal(back["etac_l"].values, ds["etac_l"].values)
    assert back.attrs["samples"] == 3000 and back.attrs["model"] == 4
    assert json.loads(back.attrs["tolerances"])["position_mm"] == 0.02


def test_tables_8_and_9(grid_analytic):
    t8 = pr.limb_deviation_table(grid_analytic)
    np.testing.assert_allclose(t8.loc[1].values[:4], t8.loc[2].values[:4], rtol=1e-9)    # mirror limbs
    np.testing.assert_allclose(t8.loc[3, "rho_l mean %"], 100 * grid_analytic["rho_l"].sel(limb=3).mean(), rtol=1e-12)
    assert t8.loc[1, "paper rho_l mean %"] == 56.6 and t8.loc[3, "paper rho_l mean %"] == 43.2
    assert "differ" in t8.attrs["note"]
    t9 = pr.terminal_deviation_table(grid_analytic)
    np.testing.assert_allclose(t9.loc["rho_l (Eq. 20)", "max %"], 100 * grid_analytic["rho_l_terminal"].max(),
                               rtol=1e-12)
    assert t9.loc["rho_l (Eq. 20)", "paper mean %"] == 47.7
    mean_based = pr.limb_deviation_table(grid_analytic, statistic="mean")
    assert not np.allclose(mean_based.values[:, :4], t8.values[:, :4])
    with pytest.raises(InputError, match="statistic"):
        pr.limb_deviation_table(grid_analytic, statistic="median")


def test_maps_share_one_scale_and_mirror_limbs(grid, grid_analytic):
    from matplotlib.collections import QuadMesh

    from pkmerror.plots.propagation import index_figure, terminal_figure

    fig = index_figure(grid_analytic, "etac_l", slices=1)
    meshes = [[c for c in ax.collections if isinstance(c, QuadMesh)] for ax in fig.axes[:-1]]   # last: colour bar
    meshes = [m[0] for m in meshes if m]
    assert len(meshes) == 9                                   # 3 limbs x (1 slice + 2 sections)
    assert len({m.get_clim() for m in meshes}) == 1           # one colour scale across limbs
    assert "µm" in fig.axes[-1].get_ylabel()
    limb1, limb2, limb3 = (np.ma.getdata(meshes[3 * r].get_array()).reshape(5, 5) for r in range(3))
    np.testing.assert_allclose(limb1, limb2[:, ::-1], rtol=1e-9)     # columns are psi
    np.testing.assert_allclose(limb3, limb3[:, ::-1], rtol=1e-9)
    fig = terminal_figure(grid_analytic, "a", slices=1, angle_unit="arcsec")
    assert "arcsec" in fig.axes[-1].get_ylabel()


def test_bad_input_is_rejected_with_a_clear_message(head, few):
    poses = few[0]
    with pytest.raises(InputError, match="method"):
        pe.propagation_indices(head, poses, method="sobol")
    with pytest.raises(InputError, match="samples"):
        pe.propagation_indices(head, poses, method="montecarlo", samples=0)
    with pytest.raises(InputError, match="seed"):
        pe.propagation_indices(head, poses, method="montecarlo", seed=-1)
    with pytest.raises(InputError, match="poses"):
        pe.propagation_indices(head, np.zeros((2, 2)))
    with pytest.raises(InputError, match="no pose is reachable"):
        pe.propagation_indices(head, [[head.z_home, 1.5, 1.5]])    # the links cannot reach
    with pytest.raises(InputError, match="model"):
        pe.propagation_indices(head, poses, model=7)


def test_negative_or_missing_tolerances_are_rejected(head):
    with pytest.raises(PresetError, match="tolerances.position"):
        Tolerances(position_mm=-0.01)
    with pytest.raises(PresetError, match="tolerances.errors.dx_1_0"):
        head.tolerances.with_overrides({"dx_1_0": -1.0})
    with pytest.raises(PresetError, match="tolerances.limb.3.orientation"):
        head.tolerances.with_limb(3, orientation=float("nan"))
    table = {"position": 0.02, "orientation": 20.0, "actuator_offset": 0.01}
    with pytest.raises(PresetError, match="passive_joint: missing"):
        parse_tolerances(table)
    with pytest.raises(PresetError, match="tolerances.limb.2.position"):
        parse_tolerances({**table, "passive_joint": 60.0, "limb": {"2": {"position": -1.0}}})
    with pytest.raises(PresetError, match="tolerances.position"):
        pe.load_mechanism("2pru-1prs", **{"tolerances.position": -0.02})


def test_tolerance_tables_as_data(head):
    parsed = parse_tolerances({"position": 0.02, "orientation": 20.0, "actuator_offset": 0.01, "passive_joint": 60.0,
                               "limb": {"3": {"position": 0.01, "passive_joint": 30.0}},
                               "errors": {"dx_3_0": 0.05, "dth_1_R": 10.0}})
    assert parsed.of("dy_3_1") == 0.01 and parsed.of("dx_3_0") == 0.05 and parsed.of("dy_1_1") == 0.02
    assert parsed.of("dth_3_S2") == pytest.approx(math.radians(30 / 3600))
    assert parsed.of("dth_1_R") == pytest.approx(math.radians(10 / 3600))
    # to_dict survives JSON (limb keys become strings), as a result file stores it
    assert Tolerances(**json.loads(json.dumps(parsed.to_dict()))) == parsed
    table = tolerance_table(head)
    assert len(table) == 68 + 3 + 10
    row = table.set_index("label").loc["da_2_0"]
    assert row["display_unit"] == "arcsec" and row["tolerance_display"] == pytest.approx(20.0)
    np.testing.assert_allclose(table["sigma"], table["tolerance"] / 6)


def test_second_preset_runs(head3):
    poses = np.array([[head3.z_home, 0.0, 0.0], [head3.z_home + 30, 0.1, -0.1]])
    ds = pe.propagation_indices(head3, poses)
    assert ds.sizes["limb"] == 3 and np.all(np.isfinite(ds["rho_l"].values))
    np.testing.assert_allclose(ds["eta_a"].values[0], ds["eta_a"].values[1], rtol=1e-12)


def test_cli_writes_dataset_tables_and_figures(tmp_path, head):
    from pkmerror.cli import run

    poses = tmp_path / "poses.csv"
    poses.write_text("z,psi,theta\n" + "\n".join(f"{head.z_home + dz},{p},{t}" for dz in (-20, 20)
                                                 for p in (-6, 0, 6) for t in (-6, 0, 6)) + "\n")
    out = tmp_path / "out"
    status = run(["propagate", "--out", str(out), "--poses", str(poses), "--samples", "2000", "--seed", "1",
                  "--method", "both", "--no-progress", "--slices", "1"])
    assert status == 0
    import xarray as xr

    ds = xr.open_dataset(out / "propagation.nc")
    assert list(ds["estimator"].values) == ["analytic", "montecarlo"] and ds.sizes["pose"] == 18
    for stem in ("table8_analytic", "table9_montecarlo", "table8_analytic_meannorm"):
        assert (out / "tables" / f"{stem}.csv").exists() and (out / "tables" / f"{stem}.md").exists()
    assert (out / "figures" / "fig8_linear_montecarlo.png").stat().st_size > 10_000
    assert run(["propagate", "--out", str(out), "--poses", str(tmp_path / "none.csv")]) == 2
    assert run(["propagate", "--out", str(out), "--samples", "0"]) == 2
