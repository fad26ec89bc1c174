"""Source errors: 6 per slot frame, then the elimination rules (model.md §4).

The rules are one table (:data:`RULES`), each a function of the chain's *home geometry* --
joint types, axes and where they pass -- so a new limb type gets its error set from the same
rules.  Two rule sets exist:

* ``paper68`` (default, model.md §4.3): rules (a), (b), (b+), (b'), (d), (d'); 22 + 22 + 24 = 68
  for the 2PRU-1PRS head;
* ``minimal61``: the same plus the paper's rule (c); 20 + 20 + 21 = 61.

Labels are ASCII ``{component}_{limb}_{slot}`` (``dx_1_0``), components ``dx dy dz da db dg``
(translations along and rotations about the slot frame's own x, y, z axes, mm and rad).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors_base import InputError

__all__ = [
    "COMPONENTS",
    "ERROR_SETS",
    "RULES",
    "SourceError",
    "source_errors",
    "error_table",
    "error_columns",
    "offset_labels",
    "passive_labels",
]

#: component names in label / column order, and their index in a body twist (omega; v)
COMPONENTS = ("dx", "dy", "dz", "da", "db", "dg")
_TWIST_INDEX = {"dx": 3, "dy": 4, "dz": 5, "da": 0, "db": 1, "dg": 2}
_AXIS_NAME = "xyz"
ERROR_SETS = ("paper68", "minimal61")
_SUB = str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉")
_GREEK = {"dx": "δx", "dy": "δy", "dz": "δz", "da": "δα", "db": "δβ", "dg": "δγ"}


@dataclass(frozen=True)
class SourceError:
    """One geometric source error."""

    number: int        # 1-based position in the error set
    label: str         # "dx_1_0"
    display: str       # "δx₁,₀"
    unit: str          # "mm" or "rad"
    kind: str          # "position" or "orientation"
    limb: int          # 1-based
    slot: int          # 0-based slot of the limb's chain
    component: str     # dx dy dz da db dg
    slot_name: str     # base, slider, link, U-cross, S1-body, S2-body, platform
    meaning: str       # one line


def _coordinate_axis(vector, what):
    k = int(np.argmax(np.abs(vector)))
    if abs(abs(vector[k]) - 1.0) > 1e-9:
        raise InputError(f"elimination rules: {what} is not along a slot-frame axis; the rules need aligned frames")
    return k


def _through(point, axis):
    """Does the line through ``point`` along ``axis`` pass through the frame origin?"""
    perpendicular = point - (point @ axis) * axis
    return np.linalg.norm(perpendicular) < 1e-9


@dataclass(frozen=True)
class _SlotGeometry:
    own_kind: str | None      # "P", "R" or None (base)
    own_name: str | None
    own_axis: np.ndarray | None   # in this slot frame
    next_kind: str | None
    next_name: str | None
    next_axis: np.ndarray | None  # in this slot frame
    next_point: np.ndarray | None  # a point of the next axis, in this slot frame
    last: bool                 # own joint is the limb's last joint


def _slot_geometry(chain, slot):
    own = chain.joints[slot - 1] if slot >= 1 else None
    nxt = chain.joints[slot] if slot < chain.n_joints else None
    next_axis = next_point = None
    if nxt is not None:
        offset = chain.offsets[slot]
        next_axis = offset[:3, :3] @ nxt.axis
        next_point = offset[:3, 3]
    return _SlotGeometry(
        own.kind if own else None, own.name if own else None, own.axis if own else None,
        nxt.kind if nxt else None, nxt.name if nxt else None, next_axis, next_point,
        slot == chain.n_joints,
    )


# Each rule returns the components it drops, with the reason shown by `pkmerror errors --rules`.
def _rule_a(g):
    """(a) prismatic joint: the translation along its axis merges into the actuator offset dq."""
    if g.own_kind == "P":
        return {f"d{_AXIS_NAME[_coordinate_axis(g.own_axis, 'P axis')]}"}
    return set()


def _rule_b(g):
    """(b) revolute joint through the frame origin: the rotation about its axis merges into its variable."""
    if g.own_kind == "R":
        return {"d" + "abg"[_coordinate_axis(g.own_axis, 'joint axis')]}
    return set()


def _rule_b_next(g):
    """(b+) the next revolute axis passes through this frame's origin: the rotation about it merges into
    the next joint variable."""
    if g.next_kind == "R" and _through(g.next_point, g.next_axis):
        return {"d" + "abg"[_coordinate_axis(g.next_axis, 'next joint axis')]}
    return set()


def _rule_b_parallel(g):
    """(b') a link between parallel revolute axes: the in-plane offset normal to the link merges into the
    first joint variable."""
    if g.own_kind == "R" and g.next_kind == "R" and abs(abs(g.own_axis @ g.next_axis) - 1) < 1e-9 \
            and not _through(g.next_point, g.own_axis):
        link = g.next_point - (g.next_point @ g.own_axis) * g.own_axis
        normal = np.cross(g.own_axis, link / np.linalg.norm(link))
        return {f"d{_AXIS_NAME[_coordinate_axis(normal, 'link normal')]}"}
    return set()


def _rule_d(g):
    """(d) frames at the centre of a U or S joint carry no orientation errors."""
    if g.own_name in ("U1", "S1", "S2"):
        return {"da", "db", "dg"}
    return set()


def _rule_d_sphere(g):
    """(d') a rotation about a frame axis through the centre of the next spherical joint is absorbed by it."""
    if g.next_name == "S1":
        centre = g.next_point
        norm = np.linalg.norm(centre)
        if norm > 1e-9:
            direction = centre / norm
            k = int(np.argmax(np.abs(direction)))
            if abs(abs(direction[k]) - 1) < 1e-9:
                return {"d" + "abg"[k]}
    return set()


def _rule_c(g):
    """(c) revolute joint that is not the last: the translation along its axis is not included."""
    if g.own_kind == "R" and not g.last:
        return {f"d{_AXIS_NAME[_coordinate_axis(g.own_axis, 'joint axis')]}"}
    return set()


#: (name, rule, error sets that apply it)
RULES = (
    ("a", _rule_a, ("paper68", "minimal61")),
    ("b", _rule_b, ("paper68", "minimal61")),
    ("b+", _rule_b_next, ("paper68", "minimal61")),
    ("b'", _rule_b_parallel, ("paper68", "minimal61")),
    ("d", _rule_d, ("paper68", "minimal61")),
    ("d'", _rule_d_sphere, ("paper68", "minimal61")),
    ("c", _rule_c, ("minimal61",)),
)

_SLOT_MEANING = {
    "base": "rail placement and orientation in {O}",
    "slider": "R-axis location and orientation on the slider",
    "link": "link",
    "U-cross": "U-joint centre",
    "S1-body": "S-joint non-sphericity (first body)",
    "S2-body": "S-joint non-sphericity (second body)",
    "platform": "location of B on the platform and orientation of the platform-side axis",
}
_SPECIFIC = {
    ("link", "dx"): "link length error",
    ("link", "dz"): "offset of the distal axis along the R axis",
    ("link", "da"): "parallelism of the distal (U1/S1) axis, about the link",
    ("link", "db"): "parallelism of the distal (U1/S1) axis, about the in-plane normal",
    ("U-cross", "dx"): "U non-intersection: offset along the common normal of the U axes",
    ("U-cross", "dy"): "U-centre offset along the U2 axis",
    ("U-cross", "dz"): "U-centre offset along the U1 axis",
}


def _meaning(slot_name, component):
    if (slot_name, component) in _SPECIFIC:
        return _SPECIFIC[(slot_name, component)]
    what = "translation along" if component[1] in "xyz" else "rotation about"
    axis = {"x": "x", "y": "y", "z": "z", "a": "x", "b": "y", "g": "z"}[component[1]]
    return f"{_SLOT_MEANING[slot_name]}: {what} {axis} of the slot frame"


def _dropped(chain, slot, error_set):
    g = _slot_geometry(chain, slot)
    out = set()
    for _name, rule, sets in RULES:
        if error_set in sets:
            out |= rule(g)
    return out


def _check_set(error_set):
    if error_set not in ERROR_SETS:
        raise InputError(f"error_set: must be one of {', '.join(ERROR_SETS)}, got {error_set!r}")


def error_table(mech, error_set: str = "paper68") -> tuple:
    """All source errors of ``mech`` after elimination, in spec order (limb, slot, component).

    Returns
    -------
    tuple of SourceError
    """
    _check_set(error_set)
    cached = mech.__dict__.setdefault("_error_tables", {})
    if error_set in cached:
        return cached[error_set]
    from .kinematics import limb_chains

    out = []
    for chain in limb_chains(mech):
        i = chain.limb.index
        for slot in range(chain.n_slots):
            dropped = _dropped(chain, slot, error_set)
            for comp in COMPONENTS:
                if comp in dropped:
                    continue
                name = chain.slot_names[slot]
                out.append(SourceError(
                    number=len(out) + 1, label=f"{comp}_{i}_{slot}",
                    display=f"{_GREEK[comp]}{i}".translate(_SUB) + "," + f"{slot}".translate(_SUB),
                    unit="mm" if comp[1] in "xyz" else "rad",
                    kind="position" if comp[1] in "xyz" else "orientation",
                    limb=i, slot=slot, component=comp, slot_name=name, meaning=_meaning(name, comp),
                ))
    table = tuple(out)
    cached[error_set] = table
    return table


def source_errors(mech, error_set: str = "paper68") -> tuple:
    """ASCII labels of the source errors in spec order, e.g. ``("dx_1_0", ...)``."""
    return tuple(e.label for e in error_table(mech, error_set))


def error_columns(mech, error_set: str = "paper68"):
    """Index arrays (n,) of every error: limb (0-based), slot, and body-twist component (omega; v)."""
    table = error_table(mech, error_set)
    return (np.array([e.limb - 1 for e in table]), np.array([e.slot for e in table]),
            np.array([_TWIST_INDEX[e.component] for e in table]))


def offset_labels(mech) -> tuple:
    """Labels of the actuator zero offsets: ``("dq_1", "dq_2", "dq_3")`` (mm)."""
    return tuple(f"dq_{limb.index}" for limb in mech.limbs)


def passive_labels(mech) -> tuple:
    """Labels of the passive joint-motion errors, e.g. ``"dth_1_U1"`` (rad)."""
    from .kinematics import limb_chains

    return tuple(f"dth_{c.limb.index}_{name}" for c in limb_chains(mech) for name in c.passive)
