"""Wrenches and the four error models: reciprocity, dependencies, reference values, batch shapes."""

import json

import numpy as np
import pytest

import pkmerror as pe
from pkmerror.model import ErrorModel
from pkmerror.wrenches import actuation_wrenches, constraint_wrenches, wrench_labels

from _reference import REFERENCE


def _kin(mech, rng, n=30, spread=0.4):
    return mech.inverse_kinematics(rng.uniform(450, 590, n), rng.uniform(-spread, spread, n),
                                   rng.uniform(-spread, spread, n))


@pytest.mark.parametrize("which", ["head", "head3"])
def test_wrenches_are_reciprocal_to_their_limb(request, rng, which):
    mech = request.getfixturevalue(which)
    k = _kin(mech, rng)
    cw = constraint_wrenches(mech, k)
    aw = actuation_wrenches(mech, k)
    for i, limb in enumerate(mech.limbs):
        twists = k.twists[i]
        for label in wrench_labels(mech):
            if label[1:] == str(limb.index):
                np.testing.assert_allclose(np.einsum("sj,skj->sk", cw[label], twists), 0.0, atol=1e-12 * 1e3)
        np.testing.assert_allclose(np.einsum("sj,skj->sk", aw[:, i], twists[:, 1:]), 0.0, atol=1e-12 * 1e3)
        np.testing.assert_allclose(np.einsum("sj,sj->s", aw[:, i], twists[:, 0]),
                                   k.link[:, i] @ limb.rail, atol=1e-12)


def test_constraint_dependencies(head, rng):
    k = _kin(head, rng)
    cw = constraint_wrenches(head, k)
    assert list(cw) == ["C1", "F1", "C2", "F2", "F3"]
    stacked = np.stack(list(cw.values()), axis=-2)
    assert np.all(np.linalg.matrix_rank(stacked) == 3)      # two over-constraints
    np.testing.assert_allclose(cw["C1"], cw["C2"], atol=1e-15)
    np.testing.assert_allclose(cw["F1"] - cw["F2"] + 2 * head.rb * cw["C1"], 0.0, atol=1e-12)
    psi = k.psi
    np.testing.assert_allclose(cw["C1"][:, :3], np.stack([-np.sin(psi), 0 * psi, -np.cos(psi)], -1), atol=1e-15)


def _parse_key(key):
    parts = key.split("/")
    scale = float(parts[2].split("=")[1]) if len(parts) > 2 else 1.0
    return parts[0], int(parts[1][-1]), scale


def test_reference_coefficients(head):
    ref = json.loads(REFERENCE.read_text())
    poses = np.array(ref["poses"])
    k = head.inverse_kinematics(poses[:, 0], poses[:, 1], poses[:, 2])
    for error_set in ("paper68", "minimal61"):
        assert pe.source_errors(head, error_set) == tuple(ref["error_sets"][error_set])
    for key, expected in ref["error_coefficients"].items():
        error_set, model, scale = _parse_key(key)
        c = ErrorModel(head, model, error_set, scale).evaluate(k)
        np.testing.assert_allclose(c.E, expected, atol=1e-9, err_msg=key)
        np.testing.assert_allclose(c.Eq, ref["offset_coefficients"][key], atol=1e-9, err_msg=key)


def test_error_set_sizes(head, head3):
    assert [len(pe.source_errors(head, s)) for s in ("paper68", "minimal61")] == [68, 61]
    per_limb = [sum(e.limb == i for e in pe.error_table(head)) for i in (1, 2, 3)]
    assert per_limb == [22, 22, 24]
    # the 3-PRS head gets limb 3's set of the 2PRU-1PRS head on every limb, from the same rules
    assert len(pe.source_errors(head3)) == 72
    limb3 = [lbl.replace("_3_", "_x_") for lbl in pe.source_errors(head) if lbl.split("_")[1] == "3"]
    for i in (1, 2, 3):
        assert [lbl.replace(f"_{i}_", "_x_") for lbl in pe.source_errors(head3) if lbl.split("_")[1] == str(i)] == limb3


@pytest.mark.parametrize("model", [1, 2, 3, 4])
def test_batch_shape_independence(head, rng, model):
    em = ErrorModel(head, model)
    z, psi, theta = rng.uniform(460, 580, (2, 3)), rng.uniform(-0.3, 0.3, (2, 3)), rng.uniform(-0.3, 0.3, (2, 3))
    grid = em.error_coefficients(z, psi, theta)
    flat = em.error_coefficients(z.ravel(), psi.ravel(), theta.ravel())
    single = em.error_coefficients(float(z[1, 2]), float(psi[1, 2]), float(theta[1, 2]))
    assert grid.shape == (2, 3, 6, 68) and single.shape == (6, 68)
    np.testing.assert_allclose(grid.reshape(6, 6, 68), flat, atol=1e-12)
    np.testing.assert_allclose(grid[1, 2], single, atol=1e-12)


