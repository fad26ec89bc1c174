"""Design sweeps: the study's headline figures over a grid of preset overrides and tolerance scalings.

For every design point (one value of each swept preset field, e.g. ``ra`` and ``a``) the head is
loaded with those overrides (:func:`pkmerror.load_mechanism`, validated: a point the preset
rules reject is recorded with its one-line reason, not raised), and on a worker:

* the reachable workspace (sliced partition, model.md §8): volume (mm rad^2) and grid poses;
* error model 4 (the preset's default) at every grid pose, and for every tolerance scaling
  ``f`` (``head.tolerances.scaled(f)``) the analytic propagation indices (model.md §9):
  the workspace means of the platform error RMS ``platform_l`` (mm) and ``platform_a`` (rad),
  of the terminal relative deviations rho_l, rho_a (Eq. 20), of each limb's rho (Eq. 19);
* optionally (``samples``) the Monte-Carlo mean norm of the platform error on a spread subset of
  ``mc_poses`` poses (the paper's estimator; the propagation module's random scheme).

Design points are independent work items, so they spread over an executor
(:mod:`pkmerror.parallel`) and the Dataset is the same whatever ran them.  The workspace search
defaults to the reference slices and rays (the volume is the study's) on a 4-degree pose grid
(a quarter of the study's 2-degree grid poses: the means move by well under 1 %), which can be
changed with ``workspace=``.
"""

from __future__ import annotations

import itertools
import sys
import types
import warnings
import json
import math
from dataclasses import dataclass

import numpy as np

from .errors_base import InputError, PkmError, PresetError

__all__ = ["sweep", "parse_range", "plot_sweep", "SWEEP_WORKSPACE", "HEADLINE"]

#: workspace-search settings of a sweep (reachable_workspace keywords); the volume uses the
#: reference slices / rays, the pose grid is 4 deg
SWEEP_WORKSPACE = {"slices": 15, "slice_width": 20.0, "rays": 72, "cap_deg": 45.0, "grid_step_deg": 4.0}

#: headline variables over the swept dims: name -> (units, long name)
HEADLINE = {
    "workspace_volume": ("mm rad^2", "reachable workspace volume (sliced partition, model.md §8)"),
    "workspace_poses": ("1", "workspace grid poses the indices are averaged over"),
    "z_home": ("mm", "home height z0 (psi = theta = 0, actuators at mid-stroke)"),
    "singular_poses": ("1", "workspace grid poses left out as singular"),
    "workspace_star_shaped": ("1", "1 if every slice is star-shaped about psi = theta = 0 (the volume is then "
                                   "measured correctly), 0 if not (Workspace.star_violation)"),
}
_PER_SCALE = {
    "platform_l_mean": ("mm", "workspace mean of the RMS of the platform linear error (analytic)"),
    "platform_l_max": ("mm", "workspace maximum of the RMS of the platform linear error (analytic)"),
    "platform_a_mean": ("rad", "workspace mean of the RMS of the platform angular error (analytic)"),
    "platform_a_max": ("rad", "workspace maximum of the RMS of the platform angular error (analytic)"),
    "eta_l_total_mean": ("mm", "workspace mean of sum_i eta_l,i (Eq. 20, without interactions)"),
    "etac_l_total_mean": ("mm", "workspace mean of sum_i etac_l,i (Eq. 20, with interactions)"),
    "rho_l_terminal_mean": ("1", "workspace mean of the terminal linear relative deviation (Eq. 20)"),
    "rho_a_terminal_mean": ("1", "workspace mean of the terminal angular relative deviation (Eq. 20)"),
}
_PER_LIMB = {
    "rho_l_mean": ("1", "workspace mean of the linear relative deviation of the limb (Eq. 19)"),
    "rho_a_mean": ("1", "workspace mean of the angular relative deviation of the limb (Eq. 19)"),
}
_MONTE_CARLO = {
    "platform_l_mc_mean": ("mm", "mean over the Monte-Carlo poses of the mean norm of the platform linear error"),
    "platform_a_mc_mean": ("rad", "mean over the Monte-Carlo poses of the mean norm of the platform angular error"),
}


