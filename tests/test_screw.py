"""Screw algebra against scipy's Rotation and algebraic identities, on inputs of rank 0, 1 and 3."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pkmerror import screw


def _random_transforms(rng, shape):
    rot = Rotation.random(int(np.prod(shape)) if shape else 1, random_state=rng).as_matrix()
    rot = rot.reshape(shape + (3, 3)) if shape else rot[0]
    return screw.transform(rot, rng.normal(scale=100.0, size=shape + (3,)))


SHAPES = [(), (5,), (2, 3, 4)]


@pytest.mark.parametrize("shape", SHAPES)
def test_rotation_exp_log_match_scipy(rng, shape):
    vec = rng.normal(size=shape + (3,))
    vec *= (rng.uniform(0, 3.0, size=shape) / np.linalg.norm(vec, axis=-1))[..., None]
    expected = Rotation.from_rotvec(vec.reshape(-1, 3)).as_matrix().reshape(shape + (3, 3))
    np.testing.assert_allclose(screw.rotation_exp(vec), expected, atol=1e-14)
    np.testing.assert_allclose(screw.rotation_log(expected), vec, atol=1e-12)


def test_rotation_log_small_and_near_pi(rng):
    tiny = np.array([1e-12, -2e-12, 3e-13])
    np.testing.assert_allclose(screw.rotation_log(screw.rotation_exp(tiny)), tiny, atol=1e-24, rtol=1e-9)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    near = axis * (np.pi - 1e-7)
    np.testing.assert_allclose(screw.rotation_log(screw.rotation_exp(near)), near, atol=1e-8)


def test_axis_rotations_match_scipy():
    for fn, axis in ((screw.rot_x, "x"), (screw.rot_y, "y"), (screw.rot_z, "z")):
        np.testing.assert_allclose(fn(0.3), Rotation.from_euler(axis, 0.3).as_matrix(), atol=1e-15)


def test_skew_is_cross_product(rng):
    a, b = rng.normal(size=(2, 4, 3))
    np.testing.assert_allclose(np.einsum("...ij,...j->...i", screw.skew(a), b), np.cross(a, b), atol=1e-14)
    np.testing.assert_allclose(screw.unskew(screw.skew(a)), a)


@pytest.mark.parametrize("shape", SHAPES)
def test_adjoint_is_a_homomorphism(rng, shape):
    t1, t2 = _random_transforms(rng, shape), _random_transforms(rng, shape)
    np.testing.assert_allclose(screw.adjoint(t1 @ t2), screw.adjoint(t1) @ screw.adjoint(t2), atol=1e-9)
    np.testing.assert_allclose(screw.transform_inverse(t1) @ t1, np.broadcast_to(np.eye(4), shape + (4, 4)), atol=1e-12)


@pytest.mark.parametrize("shape", SHAPES)
def test_reciprocal_product_is_frame_invariant(rng, shape):
    t = _random_transforms(rng, shape)
    twist, wrench = rng.normal(size=(2,) + shape + (6,))
    ad = screw.adjoint(t)
    moved_twist = np.einsum("...ij,...j->...i", ad, twist)
    moved_wrench = np.einsum("...ij,...j->...i", np.swapaxes(np.linalg.inv(ad), -1, -2), wrench)
    np.testing.assert_allclose(screw.reciprocal_product(moved_wrench, moved_twist),
                               screw.reciprocal_product(wrench, twist), rtol=1e-9, atol=1e-9)


def test_adjoint_moves_twist_like_rigid_velocity(rng):
    # The twist of a body point: v_p = v_0 + omega x p, the convention of model.md §3.
    omega, v0, p = rng.normal(size=(3, 3))
    moved = screw.adjoint(screw.transform(np.eye(3), p)) @ np.concatenate([omega, v0])
    np.testing.assert_allclose(moved[3:], v0 + np.cross(p, omega))
    wrench = np.concatenate([rng.normal(size=3), rng.normal(size=3)])
    about = screw.moment_about(wrench, p)
    np.testing.assert_allclose(about[:3], wrench[:3] - np.cross(p, wrench[3:]))


def test_transform_exp_first_order_matches_twist(rng):
    eps = rng.normal(size=6) * 1e-7
    t = screw.transform_exp(eps)
    np.testing.assert_allclose(screw.pose_difference(t, np.eye(4)), eps, rtol=1e-6, atol=1e-20)
