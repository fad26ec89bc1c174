"""Each limb as a chain: nominal frames = closed form, joint twists = model.md §3, error map = FD."""

import numpy as np
import pytest

from pkmerror.chains import chain_transform, joint_values, slot_error_map
from pkmerror.kinematics import limb_chains
from pkmerror.screw import pose_difference


def _poses(rng, n=40, spread=0.4):
    return rng.uniform(450, 590, n), rng.uniform(-spread, spread, n), rng.uniform(-spread, spread, n)


@pytest.mark.parametrize("which", ["head", "head3"])
def test_nominal_chain_reproduces_closed_form_frames(request, rng, which):
    mech = request.getfixturevalue(which)
    k = mech.inverse_kinematics(*_poses(rng))
    for chain, frames in zip(limb_chains(mech), k.frames):
        values = joint_values(chain, frames)
        platform, chain_frames = chain_transform(chain, values, return_frames=True)
        np.testing.assert_allclose(chain_frames, frames, atol=1e-10)
        np.testing.assert_allclose(platform[..., :3, :3], k.rotation, atol=1e-12)
        np.testing.assert_allclose(platform[..., :3, 3], k.position, atol=1e-10)
        np.testing.assert_allclose(values[..., 0], k.q[..., chain.limb.index - 1] - mech.stroke_mid, atol=1e-10)


def test_joint_twists_are_the_analytic_ones(head, rng):
    k = head.inverse_kinematics(*_poses(rng))
    p = k.position
    ey, ex = np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])
    u, v = k.rotation[..., 0], k.rotation[..., 1]
    for i in (0, 1):   # PRU: (0; s) (e_y; (M-p) x e_y) (e_y; (B-p) x e_y) (u; 0)
        M, B = k.M[:, i], k.B[:, i]
        expected = np.stack([
            np.concatenate([np.zeros_like(p), np.broadcast_to([0, 0, 1.0], p.shape)], -1),
            np.concatenate([np.broadcast_to(ey, p.shape), np.cross(M - p, ey)], -1),
            np.concatenate([np.broadcast_to(ey, p.shape), np.cross(B - p, ey)], -1),
            np.concatenate([u, np.zeros_like(u)], -1)], axis=-2)
        np.testing.assert_allclose(k.twists[i], expected, atol=1e-11)
    M, B = k.M[:, 2], k.B[:, 2]
    phi1 = np.arctan2(v[:, 2], v[:, 1])
    s2 = np.stack([np.zeros_like(phi1), -np.sin(phi1), np.cos(phi1)], -1)   # Rot_x(phi1) e_z
    expected = np.stack([
        np.concatenate([np.zeros_like(p), np.broadcast_to([0, 0, 1.0], p.shape)], -1),
        np.concatenate([np.broadcast_to(ex, p.shape), np.cross(M - p, ex)], -1),
        np.concatenate([np.broadcast_to(ex, p.shape), np.cross(B - p, ex)], -1),
        np.concatenate([s2, np.cross(B - p, s2)], -1),
        np.concatenate([v, np.zeros_like(v)], -1)], axis=-2)
    np.testing.assert_allclose(k.twists[2], expected, atol=1e-11)


@pytest.mark.parametrize("which", ["head", "head3"])
def test_joint_twists_are_derivatives_of_the_chain(request, rng, which):
    mech = request.getfixturevalue(which)
    k = mech.inverse_kinematics(*_poses(rng, 5))
    h = 1e-6
    for chain, frames, twists in zip(limb_chains(mech), k.frames, k.twists):
        values = joint_values(chain, frames)
        for j in range(chain.n_joints):
            step = np.zeros(chain.n_joints)
            step[j] = h
            diff = pose_difference(chain_transform(chain, values + step), chain_transform(chain, values - step)) / (2 * h)
            np.testing.assert_allclose(diff, twists[:, j], atol=1e-6)


@pytest.mark.parametrize("which", ["head", "head3"])
def test_slot_error_map_is_the_derivative_of_the_perturbed_chain(request, rng, which):
    mech = request.getfixturevalue(which)
    k = mech.inverse_kinematics(*_poses(rng, 4))
    h = 1e-6
    for chain, frames in zip(limb_chains(mech), k.frames):
        values = joint_values(chain, frames)
        G = slot_error_map(frames)          # (S, slots, 6, 6)
        for slot in range(chain.n_slots):
            for comp in range(6):
                err = np.zeros((chain.n_slots, 6))
                err[slot, comp] = h
                diff = pose_difference(chain_transform(chain, values, err), chain_transform(chain, values, -err)) / (2 * h)
                np.testing.assert_allclose(diff, G[:, slot, :, comp], atol=2e-6)


def test_limb_error_twists_match_the_perturbed_open_chain(head, rng):
    # Eq. 6 against the exact open chain: small slot errors, offsets and passive-joint errors.
    from pkmerror.errors import error_columns
    from pkmerror.model import ErrorModel

    em = ErrorModel(head, 4)
    k = head.inverse_kinematics(*_poses(rng, 3))
    s = 1e-7
    eps = rng.normal(size=em.n_errors) * s
    dq = rng.normal(size=3) * s
    passive = [rng.normal(size=c.n_joints - 1) * s for c in limb_chains(head)]
    linear = em.limb_error_twists(k, eps, dq, passive)
    limb_of, slot_of, comp_of = error_columns(head)
    order = [3, 4, 5, 0, 1, 2]
    for i, (chain, frames) in enumerate(zip(limb_chains(head), k.frames)):
        values = joint_values(chain, frames)
        slot_errors = np.zeros((chain.n_slots, 6))
        mine = limb_of == i
        slot_errors[slot_of[mine], comp_of[mine]] = eps[mine]
        moved = values + np.concatenate([[dq[i]], passive[i]])
        exact = pose_difference(chain_transform(chain, moved, slot_errors), chain_transform(chain, values))
        np.testing.assert_allclose(exact[:, order], linear[:, i], atol=1e-12, rtol=1e-5)
