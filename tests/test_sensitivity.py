"""Sensitivity (Eqs. 15, 16) and identifiability (Table 4).

Independent routes: E columns by implicit differentiation of the exact closure equations of the
mechanism with the omitted constraints released (written here from the geometry, not from the
wrench code); the mirror symmetry of the head; model 4 -> model 3 as the couple weight goes to 0;
the expected zero-sensitivity sets of the spec (README "zero-sensitivity errors"); the reference
volumetric values of the independent implementation; a direct SVD of the explicitly stacked matrix.
"""

import numpy as np
import pytest
import xarray as xr
from hypothesis import given, settings, strategies as st
from scipy.spatial.transform import Rotation

import pkmerror as pe
from pkmerror.errors_base import InputError
from pkmerror.screw import adjoint, moment_about, reciprocal_product, transform
from pkmerror.sensitivity import (
    analyze_sensitivity,
    identifiability,
    local_sensitivity,
    sensitivity,
    sensitivity_norms,
    volumetric_indices,
)

MODELS = (1, 2, 3, 4)
MIRROR_MODEL = {1: 2, 2: 1, 3: 3, 4: 4}   # x -> -x swaps limbs 1, 2, hence {C1,F2,F3} <-> {F1,C2,F3}

EXPECTED_ZERO = {
    "paper68": {1: {"dy_1_0", "dy_1_1", "dz_1_2", "dz_1_3", "da_2_2"},
                2: {"dy_2_0", "dy_2_1", "dz_2_2", "dz_2_3", "da_1_2"},
                3: {"da_1_2", "da_2_2"},
                4: set()},
    "minimal61": {1: {"dy_1_0", "dy_1_1", "da_2_2"},
                  2: {"dy_2_0", "dy_2_1", "da_1_2"},
                  3: {"da_1_2", "da_2_2"},
                  4: set()},
}


def small_grid(head, half_deg=30.0, n=9, dz=80.0):
    """A feasible (z, psi, theta) grid symmetric in psi: ~200 poses for the 2PRU-1PRS head."""
    g = np.radians(np.linspace(-half_deg, half_deg, n))
    Z, P, T = np.meshgrid(head.z_home + np.array([-dz, 0.0, dz]), g, g, indexing="ij")
    poses = np.stack([Z.ravel(), P.ravel(), T.ravel()], axis=-1)
    return poses[head.inverse_kinematics(*poses.T).feasible]


@pytest.fixture(scope="module")
def grid(head):
    poses = small_grid(head)
    assert 150 <= len(poses) <= 250
    return poses


@pytest.fixture(scope="module")
def coefficients(head, grid):
    """E of the four models on the grid, both error sets: {error_set: (labels, {model: E})}."""
    out = {}
    for error_set in ("paper68", "minimal61"):
        labels = pe.source_errors(head, error_set)
        out[error_set] = (labels, {m: pe.ErrorModel(head, m, error_set).error_coefficients(*grid.T) for m in MODELS})
    return out


@pytest.fixture(scope="module")
def ident68(coefficients):
    labels, E = coefficients["paper68"]
    return identifiability(E, labels, union_over=(1, 2, 3))


# ---------------------------------------------------------------------------------------------
# Exact closure, released constraints, implicit differentiation (independent of the wrench code)
# ---------------------------------------------------------------------------------------------

def _kept(head, model):
    """Per limb: "F" (force kept: B stays in the R plane; a U's couple released, U + released couple = S),
    "C" (couple kept, force released: B free along the R axis, U2 axis stays normal to it)."""
    rows = head.models[model]
    kept = []
    for limb in head.limbs:
        mine = {r[0] for r in rows if r[1:] == str(limb.index)}
        assert mine in ({"F"}, {"C"}), "only the square models are released this way"
        kept.append(mine.pop())
    return kept


