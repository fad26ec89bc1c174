"""Maps of the error propagation indices over the workspace (the paper's Figures 6-8).

The paper draws each index over the 3-D workspace; here each index is drawn as slices of it:
colour maps over (psi, theta) at a few heights z, then over (z, psi) at the theta level nearest 0
and over (z, theta) at the psi level nearest 0.  All panels of one figure share one colour
scale (so limbs compare directly); the colour bar names the unit: um for linear indices, urad
(or arcsec) for angular ones, % for relative deviations.  Angles on the axes are in degrees.

Made for grid poses (``reachable_workspace(head).poses``): a slice holds the poses whose z, psi or
theta equals the chosen level (to 1e-9).
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from .. import propagation as prop
from ..errors_base import InputError

__all__ = ["index_figure", "terminal_figure", "propagation_figures", "display_scale"]

_ARCSEC = np.pi / (180.0 * 3600.0)
_TITLES = {
    "eta_l": "linear propagation index η_l (Eq. 17)",
    "eta_a": "angular propagation index η_a (Eq. 17)",
    "etac_l": "coupled linear propagation index η^c_l (Eq. 18)",
    "etac_a": "coupled angular propagation index η^c_a (Eq. 18)",
    "rho_l": "linear relative deviation ρ_l (Eq. 19)",
    "rho_a": "angular relative deviation ρ_a (Eq. 19)",
    "eta_l_total": "terminal linear error without interactions, Σ_i η_l,i",
    "etac_l_total": "terminal linear error with interactions, Σ_i η^c_l,i",
    "eta_a_total": "terminal angular error without interactions, Σ_i η_a,i",
    "etac_a_total": "terminal angular error with interactions, Σ_i η^c_a,i",
    "platform_l": "linear error of the full platform (all limbs)",
    "platform_a": "angular error of the full platform (all limbs)",
    "rho_l_terminal": "terminal linear relative deviation ρ_l (Eq. 20)",
    "rho_a_terminal": "terminal angular relative deviation ρ_a (Eq. 20)",
}


def display_scale(units: str, angle_unit: str = "urad"):
    """Factor and label turning values in ``units`` ("mm", "rad", "1") into display units."""
    if units == "mm":
        return 1e3, "µm"
    if units == "rad":
        if angle_unit == "arcsec":
            return 1.0 / _ARCSEC, "arcsec"
        if angle_unit == "urad":
            return 1e6, "µrad"
        raise InputError(f"angle_unit: must be urad or arcsec, got {angle_unit!r}")
    if units == "1":
        return 100.0, "%"
    return 1.0, units


def _select(ds, method):
    """One estimator of a propagation Dataset (the propagation module's own rule)."""
    ds, method = prop._select(ds, method)
    return ds, method or ""


def _levels(values):
    return np.unique(np.round(np.asarray(values, dtype=float), 9))


def _nearest_level(values, target):
    levels = _levels(values)
    # ties go to the non-negative level, so the choice is reproducible
    order = np.lexsort((-levels, np.abs(levels - target)))
    return levels[order[0]]


def _slice_heights(z, slices):
    levels = _levels(z)
    if slices >= len(levels):
        return levels
    positions = np.round(np.linspace(0, len(levels) - 1, slices + 2)[1:-1]).astype(int)
    return levels[positions]


def _gridded(x, y, values):
    """Values on the grid of unique x, y levels (NaN where no pose): xs, ys, (len(ys), len(xs))."""
    xs, ys = _levels(x), _levels(y)
    ix = np.searchsorted(xs, np.round(x, 9))
    iy = np.searchsorted(ys, np.round(y, 9))
    grid = np.full((len(ys), len(xs)), np.nan)
    grid[iy, ix] = values
    return xs, ys, grid


def _edges(levels):
    if len(levels) == 1:
        return np.array([levels[0] - 0.5, levels[0] + 0.5])
    mid = 0.5 * (levels[1:] + levels[:-1])
    return np.concatenate([[2 * levels[0] - mid[0]], mid, [2 * levels[-1] - mid[-1]]])


def _panels(ds, slices):
    """The slice definitions: (title, x name, y name, pose mask)."""
    z, psi, theta = (ds[c].values for c in ("z", "psi", "theta"))
    panels = []
    for level in _slice_heights(z, slices):
        panels.append((f"z = {level:.1f} mm", "psi", "theta", np.isclose(z, level, rtol=0, atol=1e-9)))
    theta0 = _nearest_level(theta, 0.0)
    panels.append((f"θ = {np.degrees(theta0):.1f}°", "z", "psi", np.isclose(theta, theta0, rtol=0, atol=1e-9)))
    psi0 = _nearest_level(psi, 0.0)
    panels.append((f"ψ = {np.degrees(psi0):.1f}°", "z", "theta", np.isclose(psi, psi0, rtol=0, atol=1e-9)))
    return panels


_AXIS_LABEL = {"z": "z (mm)", "psi": "ψ (deg)", "theta": "θ (deg)"}


def _coordinate(ds, name, mask):
    values = ds[name].values[mask]
    return values if name == "z" else np.degrees(values)


def _draw_rows(fig, ds, rows, slices, unit_label, cmap, norm_range):
    """rows: list of (row title, values (pose,) in display units)."""
    panels = _panels(ds, slices)
    axes = fig.subplots(len(rows), len(panels), squeeze=False)
    vmin, vmax = norm_range
    mesh = None
    for r, (row_title, values) in enumerate(rows):
        for c, (title, xname, yname, mask) in enumerate(panels):
            ax = axes[r, c]
            x = _coordinate(ds, xname, mask)
            y = _coordinate(ds, yname, mask)
            xs, ys, grid = _gridded(x, y, values[mask])
            mesh = ax.pcolormesh(_edges(xs), _edges(ys), np.ma.masked_invalid(grid), cmap=cmap, vmin=vmin,
                                 vmax=vmax, shading="flat")
            ax.set_xlabel(_AXIS_LABEL[xname], fontsize=8)
            ax.set_ylabel(_AXIS_LABEL[yname], fontsize=8)
            ax.tick_params(labelsize=7)
            ax.set_title(f"{row_title}\n{title}" if c == 0 else title, fontsize=8)
            ax.set_gid(f"{row_title}|{title}")
    # A fixed layout: constrained layout costs seconds per figure with this many axes.
    n_rows = len(rows)
    fig.subplots_adjust(left=0.06, right=0.9, bottom=0.5 / fig.get_figheight() + 0.02,
                        top=1.0 - 0.75 / fig.get_figheight(), wspace=0.35, hspace=0.55 + 0.05 * n_rows)
    cax = fig.add_axes([0.92, 0.12, 0.012, 0.76])
    cbar = fig.colorbar(mesh, cax=cax)
    cbar.set_label(unit_label)
    return axes


def _range(arrays, diverging):
    values = np.concatenate([np.ravel(a) for a in arrays])
    lo, hi = float(np.nanmin(values)), float(np.nanmax(values))
    if diverging:
        bound = max(abs(lo), abs(hi), 1e-12)
        return -bound, bound
    if hi - lo <= 1e-9 * max(abs(hi), 1e-300):
        # a constant index (eta_a is pose-independent): a narrow band around it
        pad = 1e-3 * max(abs(hi), 1e-300)
        return lo - pad, hi + pad
    return lo, hi


def index_figure(ds, name: str, *, slices: int = 3, method: str | None = None, angle_unit: str = "urad",
                 figsize=None) -> Figure:
    """Figure of one index over the workspace: one row per limb (or one row), slice panels as columns.

    Parameters
    ----------
    ds : Dataset of :func:`pkmerror.propagation_indices` over workspace grid poses
    name : a variable over (pose, limb) or (pose), e.g. "eta_l", "etac_a", "rho_l", "etac_l_total"
    slices : number of (psi, theta) maps at heights spread over the z levels
    method : with a ``method`` dimension, which one (default the first)
    angle_unit : "urad" or "arcsec" for angular indices

    Returns
    -------
    matplotlib.figure.Figure  (all panels on one colour scale; unit in the colour bar)
    """
    ds, method = _select(ds, method)
    if name not in ds:
        raise InputError(f"name: {name!r} is not a variable of the propagation Dataset")
    var = ds[name]
    factor, unit_label = display_scale(var.attrs.get("units", ""), angle_unit)
    diverging = name.startswith("rho")
    if "limb" in var.dims:
        rows = [(f"limb {int(limb)}", factor * var.sel(limb=limb).values) for limb in ds["limb"].values]
    else:
        rows = [("", factor * var.values)]
    n_cols = min(slices, len(_levels(ds["z"].values))) + 2
    fig = Figure(figsize=figsize or (2.6 * n_cols + 1.2, 2.4 * len(rows) + 0.8))
    _draw_rows(fig, ds, rows, slices, f"{name} ({unit_label})", "RdBu_r" if diverging else "viridis",
               _range([r[1] for r in rows], diverging))
    fig.suptitle(f"{_TITLES.get(name, name)} — {method}", fontsize=10)
    return fig


def terminal_figure(ds, part: str = "l", *, slices: int = 3, method: str | None = None, angle_unit: str = "urad",
                    include_platform: bool = True, figsize=None) -> Figure:
    """Figure 8: terminal error without (Σ_i η_i) and with (Σ_i η^c_i) interactions, one colour scale.

    ``part``: "l" (linear) or "a" (angular).  With ``include_platform``, a third row shows the index
    of the full platform error (all limbs' errors together).
    """
    if part not in ("l", "a"):
        raise InputError(f"part: must be 'l' or 'a', got {part!r}")
    ds, method = _select(ds, method)
    names = [f"eta_{part}_total", f"etac_{part}_total"] + ([f"platform_{part}"] if include_platform else [])
    factor, unit_label = display_scale("mm" if part == "l" else "rad", angle_unit)
    labels = {f"eta_{part}_total": "without interactions Σ η", f"etac_{part}_total": "with interactions Σ η^c",
              f"platform_{part}": "full platform error"}
    rows = [(labels[n], factor * ds[n].values) for n in names]
    n_cols = min(slices, len(_levels(ds["z"].values))) + 2
    fig = Figure(figsize=figsize or (2.6 * n_cols + 1.2, 2.4 * len(rows) + 0.8))
    what = "linear" if part == "l" else "angular"
    _draw_rows(fig, ds, rows, slices, f"terminal {what} error ({unit_label})", "viridis",
               _range([r[1] for r in rows], False))
    fig.suptitle(f"terminal {what} error without / with kinematic interactions (Eq. 20) — {method}", fontsize=10)
    return fig


def propagation_figures(ds, *, slices: int = 3, method: str | None = None, angle_unit: str = "urad") -> dict:
    """All propagation figures: file stem -> Figure (Figures 6, 7, 8 and the rho maps)."""
    out = {}
    for stem, name in (("fig6_eta_l", "eta_l"), ("fig6_etac_l", "etac_l"), ("fig7_eta_a", "eta_a"),
                       ("fig7_etac_a", "etac_a"), ("rho_l", "rho_l"), ("rho_a", "rho_a")):
        out[stem] = index_figure(ds, name, slices=slices, method=method, angle_unit=angle_unit)
    out["fig8_linear"] = terminal_figure(ds, "l", slices=slices, method=method, angle_unit=angle_unit)
    out["fig8_angular"] = terminal_figure(ds, "a", slices=slices, method=method, angle_unit=angle_unit)
    return out