# ----------------------------------------------------------------------------------------------
# Ranges
# ----------------------------------------------------------------------------------------------
def parse_range(text: str, name: str = "value") -> np.ndarray:
    """Values from ``START:STOP:STEP`` (inclusive of STOP when on the grid), ``A,B,C`` or ``A``.

    >>> parse_range("280:320:10")
    array([280., 290., 300., 310., 320.])

    Raises InputError naming ``name`` for anything else (empty, NaN/inf, step <= 0, STOP < START,
    more than 10 000 values).
    """
    text = str(text).strip()
    usage = f"{name}: {text!r} must be START:STOP:STEP, a comma list or a number"
    if ":" in text:
        try:
            parts = [float(p) for p in text.split(":")]
        except ValueError:
            raise InputError(usage) from None
        if len(parts) != 3:
            raise InputError(usage)
        start, stop, step = parts
        if not all(math.isfinite(v) for v in parts):
            raise InputError(f"{name}: {text!r} must be finite numbers START:STOP:STEP")
        if step <= 0 or stop < start:
            raise InputError(f"{name}: {text!r} needs STEP > 0 and STOP >= START")
        count = math.floor((stop - start) / step + 1e-9) + 1
        if count > 10_000:
            raise InputError(f"{name}: {text!r} gives {count} values (at most 10000)")
        values = start + step * np.arange(count)
    else:
        try:
            values = np.array([float(p) for p in text.split(",")])
        except ValueError:
            raise InputError(usage) from None
    if values.size == 0 or not np.all(np.isfinite(values)):
        raise InputError(f"{name}: {text!r} must give finite numbers")
    if np.unique(values).size != values.size:
        raise InputError(f"{name}: {text!r} repeats a value")
    return values


def _field_exists(source, key: str) -> bool:
    """Whether ``load_mechanism(..., **{key: v})`` addresses a field (same rule as the loader)."""
    geometry = source.get("geometry", {})
    path = key.split(".") if "." in key else (["geometry", key] if key in geometry else [key])
    node = source
    for part in path:
        if not hasattr(node, "get") or part not in node:
            return False
        node = node[part]
    return not hasattr(node, "get")


def _field_units(source, key: str) -> str:
    units = source.get("units", {})
    if key.startswith("limits."):
        return str(units.get("angle", "deg"))
    if key.startswith("tolerances."):
        kind = key.split(".")[-1]
        return str(units.get("tolerance_angle", "arcsec")) if kind in ("orientation", "passive_joint") else "mm"
    return str(units.get("length", "mm"))


# ----------------------------------------------------------------------------------------------
# One design point (runs on a worker)
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _DesignPoint:
    index: tuple             # position in the grid of the swept params
    head: object             # Mechanism, or None when the preset rules rejected the point
    reason: str              # the rejection ("" if loaded)
    scales: tuple            # tolerance scalings
    model: int | None
    error_set: str
    couple_scale: float
    workspace: dict
    samples: int | None
    seed: int
    mc_poses: int


def _spread(n: int, k: int) -> np.ndarray:
    """k indices spread evenly over range(n) (all of them if k >= n)."""
    if k >= n:
        return np.arange(n)
    return np.unique(np.round(np.linspace(0, n - 1, k)).astype(int))


def _evaluate_design(point: _DesignPoint) -> dict:
    """The headline figures of one design point; a PkmError becomes the point's reason."""
    if point.head is None:
        return {"reason": point.reason}
    try:
        return _headline(point)
    except PkmError as exc:
        return {"reason": " ".join(str(exc).split())}


