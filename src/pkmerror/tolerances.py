"""Tolerances of the source errors and joint-motion errors, and their sampling distributions.

The paper's Tables 5-7 were lost; the defaults are spec README "tolerances (defaults)".
A tolerance ``T`` is the full width of the tolerance zone: the error is normal with mean 0 and
standard deviation ``sigma = T / 6`` (the paper's Section 3.2), optionally truncated at ``+- T / 2``.
Internal units: mm for position-like errors, rad for orientation-like errors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

import numpy as np

from .errors_base import PresetError

__all__ = ["Tolerances", "ANGLE_UNITS", "parse_tolerances"]

#: factors from a unit name to rad
ANGLE_UNITS = {"rad": 1.0, "deg": math.pi / 180.0, "arcsec": math.pi / (180.0 * 3600.0)}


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
        Per-error values that replace the kind's default (``dx_1_0``, ``dq_2``, ...).
    truncate : bool
        Truncate the normal distribution at +- tolerance / 2.
    """

    position_mm: float = 0.02
    orientation_rad: float = 20.0 * ANGLE_UNITS["arcsec"]
    actuator_offset_mm: float = 0.01
    passive_joint_rad: float = 60.0 * ANGLE_UNITS["arcsec"]
    overrides: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    truncate: bool = False

    def of(self, label: str) -> float:
        """Tolerance of one source error or actuator offset label (mm or rad)."""
        if label in self.overrides:
            return float(self.overrides[label])
        if label.startswith("dq_"):
            return self.actuator_offset_mm
        if label[:2] in ("dx", "dy", "dz"):
            return self.position_mm
        if label[:2] in ("da", "db", "dg"):
            return self.orientation_rad
        raise KeyError(f"no tolerance kind for label {label!r}")

    def vector(self, labels) -> np.ndarray:
        """Tolerances of ``labels`` as an array (n,), mm or rad."""
        return np.array([self.of(lbl) for lbl in labels], dtype=float)

    def sigma(self, labels) -> np.ndarray:
        """Standard deviations ``T / 6`` of ``labels``, shape (n,)."""
        return self.vector(labels) / 6.0

    def scaled(self, factor: float) -> "Tolerances":
        """All tolerances multiplied by ``factor``."""
        return Tolerances(
            self.position_mm * factor,
            self.orientation_rad * factor,
            self.actuator_offset_mm * factor,
            self.passive_joint_rad * factor,
            MappingProxyType({k: v * factor for k, v in self.overrides.items()}),
            self.truncate,
        )

    def with_overrides(self, values: Mapping[str, float]) -> "Tolerances":
        """A copy with per-label tolerances replaced (mm or rad)."""
        merged = dict(self.overrides)
        for k, v in values.items():
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise PresetError(f"tolerances.errors.{k}: must be a finite number >= 0, got {v!r}")
            merged[k] = float(v)
        return Tolerances(
            self.position_mm, self.orientation_rad, self.actuator_offset_mm, self.passive_joint_rad,
            MappingProxyType(merged), self.truncate,
        )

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
    allowed = {"position", "orientation", "actuator_offset", "passive_joint", "truncate", "errors"}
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
        angular = label[:2] in ("da", "db", "dg")
        overrides[label] = _nonnegative(errors, label, f"{where}.errors", k if angular else 1.0)
    return Tolerances(
        position_mm=_nonnegative(table, "position", where),
        orientation_rad=_nonnegative(table, "orientation", where, k),
        actuator_offset_mm=_nonnegative(table, "actuator_offset", where),
        passive_joint_rad=_nonnegative(table, "passive_joint", where, k),
        overrides=MappingProxyType(overrides),
        truncate=truncate,
    )
