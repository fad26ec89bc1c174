"""The exact perturbed closed loop (model.md §10) against the first-order models and exact identities.

Independent truths used here:
* the analytic E, E_q of ErrorModel (first order: the deviation must fall in proportion to s);
* forward kinematics of the nominal head at q + dq (actuator offsets alone keep every model assembled);
* a rigid motion of the whole base (the same slot-0 error in every limb) moves the platform rigidly;
* the same platform-slot error in every limb only relabels the platform frame.
"""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import pkmerror as pe
from pkmerror.errors_base import InputError
from pkmerror.exact import linearization_check, perturbed_platform, screw_exp
from pkmerror.model import ErrorModel
from pkmerror.screw import rotation_exp, rotation_log, skew, transform_exp

# Poses across the workspace: z 440-600 mm, |psi|, |theta| up to 0.4 rad (all have a real IK).
POSES = np.array([
    [520.81, 0.0, 0.0],
    [440.0, 0.4, 0.4],
    [600.0, -0.4, 0.3],
    [500.0, 0.3, -0.4],
    [560.0, -0.2, -0.35],
    [470.0, 0.0, 0.4],
    [580.0, 0.4, 0.0],
    [450.0, -0.4, -0.4],
])
SCALES = (1e-3, 1e-4, 1e-5, 1e-6)


def _assert_second_order(ds):
    assert bool(ds.converged.all())
    dev = ds.deviation.values                                   # (scale, pose)
    assert np.all(np.isfinite(dev))
    ratio = dev[:-1] / dev[1:]
    # Relative deviation proportional to s: a factor 10 per decade (within a factor 3).
    assert np.all((ratio > 10 / 3) & (ratio < 30)), ratio
    # ... and small: the first-order model is right (a wrong column would leave O(1) here).
    assert dev[0].max() < 0.1
    assert dev[-1].max() < 1e-4


@pytest.mark.parametrize("model, couple_scale", [(1, 1.0), (2, 1.0), (3, 1.0), (4, 1.0), (4, 150.0)])
def test_first_order_every_model(head, model, couple_scale):
    ds = linearization_check(head, POSES, model=model, scales=SCALES, seed=3, couple_scale=couple_scale)
    _assert_second_order(ds)
    assert ds.deviation.dims == ("scale", "pose")
    assert ds.attrs["model"] == model


def test_first_order_minimal61(head):
    ds = linearization_check(head, POSES[:4], model=2, scales=SCALES, seed=5, error_set="minimal61")
    _assert_second_order(ds)


def test_first_order_3prs(head3):
    assert head3.models.keys() == {1}
    ds = linearization_check(head3, POSES, scales=SCALES, seed=7)
    _assert_second_order(ds)


@pytest.mark.parametrize("model", [1, 2, 3, 4])
def test_zero_errors_give_zero_platform_error(head, model):
    out = perturbed_platform(head, POSES, np.zeros(68), model=model)
    assert out.converged.all()
    assert np.abs(out.twist).max() < 1e-12
    assert np.abs(out.actuator_deviation).max() < 1e-12
    assert np.abs(out.virtual).max() < 1e-12


def test_zero_errors_3prs(head3):
    out = perturbed_platform(head3, POSES, None)
    assert out.converged.all() and np.abs(out.twist).max() < 1e-12
    assert out.virtual.shape == (len(POSES), 0)   # not over-constrained: nothing to release


@pytest.mark.parametrize("model", [1, 2, 3, 4])
def test_actuator_offsets_are_forward_kinematics(head, model, rng):
    """Offsets alone keep the over-constrained head assembled: the exact pose is FK(q + dq)."""
    dq = rng.uniform(-2.0, 2.0, (len(POSES), 3))           # mm, far beyond first order
    out = perturbed_platform(head, POSES, None, dq=dq, model=model)
    assert out.converged.all()
    kin = head.inverse_kinematics(POSES[:, 0], POSES[:, 1], POSES[:, 2])
    fk = head.forward_kinematics(kin.q + dq, initial=POSES)
    assert fk.converged.all()
    expected_p = fk.position - kin.position
    expected_phi = rotation_log(fk.rotation @ np.swapaxes(kin.rotation, -1, -2))
    np.testing.assert_allclose(out.twist[:, :3], expected_p, atol=1e-8)
    np.testing.assert_allclose(out.twist[:, 3:], expected_phi, atol=1e-10)
    assert np.abs(out.actuator_deviation).max() < 1e-9 and np.abs(out.virtual).max() < 1e-9