def _exp(eps):
    """Exp(eps) = Trans(dp) Rot(dphi), eps = (dalpha, dbeta, dgamma, dx, dy, dz) (model.md §10)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(eps[:3]).as_matrix()
    T[:3, 3] = eps[3:]
    return T


def closure_residual(head, kin, i, kept, x, base_error, link_error, platform_error):
    """Closure equations (6,) of the released mechanism at pose ``i`` for a platform pose perturbation
    ``x = (dp, dphi)`` (R = exp(dphi) R0) and, per limb, a base-slot error (6), a link-length error (mm)
    and a last-slot (platform) error (6)."""
    p0, R0 = kin.position[i], kin.rotation[i]
    P0 = np.eye(4)
    P0[:3, :3], P0[:3, 3] = R0, p0
    P = np.eye(4)
    P[:3, :3] = Rotation.from_rotvec(x[3:]).as_matrix() @ R0
    P[:3, 3] = p0 + x[:3]
    out = []
    for k, limb in enumerate(head.limbs):
        last = kin.frames[k][i, -1]                          # nominal last slot frame, world
        # The limb's end body is P . N^-1 . Exp(eps)^-1, N^-1 = P0^-1 . last (nominal).
        end = P @ np.linalg.inv(P0) @ last @ np.linalg.inv(_exp(platform_error[k]))
        c = np.linalg.inv(last) @ np.append(kin.B[i, k], 1.0)   # distal joint centre in the end body
        axis_local = last[:3, :3].T @ (R0 @ limb.platform_axis)  # U2 / S3 axis in the end body
        B_world = (end @ c)[:3]
        axis_world = end[:3, :3] @ axis_local
        base = np.linalg.inv(_exp(base_error[k]))                # into the limb's perturbed base frame
        B = (base @ np.append(B_world, 1.0))[:3]
        axis = base[:3, :3] @ axis_world
        A, s, n = limb.base_point, limb.rail, limb.revolute_axis
        link = B - A - kin.q[i, k] * s
        length = head.a + link_error[k]
        if kept[k] == "F":
            out += [(B - A) @ n, np.linalg.norm(link) - length]
        else:
            out += [np.linalg.norm(link - (link @ n) * n) - length, axis @ n]
    return np.array(out)


def exact_columns(head, model, poses, labels, h=1e-5):
    """E columns (N, 6, len(labels)) of base, link-length and platform-slot errors, by implicit
    differentiation of the released closure (central differences)."""
    kin = head.inverse_kinematics(*np.asarray(poses).T)
    kept = _kept(head, model)
    n_limbs = head.n_limbs
    slot_components = ("da", "db", "dg", "dx", "dy", "dz")   # body-twist order of an eps 6-vector
    out = np.empty((len(poses), 6, len(labels)))
    for i in range(len(poses)):
        zero = (np.zeros(6), np.zeros((n_limbs, 6)), np.zeros(n_limbs), np.zeros((n_limbs, 6)))

        def r(x=None, base=None, link=None, plat=None):
            return closure_residual(head, kin, i, kept, zero[0] if x is None else x,
                                    zero[1] if base is None else base, zero[2] if link is None else link,
                                    zero[3] if plat is None else plat)

        J = np.empty((6, 6))
        for j in range(6):
            d = np.zeros(6)
            d[j] = h
            J[:, j] = (r(x=d) - r(x=-d)) / (2 * h)
        for col, label in enumerate(labels):
            comp, limb, slot = label.split("_")
            k, slot = int(limb) - 1, int(slot)
            n_slots = kin.frames[k].shape[-3]
            d = np.zeros((n_limbs, 6))
            if slot == 0 or slot == n_slots - 1:
                d[k, slot_components.index(comp)] = h
                key = "base" if slot == 0 else "plat"
                df = (r(**{key: d}) - r(**{key: -d})) / (2 * h)
            elif slot == 2 and comp == "dx":
                e = np.zeros(n_limbs)
                e[k] = h
                df = (r(link=e) - r(link=-e)) / (2 * h)
            else:
                raise ValueError(label)
            out[i, :, col] = -np.linalg.solve(J, df)
    return out


def _testable(head, labels):
    """Labels the released closure handles: base slot, link length dx_i_2, last (platform) slot."""
    frames = head.inverse_kinematics(head.z_home, 0.0, 0.0).frames
    last = {limb.index: f.shape[-3] - 1 for limb, f in zip(head.limbs, frames)}
    keep = []
    for label in labels:
        comp, limb, slot = label.split("_")
        if int(slot) in (0, last[int(limb)]) or (slot == "2" and comp == "dx"):
            keep.append(label)
    return keep


@pytest.mark.parametrize("model", [1, 2, 3])
def test_mu_matches_exact_closure(head, model):
    """mu_p, mu_o (and the whole E column) of base, link-length and platform errors against the exact
    closure with the omitted constraints released."""
    labels = pe.source_errors(head)
    chosen = _testable(head, labels)
    assert len(chosen) >= 30
    poses = np.array([[head.z_home, 0.0, 0.0], [head.z_home - 60.0, 0.35, -0.2], [head.z_home + 70.0, -0.25, 0.3]])
    E = pe.ErrorModel(head, model).error_coefficients(*poses.T)[:, :, [labels.index(lb) for lb in chosen]]
    exact = exact_columns(head, model, poses, chosen)
    # Central differences with h = 1e-5 are good to ~5e-9 of max(|column block|, 1).
    for rows in (slice(0, 3), slice(3, 6)):
        size = np.maximum(np.abs(exact[:, rows]).max(axis=1), 1.0)
        assert np.max(np.abs(E[:, rows] - exact[:, rows]).max(axis=1) / size) < 1e-7
    mu_p, mu_o = sensitivity_norms(E)
    exact_p, exact_o = sensitivity_norms(exact)
    np.testing.assert_allclose(mu_p, exact_p, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(mu_o, exact_o, rtol=1e-5, atol=1e-8)
    # The exact closure itself has the spec's zero-sensitivity errors (those among the tested ones), no others.
    size = exact_p.max(axis=0) + exact_o.max(axis=0)
    assert {lb for lb, v in zip(chosen, size) if v < 1e-6} == EXPECTED_ZERO["paper68"][model] & set(chosen)
    assert np.all((size < 1e-6) | (size > 1e-3))


def test_base_translation_along_rail_is_actuator_offset(head, grid):
    """Closed form: with vertical rails a base translation dz_i_0 of limb i moves its slider exactly as the
    actuator zero offset dq_i does, so E[:, dz_i_0] = Eq[:, i] in every model (Eq is a different code path)."""
    labels = pe.source_errors(head)
    for model in MODELS:
        em = pe.ErrorModel(head, model)
        c = em.evaluate(head.inverse_kinematics(*grid.T))
        for i in range(3):
            np.testing.assert_allclose(c.E[:, :, labels.index(f"dz_{i + 1}_0")], c.Eq[:, :, i], atol=1e-12)


# ---------------------------------------------------------------------------------------------
# Local and volumetric indices
# ---------------------------------------------------------------------------------------------

def test_sensitivity_norms_are_row_block_norms(rng):
    E = rng.standard_normal((4, 5, 6, 7))
    mu_p, mu_o = sensitivity_norms(E)
    assert mu_p.shape == mu_o.shape == (4, 5, 7)
    np.testing.assert_allclose(mu_p[2, 3, 4], np.sqrt(np.sum(E[2, 3, :3, 4] ** 2)))
    np.testing.assert_allclose(mu_o[2, 3, 4], np.sqrt(np.sum(E[2, 3, 3:, 4] ** 2)))
    with pytest.raises(InputError):
        sensitivity_norms(rng.standard_normal((3, 5, 7)))


def test_error_coefficients_independent_of_batch_shape(head):
    """E at a scalar pose, as (N,) and as (a, b) batches agree; so do the sensitivities."""
    em = pe.ErrorModel(head, 4)
    z = head.z_home + np.array([[-50.0, 0.0, 40.0], [10.0, 60.0, -20.0]])
    psi = np.radians([[10.0, -20.0, 5.0], [0.0, 15.0, -25.0]])
    theta = np.radians([[-5.0, 20.0, 25.0], [-15.0, 0.0, 10.0]])
    E2 = em.error_coefficients(z, psi, theta)
    E1 = em.error_coefficients(z.ravel(), psi.ravel(), theta.ravel())
    assert E2.shape == (2, 3, 6, 68) and E1.shape == (6, 6, 68)
    np.testing.assert_allclose(E2.reshape(6, 6, 68), E1, rtol=0, atol=1e-12)
    E0 = em.error_coefficients(float(z[1, 2]), float(psi[1, 2]), float(theta[1, 2]))
    assert E0.shape == (6, 68)
    np.testing.assert_allclose(E0, E2[1, 2], rtol=0, atol=1e-12)
    mu2 = sensitivity_norms(E2)[0]
    np.testing.assert_allclose(mu2[1, 2], sensitivity_norms(E0)[0], atol=1e-12)


def test_sensitivity_dataset_and_chunking(head, grid, coefficients):
    labels, E = coefficients["paper68"]
    ds = sensitivity(head, grid, chunk=4096)
    ds_small = sensitivity(head, grid, chunk=7)
    xr.testing.assert_allclose(ds[["mu_p", "mu_o"]], ds_small[["mu_p", "mu_o"]], rtol=0, atol=1e-12)
    assert ds.mu_p.dims == ("model", "pose", "error")
    assert list(ds.model.values) == [1, 2, 3, 4] and list(ds.error.values) == list(labels)
    assert ds.mu_p_unit.sel(error="da_1_2").item() == "mm/rad" and ds.mu_p_unit.sel(error="dx_1_0").item() == "mm/mm"
    assert ds.mu_o_unit.sel(error="da_1_2").item() == "rad/rad" and ds.error_unit.sel(error="dz_3_5").item() == "mm"
    assert "units" in ds.mu_p.attrs and "units" in ds.mu_o.attrs
    np.testing.assert_allclose(ds.z.values, grid[:, 0])
    assert bool(ds.valid.all())
    # the pure array route gives the same numbers
    pure = local_sensitivity(E, labels, grid)
    xr.testing.assert_allclose(pure[["mu_p", "mu_o"]], ds[["mu_p", "mu_o"]], rtol=0, atol=1e-12)
    vol = volumetric_indices(ds)
    assert vol.mu_p.dims == ("model", "error")
    np.testing.assert_allclose(vol.mu_p.values, ds.mu_p.mean("pose").values, rtol=1e-13)
    assert int(vol.n_poses.sel(model=1)) == len(grid)


def test_bad_input(head, grid):
    with pytest.raises(InputError):
        sensitivity(head, grid[:, :2])
    with pytest.raises(InputError):
        sensitivity(head, grid, models=[5])
    with pytest.raises(InputError):
        sensitivity(head, grid, chunk=0)
    with pytest.raises(InputError):
        sensitivity(head, np.array([[np.nan, 0.0, 0.0]]))
    with pytest.raises(InputError):
        local_sensitivity({1: np.zeros((3, 6, 5))}, ["dx_1_0"] * 4)
    with pytest.raises(InputError):
        identifiability({1: np.zeros((3, 6, 2))}, ["dx_1_0", "dq_1"])


def test_invalid_poses_are_flagged_not_silent(head):
    poses = np.array([[head.z_home, 0.0, 0.0], [head.z_home, 2.5, 0.0]])   # second: no real IK solution
    with pytest.warns(UserWarning):
        ds = sensitivity(head, poses, models=[3])
    assert ds.valid.values.tolist() == [[True, False]]
    vol = volumetric_indices(ds)
    assert vol.n_poses.values.tolist() == [1] and np.all(np.isfinite(vol.mu_p.values))


# ---------------------------------------------------------------------------------------------
# Symmetries and limits
# ---------------------------------------------------------------------------------------------

def _partner(label):
    comp, limb, slot = label.split("_")
    return f"{comp}_{ {'1': '2', '2': '1'}.get(limb, limb)}_{slot}".replace(" ", "")


def test_mirror_symmetry_volumetric(head, grid, coefficients):
    """x -> -x maps limb 1 to limb 2 and (z, psi, theta) to (z, -psi, theta): on a psi-symmetric grid the
    volumetric index of every limb-1 error equals that of its limb-2 counterpart in the mirrored model,
    and limb 3's are their own mirror."""
    mirrored = grid * np.array([1.0, -1.0, 1.0])
    key = lambda p: tuple(np.round(p, 9))  # noqa: E731
    assert {key(p) for p in grid} == {key(p) for p in mirrored}
    labels, E = coefficients["paper68"]
    vol = volumetric_indices(local_sensitivity(E, labels))
    partners = [_partner(lb) for lb in labels]
    for m in MODELS:
        for name in ("mu_p", "mu_o"):
            a = vol[name].sel(model=m).values
            b = vol[name].sel(model=MIRROR_MODEL[m], error=partners).values
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-14)
    # not trivially true: limb-1 errors do differ between models 1 and 2
    assert vol.mu_p.sel(model=1, error="da_1_0") < 0.5 * vol.mu_p.sel(model=2, error="da_1_0")


