"""Tolerance files from colleagues: TOML only, validated, never executed.

A file holds a ``[tolerances]`` table with the preset's fields (``position`` mm, ``orientation``,
``actuator_offset`` mm, ``passive_joint``, ``truncate``, ``[tolerances.errors]`` per label), and an
optional ``[units] tolerance_angle`` ("arcsec" by default, "deg" or "rad").  Missing kind fields
keep the head's values.
"""

from __future__ import annotations

import tomllib
from dataclasses import replace
from pathlib import Path

from .errors import offset_labels, passive_labels, source_errors
from .errors_base import PresetError
from .tolerances import ANGLE_UNITS, Tolerances, parse_tolerances

__all__ = ["load_tolerances", "tolerances_from_dict"]


def tolerances_from_dict(data: dict, head, where: str = "tolerances") -> Tolerances:
    """Validate a parsed tolerance document against ``head``; returns :class:`Tolerances`."""
    if not isinstance(data, dict):
        raise PresetError(f"{where}: must be a TOML document")
    extra = set(data) - {"tolerances", "units"}
    if extra:
        raise PresetError(f"{sorted(extra)[0]}: unknown section in a tolerance file (allowed: tolerances, units)")
    if "tolerances" not in data:
        raise PresetError("tolerances: missing section [tolerances]")
    units = data.get("units", {})
    if not isinstance(units, dict) or set(units) - {"tolerance_angle"}:
        raise PresetError("units: a tolerance file may only set units.tolerance_angle")
    angle = units.get("tolerance_angle", "arcsec")
    if not isinstance(angle, str) or angle not in ANGLE_UNITS:
        raise PresetError(f"units.tolerance_angle: must be one of {sorted(ANGLE_UNITS)}, got {angle!r}")
    base = head.tolerances
    factor = ANGLE_UNITS[angle]
    table = dict(data["tolerances"]) if isinstance(data["tolerances"], dict) else data["tolerances"]
    if isinstance(table, dict):
        table.setdefault("position", base.position_mm)
        table.setdefault("orientation", base.orientation_rad / factor)
        table.setdefault("actuator_offset", base.actuator_offset_mm)
        table.setdefault("passive_joint", base.passive_joint_rad / factor)
        table.setdefault("truncate", base.truncate)
    known = (set(source_errors(head, "paper68")) | set(source_errors(head, "minimal61")) | set(offset_labels(head))
             | set(passive_labels(head)))
    parsed = parse_tolerances(table, angle, known_labels=known, where=where)
    from .mechanism import check_tolerance_limbs

    check_tolerance_limbs(parsed, head.n_limbs)
    # The file refines the head's tolerances: its per-error and per-limb values win, the rest stay.
    merged = base.with_overrides({**dict(base.overrides), **dict(parsed.overrides)})
    merged = replace(parsed, overrides=merged.overrides,
                     limbs={**{i: dict(k) for i, k in base.limbs.items()}, **{i: dict(k) for i, k in parsed.limbs.items()}})
    return merged


def load_tolerances(path, head) -> Tolerances:
    """Read and validate a tolerance TOML file for ``head`` (see module docstring)."""
    path = Path(path)
    if path.suffix != ".toml":
        raise PresetError(f"tolerances: {path} is not a .toml file (tolerance files are TOML only)")
    if not path.is_file():
        raise PresetError(f"tolerances: no such file {str(path)!r}")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise PresetError(f"tolerances: {path} is not valid TOML: {exc}".splitlines()[0]) from None
    except UnicodeDecodeError:
        raise PresetError(f"tolerances: {path} is not UTF-8 text") from None
    return tolerances_from_dict(data, head, where="tolerances")