@pytest.mark.parametrize("model", [1, 4])
def test_single_offset_moves_like_Eq(head, model):
    em = ErrorModel(head, model=model)
    Eq = em.evaluate(head.inverse_kinematics(POSES[:, 0], POSES[:, 1], POSES[:, 2])).Eq
    step = 1e-5
    for i in range(3):
        dq = np.zeros(3)
        dq[i] = step
        out = perturbed_platform(head, POSES, None, dq=dq, model=model)
        np.testing.assert_allclose(out.twist / step, Eq[:, :, i], rtol=1e-3, atol=1e-6)


def test_single_offset_moves_like_Eq_3prs(head3):
    em = ErrorModel(head3)
    Eq = em.evaluate(head3.inverse_kinematics(POSES[:, 0], POSES[:, 1], POSES[:, 2])).Eq
    out = perturbed_platform(head3, POSES, {"dq_2": 1e-5})
    np.testing.assert_allclose(out.twist / 1e-5, Eq[:, :, 1], rtol=1e-3, atol=1e-6)


def _base_motion(head, error_set, eps0):
    """Errors putting the same base-slot error eps0 (dx dy dz da db dg) in every limb."""
    return {f"{c}_{k}_0": v for k in range(1, head.n_limbs + 1) for c, v in zip(("dx", "dy", "dz", "da", "db", "dg"), eps0)}


def _rigid_base_expected(kin, eps0):
    """Platform error of the nominal head moved by Exp(eps0) = Trans(dp) Rot(dphi) in {O}."""
    R_e = rotation_exp(eps0[3:])
    p_actual = kin.position @ R_e.T + eps0[:3]
    return np.concatenate([p_actual - kin.position, np.broadcast_to(eps0[3:], kin.position.shape)], axis=-1)


@pytest.mark.parametrize("name, model", [("2pru-1prs", 1), ("2pru-1prs", 2), ("2pru-1prs", 3), ("2pru-1prs", 4),
                                         ("3prs", 1)])
def test_rigid_base_motion_is_exact(name, model):
    head = pe.load_mechanism(name)
    eps0 = np.array([1.5, -2.0, 0.8, 0.03, -0.02, 0.05])   # mm, rad: large, the identity is exact
    out = perturbed_platform(head, POSES, _base_motion(head, "paper68", eps0), model=model)
    assert out.converged.all()
    kin = head.inverse_kinematics(POSES[:, 0], POSES[:, 1], POSES[:, 2])
    np.testing.assert_allclose(out.twist, _rigid_base_expected(kin, eps0), atol=1e-9)
    assert np.all(np.abs(out.virtual) < 1e-9) and np.all(np.abs(out.actuator_deviation) < 1e-9)


@settings(max_examples=10, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6), st.sampled_from([1, 2, 3, 4]))
def test_rigid_base_motion_property(head, values, model):
    eps0 = np.array(values) * np.array([2.0, 2.0, 2.0, 0.05, 0.05, 0.05])
    out = perturbed_platform(head, POSES[:3], _base_motion(head, "paper68", eps0), model=model)
    kin = head.inverse_kinematics(POSES[:3, 0], POSES[:3, 1], POSES[:3, 2])
    assert out.converged.all()
    np.testing.assert_allclose(out.twist, _rigid_base_expected(kin, eps0), atol=1e-9)


@pytest.mark.parametrize("model", [1, 2, 3, 4])
def test_common_platform_frame_error_relabels_the_platform(head, model):
    """The same error of {o'} against every limb's last joint: the platform frame is X Exp(eps)."""
    eps = np.array([0.7, -1.1, 0.4, 0.0, 0.0, 0.04])        # dx dy dz (mm), dg (rad); da, db are not in every limb
    slots = {1: 4, 2: 4, 3: 5}
    errors = {f"{c}_{k}_{s}": v for k, s in slots.items() for c, v in zip(("dx", "dy", "dz", "dg"), eps[[0, 1, 2, 5]])}
    out = perturbed_platform(head, POSES, errors, model=model)
    assert out.converged.all()
    kin = head.inverse_kinematics(POSES[:, 0], POSES[:, 1], POSES[:, 2])
    actual = kin.rotation @ transform_exp(np.concatenate([eps[3:], eps[:3]]))[:3, :3]
    expected = np.concatenate([np.einsum("nij,j->ni", kin.rotation, eps[:3]),
                               rotation_log(actual @ np.swapaxes(kin.rotation, -1, -2))], axis=-1)
    np.testing.assert_allclose(out.twist, expected, atol=1e-9)