_MODEL_CACHE = {}


def _error_model(head, model):
    key = (head.preset_hash(), model)
    if key not in _MODEL_CACHE:
        _MODEL_CACHE[key] = pe.ErrorModel(head, model)
    return _MODEL_CACHE[key]


@settings(max_examples=15, deadline=None)
@given(dz=st.floats(-60, 60), psi=st.floats(-0.4, 0.4), theta=st.floats(-0.4, 0.4))
def test_mirror_symmetry_pointwise(head, dz, psi, theta):
    """Pointwise: D E_m(z, psi, theta)[:, n] = +-E_m'(z, -psi, theta)[:, n'] with D = diag(-1,1,1, 1,-1,-1)
    (reflection of a displacement and of a rotation vector), so mu_p, mu_o agree."""
    labels = pe.source_errors(head)
    partners = [labels.index(_partner(lb)) for lb in labels]
    D = np.diag([-1.0, 1.0, 1.0, 1.0, -1.0, -1.0])
    z = head.z_home + dz
    for m in MODELS:
        E = _error_model(head, m).error_coefficients(z, psi, theta)
        Em = _error_model(head, MIRROR_MODEL[m]).error_coefficients(z, -psi, theta)[:, partners]
        reflected = D @ E
        # relative to each column, with an absolute floor for columns that vanish at this pose (round-off;
        # e.g. da_1_0 of model 1 at psi = 0)
        allowed = 1e-9 * np.abs(E).max(axis=0) + 1e-12 * np.abs(E).max()
        same = np.max(np.abs(reflected - Em), axis=0)
        opposite = np.max(np.abs(reflected + Em), axis=0)
        assert np.all(np.minimum(same, opposite) <= allowed)


