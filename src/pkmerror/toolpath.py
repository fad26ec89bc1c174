"""Accuracy along a tool path: feasibility, conditioning and terminal error at every point.

The paper closes by advising that error propagation be used in trajectory planning (its Sec. 4,
discussion of Figure 6).  This module does that check for a given path: at every point it reports

* feasibility of the inverse kinematics and why not (unreachable, stroke, passive joint limit);
* the 2-norm condition number of the (weighted) J of the error model (default: model 4), and a
  "near-singular" flag above ``max_condition``;
* the analytic terminal error of the tool point (o' or the tool tip): its covariance is
  ``C = E Sigma E^T + E_q Sigma_q E_q^T`` (Eq. 14 propagated; sigma = tolerance / 6, model.md §9),
  from which the RMS ``sqrt(trace C)`` and a 99.73 % value follow (:data:`P9973_FACTOR`);
* the coupled contribution of each limb (model.md §9, Eq. 18 without the passive errors), whose
  squares add up to the squared total RMS;
* flags where the 99.73 % value exceeds a given linear or angular spec.

A path is given either as poses ``(z, psi, theta)`` or as tool-tip positions and tool axes, which
:func:`poses_from_tool` converts (see there).  Points that cannot be evaluated (unreachable,
singular, tool pose not solved) are masked (``valid`` False, ``flag`` says why) and their numbers
are NaN in the Dataset and empty fields in the CSV -- never a silent NaN.

Units: mm and rad (CSV files take psi, theta in degrees; see :func:`read_toolpath`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import error_table
from .errors_base import InputError
from .kinematics import NO_SOLUTION, inverse_kinematics
from .model import ErrorModel

__all__ = [
    "P9973_CHI2",
    "P9973_FACTOR",
    "ToolPath",
    "read_toolpath",
    "poses_from_tool",
    "error_covariance",
    "condition_number",
    "path_accuracy",
    "write_path_csv",
]

#: chi-square quantile with 3 degrees of freedom at 0.9973 (the 1D "3 sigma" probability)
P9973_CHI2 = 14.1562525005409  # scipy.stats.chi2.ppf(0.9973, 3)
#: the 99.73 % value of a 3D Gaussian error is ``P9973_FACTOR * sqrt(largest eigenvalue of C)``
P9973_FACTOR = math.sqrt(P9973_CHI2)

_POSE_COLUMNS = ("z", "psi", "theta")
_TOOL_COLUMNS = ("x", "y", "z", "ax", "ay", "az")
_DEFAULT_MAX_CONDITION = 1.0e4
_CHUNK = 4096


@dataclass(frozen=True)
class ToolPath:
    """A path read from a file, as poses (and the tool data it came from, if any).

    Attributes
    ----------
    z, psi, theta : (N,)   poses, mm and rad
    solved : (N,) bool     False where a tool-tip point had no pose (then z, psi, theta are the
                           last Newton iterate and the point is masked)
    tool_length : float    mm, along w
    tip, axis : (N, 3) or None      tool-tip positions (mm) and unit tool axes, if given so
    external : (N, 2) or None       x, y the external axes must add (mm), if given as tool tips
    source : str           "pose" or "tool"
    """

    z: np.ndarray
    psi: np.ndarray
    theta: np.ndarray
    solved: np.ndarray
    tool_length: float = 0.0
    tip: np.ndarray | None = None
    axis: np.ndarray | None = None
    external: np.ndarray | None = None
    source: str = "pose"

    def __len__(self) -> int:
        return int(self.z.shape[0])

    @property
    def poses(self) -> np.ndarray:
        """(N, 3): (z, psi, theta), mm and rad."""
        return np.stack([self.z, self.psi, self.theta], axis=-1)


def poses_from_tool(head, tip, axis, tool_length: float = 0.0, *, iterations: int = 30, tol: float = 1e-10):
    """Poses ``(z, psi, theta)`` that put the tool axis along ``axis`` and the tip at height ``tip_z``.

    The head has three degrees of freedom (z, psi, theta); a tool pose has five (tip position and
    axis direction).  As in the paper's hybrid machine, the head is carried by external x, y axes:
    the head sets the tool *direction* and the tip *height*, and the external axes supply the
    horizontal position, including the head's parasitic motion (x = -rb sin psi sin theta for the
    2PRU-1PRS head, model.md §2).  So we solve, per point,

        w(z, psi, theta) = axis,        o'_z + L w_z = tip_z,

    with w the platform normal (third column of R) and o' from the IK (parasitic motion included),
    tool tip = o' + L w.  For the 2PRU-1PRS head this is closed form (psi = atan2(a_x, a_z),
    theta = -asin(a_y), z = tip_z - L w_z, since the parasitic motion is a translation in x); for a
    head with a parasitic rotation (3-PRS) batched Newton on the IK, from that closed form.

    Parameters
    ----------
    head : Mechanism
    tip : (N, 3) mm;  axis : (N, 3) tool axis directions (normalised here), pointing from o' to the tip
    tool_length : float, mm, the distance from o' to the tip along w (>= 0)

    Returns
    -------
    z, psi, theta : (N,) mm, rad;  external : (N, 2) mm, the x, y the external axes add to the
    head's own tip position;  solved : (N,) bool
    """
    tip = np.asarray(tip, dtype=float)
    axis = np.asarray(axis, dtype=float)
    if tip.shape[-1:] != (3,) or axis.shape != tip.shape:
        raise InputError(f"tool path: tip and axis must both have shape (N, 3), got {tip.shape} and {axis.shape}")
    if not (math.isfinite(tool_length) and tool_length >= 0):
        raise InputError(f"--tool-length: must be a finite length >= 0 mm, got {tool_length!r}")
    norm = np.linalg.norm(axis, axis=-1)
    if np.any(norm < 1e-12):
        row = int(np.flatnonzero(norm < 1e-12)[0])
        raise InputError(f"tool path row {row + 1}: tool axis (ax, ay, az) has zero length")
    a = axis / norm[..., None]
    # Closed form of the "yx" head (exact there); the starting point of Newton otherwise.
    psi = np.arctan2(a[..., 0], a[..., 2])
    theta = -np.arcsin(np.clip(a[..., 1], -1.0, 1.0))
    w = np.stack([np.sin(psi) * np.cos(theta), -np.sin(theta), np.cos(psi) * np.cos(theta)], axis=-1)
    z = tip[..., 2] - tool_length * w[..., 2]
    x = np.stack([z, psi, theta], axis=-1)

    def residual(pose):
        k = inverse_kinematics(head, pose[..., 0], pose[..., 1], pose[..., 2])
        w = k.rotation[..., :, 2]
        return np.stack([w[..., 0] - a[..., 0], w[..., 1] - a[..., 1],
                         k.position[..., 2] + tool_length * w[..., 2] - tip[..., 2]], axis=-1), k

    r, k = residual(x)
    # Residual scale: the axis components are unitless, the height is in mm.
    scale = np.stack([np.ones(tip.shape[:-1]), np.ones(tip.shape[:-1]), 1.0 + np.abs(tip[..., 2])], axis=-1)
    step_h = np.array([1e-4, 1e-7, 1e-7])
    for _ in range(iterations):
        if np.all(np.abs(r) < tol * scale):
            break
        jac = np.empty(r.shape + (3,))
        for c in range(3):
            dx = np.zeros(3)
            dx[c] = step_h[c]
            jac[..., c] = (residual(x + dx)[0] - residual(x - dx)[0]) / (2 * step_h[c])
        bad = np.abs(np.linalg.det(jac)) < 1e-12
        safe = np.where(bad[..., None, None], np.eye(3), jac)
        step = np.where(bad[..., None], 0.0, np.linalg.solve(safe, r[..., None])[..., 0])
        x = x - step
        r, k = residual(x)
    solved = np.all(np.abs(r) < 1e-8 * scale, axis=-1)
    head_tip = k.position + tool_length * k.rotation[..., :, 2]
    external = tip[..., :2] - head_tip[..., :2]
    return x[..., 0], x[..., 1], x[..., 2], external, np.asarray(solved)


def read_toolpath(path, head, tool_length: float = 0.0) -> ToolPath:
    """Read a tool path CSV.

    Two layouts, told apart by the header (lines starting with ``#`` are comments):

    * ``z, psi, theta``: poses, z in mm, psi and theta in **degrees** (``psi_rad, theta_rad`` in rad
      are accepted instead);
    * ``x, y, z, ax, ay, az``: tool-tip position (mm) and tool axis (any length), converted to poses
      by :func:`poses_from_tool` with ``tool_length`` (mm).

    Raises InputError (one line, naming the file, row and column) on a missing column, a non-number
    or a non-finite value.
    """
    import pandas as pd

    path = Path(path)
    if not path.is_file():
        raise InputError(f"tool path: no such file {str(path)!r}")
    try:
        table = pd.read_csv(path, comment="#", skipinitialspace=True)
    except Exception as exc:  # pandas raises many types; the user needs one line
        raise InputError(f"tool path {path}: cannot read as CSV ({str(exc).splitlines()[0]})") from None
    table.columns = [str(c).strip().lower() for c in table.columns]
    columns = set(table.columns)
    if len(table) == 0:
        raise InputError(f"tool path {path}: no points")

    def numbers(name):
        values = pd.to_numeric(table[name], errors="coerce").to_numpy(dtype=float)
        bad = ~np.isfinite(values)
        if np.any(bad):
            row = int(np.flatnonzero(bad)[0])
            raise InputError(f"tool path {path} row {row + 1}, column {name}: must be a finite number, "
                             f"got {table[name].iloc[row]!r}")
        return values

    if set(_TOOL_COLUMNS) <= columns:
        tip = np.stack([numbers(c) for c in ("x", "y", "z")], axis=-1)
        axis = np.stack([numbers(c) for c in ("ax", "ay", "az")], axis=-1)
        z, psi, theta, external, solved = poses_from_tool(head, tip, axis, tool_length)
        norm = np.linalg.norm(axis, axis=-1, keepdims=True)
        return ToolPath(z, psi, theta, solved, float(tool_length), tip, axis / norm, external, "tool")
    if "z" in columns and {"psi", "theta"} <= columns:
        psi, theta = np.radians(numbers("psi")), np.radians(numbers("theta"))
    elif "z" in columns and {"psi_rad", "theta_rad"} <= columns:
        psi, theta = numbers("psi_rad"), numbers("theta_rad")
    else:
        raise InputError(f"tool path {path}: needs columns z, psi, theta (mm, deg) or x, y, z, ax, ay, az "
                         f"(mm, tool axis); got {', '.join(table.columns)}")
    z = numbers("z")
    return ToolPath(z, psi, theta, np.ones(z.shape, dtype=bool), float(tool_length))


def condition_number(jacobian) -> np.ndarray:
    """2-norm condition number ``sigma_max / sigma_min`` of J (S..., m, 6); inf where rank-deficient."""
    s = np.linalg.svd(jacobian, compute_uv=False)
    with np.errstate(divide="ignore"):
        return np.where(s[..., -1] > s[..., 0] * 1e-300, s[..., 0] / s[..., -1], np.inf)


def _tool_point_map(E, rotation, tool_length):
    """Rows dx..dg of the tool tip o' + L w from rows dx..dg of o': dp_tip = dp + dphi x (L w)."""
    if tool_length == 0.0:
        return E
    lever = tool_length * rotation[..., :, 2]                           # (S, 3)
    out = E.copy()
    out[..., :3, :] = E[..., :3, :] + np.cross(E[..., 3:, :], lever[..., :, None], axis=-2)
    return out


def error_covariance(head, coefficients, *, rotation=None, tool_length: float = 0.0, error_set="paper68"):
    """Covariance of the terminal error twist, total and per limb (analytic, model.md §9).

    ``C = E Sigma E^T + E_q Sigma_q E_q^T`` with ``Sigma = diag((T/6)^2)`` from ``head.tolerances``
    (source errors of ``error_set`` and the actuator offsets dq_i; the passive joint-motion errors
    never reach the platform).  Limb i's part sums its own source errors and its dq_i.

    Parameters
    ----------
    coefficients : ModelCoefficients   E (S..., 6, n), Eq (S..., 6, n_limbs) of an ErrorModel
    rotation : (S..., 3, 3), needed when tool_length > 0
    tool_length : float, mm    evaluate at the tool tip o' + L w instead of o'

    Returns
    -------
    total : (S..., 6, 6)    rows / columns dx dy dz (mm) da db dg (rad)
    by_limb : (S..., n_limbs, 6, 6)
    """
    table = error_table(head, error_set)
    labels = [e.label for e in table]
    limb_of = np.array([e.limb - 1 for e in table])
    sigma = head.tolerances.sigma(labels)
    sigma_q = head.tolerances.sigma([f"dq_{k + 1}" for k in range(head.n_limbs)])
    E, Eq = coefficients.E, coefficients.Eq
    if tool_length:
        E = _tool_point_map(E, rotation, tool_length)
        Eq = _tool_point_map(Eq, rotation, tool_length)
    Ew = E * sigma
    Eqw = Eq * sigma_q
    parts = []
    for k in range(head.n_limbs):
        own = Ew[..., :, limb_of == k]
        parts.append(own @ np.swapaxes(own, -1, -2) + Eqw[..., :, k, None] * Eqw[..., None, :, k])
    by_limb = np.stack(parts, axis=-3)
    return by_limb.sum(axis=-3), by_limb


def _p9973(cov3):
    """99.73 % value of a 3D Gaussian error of covariance (S..., 3, 3): the largest semi-axis of the
    chi-square (3 dof, 0.9973) ellipsoid, which the norm exceeds with probability <= 0.27 %."""
    return P9973_FACTOR * np.sqrt(np.maximum(np.linalg.eigvalsh(cov3)[..., -1], 0.0))


def path_accuracy(head, z, psi, theta, *, model: int | None = None, error_set: str = "paper68",
                  couple_scale: float = 1.0, tool_length: float = 0.0, spec_linear: float | None = None,
                  spec_angular: float | None = None, max_condition: float = _DEFAULT_MAX_CONDITION,
                  solved=None, progress: bool = False):
    """Predicted accuracy at every point of a path (analytic).

    Parameters
    ----------
    head : Mechanism
    z, psi, theta : array-like (N,)   poses, mm and rad
    model : int, optional             error model (default: the preset's, 4 for 2PRU-1PRS)
    error_set, couple_scale           as :class:`~pkmerror.model.ErrorModel`
    tool_length : float, mm           errors of the tool tip o' + L w (0: of o')
    spec_linear : float, mm; spec_angular : float, rad    flag points whose 99.73 % value exceeds them
    max_condition : float             2-norm condition number of J above which a point is near-singular
    solved : (N,) bool, optional      False masks points whose pose could not be found (tool input)
    progress : bool                   tqdm bar over chunks of points

    Returns
    -------
    xarray.Dataset over ``point`` (and ``limb``): z, psi, theta, parasitic_x, parasitic_y, q,
    feasible, reason, condition, valid, rms_linear, rms_angular, p9973_linear, p9973_angular,
    limb_linear, limb_angular, exceeds_linear, exceeds_angular, flag.  Units in attrs; numbers are
    NaN exactly where ``valid`` is False (unreachable, near-singular, pose not solved).
    """
    import xarray as xr
    from tqdm import tqdm

    z, psi, theta = np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, dtype=float)) for v in (z, psi, theta)))
    if z.ndim != 1:
        raise InputError(f"path: z, psi, theta must be 1-D arrays of points, got shape {z.shape}")
    n = z.shape[0]
    for name, value, unit in (("spec_linear", spec_linear, "mm"), ("spec_angular", spec_angular, "rad")):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise InputError(f"--{name.replace('_', '-')}: must be a positive number of {unit}, got {value!r}")
    if not (math.isfinite(tool_length) and tool_length >= 0):
        raise InputError(f"--tool-length: must be a finite length >= 0 mm, got {tool_length!r}")
    if not max_condition > 1:
        raise InputError(f"--max-condition: must be > 1, got {max_condition!r}")
    solved = np.ones(n, dtype=bool) if solved is None else np.asarray(solved, dtype=bool)
    em = ErrorModel(head, model=model, error_set=error_set, couple_scale=couple_scale)
    nl = head.n_limbs
    out = {name: np.full(n, np.nan) for name in ("condition", "rms_linear", "rms_angular",
                                                  "p9973_linear", "p9973_angular", "parasitic_x", "parasitic_y")}
    out["limb_linear"] = np.full((n, nl), np.nan)
    out["limb_angular"] = np.full((n, nl), np.nan)
    out["q"] = np.full((n, nl), np.nan)
    status = np.zeros(n, dtype=int)
    reason = np.empty(n, dtype=object)
    starts = range(0, n, _CHUNK)
    for start in tqdm(starts, disable=not progress, desc="path", unit="chunk"):
        sl = slice(start, min(start + _CHUNK, n))
        # Unsolved tool poses are still evaluated at their last iterate, then masked below.
        kin = inverse_kinematics(head, z[sl], psi[sl], theta[sl])
        status[sl] = kin.status
        reason[sl] = kin.reason
        reachable = (kin.status & NO_SOLUTION) == 0
        out["q"][sl] = np.where(reachable[:, None], kin.q, np.nan)
        out["parasitic_x"][sl] = np.where(reachable, kin.position[:, 0], np.nan)
        out["parasitic_y"][sl] = np.where(reachable, kin.position[:, 1], np.nan)
        jac = em.jacobian(kin)
        # The condition number is ours (SVD), not ModelCoefficients.condition: a Frobenius estimate
        # through (J^T J)^-1 can miss an exactly singular J.
        cond = np.where(reachable, condition_number(np.where(reachable[:, None, None], jac, np.eye(*jac.shape[-2:]))),
                        np.nan)
        out["condition"][sl] = cond
        ok = reachable & (cond <= max_condition) & solved[sl]
        coeffs = em.evaluate(kin)
        E = np.where(ok[:, None, None], np.nan_to_num(coeffs.E), 0.0)
        Eq = np.where(ok[:, None, None], np.nan_to_num(coeffs.Eq), 0.0)
        masked = type(coeffs)(E, Eq, coeffs.condition, ok)
        total, by_limb = error_covariance(head, masked, rotation=kin.rotation, tool_length=tool_length,
                                          error_set=error_set)
        lin = np.trace(total[:, :3, :3], axis1=-2, axis2=-1)
        ang = np.trace(total[:, 3:, 3:], axis1=-2, axis2=-1)
        nan = np.where(ok, 1.0, np.nan)
        out["rms_linear"][sl] = np.sqrt(lin) * nan
        out["rms_angular"][sl] = np.sqrt(ang) * nan
        out["p9973_linear"][sl] = _p9973(total[:, :3, :3]) * nan
        out["p9973_angular"][sl] = _p9973(total[:, 3:, 3:]) * nan
        out["limb_linear"][sl] = np.sqrt(np.trace(by_limb[..., :3, :3], axis1=-2, axis2=-1)) * nan[:, None]
        out["limb_angular"][sl] = np.sqrt(np.trace(by_limb[..., 3:, 3:], axis1=-2, axis2=-1)) * nan[:, None]
    cond = out["condition"]
    reachable = (status & NO_SOLUTION) == 0
    singular = reachable & ~(cond <= max_condition)
    valid = reachable & ~singular & solved
    exceeds_linear = valid & (out["p9973_linear"] > spec_linear) if spec_linear else np.zeros(n, dtype=bool)
    exceeds_angular = valid & (out["p9973_angular"] > spec_angular) if spec_angular else np.zeros(n, dtype=bool)
    flags = []
    for i in range(n):  # strings only; the numbers above are vectorised
        parts = []
        if not solved[i]:
            parts.append("tool pose not solved")
        if reason[i]:
            parts.append(str(reason[i]))
        if singular[i]:
            parts.append(f"near-singular (condition {cond[i]:.3g} > {max_condition:g})")
        if exceeds_linear[i]:
            parts.append("exceeds linear spec")
        if exceeds_angular[i]:
            parts.append("exceeds angular spec")
        flags.append("; ".join(parts))
    point = np.arange(n)
    limb = np.arange(1, nl + 1)
    mm, rad = {"units": "mm"}, {"units": "rad"}
    ds = xr.Dataset(
        {
            "z": ("point", z, mm), "psi": ("point", psi, rad), "theta": ("point", theta, rad),
            "parasitic_x": ("point", out["parasitic_x"], {"units": "mm", "long_name": "x of o' (parasitic)"}),
            "parasitic_y": ("point", out["parasitic_y"], {"units": "mm", "long_name": "y of o' (parasitic)"}),
            "q": (("point", "limb"), out["q"], {"units": "mm", "long_name": "actuator displacement"}),
            "feasible": ("point", status == 0, {"long_name": "IK feasible (real, stroke, passive limits)"}),
            "reason": ("point", np.array([str(r) for r in reason], dtype=str), {"long_name": "why not feasible"}),
            "condition": ("point", cond, {"units": "1", "long_name": f"2-norm condition number of J (model {em.model})"}),
            "valid": ("point", valid, {"long_name": "reachable, not near-singular, pose solved: numbers defined"}),
            "rms_linear": ("point", out["rms_linear"], {"units": "mm", "long_name": "RMS terminal linear error"}),
            "rms_angular": ("point", out["rms_angular"], {"units": "rad", "long_name": "RMS terminal angular error"}),
            "p9973_linear": ("point", out["p9973_linear"],
                             {"units": "mm", "long_name": "99.73 % terminal linear error (chi-square 3 dof bound)"}),
            "p9973_angular": ("point", out["p9973_angular"],
                              {"units": "rad", "long_name": "99.73 % terminal angular error (chi-square 3 dof bound)"}),
            "limb_linear": (("point", "limb"), out["limb_linear"],
                            {"units": "mm", "long_name": "coupled RMS linear contribution of each limb"}),
            "limb_angular": (("point", "limb"), out["limb_angular"],
                             {"units": "rad", "long_name": "coupled RMS angular contribution of each limb"}),
            "exceeds_linear": ("point", exceeds_linear), "exceeds_angular": ("point", exceeds_angular),
            "flag": ("point", np.array(flags, dtype=str), {"long_name": "empty where the point is fine"}),
        },
        coords={"point": point, "limb": limb},
        attrs={
            "mechanism": head.name, "preset_hash": head.preset_hash(), "model": em.model, "error_set": error_set,
            "couple_scale_mm": em.couple_scale, "tool_length_mm": float(tool_length),
            "evaluated_at": "tool tip o' + L w" if tool_length else "platform centre o'",
            "spec_linear_mm": float(spec_linear) if spec_linear else "none",
            "spec_angular_rad": float(spec_angular) if spec_angular else "none",
            "max_condition": float(max_condition),
            "p9973_definition": (f"sqrt(chi2_3(0.9973) * largest eigenvalue of the covariance), chi2_3(0.9973) = "
                                 f"{P9973_CHI2:.6f}: the largest semi-axis of the 99.73 % ellipsoid; "
                                 "P(|error| > value) <= 0.27 %"),
            "sigma": "tolerance / 6 (head.tolerances); source errors and actuator offsets dq",
        },
    )
    return ds


def write_path_csv(ds, path, tool: ToolPath | None = None) -> Path:
    """Write a :func:`path_accuracy` Dataset as CSV: angles in degrees in the pose columns, errors in
    mm and rad; masked numbers are empty fields (never "nan").  Returns the path."""
    import pandas as pd

    cols = {"point": ds.point.values}
    if tool is not None and tool.tip is not None:
        for k, c in enumerate("xyz"):
            cols[f"tip_{c}_mm"] = tool.tip[:, k]
        for k, c in enumerate("xyz"):
            cols[f"axis_{c}"] = tool.axis[:, k]
        cols["external_x_mm"] = np.where(tool.solved, tool.external[:, 0], np.nan)
        cols["external_y_mm"] = np.where(tool.solved, tool.external[:, 1], np.nan)
    solved = np.ones(ds.sizes["point"], dtype=bool) if tool is None else tool.solved
    cols["z_mm"] = np.where(solved, ds.z.values, np.nan)
    cols["psi_deg"] = np.where(solved, np.degrees(ds.psi.values), np.nan) + 0.0  # no "-0"
    cols["theta_deg"] = np.where(solved, np.degrees(ds.theta.values), np.nan) + 0.0
    cols["parasitic_x_mm"] = ds.parasitic_x.values
    cols["parasitic_y_mm"] = ds.parasitic_y.values
    for k in ds.limb.values:
        cols[f"q{k}_mm"] = ds.q.sel(limb=k).values
    cols["feasible"] = ds.feasible.values.astype(int)
    cols["valid"] = ds.valid.values.astype(int)
    cols["condition"] = ds.condition.values
    cols["rms_linear_mm"] = ds.rms_linear.values
    cols["p9973_linear_mm"] = ds.p9973_linear.values
    cols["rms_angular_rad"] = ds.rms_angular.values
    cols["p9973_angular_rad"] = ds.p9973_angular.values
    for k in ds.limb.values:
        cols[f"limb{k}_linear_mm"] = ds.limb_linear.sel(limb=k).values
    for k in ds.limb.values:
        cols[f"limb{k}_angular_rad"] = ds.limb_angular.sel(limb=k).values
    cols["exceeds_linear"] = ds.exceeds_linear.values.astype(int)
    cols["exceeds_angular"] = ds.exceeds_angular.values.astype(int)
    cols["flag"] = ds.flag.values
    frame = pd.DataFrame(cols)
    # inf (a rank-deficient J) is written as empty too: the flag column says why.
    frame = frame.replace([np.inf, -np.inf], np.nan)
    path = Path(path)
    frame.to_csv(path, index=False, na_rep="", float_format="%.10g")
    return path
