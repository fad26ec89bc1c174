"""External cross-check with Pinocchio (PyPI ``pin``): each limb built as a serial chain there must
reproduce our slot frames, joint twists and open-chain error map to round-off.

Pinocchio knows nothing of our closed forms: it gets only the home offsets N_k and the joint axes of
``limb_chains(head)[i]`` (what a URDF of the limb would hold), and the joint values.  For the
2PRU-1PRS head the passive joint values come from the closed forms of model.md §2, not from our
code.  The error map is Pinocchio's forward kinematics with perturbed joint placements,
differentiated numerically (4-point central differences), against ``ErrorModel.limb_error_map``.
"""

from __future__ import annotations

import numpy as np
import pytest

pin = pytest.importorskip(
    "pinocchio", reason="pinocchio (PyPI package `pin`) is not importable: the Pinocchio cross-check is skipped")

import pkmerror as pe  # noqa: E402
from pkmerror.chains import chain_transform  # noqa: E402
from pkmerror.errors import error_table  # noqa: E402
from pkmerror.kinematics import limb_chains  # noqa: E402

_BODY = {"da": 0, "db": 1, "dg": 2, "dx": 3, "dy": 4, "dz": 5}


def _se3(matrix):
    return pin.SE3(np.array(matrix[:3, :3]), np.array(matrix[:3, 3]))


def _error_se3(eps):
    """Exp(eps) = Trans(dp) . Rot(dphi) of a body twist (dalpha, dbeta, dgamma, dx, dy, dz) (model.md §10)."""
    return pin.SE3(pin.exp3(np.asarray(eps[:3], dtype=float)), np.asarray(eps[3:], dtype=float))


class PinocchioLimb:
    """A limb as a Pinocchio serial chain: joint k placed at N_k on joint k-1, a frame at o'."""

    def __init__(self, chain):
        self.chain = chain
        self.model = pin.Model()
        parent = 0
        self.joint_ids = []
        for k, joint in enumerate(chain.joints):
            axis = np.array(joint.axis, dtype=float)
            jm = pin.JointModelPrismaticUnaligned(axis) if joint.kind == "P" else pin.JointModelRevoluteUnaligned(axis)
            parent = self.model.addJoint(parent, jm, _se3(chain.offsets[k]), f"{joint.name}")
            self.joint_ids.append(parent)
        self.nominal = [pin.SE3(self.model.jointPlacements[j]) for j in self.joint_ids]
        self.platform_nominal = _se3(chain.platform_offset)
        self.platform = self.model.addFrame(pin.Frame("platform", parent, self.platform_nominal, pin.FrameType.OP_FRAME))
        self.data = self.model.createData()

    def perturb(self, slot_errors=None):
        """Slot j's error sits between joint j and joint j+1: it multiplies joint j+1's placement
        (slot 0 = the base: the first joint's), and the platform frame's for the last slot."""
        n = len(self.joint_ids)
        slot_errors = np.zeros((n + 1, 6)) if slot_errors is None else slot_errors
        for k, j in enumerate(self.joint_ids):
            self.model.jointPlacements[j] = _error_se3(slot_errors[k]) * self.nominal[k]
        self.model.frames[self.platform].placement = _error_se3(slot_errors[n]) * self.platform_nominal

    def platform_pose(self, q):
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return self.data.oMf[self.platform]

    def joint_frames(self, q):
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return [self.data.oMi[j] for j in self.joint_ids]


def _signed(a, b, axis):
    return np.arctan2(np.cross(a, b) @ axis, a @ b)


def _passive_closed_form(head, kin, i, limb):
    """Passive joint values of model.md §2 (relative to home), from the pose and the link direction."""
    home = head.inverse_kinematics(head.z_home, 0.0, 0.0)
    n = limb.revolute_axis
    theta_r = _signed(home.link[limb.index - 1], kin.link[limb.index - 1], n)
    psi, theta = float(kin.psi), float(kin.theta)
    if limb.distal == "U":
        return np.array([theta_r, psi - theta_r, theta])
    R = kin.rotation
    v = R[:, 1]
    phi1, phi2, phi3 = np.arctan2(v[2], v[1]), -np.arcsin(v[0]), np.arctan2(R[0, 2], R[0, 0])
    return np.array([theta_r, phi1 - theta_r, phi2, phi3])


POSES = [(520.80992, 0.0, 0.0), (500.0, 0.21, -0.13), (585.0, -0.33, 0.27), (450.0, 0.05, 0.38)]