def test_model4_tends_to_model3_as_couple_weight_vanishes(head, grid):
    """Weighting the couple rows by L -> 0 leaves the square system {A, F1, F2, F3} of model 3."""
    E3 = pe.ErrorModel(head, 3).error_coefficients(*grid.T)
    E4 = pe.ErrorModel(head, 4, couple_scale=1e-6).error_coefficients(*grid.T)
    scale = np.abs(E3).max()
    assert np.max(np.abs(E4 - E3)) / scale < 1e-9
    # and with the default L = 1 mm model 4 is not model 3 (da_1_2 is seen through the couples only)
    E4_default = pe.ErrorModel(head, 4).error_coefficients(*grid.T)
    assert np.max(np.abs(E4_default - E3)) / scale > 1e-7


def test_reciprocal_products_are_frame_invariant(head, rng):
    """r . t is unchanged when twists map with Ad(T) and wrench rows with Ad(T)^-T; the constraint rows
    annihilate their limb's joint twists in any frame; moving the reference point two ways agrees."""
    kin = head.inverse_kinematics(head.z_home + np.array([-40.0, 30.0]), np.array([0.2, -0.3]), np.array([-0.1, 0.25]))
    constraint = pe.constraint_wrenches(head, kin)
    actuation = pe.actuation_wrenches(head, kin)
    T = transform(Rotation.from_rotvec(rng.normal(size=3)).as_matrix(), rng.normal(scale=200.0, size=3))
    Ad = adjoint(T)
    Ad_inv_T = np.linalg.inv(Ad).T
    for label, w in constraint.items():
        k = int(label[1:]) - 1
        twists = kin.twists[k]                                     # (S, n_joints, 6)
        before = reciprocal_product(w[:, None, :], twists)
        after = reciprocal_product((Ad_inv_T @ w[..., None])[..., 0][:, None, :], (Ad @ twists[..., None])[..., 0])
        np.testing.assert_allclose(after, before, atol=1e-9)
        np.testing.assert_allclose(after, 0.0, atol=1e-9)
    for k in range(head.n_limbs):
        w = actuation[:, k]
        t = kin.twists[k][:, 0]
        after = reciprocal_product((Ad_inv_T @ w[..., None])[..., 0], (Ad @ t[..., None])[..., 0])
        np.testing.assert_allclose(after, np.sum(kin.link[:, k] * head.limbs[k].rail, axis=-1), atol=1e-9)
    # Re-expressing about a point c: twist with Ad(Trans(p - c)), wrench with moment_about(., c - p).
    c = rng.normal(scale=300.0, size=3)
    shift = transform(np.eye(3), kin.position[0] - c)
    w = constraint["F3"][0]
    np.testing.assert_allclose(moment_about(w, c - kin.position[0]), np.linalg.inv(adjoint(shift)).T @ w, atol=1e-9)


