"""Each limb as a serial chain of typed joints: slot frames, joint twists and the perturbed chain.

A limb is the chain (model.md §4.1)::

    T_i = Exp(eps_0) . N_1 . J_1 . Exp(eps_1) . N_2 . J_2 . Exp(eps_2) ... N_n . J_n . Exp(eps_n)

``J_k`` is the motion of joint k about (R) or along (P) an axis fixed in the frame *after* it,
``N_k`` the constant nominal transform between slot frames at home, and ``eps_j`` the 6-vector
of source errors of slot j, a body twist ``(dalpha, dbeta, dgamma; dx, dy, dz)`` at the slot
frame's origin.  With every ``eps = 0`` the chain reproduces the closed-form frames of
:func:`slot_frames`; with errors it is the exact perturbed limb used by :mod:`pkmerror.exact`.

Universal and spherical joints are modelled as 2 and 3 orthogonal revolutes.  The middle axis
of a spherical joint is the common normal ``n x a_p`` of its first (link-fixed, parallel to the R
axis ``n``) and last (platform-fixed ``a_p``) axes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .screw import rotation_exp, rotation_log, transform, transform_exp, transform_inverse

__all__ = [
    "Joint",
    "LimbChain",
    "build_chain",
    "slot_frames",
    "joint_values",
    "joint_twists",
    "chain_transform",
    "slot_error_map",
]

_EX, _EY, _EZ = np.eye(3)


@dataclass(frozen=True)
class Joint:
    """One single-DOF joint of a chain: ``kind`` "P" or "R", ``axis`` in the frame after it."""

    name: str
    kind: str
    axis: np.ndarray


#: slot names and joints by limb type (model.md §4.1 table)
_LAYOUT = {
    "PRU": (("base", "slider", "link", "U-cross", "platform"), ("P", "R", "U1", "U2")),
    "PRS": (("base", "slider", "link", "S1-body", "S2-body", "platform"), ("P", "R", "S1", "S2", "S3")),
}


@dataclass(frozen=True)
class LimbChain:
    """A limb as a chain: joints, slot names, home slot frames and nominal offsets ``N``."""

    limb: object
    joints: tuple
    slot_names: tuple
    home_frames: np.ndarray  # (n_slots, 4, 4)
    offsets: np.ndarray      # (n_joints, 4, 4): N_k = F_{k-1,home}^-1 F_{k,home}
    platform_offset: np.ndarray  # (4, 4): platform {o'} = last slot frame @ platform_offset

    @property
    def n_slots(self) -> int:
        return len(self.slot_names)

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def passive(self) -> tuple:
        """Names of the passive joints (all but the actuated P)."""
        return tuple(j.name for j in self.joints[1:])


def platform_slot_rotation(limb) -> np.ndarray:
    """Rotation about w that aligns the last slot frame with the limb's platform-side axis.

    The last slot is the platform frame {o'} turned about w so that the U2 axis is its x axis
    and the S3 axis its y axis.  For the 2PRU-1PRS head (u and v) this is the identity; for a
    3-PRS head it lets every limb use the same slot convention.
    """
    a = np.asarray(limb.platform_axis, dtype=float)
    if abs(a[2]) > 1e-9:
        from .errors_base import PresetError

        raise PresetError(f"limbs[{limb.index}].platform_axis: must lie in the platform plane (w component 0)")
    reference = _EX if limb.distal == "U" else _EY
    angle = np.arctan2(reference[0] * a[1] - reference[1] * a[0], reference @ a)
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _frame(x, y, z, origin):
    return transform(np.stack([x, y, z], axis=-1), origin)


def slot_frames(limb, rotation, position, M, B, link):
    """Closed-form slot frames of one limb after motion (model.md §4.1 table).

    Parameters
    ----------
    limb : Limb
    rotation : (..., 3, 3)  platform orientation R
    position : (..., 3)     platform centre o', mm
    M, B : (..., 3)         R-joint centre and distal joint centre, mm
    link : (..., 3)         unit link direction l = (B - M) / a

    Returns
    -------
    ndarray, shape (..., n_slots, 4, 4)
    """
    shape = np.broadcast_shapes(rotation.shape[:-2], M.shape[:-1])
    n = np.broadcast_to(limb.revolute_axis, shape + (3,))
    s = np.broadcast_to(limb.rail, shape + (3,))
    a_p = np.einsum("...ij,j->...i", rotation, limb.platform_axis)
    frames = [np.broadcast_to(np.eye(4), shape + (4, 4)),
              _frame(np.cross(n, s), n, s, M),
              _frame(link, np.cross(n, link), n, M)]
    if limb.distal == "U":
        frames.append(_frame(np.cross(a_p, n), a_p, n, B))
    else:
        middle = _unit(np.cross(n, a_p))
        frames.append(_frame(np.cross(middle, n), middle, n, B))
        frames.append(_frame(np.cross(a_p, middle), a_p, middle, B))
    last = np.broadcast_to(rotation, shape + (3, 3)) @ platform_slot_rotation(limb)
    frames.append(transform(last, np.broadcast_to(position, shape + (3,))))
    return np.stack(frames, axis=-3)


def build_chain(limb, home_frames) -> LimbChain:
    """The chain of ``limb`` from its home slot frames (n_slots, 4, 4)."""
    slot_names, joint_names = _LAYOUT[limb.joints]
    joints = []
    turn = platform_slot_rotation(limb)
    for name in joint_names:
        if name == "P":
            joints.append(Joint(name, "P", _EZ.copy()))
        elif name in ("U2", "S3"):
            joints.append(Joint(name, "R", turn.T @ limb.platform_axis))
        else:
            joints.append(Joint(name, "R", _EZ.copy()))
    home = np.array(home_frames, dtype=float)
    offsets = transform_inverse(home[:-1]) @ home[1:]
    platform_offset = transform(turn.T, np.zeros(3))
    for arr in (home, offsets, platform_offset):
        arr.setflags(write=False)
    return LimbChain(limb, tuple(joints), slot_names, home, offsets, platform_offset)


def joint_values(chain: LimbChain, frames):
    """Joint displacements relative to home from slot frames (..., n_slots, 4, 4).

    Returns (..., n_joints): mm for the P joint, rad for the revolutes.  Inverse of
    :func:`chain_transform` with zero errors.
    """
    relative = np.einsum("kij,...kjl->...kil", transform_inverse(chain.offsets),
                         transform_inverse(frames[..., :-1, :, :]) @ frames[..., 1:, :, :])
    out = []
    for k, joint in enumerate(chain.joints):
        if joint.kind == "P":
            out.append(relative[..., k, :3, 3] @ joint.axis)
        else:
            out.append(rotation_log(relative[..., k, :3, :3]) @ joint.axis)
    return np.stack(out, axis=-1)


def joint_twists(chain: LimbChain, frames):
    """Unit joint twists ``(omega; v_o')`` of the limb in world axes at o' (Eqs. 4, 5).

    Parameters
    ----------
    frames : (..., n_slots, 4, 4)  slot frames after motion; the last has its origin at o'.

    Returns
    -------
    ndarray, shape (..., n_joints, 6)
    """
    p = frames[..., -1, None, :3, 3]
    after = frames[..., 1:, :, :]
    axes = np.stack([j.axis for j in chain.joints])  # (n_joints, 3)
    direction = np.einsum("...kij,kj->...ki", after[..., :3, :3], axes)
    is_prismatic = np.array([j.kind == "P" for j in chain.joints])[:, None]
    omega = np.where(is_prismatic, 0.0, direction)
    v = np.where(is_prismatic, direction, np.cross(after[..., :3, 3] - p, direction))
    return np.concatenate([omega, v], axis=-1)


def _joint_motion(joint: Joint, value):
    value = np.asarray(value, dtype=float)
    if joint.kind == "P":
        return transform(np.broadcast_to(np.eye(3), value.shape + (3, 3)), value[..., None] * joint.axis)
    return transform(rotation_exp(value[..., None] * joint.axis), np.zeros(value.shape + (3,)))


def chain_transform(chain: LimbChain, values, slot_errors=None, return_frames=False):
    """The exact (perturbed) limb chain: platform frame from joint values and slot errors.

    Parameters
    ----------
    values : (..., n_joints)  joint displacements relative to home, mm / rad
    slot_errors : (..., n_slots, 6), optional
        Body twists ``(dalpha, dbeta, dgamma, dx, dy, dz)`` of every slot (rad, mm), applied as
        ``Exp(eps) = Trans(dp) . Rot(dphi)`` after each joint (model.md §10).
    return_frames : bool
        Also return every slot frame (..., n_slots, 4, 4).

    Returns
    -------
    ndarray, shape (..., 4, 4)
        The platform frame {o'} (and the slot frames if asked).
    """
    values = np.asarray(values, dtype=float)
    shape = values.shape[:-1]
    if slot_errors is not None:
        slot_errors = np.asarray(slot_errors, dtype=float)
        shape = np.broadcast_shapes(shape, slot_errors.shape[:-2])
    frame = np.broadcast_to(np.eye(4), shape + (4, 4))
    if slot_errors is not None:
        frame = frame @ transform_exp(slot_errors[..., 0, :])
    frames = [frame]
    for k, joint in enumerate(chain.joints):
        frame = frame @ chain.offsets[k] @ _joint_motion(joint, values[..., k])
        if slot_errors is not None:
            frame = frame @ transform_exp(slot_errors[..., k + 1, :])
        frames.append(frame)
    platform = frame @ chain.platform_offset
    if return_frames:
        return platform, np.stack(frames, axis=-3)
    return platform


def slot_error_map(frames):
    """Columns of ``G_i`` (Eq. 6): world twist at o' of a unit error in every slot component.

    ``Ad_o'(R_j, o_j) = [[R, 0], [[o_j - p]x R, R]]`` applied to the six unit body twists.

    Parameters
    ----------
    frames : (..., n_slots, 4, 4)  slot frames after motion; the last is {o'}.

    Returns
    -------
    ndarray, shape (..., n_slots, 6, 6)
        ``[..., j, :, c]`` is the twist ``(omega; v_o')`` of component c of slot j, components
        in the body order ``(dalpha, dbeta, dgamma, dx, dy, dz)``.
    """
    rot = frames[..., :3, :3]
    offset = frames[..., :3, 3] - frames[..., -1, None, :3, 3]
    out = np.zeros(frames.shape[:-2] + (6, 6))
    out[..., :3, :3] = rot
    out[..., 3:, 3:] = rot
    out[..., 3:, :3] = np.cross(offset[..., :, None, :], np.swapaxes(rot, -1, -2)).swapaxes(-1, -2)
    return out