def _joint_values(head, kin, k, use_closed_form):
    home_q = head.inverse_kinematics(head.z_home, 0.0, 0.0).q
    limb = head.limbs[k]
    passive = _passive_closed_form(head, kin, k, limb) if use_closed_form else kin.passive[k]
    return np.concatenate([[kin.q[k] - home_q[k]], passive])


@pytest.mark.parametrize("preset", ["2pru-1prs", "3prs"])
@pytest.mark.parametrize("pose", POSES)
def test_frames_and_twists(preset, pose):
    head = pe.load_mechanism(preset)
    kin = head.inverse_kinematics(*pose)
    assert kin.feasible
    for k, chain in enumerate(limb_chains(head)):
        closed_form = head.orientation == "yx"
        q = _joint_values(head, kin, k, closed_form)
        if closed_form:  # model.md §2's passive angles are what the project computes
            np.testing.assert_allclose(kin.passive[k], q[1:], atol=1e-12)
        limb = PinocchioLimb(chain)
        limb.perturb()
        # Joint frames are the slot frames 1..n (slot 0 is the base, identity); o' the platform.
        frames = kin.frames[k]
        for j, oMi in enumerate(limb.joint_frames(q)):
            np.testing.assert_allclose(oMi.homogeneous, frames[j + 1], atol=1e-11, err_msg=f"limb {k + 1} slot {j + 1}")
        oMf = limb.platform_pose(q)
        np.testing.assert_allclose(oMf.rotation, kin.rotation, atol=1e-12)
        np.testing.assert_allclose(oMf.translation, kin.position, atol=1e-10)
        # Frame Jacobian at o' in world axes: rows (v; omega), ours (omega; v).
        jac = pin.computeFrameJacobian(limb.model, limb.data, q, limb.platform, pin.LOCAL_WORLD_ALIGNED)
        ours = kin.twists[k]                                       # (n_joints, 6)
        np.testing.assert_allclose(jac[:3].T, ours[:, 3:], atol=1e-10)
        np.testing.assert_allclose(jac[3:].T, ours[:, :3], atol=1e-12)


def _platform_twist(limb, q, errors):
    """(omega; v_o') of the perturbed platform relative to the nominal one, world axes."""
    limb.perturb()
    nominal = pin.SE3(limb.platform_pose(q))
    limb.perturb(errors)
    moved = limb.platform_pose(q)
    return np.concatenate([pin.log3(moved.rotation @ nominal.rotation.T), moved.translation - nominal.translation])


@pytest.mark.parametrize("preset", ["2pru-1prs", "3prs"])
def test_open_chain_error_map(preset):
    head = pe.load_mechanism(preset)
    em = pe.ErrorModel(head)
    kin = head.inverse_kinematics(*POSES[2])
    table = error_table(head, "paper68")
    h = 1e-3
    for k, chain in enumerate(limb_chains(head)):
        q = _joint_values(head, kin, k, head.orientation == "yx")
        limb = PinocchioLimb(chain)
        G, cols = em.limb_error_map(kin, k)
        for column, index in enumerate(cols):
            e = table[index]
            assert e.limb == k + 1

            def twist(step):
                errors = np.zeros((chain.n_slots, 6))
                errors[e.slot, _BODY[e.component]] = step
                return _platform_twist(limb, q, errors)

            # 4-point central difference: truncation O(h^4), ~1e-10 mm at 500 mm lever arms (measured 9e-11).
            fd = (8 * (twist(h) - twist(-h)) - (twist(2 * h) - twist(-2 * h))) / (12 * h)
            np.testing.assert_allclose(G[:, column], fd, atol=1e-9, err_msg=e.label)


@pytest.mark.parametrize("preset", ["2pru-1prs", "3prs"])
def test_exact_perturbed_chain(preset, rng):
    """chains.chain_transform with finite slot errors equals Pinocchio with perturbed placements."""
    head = pe.load_mechanism(preset)
    kin = head.inverse_kinematics(*POSES[1])
    for k, chain in enumerate(limb_chains(head)):
        q = _joint_values(head, kin, k, head.orientation == "yx")
        errors = rng.normal(size=(chain.n_slots, 6)) * np.array([1e-2, 1e-2, 1e-2, 0.5, 0.5, 0.5])
        limb = PinocchioLimb(chain)
        limb.perturb(errors)
        ours = chain_transform(chain, q, errors)
        np.testing.assert_allclose(limb.platform_pose(q).homogeneous, ours, atol=1e-10)