# ---------------------------------------------------------------------------------------------
# Identifiability
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("error_set", ["paper68", "minimal61"])
def test_zero_sensitivity_sets(coefficients, error_set):
    labels, E = coefficients[error_set]
    ident = identifiability(E, labels, union_over=(1, 2, 3))
    for m in MODELS:
        assert set(ident.zero[m]) == EXPECTED_ZERO[error_set][m], m
    union = set().union(*(EXPECTED_ZERO[error_set][m] for m in (1, 2, 3)))
    assert set(ident.union_zero) == union
    if error_set == "minimal61":
        assert len(ident.union_zero) == 6          # the paper's "six errors unidentified by models 1-3"
    else:
        assert len(ident.union_zero) == 10
    # the tolerance is not borderline: zeros are round-off, the smallest non-zero is far above tol
    for m in MODELS:
        relative = ident.max_scaled[m] / ident.max_scaled[m].max()
        is_zero = np.isin(labels, ident.zero[m])
        assert np.all(relative[is_zero] < 1e-14)
        assert np.all(relative[~is_zero] > 1e-6)


def test_identifiability_independent_of_chunk_and_length_scale(coefficients):
    labels, E = coefficients["paper68"]
    a = identifiability(E, labels, chunk=4096)
    b = identifiability(E, labels, chunk=13, length_scale=100.0)
    for m in MODELS:
        assert a.zero[m] == b.zero[m] and a.rank[m] == b.rank[m]
        assert {(x, y) for x, y, _ in a.duplicates[m]} == {(x, y) for x, y, _ in b.duplicates[m]}
    assert a.identical_all == b.identical_all


