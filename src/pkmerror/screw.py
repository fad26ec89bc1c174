"""Batched screw algebra: rotations, rigid transforms, twists and wrenches.

Conventions (model.md §3, §5):

* A twist is ``(omega; v)`` -- shape ``(..., 6)``, angular part first, the linear part being
  the velocity of the point the twist is *expressed at* (usually the platform centre o').
* A wrench row is ``r = (m; f)`` -- shape ``(..., 6)``, the moment about the same point first --
  so that the reciprocal product is the plain dot product ``r . t = m . omega + f . v``.
* A rigid transform is a homogeneous matrix of shape ``(..., 4, 4)``.

All functions keep the caller's leading (batch) shape.  Units: mm and rad.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "skew",
    "unskew",
    "rotation_exp",
    "rotation_log",
    "rot_x",
    "rot_y",
    "rot_z",
    "transform",
    "transform_inverse",
    "transform_exp",
    "adjoint",
    "reciprocal_product",
    "moment_about",
    "pose_difference",
]


def skew(vector):
    """Skew-symmetric matrix ``[v]x`` with ``[v]x @ w == cross(v, w)``.

    Parameters
    ----------
    vector : array-like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    v = np.asarray(vector, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def unskew(matrix):
    """Vector of the skew-symmetric part of ``matrix``, shape (..., 3, 3) -> (..., 3)."""
    m = np.asarray(matrix, dtype=float)
    return 0.5 * np.stack(
        [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]],
        axis=-1,
    )


