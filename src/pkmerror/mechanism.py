"""The mechanism as data: preset TOML schema, validation and the frozen :class:`Mechanism`.

A preset never runs code: it is TOML, read with :mod:`tomllib`.  Every field is validated at
load time with a one-line :class:`~pkmerror.errors_base.PresetError` that names the field and
what is allowed.  Internal units are mm and rad.
"""

from __future__ import annotations

import copy
import copyreg
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

import numpy as np

from .errors_base import InputError, PresetError
from .tolerances import ANGLE_UNITS, Tolerances, parse_tolerances

__all__ = ["Limb", "Mechanism", "load_mechanism", "presets", "LIMB_TYPES"]


def _rebuild_mappingproxy(data):
    return MappingProxyType(data)


def _reduce_mappingproxy(proxy):
    return _rebuild_mappingproxy, (dict(proxy),)


# Heads and tolerance sets keep read-only mappings; pickle (and Dask's cloudpickle, which consults
# copyreg) cannot ship those by default, so teach it to rebuild them.
copyreg.pickle(MappingProxyType, _reduce_mappingproxy)

#: limb types the engine knows: a prismatic actuator on the base, a revolute joint whose axis is
#: normal to the limb plane, and a distal universal (2 revolutes) or spherical (3 revolutes) joint.
LIMB_TYPES = ("PRU", "PRS")
_LARGEST = 1e6  # mm or the file's angle unit: anything larger is a typo, and would overflow downstream
ORIENTATIONS = {"yx": ("psi", "theta"), "zyx": ("phi", "psi", "theta")}


@dataclass(frozen=True)
class Limb:
    """One limb, geometry in the base frame {O} and the platform frame {o'} (mm, unit vectors)."""

    index: int                 # 1-based limb number
    joints: str                # "PRU" or "PRS"
    base_point: np.ndarray     # A_i (3,), mm, {O}
    rail: np.ndarray           # s_i (3,), unit, {O}
    revolute_axis: np.ndarray  # n_i (3,), unit, {O}: R axis, also U1/S1
    platform_point: np.ndarray  # b_i (3,), mm, {o'}
    platform_axis: np.ndarray  # U2 / S3 axis (3,), unit, {o'}

    @property
    def distal(self) -> str:
        """The distal joint type, "U" or "S"."""
        return self.joints[2]


@dataclass(frozen=True)
class Mechanism:
    """A spindle head, validated and immutable.  Load with :func:`load_mechanism`.

    Attributes
    ----------
    name : str
    ra, rb, a : float
        mm: base radius, platform radius, link length.
    stroke : (float, float)
        mm: actuator range.
    orientation : str
        "yx" (R = Rot_y(psi) Rot_x(theta)) or "zyx" (parasitic phi about z first).
    limits_rad : mapping
        Passive joint limits, rad: keys "revolute", "universal", "spherical".
    limbs : tuple of Limb
    models : mapping int -> tuple of wrench labels
        Constraint wrenches kept by each error model.
    default_model : int
    tolerances : Tolerances
    z_home : float
        mm, the home pose: psi = theta = 0 with actuator 1 at mid-stroke.
    source : mapping
        The validated preset as plain data (units of the file), for saving with results.
    """

    name: str
    description: str
    ra: float
    rb: float
    a: float
    stroke: tuple
    orientation: str
    limits_rad: Mapping[str, float]
    limbs: tuple
    models: Mapping[int, tuple]
    default_model: int
    tolerances: Tolerances
    source: Mapping = field(repr=False)
    z_home: float = field(default=float("nan"))

    @property
    def n_limbs(self) -> int:
        return len(self.limbs)

    @property
    def stroke_mid(self) -> float:
        return 0.5 * (self.stroke[0] + self.stroke[1])

    @property
    def free_coordinates(self) -> tuple:
        """Names of the pose coordinates the user gives: ("z", "psi", "theta")."""
        return ("z", "psi", "theta")

    @property
    def parasitic_coordinates(self) -> tuple:
        """Names of the coordinates the constraints fix: ("x", "y") or ("x", "y", "phi")."""
        return ("x", "y", "phi") if self.orientation == "zyx" else ("x", "y")

    def preset_toml(self) -> str:
        """The validated preset as TOML text (units of the file)."""
        import tomli_w

        return tomli_w.dumps(_plain(self.source))

    def preset_hash(self) -> str:
        """SHA-256 (first 16 hex digits) of the preset's canonical JSON form."""
        return hashlib.sha256(json.dumps(_plain(self.source), sort_keys=True).encode()).hexdigest()[:16]

    # Thin forwards so the api.md calls work on the object.
    def inverse_kinematics(self, z, psi, theta):
        """See :func:`pkmerror.kinematics.inverse_kinematics`."""
        from .kinematics import inverse_kinematics

        return inverse_kinematics(self, z, psi, theta)

    def forward_kinematics(self, q, **kwargs):
        """See :func:`pkmerror.kinematics.forward_kinematics`."""
        from .kinematics import forward_kinematics

        return forward_kinematics(self, q, **kwargs)

    def with_tolerances(self, tolerances: Tolerances) -> "Mechanism":
        """A copy of this head with another tolerance set."""
        from dataclasses import replace

        return replace(self, tolerances=tolerances)