def test_rank_against_direct_svd(coefficients, ident68):
    """TSQR + SVD of R against an SVD of the explicitly stacked, scaled matrix."""
    labels, E = coefficients["paper68"]
    rad = np.array([lb[:2] in ("da", "db", "dg") for lb in labels])
    L = ident68.length_scale
    for m in MODELS:
        S = E[m] * np.array([1, 1, 1, L, L, L])[:, None] / np.where(rad, L, 1.0)
        sv = np.linalg.svd(S.reshape(-1, len(labels)), compute_uv=False)
        assert ident68.rank[m] == int(np.sum(sv > ident68.rank_tol * sv[0]))
        np.testing.assert_allclose(ident68.singular_values[m][:ident68.rank[m]], sv[:ident68.rank[m]], rtol=1e-8)
        assert len(ident68.dependent[m]) == len(labels) - ident68.rank[m]
    assert ident68.rank[4] > ident68.rank[3]     # the couples add information in model 4


def test_duplicates_translations_along_ey(head, ident68):
    """dy_1_0, dy_1_1, dz_1_2 and dz_1_3 all translate the rest of limb 1 along e_y (their slot axes are
    e_y at every pose), so where they are not zero they are one group of identical columns."""
    kin = head.inverse_kinematics(head.z_home + 30.0, 0.3, -0.2)
    frames = kin.frames[0]
    for slot, axis in ((0, 1), (1, 1), (2, 2), (3, 2)):
        np.testing.assert_allclose(frames[slot, :3, axis], [0.0, 1.0, 0.0], atol=1e-12)
    group = {"dy_1_0", "dy_1_1", "dz_1_2", "dz_1_3"}
    for m in (2, 3, 4):
        pairs = {(a, b): s for a, b, s in ident68.duplicates[m]}
        for a in group:
            for b in group:
                if a < b:
                    key = (a, b) if (a, b) in pairs else (b, a)
                    assert pairs[key] == 1
        assert any(group <= set(g) for g in ident68.duplicate_groups[m])
    # in model 1 they have zero sensitivity: not reported as duplicates
    flat = {x for a, b, _ in ident68.duplicates[1] for x in (a, b)}
    assert not (group & flat)