def test_model4_tends_to_model3_without_couple_weight(head, rng):
    k = _kin(head, rng, 10)
    e3 = ErrorModel(head, 3).evaluate(k)
    e4 = ErrorModel(head, 4, couple_scale=1e-7).evaluate(k)
    np.testing.assert_allclose(e4.E, e3.E, atol=1e-9)
    np.testing.assert_allclose(e4.Eq, e3.Eq, atol=1e-12)


def test_square_models_do_not_depend_on_couple_scale(head, rng):
    k = _kin(head, rng, 10)
    for model in (1, 2, 3):
        np.testing.assert_allclose(ErrorModel(head, model, couple_scale=150.0).evaluate(k).E,
                                   ErrorModel(head, model).evaluate(k).E, atol=1e-9)


def test_model4_is_the_least_squares_solution(head, rng):
    # Independent route: solve the stacked system J t = G eps + Q dq with numpy lstsq per pose.
    k = _kin(head, rng, 5)
    em = ErrorModel(head, 4, couple_scale=150.0)
    c = em.evaluate(k)
    eps = rng.normal(size=em.n_errors) * 0.01
    dq = rng.normal(size=3) * 0.01
    jac = em.jacobian(k)
    order = [3, 4, 5, 0, 1, 2]
    for s in range(5):
        rhs = []
        for r, row in enumerate(jac[s]):
            limb = r if r < 3 else int(em.rows[r - 3][1]) - 1
            G, cols = em.limb_error_map(k, limb)
            value = row @ G[s] @ eps[cols]
            if r < 3:
                value += (k.link[s, r] @ head.limbs[r].rail) * dq[r]
            rhs.append(value)
        t = np.linalg.lstsq(jac[s], np.array(rhs), rcond=None)[0]
        np.testing.assert_allclose(c.E[s] @ eps + c.Eq[s] @ dq, t[order], atol=1e-12)


def test_mirror_symmetry_of_coefficients(head, rng):
    # x -> -x maps limb 1 to limb 2 and psi -> -psi; platform dx, da flip... check the norms per error.
    z, psi, theta = rng.uniform(460, 580, 20), rng.uniform(-0.3, 0.3, 20), rng.uniform(-0.3, 0.3, 20)
    labels = pe.source_errors(head)
    swap = [labels.index(lbl.replace("_1_", "_#_").replace("_2_", "_1_").replace("_#_", "_2_")) for lbl in labels]
    for model in (3, 4):
        em = ErrorModel(head, model)
        a = em.error_coefficients(z, psi, theta)
        b = em.error_coefficients(z, -psi, theta)[..., swap]
        np.testing.assert_allclose(np.linalg.norm(a[:, :3], axis=1), np.linalg.norm(b[:, :3], axis=1), atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(a[:, 3:], axis=1), np.linalg.norm(b[:, 3:], axis=1), atol=1e-12)
    e1 = ErrorModel(head, 1).error_coefficients(z, psi, theta)
    e2 = ErrorModel(head, 2).error_coefficients(z, -psi, theta)[..., swap]
    np.testing.assert_allclose(np.linalg.norm(e1[:, :3], axis=1), np.linalg.norm(e2[:, :3], axis=1), atol=1e-8)


def test_invalid_poses_are_flagged_not_poisoning(head):
    em = ErrorModel(head, 4)
    k = head.inverse_kinematics([head.z_home, head.z_home], [0.0, 3.0], 0.0)
    c = em.evaluate(k)
    assert c.valid.tolist() == [True, False]
    assert np.all(np.isfinite(c.E[0])) and np.all(np.isnan(c.E[1]))


def test_bad_model_arguments(head):
    with pytest.raises(pe.InputError, match="model"):
        ErrorModel(head, 7)
    with pytest.raises(pe.InputError, match="couple_scale"):
        ErrorModel(head, 4, couple_scale=-1.0)
    with pytest.raises(pe.InputError, match="error_set"):
        ErrorModel(head, 4, error_set="paper99")


def test_numerically_singular_pose_is_flagged(head):
    # A pose where J of models 3 and 4 loses rank (found by the tool-path tests): inv() does not raise.
    k = head.inverse_kinematics(600.0, np.radians(51.0), np.radians(-54.99533899699888))
    for model in (3, 4):
        c = ErrorModel(head, model).evaluate(k)
        assert not c.valid and np.all(np.isnan(c.E))