def _headline(point: _DesignPoint) -> dict:
    from .kinematics import inverse_kinematics
    from .model import ErrorModel
    from .propagation import analytic_indices, monte_carlo_indices, propagation_maps, relative_deviation
    from .workspace import WorkspaceWarning, reachable_workspace

    head = point.head
    out = {"z_home": float(head.z_home)}
    with warnings.catch_warnings():
        # recorded in the Dataset (workspace_star_shaped) rather than printed by every worker
        warnings.simplefilter("ignore", WorkspaceWarning)
        ws = reachable_workspace(head, **point.workspace)
    out["workspace_star_shaped"] = float(ws.star_shaped)
    out["workspace_volume"] = float(ws.volume)
    out["workspace_poses"] = int(ws.n_poses)
    if ws.n_poses == 0:
        out["reason"] = "workspace: no feasible grid pose"
        return out
    em = ErrorModel(head, model=point.model, error_set=point.error_set, couple_scale=point.couple_scale)
    poses = ws.poses
    kin = inverse_kinematics(head, poses[:, 0], poses[:, 1], poses[:, 2])
    c = em.evaluate(kin)
    out["singular_poses"] = int(np.count_nonzero(~c.valid))
    if not np.all(c.valid):   # singular grid poses are left out of the means, and counted
        poses = poses[c.valid]
        if len(poses) == 0:
            out["reason"] = "workspace: every grid pose is singular"
            return out
        kin = inverse_kinematics(head, poses[:, 0], poses[:, 1], poses[:, 2])
        c = em.evaluate(kin)
    mc_index = _spread(len(poses), point.mc_poses) if point.samples else None
    names = list(_PER_SCALE) + list(_PER_LIMB) + (list(_MONTE_CARLO) if point.samples else [])
    per_scale = {name: [] for name in names}
    for f in point.scales:
        tolerances = head.tolerances.scaled(f)
        maps = propagation_maps(em, kin, c.E, c.Eq, tolerances)
        v = analytic_indices(maps)                                           # Eqs. 17, 18 (exact RMS)
        eta_l_total, etac_l_total = v["eta_l"].sum(-1), v["etac_l"].sum(-1)
        rho_l_terminal = relative_deviation(eta_l_total, etac_l_total)       # Eq. 20
        rho_a_terminal = relative_deviation(v["eta_a"].sum(-1), v["etac_a"].sum(-1))
        per_scale["platform_l_mean"].append(float(v["platform_l"].mean()))
        per_scale["platform_l_max"].append(float(v["platform_l"].max()))
        per_scale["platform_a_mean"].append(float(v["platform_a"].mean()))
        per_scale["platform_a_max"].append(float(v["platform_a"].max()))
        per_scale["eta_l_total_mean"].append(float(eta_l_total.mean()))
        per_scale["etac_l_total_mean"].append(float(etac_l_total.mean()))
        per_scale["rho_l_terminal_mean"].append(float(rho_l_terminal.mean()))
        per_scale["rho_a_terminal_mean"].append(float(rho_a_terminal.mean()))
        per_scale["rho_l_mean"].append(relative_deviation(v["eta_l"], v["etac_l"]).mean(axis=0))   # Eq. 19
        per_scale["rho_a_mean"].append(relative_deviation(v["eta_a"], v["etac_a"]).mean(axis=0))
        if point.samples:
            mc = monte_carlo_indices(maps.take(mc_index), point.samples, point.seed, tolerances.truncate)
            per_scale["platform_l_mc_mean"].append(float(mc["platform_l"].mean()))
            per_scale["platform_a_mc_mean"].append(float(mc["platform_a"].mean()))
    out.update({name: np.array(values) for name, values in per_scale.items()})
    out["reason"] = ""
    return out