def test_identical_in_all_models(head, ident68):
    """Limb 3's errors reach the platform through rows A3, F3 only, and span{C1,F2} = span{F1,F2} =
    span{F1,C2} (F1 - F2 + 2 rb C1 = 0): their columns are the same in all four models.  So are errors
    seen by the actuation row alone, e.g. the link lengths dx_i_2.  Couple-only errors are not."""
    limb3 = {lb for lb in ident68.labels if lb.split("_")[1] == "3"}
    assert limb3 <= set(ident68.identical_all)
    assert {"dx_1_2", "dx_2_2"} <= set(ident68.identical_all)
    assert not {"da_1_2", "da_2_2", "dy_1_0"} & set(ident68.identical_all)


def test_identifiability_tables(ident68, tmp_path):
    table = ident68.table()
    assert list(table["label"]) == list(ident68.labels)
    assert table.loc[table.label == "da_2_2", "zero_model1"].item()
    assert not table.loc[table.label == "da_2_2", "zero_model4"].item()
    assert table["zero_union"].sum() == 10
    text = ident68.to_csv(tmp_path / "ident.csv")
    assert (tmp_path / "ident.csv").read_text() == text and text.startswith("number,label,unit,zero_model1")
    md = ident68.to_markdown()
    assert "dy_1_0 dy_1_1 dz_1_2 dz_1_3 da_2_2" in md and "| model |" in md
    assert "model 3: zero sensitivity 2" in str(ident68)


# ---------------------------------------------------------------------------------------------
# Reference values (independent implementation, spec README) on the full reachable workspace
# ---------------------------------------------------------------------------------------------

def test_reference_volumetric_da_1_2(head):
    ws = pe.reachable_workspace(head)
    assert ws.poses.shape[0] == 13534
    vol = volumetric_indices(sensitivity(head, ws.poses, models=[1, 4]))
    assert vol.mu_p.sel(model=4, error="da_1_2").item() == pytest.approx(0.0031, abs=5e-5)
    assert vol.mu_p.sel(model=1, error="da_1_2").item() == pytest.approx(195.0, abs=1.0)
    vol150 = volumetric_indices(sensitivity(head, ws.poses, models=[4], couple_scale=150.0))
    assert vol150.mu_p.sel(model=4, error="da_1_2").item() == pytest.approx(34.7, abs=0.05)


