"""Inverse and forward kinematics against independent conditions (closure, symmetry, reference)."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import pkmerror as pe
from pkmerror.kinematics import NO_SOLUTION, PASSIVE_LIMIT, STROKE

from _reference import REFERENCE


def _random_poses(rng, n, spread=0.45):
    return rng.uniform(440, 600, n), rng.uniform(-spread, spread, n), rng.uniform(-spread, spread, n)


def test_closure_conditions(head, rng):
    z, psi, theta = _random_poses(rng, 500)
    k = head.inverse_kinematics(z, psi, theta)
    # |B_i - M_i| = a; B_1, B_2 in y = 0 and B_3 in x = 0; o' is the midpoint of B_1 B_2.
    np.testing.assert_allclose(np.linalg.norm(k.B - k.M, axis=-1), head.a, rtol=1e-13)
    np.testing.assert_allclose(k.B[:, :2, 1], 0.0, atol=1e-11)
    np.testing.assert_allclose(k.B[:, 2, 0], 0.0, atol=1e-11)
    np.testing.assert_allclose((k.B[:, 0] + k.B[:, 1]) / 2, k.position, atol=1e-11)
    # M_i on its rail: A_i + q_i e_z for vertical rails
    np.testing.assert_allclose(k.M[..., 2], k.q, atol=1e-11)
    np.testing.assert_allclose(k.M[..., :2], k.A[..., :2], atol=1e-11)
    # U axes orthogonal: U1 = e_y fixed, U2 = u carried by the platform
    np.testing.assert_allclose(k.rotation[:, :, 0] @ np.array([0.0, 1.0, 0.0]), 0.0, atol=1e-15)
    # the link is normal to the R axis (it moves in the limb plane)
    np.testing.assert_allclose(k.link[:, 0, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(k.link[:, 2, 0], 0.0, atol=1e-12)


def test_closed_form_and_parasitic_motion(head, rng):
    z, psi, theta = _random_poses(rng, 200)
    k = head.inverse_kinematics(z, psi, theta)
    ra, rb, a = head.ra, head.rb, head.a
    sp, cp, st_, ct = np.sin(psi), np.cos(psi), np.sin(theta), np.cos(theta)
    np.testing.assert_allclose(k.position[:, 0], -rb * sp * st_, atol=1e-12)   # model.md §2
    q1 = z - rb * sp - np.sqrt(a**2 - (ra - rb * cp + rb * sp * st_) ** 2)
    q2 = z + rb * sp - np.sqrt(a**2 - (ra - rb * cp - rb * sp * st_) ** 2)
    q3 = z + rb * cp * st_ - np.sqrt(a**2 - (ra - rb * ct) ** 2)
    np.testing.assert_allclose(k.q, np.stack([q1, q2, q3], axis=-1), atol=1e-10)


def test_reference_values(head):
    ref = json.loads(REFERENCE.read_text())
    poses = np.array(ref["poses"])
    k = head.inverse_kinematics(poses[:, 0], poses[:, 1], poses[:, 2])
    np.testing.assert_allclose(k.q, ref["inverse_kinematics"]["q"], atol=1e-9)
    np.testing.assert_allclose(k.position, ref["inverse_kinematics"]["position"], atol=1e-9)
    np.testing.assert_allclose(k.rotation, ref["inverse_kinematics"]["rotation"], atol=1e-12)
    home = head.inverse_kinematics(head.z_home, 0.0, 0.0)
    np.testing.assert_allclose(home.link, [[-0.375, 0, 0.92702481], [0.375, 0, 0.92702481], [0, -0.375, 0.92702481]],
                               atol=1e-8)


def test_mirror_symmetry(head, rng):
    # x -> -x maps limb 1 to limb 2 and (psi, theta) -> (-psi, theta)
    z, psi, theta = _random_poses(rng, 100)
    k = head.inverse_kinematics(z, psi, theta)
    m = head.inverse_kinematics(z, -psi, theta)
    np.testing.assert_allclose(m.q[:, [1, 0, 2]], k.q, atol=1e-10)
    np.testing.assert_allclose(m.position[:, 0], -k.position[:, 0], atol=1e-12)
    np.testing.assert_array_equal(m.feasible, k.feasible)


def test_passive_angles_match_spec_formulas(head, rng):
    z, psi, theta = _random_poses(rng, 50)
    k = head.inverse_kinematics(z, psi, theta)
    home = head.inverse_kinematics(head.z_home, 0.0, 0.0)
    for i, n in ((0, [0, 1, 0]), (1, [0, 1, 0]), (2, [1, 0, 0])):
        lh, l = home.link[i], k.link[:, i]
        theta_r = np.arctan2(np.cross(lh, l) @ np.array(n, float), l @ lh)
        np.testing.assert_allclose(k.passive[i][:, 0], theta_r, atol=1e-12)
        if i < 2:  # model.md §2: theta_U1 = psi - theta_R, theta_U2 = theta
            np.testing.assert_allclose(k.passive[i][:, 1], psi - theta_r, atol=1e-12)
            np.testing.assert_allclose(k.passive[i][:, 2], theta, atol=1e-12)
            np.testing.assert_allclose(k.limit_angles[:, i, 1], np.abs(psi - theta_r), atol=1e-12)
            np.testing.assert_allclose(k.limit_angles[:, i, 2], np.abs(theta), atol=1e-12)
        else:  # R = Rot_x(phi1) Rot_z(phi2) Rot_y(phi3)
            v = k.rotation[:, :, 1]
            phi1, phi2 = np.arctan2(v[:, 2], v[:, 1]), -np.arcsin(v[:, 0])
            phi3 = np.arctan2(k.rotation[:, 0, 2], k.rotation[:, 0, 0])
            np.testing.assert_allclose(k.passive[i][:, 1:], np.stack([phi1 - theta_r, phi2, phi3], -1), atol=1e-12)
            cone = np.arccos(np.clip(np.einsum("nj,nj->n", l, np.einsum("nij,j->ni", k.rotation, lh)), -1, 1))
            np.testing.assert_allclose(k.limit_angles[:, i, 1], cone, atol=1e-12)


def test_feasibility_flags(head):
    k = head.inverse_kinematics([head.z_home, head.z_home, head.z_home - 200.0, head.z_home],
                                [0.0, 3.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.9])
    assert k.feasible[0] and not k.feasible[1:].any()
    assert k.status[1] & NO_SOLUTION
    assert k.status[2] & STROKE
    assert k.status[3] & PASSIVE_LIMIT
    assert k.reason[0] == "" and "unreachable" in k.reason[1]
    assert np.all(np.isfinite(k.q))   # flagged, never NaN


def test_bad_pose_input(head):
    with pytest.raises(pe.InputError, match="pose.psi"):
        head.inverse_kinematics(500.0, np.nan, 0.0)


def test_forward_of_inverse_is_identity(head, rng):
    z, psi, theta = _random_poses(rng, 3000)
    k = head.inverse_kinematics(z, psi, theta)
    ok = k.feasible
    f = head.forward_kinematics(k.q[ok])
    assert f.converged.all()
    np.testing.assert_allclose(f.z, z[ok], atol=1e-9)
    np.testing.assert_allclose(f.psi, psi[ok], atol=1e-9)
    np.testing.assert_allclose(f.theta, theta[ok], atol=1e-9)
    np.testing.assert_allclose(f.position, k.position[ok], atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(z=st.floats(430, 610), psi=st.floats(-0.5, 0.5), theta=st.floats(-0.5, 0.5))
def test_forward_inverse_property(head, z, psi, theta):
    k = head.inverse_kinematics(z, psi, theta)
    if not k.feasible:
        return
    f = head.forward_kinematics(k.q)
    assert f.converged
    assert abs(f.z - z) < 1e-9 and abs(f.psi - psi) < 1e-9 and abs(f.theta - theta) < 1e-9


def test_forward_reports_failure_without_nan(head):
    f = head.forward_kinematics(np.array([[0.0, 300.0, 0.0], [150.0, 150.0, 150.0]]))
    assert f.converged.tolist() == [False, True]
    assert f.reason[0] != "" and f.reason[1] == ""
    assert np.all(np.isfinite(f.z))


def test_three_prs_parasitic_motion(head3, rng):
    z, psi, theta = _random_poses(rng, 200, spread=0.3)
    k = head3.inverse_kinematics(z, psi, theta)
    for i, limb in enumerate(head3.limbs):
        # B_i stays in the vertical plane of rail i
        np.testing.assert_allclose((k.B[:, i] - limb.base_point) @ limb.revolute_axis, 0.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(k.B - k.M, axis=-1), head3.a, rtol=1e-12)
    f = head3.forward_kinematics(k.q[k.feasible])
    np.testing.assert_allclose(f.psi, psi[k.feasible], atol=1e-9)
    np.testing.assert_allclose(f.theta, theta[k.feasible], atol=1e-9)