# ----------------------------------------------------------------------------------------------
# The sweep
# ----------------------------------------------------------------------------------------------
def sweep(base="2pru-1prs", params: dict | None = None, tolerance_scale=None, samples: int | None = None, *,
          seed: int = 0, executor=None, progress: bool = False, overrides: dict | None = None, tolerances=None,
          model: int | None = None, error_set: str = "paper68", couple_scale: float = 1.0,
          workspace: dict | None = None, mc_poses: int = 64):
    """The study's headline figures over a grid of design points.

    Parameters
    ----------
    base : str or path
        Built-in preset name or TOML file (:func:`pkmerror.load_mechanism`).
    params : dict name -> 1-D values
        Preset fields to sweep, in the file's units (``{"ra": np.arange(280, 321, 5), "a": [380, 400]}``;
        geometry names directly, other fields dotted: ``"limits.revolute"``).  The grid is their
        Cartesian product, one Dataset dim per field in this order.
    tolerance_scale : 1-D values, optional
        Factors ``f`` of ``head.tolerances.scaled(f)``: a last dim ``tolerance_scale``.
    samples : int, optional
        Also a Monte-Carlo estimate (mean norm) on ``mc_poses`` poses spread over each workspace.
    seed : int   Monte-Carlo seed
    executor : None | Executor | dask Client | dict   (:func:`pkmerror.parallel.using_executor`)
    progress : bool   a tqdm bar over design points
    overrides : dict, optional    fixed overrides applied to every point (like ``--set``)
    tolerances : Tolerances, optional   replace the preset's tolerances at every point (before scaling)
    model, error_set, couple_scale : the error model of the coupled indices (default 4, paper68, 1 mm)
    workspace : dict, optional   reachable_workspace settings (default :data:`SWEEP_WORKSPACE`)
    mc_poses : int   poses of the Monte-Carlo estimate

    Returns
    -------
    xarray.Dataset
        dims: the swept fields (coordinates = their values, units in attrs), ``tolerance_scale``,
        ``limb``.  Variables: ``workspace_volume`` (mm rad^2), ``workspace_poses``, ``z_home`` (mm),
        ``singular_poses``; per scale ``platform_l_mean``/``_max`` (mm), ``platform_a_mean``/``_max``
        (rad), ``eta_l_total_mean``, ``etac_l_total_mean`` (mm), ``rho_l_terminal_mean``,
        ``rho_a_terminal_mean`` (1, Eq. 20), ``rho_l_mean``, ``rho_a_mean`` over limb (1, Eq. 19)
        [, ``platform_l_mc_mean``, ``platform_a_mc_mean``]; ``valid`` (bool) and ``reason`` (str):
        a rejected point has NaN figures, ``valid`` False and the one-line reason.

    Raises
    ------
    InputError / PresetError
        A field that does not exist, bad values or options, or an invalid base preset.
    """
    import xarray as xr

    from .mechanism import load_mechanism
    from .parallel import map_chunks

    params = dict(params or {})
    overrides = dict(overrides or {})
    template = load_mechanism(base, **overrides)          # the base must load: its errors are the user's
    source = template.source
    names, grids = [], []
    for name, values in params.items():
        if not isinstance(name, str) or not _field_exists(source, name):
            fields = ", ".join(sorted(source.get("geometry", {})))
            raise InputError(f"params.{name}: not a field of preset {template.name} "
                             f"(geometry: {fields}; others dotted, e.g. limits.revolute)")
        if name in overrides:
            raise InputError(f"params.{name}: also given as a fixed override")
        try:
            array = np.asarray(values, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise InputError(f"params.{name}: must be numbers") from None
        if array.size == 0 or not np.all(np.isfinite(array)):
            raise InputError(f"params.{name}: must be a non-empty list of finite numbers")
        if np.unique(array).size != array.size:
            raise InputError(f"params.{name}: repeats a value")
        names.append(name)
        grids.append(array)
    if tolerance_scale is None:
        scales, scale_dim = np.array([1.0]), False
    else:
        try:
            scales = np.asarray(tolerance_scale, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise InputError("tolerance_scale: must be numbers") from None
        if scales.size == 0 or not np.all(np.isfinite(scales)) or np.any(scales <= 0):
            raise InputError("tolerance_scale: must be finite factors > 0")
        if np.unique(scales).size != scales.size:
            raise InputError("tolerance_scale: repeats a value")
        scale_dim = True
    if samples is not None:
        if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
            raise InputError(f"samples: must be an integer >= 1, got {samples!r}")
        samples = int(samples)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed: must be an integer >= 0, got {seed!r}")
    if isinstance(mc_poses, bool) or not isinstance(mc_poses, (int, np.integer)) or mc_poses < 1:
        raise InputError(f"mc_poses: must be an integer >= 1, got {mc_poses!r}")
    ws_settings = dict(SWEEP_WORKSPACE)
    ws_settings.update(workspace or {})
    from .model import ErrorModel

    ErrorModel(template, model=model, error_set=error_set, couple_scale=couple_scale)   # validates the options

    points = []
    for index in itertools.product(*(range(len(g)) for g in grids)):
        point_overrides = dict(overrides)
        for name, grid, i in zip(names, grids, index):
            point_overrides[name] = float(grid[i])
        head, reason = None, ""
        try:
            head = load_mechanism(base, **point_overrides)
            if tolerances is not None:
                head = head.with_tolerances(tolerances)
            if model is not None and model not in head.models:
                raise InputError(f"model: {model} is not a model of this design")
        except (PresetError, InputError) as exc:
            head, reason = None, " ".join(str(exc).split())
        points.append(_DesignPoint(index, head, reason, tuple(float(f) for f in scales), model, error_set,
                                   float(couple_scale), ws_settings, samples, int(seed), int(mc_poses)))

    results = map_chunks(_evaluate_design, points, executor, progress=progress, desc="design points")

    shape = tuple(len(g) for g in grids)
    n_scales, n_limbs = len(scales), template.n_limbs
    data = {name: np.full(shape, np.nan) for name in HEADLINE}
    data.update({name: np.full(shape + (n_scales,), np.nan) for name in _PER_SCALE})
    data.update({name: np.full(shape + (n_scales, n_limbs), np.nan) for name in _PER_LIMB})
    if samples:
        data.update({name: np.full(shape + (n_scales,), np.nan) for name in _MONTE_CARLO})
    reasons = np.full(shape, "", dtype=object)
    for point, result in zip(points, results):
        reasons[point.index] = result.get("reason", "")
        for name, value in result.items():
            if name == "reason":
                continue
            target = data[name]
            if np.ndim(value) == 0:
                target[point.index] = value
            elif target.shape[len(shape):] == np.shape(value):
                target[point.index] = value
            else:   # a design with another number of limbs than the base: keep what fits
                target[point.index][..., :np.shape(value)[-1]] = value
    valid = reasons == ""

    dims = tuple(names)
    coords = {name: (name, grid, {"units": _field_units(source, name), "long_name": f"preset field {name}"})
              for name, grid in zip(names, grids)}
    coords["tolerance_scale"] = ("tolerance_scale", scales, {"units": "1", "long_name": "factor on every tolerance"})
    coords["limb"] = ("limb", np.arange(1, n_limbs + 1))
    variables = {}
    for name, (units, long_name) in HEADLINE.items():
        variables[name] = (dims, data[name], {"units": units, "long_name": long_name})
    for table, extra in ((_PER_SCALE, ("tolerance_scale",)), (_PER_LIMB, ("tolerance_scale", "limb")),
                         (_MONTE_CARLO if samples else {}, ("tolerance_scale",))):
        for name, (units, long_name) in table.items():
            variables[name] = (dims + extra, data[name], {"units": units, "long_name": long_name})
    variables["valid"] = (dims, valid, {"long_name": "the design point loaded and was evaluated"})
    variables["reason"] = (dims, reasons.astype(str), {"long_name": "why a design point is invalid ('' if valid)"})
    ds = xr.Dataset(variables, coords=coords)
    if not scale_dim:
        ds = ds.squeeze("tolerance_scale")
    from . import __version__

    ds.attrs.update(
        title="design sweep: headline figures of the study per design point (pkmerror.sweep)",
        base=str(base), mechanism=template.name, base_preset_hash=template.preset_hash(),
        swept=",".join(names), overrides=json.dumps(overrides, sort_keys=True, default=float),
        tolerances=json.dumps((tolerances or template.tolerances).to_dict(), sort_keys=True, default=float),
        model=int(model if model is not None else template.default_model), error_set=error_set,
        couple_scale_mm=float(couple_scale), workspace=json.dumps(ws_settings, sort_keys=True),
        estimator="analytic: exact RMS (model.md §9), workspace means over the grid poses",
        samples=int(samples or 0), seed=int(seed), mc_poses=int(mc_poses) if samples else 0,
        invalid_points=int(np.count_nonzero(~valid)), pkmerror_version=__version__,
        length_unit="mm", angle_unit="rad")
    return ds


# ----------------------------------------------------------------------------------------------
# Figure
# ----------------------------------------------------------------------------------------------
_PANELS = (("workspace_volume", 1.0, "workspace volume (mm rad²)"),
           ("platform_l_mean", 1e3, "mean platform linear RMS (µm)"),
           ("platform_a_mean", 1e6, "mean platform angular RMS (µrad)"),
           ("rho_l_terminal_mean", 100.0, "mean ρ_l, Eq. 20 (%)"))


def _two_dims(ds):
    """The (at most two) dims to draw; other swept dims at their middle value."""
    swept = [d for d in ds.attrs.get("swept", "").split(",") if d]
    if "tolerance_scale" in ds.dims:
        swept.append("tolerance_scale")
    shown = swept[:2]
    fixed = {}
    for d in swept[2:]:   # the rest at their middle value; tolerance_scale at the factor nearest 1
        fixed[d] = int(np.argmin(np.abs(ds[d].values - 1.0))) if d == "tolerance_scale" else ds.sizes[d] // 2
    return shown, fixed


def plot_sweep(ds):
    """Headline figures of a :func:`sweep` Dataset: maps over two swept fields, or curves over one.

    Panels: workspace volume, mean platform linear and angular RMS, mean terminal ρ_l (Eq. 20);
    rejected design points are left blank (and counted in the title).  Returns a Figure.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown, fixed = _two_dims(ds)
    view = ds.isel(fixed) if fixed else ds
    fig, axes = plt.subplots(1, len(_PANELS), figsize=(4.2 * len(_PANELS), 3.6), constrained_layout=True)
    for ax, (name, factor, label) in zip(np.atleast_1d(axes), _PANELS):
        da = view[name]
        if "tolerance_scale" in da.dims and "tolerance_scale" not in shown:
            da = da.sel(tolerance_scale=1.0, method="nearest")
        missing = {d: view[d].values for d in shown if d not in da.dims}
        if missing:   # e.g. the volume does not depend on the tolerance scale
            da = da.expand_dims(missing)
        values = da.transpose(*shown).values * factor if shown else np.atleast_1d(da.values * factor)
        if len(shown) == 2:
            x, y = view[shown[1]].values, view[shown[0]].values
            mesh = ax.pcolormesh(x, y, np.ma.masked_invalid(values), shading="nearest", cmap="viridis")
            fig.colorbar(mesh, ax=ax, shrink=0.85)
            ax.set_xlabel(_axis_label(view, shown[1]))
            ax.set_ylabel(_axis_label(view, shown[0]))
            valid = view["valid"]
            valid = valid.expand_dims({d: view[d].values for d in shown if d not in valid.dims})
            invalid = ~valid.transpose(*shown).values
            if invalid.any():
                yy, xx = np.nonzero(invalid)
                ax.plot(x[xx], y[yy], "x", color="0.4", ms=5, label="invalid")
        elif len(shown) == 1:
            ax.plot(view[shown[0]].values, values, "o-", ms=3)
            ax.set_xlabel(_axis_label(view, shown[0]))
            ax.grid(alpha=0.3)
        else:
            ax.bar([0], values[:1])
            ax.set_xticks([])
        ax.set_title(label, fontsize=10)
    invalid = int(ds.attrs.get("invalid_points", 0))
    where = ", ".join(f"{d} = {float(view[d].values):g}" for d in fixed)
    fig.suptitle(f"design sweep of {ds.attrs.get('mechanism', '')}"
                 + (f" ({where})" if where else "") + (f" — {invalid} invalid point(s)" if invalid else ""),
                 fontsize=11)
    return fig


def _axis_label(ds, dim):
    units = ds[dim].attrs.get("units", "")
    return f"{dim} ({units})" if units and units != "1" else dim


# ----------------------------------------------------------------------------------------------
# ``pkmerror.sweep`` is both this module and the function ``pe.sweep`` (the package exposes the
# function lazily, but importing the module binds the package attribute to the module).  Making
# the module callable keeps ``pe.sweep(...)`` working whichever of the two the attribute holds.
# ----------------------------------------------------------------------------------------------
class _CallableModule(types.ModuleType):
    def __call__(self, *args, **kwargs):
        return sweep(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