def rotation_exp(rotation_vector):
    """Rodrigues' formula: rotation matrix of a rotation vector (rad).

    Parameters
    ----------
    rotation_vector : array-like, shape (..., 3)
        Axis times angle, rad.

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    w = np.asarray(rotation_vector, dtype=float)
    angle = np.linalg.norm(w, axis=-1)[..., None, None]
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    # Taylor series below 1e-8 rad keeps full precision where sin(x)/x would cancel.
    a = np.where(small, 1.0 - angle**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - angle**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    k = skew(w)
    return np.eye(3) + a * k + b * (k @ k)


def rotation_log(rotation):
    """Rotation vector (rad) of a rotation matrix, angles in [0, pi).

    Parameters
    ----------
    rotation : array-like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 3)
    """
    r = np.asarray(rotation, dtype=float)
    cos_angle = np.clip((np.trace(r, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    sin_vec = unskew(r)  # = sin(angle) * axis
    sin_angle = np.linalg.norm(sin_vec, axis=-1)
    angle = np.arctan2(sin_angle, cos_angle)
    small = sin_angle < 1e-12
    factor = np.where(small, 1.0 + angle**2 / 6.0, angle / np.where(small, 1.0, sin_angle))
    out = factor[..., None] * sin_vec
    near_pi = cos_angle < -0.99
    if np.any(near_pi):
        # Near pi the skew part vanishes; take the axis from the symmetric part instead.
        sym = (r[near_pi] + np.swapaxes(r[near_pi], -1, -2)) / 2.0 - cos_angle[near_pi][:, None, None] * np.eye(3)
        idx = np.argmax(np.abs(np.diagonal(sym, axis1=-2, axis2=-1)), axis=-1)
        axis = sym[np.arange(len(idx)), :, idx]
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        sign = np.sign(np.sum(axis * sin_vec[near_pi], axis=-1))
        sign = np.where(sign == 0, 1.0, sign)
        out[near_pi] = (sign * angle[near_pi])[:, None] * axis
    return out


def _axis_rotation(angle, axis: int):
    c = np.cos(angle)
    s = np.sin(angle)
    out = np.zeros(np.shape(angle) + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[..., axis, axis] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -s
    out[..., j, i] = s
    return out


def rot_x(angle):
    """Rotation about x by ``angle`` (rad); shape (...) -> (..., 3, 3)."""
    return _axis_rotation(np.asarray(angle, dtype=float), 0)


def rot_y(angle):
    """Rotation about y by ``angle`` (rad); shape (...) -> (..., 3, 3)."""
    return _axis_rotation(np.asarray(angle, dtype=float), 1)


def rot_z(angle):
    """Rotation about z by ``angle`` (rad); shape (...) -> (..., 3, 3)."""
    return _axis_rotation(np.asarray(angle, dtype=float), 2)


def transform(rotation, translation):
    """Homogeneous transform from a rotation (..., 3, 3) and a translation (..., 3) in mm."""
    rotation = np.asarray(rotation, dtype=float)
    translation = np.asarray(translation, dtype=float)
    shape = np.broadcast_shapes(rotation.shape[:-2], translation.shape[:-1])
    out = np.zeros(shape + (4, 4))
    out[..., :3, :3] = rotation
    out[..., :3, 3] = translation
    out[..., 3, 3] = 1.0
    return out


def transform_inverse(matrix):
    """Inverse of homogeneous transforms, shape (..., 4, 4)."""
    m = np.asarray(matrix, dtype=float)
    rt = np.swapaxes(m[..., :3, :3], -1, -2)
    return transform(rt, -np.einsum("...ij,...j->...i", rt, m[..., :3, 3]))


def transform_exp(twist):
    """The small-error transform of model.md §10: ``Exp(eps) = Trans(dp) . Rot(dphi)``.

    Parameters
    ----------
    twist : array-like, shape (..., 6)
        ``(dalpha, dbeta, dgamma, dx, dy, dz)``: rotation vector (rad) and translation (mm),
        both in the frame the error is written in.

    Returns
    -------
    ndarray, shape (..., 4, 4)
    """
    t = np.asarray(twist, dtype=float)
    return transform(rotation_exp(t[..., :3]), t[..., 3:])


def adjoint(matrix):
    """Adjoint of a transform acting on ``(omega; v)`` twists.

    ``Ad(T) = [[R, 0], [[p]x R, R]]``, so that ``Ad(T1 @ T2) = Ad(T1) @ Ad(T2)``.

    Parameters
    ----------
    matrix : array-like, shape (..., 4, 4)

    Returns
    -------
    ndarray, shape (..., 6, 6)
    """
    m = np.asarray(matrix, dtype=float)
    r = m[..., :3, :3]
    out = np.zeros(m.shape[:-2] + (6, 6))
    out[..., :3, :3] = r
    out[..., 3:, 3:] = r
    out[..., 3:, :3] = skew(m[..., :3, 3]) @ r
    return out


def reciprocal_product(wrench, twist):
    """Reciprocal product ``r . t = m . omega + f . v`` of wrench rows and twists.

    Both must be expressed at the same point, shapes (..., 6) broadcast.  Under a change of
    frame ``T`` the twist maps with ``Ad(T)`` and the wrench row with ``Ad(T)^-T``, which leaves
    the product unchanged.
    """
    return np.sum(np.asarray(wrench, dtype=float) * np.asarray(twist, dtype=float), axis=-1)


def moment_about(wrench, offset):
    """Re-express wrench rows ``(m; f)`` about a point displaced by ``offset`` (..., 3), mm."""
    w = np.asarray(wrench, dtype=float)
    m = w[..., :3] - np.cross(offset, w[..., 3:])
    return np.concatenate([m, np.broadcast_to(w[..., 3:], m.shape)], axis=-1)


def pose_difference(actual, nominal):
    """Small pose error of ``actual`` against ``nominal`` transforms, (..., 4, 4) -> (..., 6).

    Returns ``(dphi; dp)``: the rotation vector of ``R_actual R_nominal^T`` (world axes, rad)
    and the displacement of the frame origin (mm).
    """
    a = np.asarray(actual, dtype=float)
    n = np.asarray(nominal, dtype=float)
    dphi = rotation_log(a[..., :3, :3] @ np.swapaxes(n[..., :3, :3], -1, -2))
    return np.concatenate([dphi, a[..., :3, 3] - n[..., :3, 3]], axis=-1)