# ---------------------------------------------------------------------------------------------
# One pass, 3-PRS head, figures, CLI
# ---------------------------------------------------------------------------------------------

def test_analyze_sensitivity_matches_parts(head, grid, ident68):
    res = analyze_sensitivity(head, grid)
    assert res.identifiability.union_over == (1, 2, 3)      # the square models, from the head
    assert res.identifiability.zero == ident68.zero
    assert res.identifiability.length_scale == head.rb
    ds = res.dataset
    assert bool(ds.zero_sensitivity.sel(model=3, error="da_1_2")) and not bool(ds.zero_sensitivity.sel(model=4).any())
    np.testing.assert_allclose(ds.mu_p_volumetric.values, res.volumetric.mu_p.values)


def test_3prs_head_runs_through_the_same_code(head3):
    poses = small_grid(head3)
    res = analyze_sensitivity(head3, poses)
    ident = res.identifiability
    assert ident.models == (1,) and ident.union_over == (1,)
    assert ident.zero[1] == ()                       # one square model sees every error
    assert 0 < ident.rank[1] < ident.n_errors
    labels = pe.source_errors(head3)
    chosen = _testable(head3, labels)
    E = pe.ErrorModel(head3, 1).error_coefficients(*poses[:2].T)
    exact = exact_columns(head3, 1, poses[:2], chosen)
    np.testing.assert_allclose(E[:, :, [labels.index(lb) for lb in chosen]], exact, atol=2e-6)


def test_figures(ident68, coefficients):
    from pkmerror.plots.sensitivity import orientation_sensitivity_figure, position_sensitivity_figure

    labels, E = coefficients["paper68"]
    vol = volumetric_indices(local_sensitivity(E, labels))
    zero = np.array([[lb in ident68.zero[m] for lb in labels] for m in MODELS])
    fig = position_sensitivity_figure(vol.assign(zero_sensitivity=(("model", "error"), zero)))
    lefts = fig.axes[:3]
    sizes = [len(ax.get_xticklabels()) for ax in lefts]
    assert sizes == [23, 23, 22]
    assert [t.get_text() for t in lefts[0].get_xticklabels()] == list(labels[:23])
    assert "mm/mm" in lefts[0].get_ylabel() and "mm/rad" in fig.axes[3].get_ylabel()
    fig5 = orientation_sensitivity_figure(vol, log=True)
    assert "rad/mm" in fig5.axes[0].get_ylabel() and "rad/rad" in fig5.axes[3].get_ylabel()
    assert fig.legends and len(fig.legends[0].get_texts()) == 5   # 4 models + the zero mark


def test_cli_sensitivity(head, grid, tmp_path, monkeypatch):
    import types

    import pkmerror.workspace
    from pkmerror.cli import run

    monkeypatch.setattr(pkmerror.workspace, "reachable_workspace",
                        lambda h, **kw: types.SimpleNamespace(poses=small_grid(h, n=5), volume=1.0))
    out = tmp_path / "sens"
    assert run(["sensitivity", "--out", str(out), "--error-set", "minimal61"]) == 0
    for name in ("figures/sensitivity_position.png", "figures/sensitivity_orientation.png",
                 "tables/volumetric_indices.csv", "tables/identifiability.csv", "tables/identifiability.md",
                 "sensitivity.nc"):
        assert (out / name).is_file(), name
    with xr.open_dataset(out / "sensitivity.nc") as ds:
        assert set(ds.mu_p.dims) == {"model", "pose", "error"} and ds.sizes["error"] == 61
        assert set(ds.zero_sensitivity.sel(model=1).error.values[ds.zero_sensitivity.sel(model=1).values]) == \
            EXPECTED_ZERO["minimal61"][1]
    header = (out / "tables/volumetric_indices.csv").read_text().splitlines()[0].split(",")
    assert header[:2] == ["number", "label"] and "mu_p_model4" in header and "mu_o_model1" in header
    assert run(["sensitivity", "--out", str(out), "--couple-scale", "-1"]) == 2