def _plain(obj):
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj


def presets() -> tuple:
    """Names of the built-in heads."""
    files = resources.files("pkmerror") / "presets"
    return tuple(sorted(p.name[:-5] for p in files.iterdir() if p.name.endswith(".toml")))


def _read_preset(name_or_path) -> tuple[dict, str]:
    path = Path(str(name_or_path))
    if str(name_or_path) in presets():
        text = (resources.files("pkmerror") / "presets" / f"{name_or_path}.toml").read_text()
        where = f"preset {name_or_path}"
    elif path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise PresetError(f"mechanism: no such preset or file {str(name_or_path)!r} (built-in: {', '.join(presets())})")
        if path.suffix != ".toml":
            raise PresetError(f"mechanism: {path} is not a .toml file (presets are TOML only)")
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise PresetError(f"mechanism: {path} is not UTF-8 text") from None
        where = str(path)
    else:
        raise PresetError(f"mechanism: unknown preset {str(name_or_path)!r} (built-in: {', '.join(presets())}, or a .toml path)")
    try:
        return tomllib.loads(text), where
    except tomllib.TOMLDecodeError as exc:
        raise PresetError(f"{where}: not valid TOML: {exc}".splitlines()[0]) from None


def _number(table, key, where, *, positive=False, nonnegative=False):
    if key not in table:
        raise PresetError(f"{where}.{key}: missing")
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise PresetError(f"{where}.{key}: must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise PresetError(f"{where}.{key}: must be finite, got {v!r}")
    if positive and v <= 0:
        raise PresetError(f"{where}.{key}: must be > 0, got {v!r}")
    if nonnegative and v < 0:
        raise PresetError(f"{where}.{key}: must be >= 0, got {v!r}")
    if abs(v) > _LARGEST:
        raise PresetError(f"{where}.{key}: must be at most {_LARGEST:g} in magnitude, got {v!r}")
    return v


def _vector(table, key, where):
    if key not in table:
        raise PresetError(f"{where}.{key}: missing")
    v = table[key]
    if not isinstance(v, list) or len(v) != 3 or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
        raise PresetError(f"{where}.{key}: must be a list of 3 numbers, got {v!r}")
    arr = np.array(v, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise PresetError(f"{where}.{key}: must be finite, got {v!r}")
    scale = np.max(np.abs(arr))
    if scale > 0:
        arr = arr / scale
    norm = np.linalg.norm(arr)
    if norm < 1e-12:
        raise PresetError(f"{where}.{key}: must be a non-zero direction, got {v!r}")
    return arr / norm


def _check_keys(table, allowed, where):
    if not isinstance(table, dict):
        raise PresetError(f"{where}: must be a table")
    for key in table:
        if key not in allowed:
            raise PresetError(f"{where}.{key}: unknown field (allowed: {', '.join(sorted(allowed))})")


def _apply_overrides(data: dict, overrides: dict) -> dict:
    data = copy.deepcopy(data)
    for key, value in overrides.items():
        path = key.split(".") if "." in key else (["geometry", key] if key in data.get("geometry", {}) else [key])
        target = data
        for part in path[:-1]:
            if not isinstance(target, dict) or part not in target:
                raise PresetError(f"override {key}: unknown field")
            target = target[part]
        if not isinstance(target, dict) or path[-1] not in target:
            raise PresetError(f"override {key}: unknown field (geometry: {', '.join(sorted(data.get('geometry', {})))})")
        target[path[-1]] = value
    return data


def load_mechanism(name_or_path="2pru-1prs", **overrides) -> Mechanism:
    """Load and validate a head: a built-in preset name or a path to a TOML file.

    Parameters
    ----------
    name_or_path : str or path
        ``"2pru-1prs"``, ``"3prs"`` (see :func:`presets`) or a ``.toml`` file.
    **overrides
        Field overrides: geometry names directly (``ra=320.0``, mm) or dotted paths passed as a
        dict (``**{"limits.revolute": 40.0}``, ``**{"tolerances.position": 0.01}``), in the
        units of the file.

    Raises
    ------
    PresetError
        One-line message naming the field and what is allowed.
    """
    data, where = _read_preset(name_or_path)
    if overrides:
        data = _apply_overrides(data, overrides)
    return _build(data, where)


def _build(data: dict, where: str) -> Mechanism:
    _check_keys(data, {"schema", "name", "description", "units", "geometry", "limits", "limbs", "models", "tolerances"}, where)
    for key in ("units", "geometry", "limits", "limbs", "models", "tolerances"):
        if key not in data:
            raise PresetError(f"{key}: missing section")
    name = data.get("name", Path(where).stem)
    if not isinstance(name, str) or not name:
        raise PresetError("name: must be a non-empty string")
    units = data["units"]
    _check_keys(units, {"length", "angle", "tolerance_angle"}, "units")
    if units.get("length") != "mm":
        raise PresetError(f"units.length: must be \"mm\", got {units.get('length')!r}")
    angle_unit = units.get("angle")
    if not isinstance(angle_unit, str) or angle_unit not in ("deg", "rad"):
        raise PresetError(f"units.angle: must be \"deg\" or \"rad\", got {angle_unit!r}")
    to_rad = ANGLE_UNITS[angle_unit]
    tol_angle = units.get("tolerance_angle", "arcsec")
    if not isinstance(tol_angle, str) or tol_angle not in ANGLE_UNITS:
        raise PresetError(f"units.tolerance_angle: must be one of {sorted(ANGLE_UNITS)}, got {tol_angle!r}")

    geometry = data["geometry"]
    _check_keys(geometry, {"ra", "rb", "a", "stroke", "orientation"}, "geometry")
    ra = _number(geometry, "ra", "geometry", positive=True)
    rb = _number(geometry, "rb", "geometry", positive=True)
    a = _number(geometry, "a", "geometry", positive=True)
    stroke = geometry.get("stroke")
    if (not isinstance(stroke, list) or len(stroke) != 2
            or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) or abs(x) > _LARGEST
                   for x in stroke)):
        raise PresetError(f"geometry.stroke: must be [min, max] in mm, got {stroke!r}")
    if not stroke[1] > stroke[0]:
        raise PresetError(f"geometry.stroke: max must exceed min, got {stroke!r}")
    orientation = geometry.get("orientation", "yx")
    if not isinstance(orientation, str) or orientation not in ORIENTATIONS:
        raise PresetError(f"geometry.orientation: must be one of {', '.join(ORIENTATIONS)}, got {orientation!r}")

    limits = data["limits"]
    _check_keys(limits, {"revolute", "universal", "spherical"}, "limits")
    limits_rad = {}
    for key in ("revolute", "universal", "spherical"):
        v = _number(limits, key, "limits", positive=True)
        if v * to_rad > math.pi:
            raise PresetError(f"limits.{key}: must be at most 180 deg, got {v!r} {angle_unit}")
        limits_rad[key] = v * to_rad

    raw_limbs = data["limbs"]
    if not isinstance(raw_limbs, list) or len(raw_limbs) != 3:
        raise PresetError(f"limbs: must be a list of 3 limb tables, got {0 if not isinstance(raw_limbs, list) else len(raw_limbs)}")
    limbs = []
    for i, limb in enumerate(raw_limbs, start=1):
        w = f"limbs[{i}]"
        _check_keys(limb, {"joints", "base_angle", "rail_tilt", "revolute_axis", "platform_angle", "platform_axis"}, w)
        joints = limb.get("joints")
        if not isinstance(joints, str) or joints not in LIMB_TYPES:
            raise PresetError(f"{w}.joints: unknown joint type {joints!r} (allowed: {', '.join(LIMB_TYPES)})")
        g = _number(limb, "base_angle", w) * to_rad
        tilt = _number(limb, "rail_tilt", w) * to_rad
        if abs(tilt) >= math.pi / 2:
            raise PresetError(f"{w}.rail_tilt: must be within +-90 deg of vertical, got {limb['rail_tilt']!r} {angle_unit}")
        gp = _number(limb, "platform_angle", w) * to_rad
        radial = np.array([math.cos(g), math.sin(g), 0.0])
        rail = math.cos(tilt) * np.array([0.0, 0.0, 1.0]) - math.sin(tilt) * radial
        n = _vector(limb, "revolute_axis", w)
        if abs(n @ rail) > 1e-9:
            raise PresetError(f"{w}.revolute_axis: must be perpendicular to the rail (R axis normal to the limb plane)")
        pa = _vector(limb, "platform_axis", w)
        limbs.append(Limb(
            index=i, joints=joints,
            base_point=ra * radial, rail=rail, revolute_axis=n,
            platform_point=rb * np.array([math.cos(gp), math.sin(gp), 0.0]), platform_axis=pa,
        ))
        for arr in (limbs[-1].base_point, limbs[-1].rail, limbs[-1].revolute_axis,
                    limbs[-1].platform_point, limbs[-1].platform_axis):
            arr.setflags(write=False)

    models_table = data["models"]
    if not isinstance(models_table, dict):
        raise PresetError("models: must be a table")
    wrench_labels = set()
    for limb in limbs:
        wrench_labels.add(f"F{limb.index}")
        if limb.distal == "U":
            wrench_labels.add(f"C{limb.index}")
    models = {}
    for key, value in models_table.items():
        if key == "default":
            continue
        if not key.isdigit():
            raise PresetError(f"models.{key}: model names must be integers")
        if not isinstance(value, list) or not value or any(not isinstance(v, str) or v not in wrench_labels for v in value):
            raise PresetError(f"models.{key}: must list constraint wrenches among {', '.join(sorted(wrench_labels))}, got {value!r}")
        models[int(key)] = tuple(value)
    if not models:
        raise PresetError("models: at least one model is required")
    default_model = models_table.get("default", max(models))
    if isinstance(default_model, bool) or not isinstance(default_model, int) or default_model not in models:
        raise PresetError(f"models.default: must be one of {sorted(models)}, got {default_model!r}")

    tolerances = parse_tolerances(data["tolerances"], tol_angle)
    check_tolerance_limbs(tolerances, len(limbs))

    mech = Mechanism(
        name=name,
        description=str(data.get("description", "")),
        ra=ra, rb=rb, a=a,
        stroke=(float(stroke[0]), float(stroke[1])),
        orientation=orientation,
        limits_rad=MappingProxyType(limits_rad),
        limbs=tuple(limbs),
        models=MappingProxyType(models),
        default_model=int(default_model),
        tolerances=tolerances,
        source=MappingProxyType(copy.deepcopy(data)),
    )
    from .kinematics import home_height
    from .errors import source_errors

    z_home = home_height(mech)
    object.__setattr__(mech, "z_home", z_home)
    from .kinematics import inverse_kinematics

    home = inverse_kinematics(mech, z_home, 0.0, 0.0)
    if not home.feasible:
        raise PresetError(f"geometry: the home pose (z = {z_home:.3f} mm, psi = theta = 0) is not feasible "
                          f"({home.reason}); check ra, rb, a, stroke, limits and the limbs' axes")
    try:
        from .errors import offset_labels, passive_labels

        labels = set(source_errors(mech, "paper68")) | set(offset_labels(mech)) | set(passive_labels(mech))
    except InputError as exc:
        raise PresetError(f"limbs: {exc}") from None
    # Validate per-error tolerance overrides against the labels of the error set.
    for label in tolerances.overrides:
        if label not in labels:
            raise PresetError(f"tolerances.errors.{label}: unknown source error label (see `pkmerror errors`)")
    for model, rows in models.items():
        _check_model_rank(mech, model, rows)
    return mech


def check_tolerance_limbs(tolerances, n_limbs):
    """Reject ``[tolerances.limb.N]`` tables for limbs the head does not have."""
    for limb in tolerances.limbs:
        if not 1 <= int(limb) <= n_limbs:
            raise PresetError(f"tolerances.limb.{limb}: the head has limbs 1..{n_limbs}")


def _check_model_rank(mech, model, rows):
    from .model import assemble_rows
    from .kinematics import inverse_kinematics

    k = inverse_kinematics(mech, mech.z_home, 0.0, 0.0)
    jac = assemble_rows(mech, k, rows)
    if np.linalg.matrix_rank(jac) < 6:
        raise PresetError(f"models.{model}: the wrenches {', '.join(rows)} with the actuation wrenches do not span all 6 "
                          "directions at home (singular model)")
