"""Constraint and actuation wrenches (Eqs. 7-8, model.md §5), by limb type.

Rows are ``r = (m_o'; f)`` about the platform centre o' in world axes, unit wrenches (unit
force, or unit couple), so that ``r . t = m . dphi + f . dp``.

One rule per distal joint type:

* every P-R-(U|S) limb transmits a constraint force ``F_i`` along its R axis ``n_i`` through B_i;
* a U joint also transmits a couple ``C_i`` along the common normal ``n_i x a_p`` of its axes;
* the locked actuator transmits a force ``A_i`` along the link ``l_i`` through B_i.
"""

from __future__ import annotations

import numpy as np

__all__ = ["constraint_wrenches", "actuation_wrenches", "wrench_labels", "limb_wrench_labels"]


def limb_wrench_labels(limb) -> tuple:
    """Constraint wrench labels of one limb, in spec order: ("C1", "F1") or ("F3",)."""
    return (f"C{limb.index}", f"F{limb.index}") if limb.distal == "U" else (f"F{limb.index}",)


def wrench_labels(mech) -> tuple:
    """All constraint wrench labels of a head in spec order, e.g. ("C1", "F1", "C2", "F2", "F3")."""
    return tuple(lbl for limb in mech.limbs for lbl in limb_wrench_labels(limb))


def _force_row(point, direction, origin):
    return np.concatenate([np.cross(point - origin, direction), direction], axis=-1)


def constraint_wrenches(mech, kin) -> dict:
    """Unit constraint wrench rows of every limb at the poses of ``kin``.

    Parameters
    ----------
    kin : Kinematics   (batch shape S)

    Returns
    -------
    dict label -> ndarray (S..., 6)
        In the order of :func:`wrench_labels`.
    """
    out = {}
    p = kin.position
    for k, limb in enumerate(mech.limbs):
        n = np.broadcast_to(limb.revolute_axis, p.shape)
        B = kin.B[..., k, :]
        if limb.distal == "U":
            a_p = np.einsum("...ij,j->...i", kin.rotation, limb.platform_axis)
            c = np.cross(n, a_p)
            c /= np.linalg.norm(c, axis=-1, keepdims=True)
            out[f"C{limb.index}"] = np.concatenate([c, np.zeros_like(c)], axis=-1)
        out[f"F{limb.index}"] = _force_row(B, n, p)
    return out


def actuation_wrenches(mech, kin) -> np.ndarray:
    """Actuation wrench rows ``A_i``: unit force along l_i through B_i, shape (S..., 3, 6)."""
    return _force_row(kin.B, kin.link, kin.position[..., None, :])
