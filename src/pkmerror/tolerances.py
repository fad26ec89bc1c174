"""Tolerances of the source errors and joint-motion errors, and their sampling distributions.

The paper's Tables 5-7 were lost; the defaults are spec README "tolerances (defaults)".
A tolerance ``T`` is the full width of the tolerance zone: the error is normal with mean 0 and
standard deviation ``sigma = T / 6`` (the paper's Section 3.2), optionally truncated at ``+- T / 2``.
Internal units: mm for position-like errors, rad for orientation-like errors.

A tolerance is looked up (:meth:`Tolerances.of`) in this order: a per-error override (``dx_1_0``,
``dq_2``, ``dth_3_S1``), then the kind's value for that limb (``[tolerances.limb.3]``), then the
kind's default.  Kinds: ``position`` (dx dy dz), ``orientation`` (da db dg), ``actuator_offset``
(dq_i) and ``passive_joint`` (dth_i_J, the passive joint-motion errors).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Mapping

import numpy as np

from .errors_base import PresetError

__all__ = ["Tolerances", "ANGLE_UNITS", "KINDS", "parse_tolerances", "tolerance_kind", "label_limb",
           "tolerance_table"]

#: factors from a unit name to rad
ANGLE_UNITS = {"rad": 1.0, "deg": math.pi / 180.0, "arcsec": math.pi / (180.0 * 3600.0)}

#: tolerance kinds, the attribute holding each default, and whether it is an angle
KINDS = {
    "position": ("position_mm", False),
    "orientation": ("orientation_rad", True),
    "actuator_offset": ("actuator_offset_mm", False),
    "passive_joint": ("passive_joint_rad", True),
}


def tolerance_kind(label: str) -> str:
    """Kind of a label: ``dx_1_0`` -> "position", ``da_1_0`` -> "orientation", ``dq_1`` ->
    "actuator_offset", ``dth_1_R`` -> "passive_joint".  KeyError for anything else."""
    if label.startswith("dq_"):
        return "actuator_offset"
    if label.startswith("dth_"):
        return "passive_joint"
    if label[:2] in ("dx", "dy", "dz"):
        return "position"
    if label[:2] in ("da", "db", "dg"):
        return "orientation"
    raise KeyError(f"no tolerance kind for label {label!r}")


def label_limb(label: str) -> int | None:
    """1-based limb of a label (``dx_2_0`` -> 2, ``dq_3`` -> 3, ``dth_1_R`` -> 1), None if it names none."""
    parts = label.split("_")
    if len(parts) >= 2 and parts[1].isdigit():
        return int(parts[1])
    return None


def _check_value(value, where):
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) \
            or not math.isfinite(value) or value < 0:
        raise PresetError(f"{where}: must be a finite number >= 0, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Tolerances:
    """Tolerance set, all values in mm (position-like) or rad (orientation-like).

    Attributes
    ----------
    position_mm, orientation_rad : float
        Tolerance of every ``dx dy dz`` (mm) and every ``da db dg`` (rad) source error.
    actuator_offset_mm : float
        Tolerance of the actuator zero offsets ``dq_1..dq_3``.
    passive_joint_rad : float
        Tolerance of the passive joint-motion errors (individual-limb indices only).
    overrides : mapping label -> tolerance
        Per-error values that replace the kind's default (``dx_1_0``, ``dq_2``, ``dth_1_R``, ...).
    truncate : bool
        Truncate the normal distribution at +- tolerance / 2.
    limbs : mapping limb (1-based int) -> mapping kind -> tolerance
        Per-limb values of a kind (``{3: {"position": 0.01}}``), between the overrides and the defaults.

    Every value must be finite and >= 0 (:class:`PresetError` otherwise).
    """

    position_mm: float = 0.02
    orientation_rad: float = 20.0 * ANGLE_UNITS["arcsec"]
    actuator_offset_mm: float = 0.01
    passive_joint_rad: float = 60.0 * ANGLE_UNITS["arcsec"]
    overrides: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    truncate: bool = False
    limbs: Mapping[int, Mapping[str, float]] = field(default_factory=lambda: MappingProxyType({}))

    def __post_init__(self):
        for kind, (attr, _angle) in KINDS.items():
            object.__setattr__(self, attr, _check_value(getattr(self, attr), f"tolerances.{kind}"))
        overrides = {str(k): _check_value(v, f"tolerances.errors.{k}") for k, v in self.overrides.items()}
        object.__setattr__(self, "overrides", MappingProxyType(overrides))
        limbs = {}
        for limb, kinds in self.limbs.items():
            if isinstance(limb, str) and limb.isdigit():   # keys of a JSON / TOML round trip
                limb = int(limb)
            if isinstance(limb, bool) or not isinstance(limb, (int, np.integer)) or limb < 1:
                raise PresetError(f"tolerances.limb.{limb}: limb must be a 1-based integer")
            unknown = set(kinds) - set(KINDS)
            if unknown:
                raise PresetError(f"tolerances.limb.{limb}.{sorted(unknown)[0]}: unknown kind "
                                  f"(allowed: {', '.join(KINDS)})")
            limbs[int(limb)] = MappingProxyType(
                {k: _check_value(v, f"tolerances.limb.{limb}.{k}") for k, v in kinds.items()})
        object.__setattr__(self, "limbs", MappingProxyType(limbs))
        if not isinstance(self.truncate, (bool, np.bool_)):
            raise PresetError(f"tolerances.truncate: must be true or false, got {self.truncate!r}")

    def of(self, label: str) -> float:
        """Tolerance of one label (mm or rad): source error, ``dq_i`` or passive joint ``dth_i_J``.

        Per-error override, else the limb's value of the kind, else the kind's default.
        """
        if label in self.overrides:
            return float(self.overrides[label])
        kind = tolerance_kind(label)
        limb = label_limb(label)
        if limb in self.limbs and kind in self.limbs[limb]:
            return float(self.limbs[limb][kind])
        return float(getattr(self, KINDS[kind][0]))

    def vector(self, labels) -> np.ndarray:
        """Tolerances of ``labels`` as an array (n,), mm or rad."""
        return np.array([self.of(lbl) for lbl in labels], dtype=float)

    def sigma(self, labels) -> np.ndarray:
        """Standard deviations ``T / 6`` of ``labels``, shape (n,)."""
        return self.vector(labels) / 6.0

    def scaled(self, factor: float) -> "Tolerances":
        """All tolerances multiplied by ``factor``."""
        return replace(
            self,
            position_mm=self.position_mm * factor,
            orientation_rad=self.orientation_rad * factor,
            actuator_offset_mm=self.actuator_offset_mm * factor,
            passive_joint_rad=self.passive_joint_rad * factor,
            overrides=MappingProxyType({k: v * factor for k, v in self.overrides.items()}),
            limbs=MappingProxyType({i: {k: v * factor for k, v in kinds.items()} for i, kinds in self.limbs.items()}),
        )

    def with_limb(self, limb: int, **kinds: float) -> "Tolerances":
        """A copy with per-limb kind values set, e.g. ``with_limb(3, position=0.01)`` (mm or rad)."""
        merged = {i: dict(k) for i, k in self.limbs.items()}
        merged.setdefault(limb, {}).update(kinds)
        return replace(self, limbs=MappingProxyType(merged))

    def with_truncation(self, truncate: bool = True) -> "Tolerances":
        """A copy that samples a normal truncated at +- T / 2 (or not)."""
        return replace(self, truncate=bool(truncate))

    def with_overrides(self, values: Mapping[str, float]) -> "Tolerances":
        """A copy with per-label tolerances replaced (mm or rad)."""
        merged = dict(self.overrides)
        for k, v in values.items():
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise PresetError(f"tolerances.errors.{k}: must be a finite number >= 0, got {v!r}")
            merged[k] = float(v)
        return replace(self, overrides=MappingProxyType(merged))

    def sample(self, labels, size, rng) -> np.ndarray:
        """Draw errors for ``labels``: array (size..., n) in mm / rad.

        Normal(0, T/6); with ``truncate`` resampled by inverse CDF inside +- T/2.
        """
        sigma = self.sigma(labels)
        shape = tuple(np.atleast_1d(size)) + (len(sigma),)
        if not self.truncate:
            return rng.standard_normal(shape) * sigma
        from scipy.stats import truncnorm

        return truncnorm.rvs(-3.0, 3.0, size=shape, random_state=rng) * sigma

    def to_dict(self) -> dict:
        """Plain dict in internal units (mm, rad), for attrs and JSON."""
        return {
            "position_mm": self.position_mm,
            "orientation_rad": self.orientation_rad,
            "actuator_offset_mm": self.actuator_offset_mm,
            "passive_joint_rad": self.passive_joint_rad,
            "truncate": self.truncate,
            "overrides": dict(self.overrides),
            "limbs": {i: dict(k) for i, k in self.limbs.items()},
        }


def _nonnegative(table, key, where, factor=1.0):
    if key not in table:
        raise PresetError(f"{where}.{key}: missing (a tolerance >= 0 is required)")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise PresetError(f"{where}.{key}: must be a finite number >= 0, got {value!r}")
    return float(value) * factor


def parse_tolerances(table, angle_unit: str = "arcsec", known_labels=None, where="tolerances") -> Tolerances:
    """Validate a ``[tolerances]`` TOML table into :class:`Tolerances`.

    Position tolerances are in mm, orientation ones in ``angle_unit``.  ``known_labels`` (a set of
    source-error labels) rejects overrides for labels the head does not have.
    """
    if not isinstance(table, dict):
        raise PresetError(f"{where}: must be a table")
    if angle_unit not in ANGLE_UNITS:
        raise PresetError(f"units.tolerance_angle: must be one of {sorted(ANGLE_UNITS)}, got {angle_unit!r}")
    k = ANGLE_UNITS[angle_unit]
    allowed = {"position", "orientation", "actuator_offset", "passive_joint", "truncate", "errors", "limb"}
    for key in table:
        if key not in allowed:
            raise PresetError(f"{where}.{key}: unknown field (allowed: {', '.join(sorted(allowed))})")
    truncate = table.get("truncate", False)
    if not isinstance(truncate, bool):
        raise PresetError(f"{where}.truncate: must be true or false, got {truncate!r}")
    overrides = {}
    errors = table.get("errors", {})
    if not isinstance(errors, dict):
        raise PresetError(f"{where}.errors: must be a table label = tolerance")
    for label, value in errors.items():
        if known_labels is not None and label not in known_labels:
            raise PresetError(f"{where}.errors.{label}: unknown source error label (see `pkmerror errors`)")
        try:
            angular = KINDS[tolerance_kind(label)][1]
        except KeyError:
            raise PresetError(f"{where}.errors.{label}: not a source error, dq_i or dth_i_J label") from None
        overrides[label] = _nonnegative(errors, label, f"{where}.errors", k if angular else 1.0)
    limbs = {}
    limb_tables = table.get("limb", {})
    if not isinstance(limb_tables, dict):
        raise PresetError(f"{where}.limb: must be a table of limb tables, e.g. [{where}.limb.3] position = 0.01")
    for limb, kinds in limb_tables.items():
        name = f"{where}.limb.{limb}"
        if not str(limb).isdigit() or int(limb) < 1:
            raise PresetError(f"{name}: the key must be a 1-based limb number")
        if not isinstance(kinds, dict):
            raise PresetError(f"{name}: must be a table kind = tolerance")
        for kind in kinds:
            if kind not in KINDS:
                raise PresetError(f"{name}.{kind}: unknown kind (allowed: {', '.join(KINDS)})")
        limbs[int(limb)] = {kind: _nonnegative(kinds, kind, name, k if KINDS[kind][1] else 1.0) for kind in kinds}
    return Tolerances(
        position_mm=_nonnegative(table, "position", where),
        orientation_rad=_nonnegative(table, "orientation", where, k),
        actuator_offset_mm=_nonnegative(table, "actuator_offset", where),
        passive_joint_rad=_nonnegative(table, "passive_joint", where, k),
        overrides=MappingProxyType(overrides),
        truncate=truncate,
        limbs=MappingProxyType(limbs),
    )


def tolerance_table(head, error_set: str = "paper68", tolerances: Tolerances | None = None):
    """The tolerances of every error of ``head`` as data (the paper's lost Tables 5-7).

    Returns
    -------
    pandas.DataFrame
        One row per label (source errors in spec order, then ``dq_i``, then passive ``dth_i_J``)
        with columns label, limb, kind, unit ("mm" or "rad"), tolerance, sigma (= tolerance / 6),
        tolerance_display (mm or arcsec, as typed in a preset).
    """
    import pandas as pd

    from .errors import offset_labels, passive_labels, source_errors

    tolerances = head.tolerances if tolerances is None else tolerances
    labels = tuple(source_errors(head, error_set)) + tuple(offset_labels(head)) + tuple(passive_labels(head))
    kinds = [tolerance_kind(lbl) for lbl in labels]
    angular = np.array([KINDS[k][1] for k in kinds])
    values = tolerances.vector(labels)
    return pd.DataFrame({
        "label": labels,
        "limb": [label_limb(lbl) for lbl in labels],
        "kind": kinds,
        "unit": np.where(angular, "rad", "mm"),
        "tolerance": values,
        "sigma": values / 6.0,
        "tolerance_display": np.where(angular, values / ANGLE_UNITS["arcsec"], values),
        "display_unit": np.where(angular, "arcsec", "mm"),
    })