def test_inputs_dict_array_and_batch_shapes(head, rng):
    labels = pe.source_errors(head)
    eps = rng.standard_normal(len(labels)) * 1e-3
    dq = np.array([1e-3, -2e-3, 5e-4])
    as_array = perturbed_platform(head, POSES, eps, dq=dq, model=2)
    as_dict = perturbed_platform(head, POSES, {**dict(zip(labels, eps)), "dq_1": dq[0], "dq_2": dq[1], "dq_3": dq[2]},
                                 model=2)
    np.testing.assert_array_equal(as_array.twist, as_dict.twist)
    grid = perturbed_platform(head, POSES.reshape(2, 4, 3), eps, dq=dq, model=2)
    assert grid.twist.shape == (2, 4, 6) and grid.converged.shape == (2, 4)
    np.testing.assert_allclose(grid.twist.reshape(8, 6), as_array.twist, atol=1e-14)
    single = perturbed_platform(head, POSES[3], eps, dq=dq, model=2)
    assert single.twist.shape == (6,)
    np.testing.assert_allclose(single.twist, as_array.twist[3], atol=1e-14)
    per_pose = perturbed_platform(head, POSES, np.tile(eps, (8, 1)), dq=np.tile(dq, (8, 1)), model=2)
    np.testing.assert_allclose(per_pose.twist, as_array.twist, atol=1e-14)
    assert as_array.virtual_labels == ("C1", "F2")   # model 2 keeps F1, C2, F3


def test_released_joints_per_model(head):
    released = {m: perturbed_platform(head, POSES[:1], None, model=m).virtual_labels for m in (1, 2, 3, 4)}
    assert released == {1: ("F1", "C2"), 2: ("C1", "F2"), 3: ("C1", "C2"), 4: ("C1", "F1", "C2", "F2", "F3")}


@pytest.mark.parametrize("kwargs, field", [
    (dict(errors={"dx_9_9": 1.0}), "errors"),
    (dict(errors=np.zeros(5)), "errors"),
    (dict(errors={"dq_1": 0.1}, dq=np.zeros(3)), "dq"),
    (dict(dq=np.zeros(2)), "dq"),
    (dict(errors=np.full(68, np.nan)), "errors"),
    (dict(model=7), "model"),
    (dict(couple_scale=0.0), "couple_scale"),
])
def test_bad_input_is_a_one_line_error(head, kwargs, field):
    with pytest.raises(InputError, match=rf"^{field}"):
        perturbed_platform(head, POSES[:2], **kwargs)


def test_unreachable_pose_is_an_error(head):
    with pytest.raises(InputError, match="^poses"):
        perturbed_platform(head, [[520.0, 3.0, 0.0]], None)


def test_no_assembly_is_flagged_not_silent(head):
    # Link 3 two metres too long: limbs 1 and 2 cannot follow, there is no assembly.
    out = perturbed_platform(head, POSES[:2], {"dx_3_2": 2000.0}, model=1, max_iterations=20)
    assert not out.converged.any()
    assert all(out.reason)
    assert np.all(np.isfinite(out.twist))
    with pytest.raises(InputError, match="^errors"):
        out.raise_if_not_converged()


def test_screw_exp_is_the_matrix_exponential(rng):
    from scipy.linalg import expm

    for twist in (rng.standard_normal(6), np.r_[1e-9 * rng.standard_normal(3), rng.standard_normal(3)]):
        hat = np.zeros((4, 4))
        hat[:3, :3], hat[:3, 3] = skew(twist[:3]), twist[3:]
        np.testing.assert_allclose(screw_exp(twist), expm(hat), atol=1e-13)
