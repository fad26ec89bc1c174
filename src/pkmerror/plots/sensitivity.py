"""The paper's Figures 4 and 5: volumetric position and orientation sensitivity of every source error.

Three panels (errors 1-23, 24-46, 47-68 for the 68-error set; ``numpy.array_split`` in general), the
models' bars side by side, x tick labels the error labels.  Position errors and orientation errors
differ in unit and in size by two orders of magnitude, so each panel has two y-axes: the left one for
the position errors (mm/mm in Fig. 4, rad/mm in Fig. 5), the right one for the orientation errors
(mm/rad, rad/rad); orientation-error columns are shaded and their tick labels coloured like the right
axis.  The scale is linear by default, as in the paper: within each axis the values span about one
decade, and the one thing a log scale would add -- telling a tiny sensitivity (model 4's couple-only
errors, ~1e-3 mm/rad with L = 1 mm) from an exact zero -- is shown directly: errors with zero
sensitivity over the workspace are marked with an "x" on the baseline.  ``log=True`` is available.
"""

from __future__ import annotations

import numpy as np

__all__ = ["sensitivity_bars", "position_sensitivity_figure", "orientation_sensitivity_figure"]

_RIGHT_COLOUR = "#8c2d04"
_LOG_FLOOR = 1e-9   # on log axes, values below this fraction of the axis group's largest are not drawn
_QUANTITY = {
    "mu_p": ("position sensitivity", {"mm": "mm/mm", "rad": "mm/rad"}),
    "mu_o": ("orientation sensitivity", {"mm": "rad/mm", "rad": "rad/rad"}),
}


def _unit_of(volumetric, labels):
    if "error_unit" in volumetric.coords:
        return np.asarray(volumetric["error_unit"].values).astype(str)
    from ..sensitivity import error_units

    return error_units(labels)


def sensitivity_bars(volumetric, quantity: str = "mu_p", panels: int = 3, zero=None, log: bool = False,
                     model_names=None, title: str | None = None, figsize=None):
    """Bar chart of a volumetric sensitivity index per error and model (Figs. 4, 5).

    Parameters
    ----------
    volumetric : xarray.Dataset
        ``mu_p`` and/or ``mu_o`` with dims (model, error), e.g. :func:`pkmerror.sensitivity.volumetric_indices`;
        an ``error_unit`` coordinate ("mm"/"rad") if present, else taken from the labels.
    quantity : {"mu_p", "mu_o"}
    panels : int
        Number of stacked panels the errors are split into (3: 23/23/22 for 68 errors).
    zero : (model, error) bool array-like, optional
        Errors with zero sensitivity over the workspace, marked "x"; default ``volumetric["zero_sensitivity"]``
        if present.
    log : bool
        Log y-scales instead of linear (zero bars are then not drawn; the "x" marks remain).
    model_names : dict model -> str, optional
        Legend entries (default "model m").
    title, figsize : optional

    Returns
    -------
    matplotlib.figure.Figure
        ``fig.axes``: the left axes of the panels first, then their right twins.
    """
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    if quantity not in _QUANTITY:
        from ..errors_base import InputError

        raise InputError(f"quantity: must be 'mu_p' or 'mu_o', got {quantity!r}")
    data = volumetric[quantity].transpose("model", "error")
    values = np.asarray(data.values, dtype=float)
    models = [int(m) for m in data["model"].values]
    labels = [str(x) for x in data["error"].values]
    units = _unit_of(volumetric, labels)
    if zero is None and "zero_sensitivity" in volumetric:
        zero = volumetric["zero_sensitivity"].transpose("model", "error").values
    zero = np.zeros_like(values, dtype=bool) if zero is None else np.asarray(zero, dtype=bool)
    names = {m: f"model {m}" for m in models}
    names.update(model_names or {})
    name, unit_of = _QUANTITY[quantity]

    n_models = len(models)
    groups = [g for g in np.array_split(np.arange(len(labels)), max(1, int(panels))) if g.size]
    width = 0.8 / n_models
    colours = [f"C{i}" for i in range(n_models)]
    fig = Figure(figsize=figsize or (max(10.0, 0.45 * max(g.size for g in groups) + 2.0), 3.3 * len(groups)),
                 layout="constrained")
    lefts = fig.subplots(len(groups), 1, squeeze=False)[:, 0]
    rights = [ax.twinx() for ax in lefts]
    is_rad_all = units == "rad"
    floor_ref = [np.nanmax(values[:, ~is_rad_all], initial=0.0), np.nanmax(values[:, is_rad_all], initial=0.0)]
    for ax, ax_r, cols in zip(lefts, rights, groups):
        x = np.arange(cols.size)
        is_rad = is_rad_all[cols]
        for xi in x[is_rad]:
            ax.axvspan(xi - 0.5, xi + 0.5, color=_RIGHT_COLOUR, alpha=0.06, lw=0)
        for i, m in enumerate(models):
            offset = (i - (n_models - 1) / 2) * width
            v = values[i, cols]
            for axis, mask in ((ax, ~is_rad), (ax_r, is_rad)):
                if np.any(mask):
                    heights = v[mask]
                    if log:  # round-off (|E| ~ 1e-16) is no sensitivity: do not draw it on a log axis
                        heights = np.where(heights > _LOG_FLOOR * floor_ref[axis is ax_r], heights, np.nan)
                    axis.bar(x[mask] + offset, heights, width, color=colours[i])
                    z = zero[i, cols][mask]
                    if np.any(z):
                        # On the baseline: 0 on a linear axis, the bottom of the axis on a log one.
                        where = axis.get_xaxis_transform()
                        axis.plot(x[mask][z] + offset, np.zeros(np.count_nonzero(z)), "x", color=colours[i],
                                  ms=5, mew=1.2, clip_on=False, zorder=5, transform=where)
        ax.set_xticks(x)
        ax.set_xticklabels([labels[c] for c in cols], rotation=90, fontsize=8)
        for tick, rad in zip(ax.get_xticklabels(), is_rad):
            if rad:
                tick.set_color(_RIGHT_COLOUR)
        ax.set_xlim(-0.6, cols.size - 0.4)
        ax.set_ylabel(f"position errors\n[{unit_of['mm']}]")
        ax_r.set_ylabel(f"orientation errors\n[{unit_of['rad']}]", color=_RIGHT_COLOUR)
        ax_r.tick_params(axis="y", colors=_RIGHT_COLOUR)
        for axis in (ax, ax_r):
            if log:
                axis.set_yscale("log")
            else:
                axis.set_ylim(bottom=0.0)
        ax.grid(axis="y", alpha=0.3)
    # One legend for the whole figure (proxy handles: the models, and the zero mark if used).
    handles = [Patch(color=c, label=names[m]) for c, m in zip(colours, models)]
    if np.any(zero):
        handles.append(Line2D([], [], ls="", marker="x", color="k", label="zero over the workspace"))
    fig.suptitle(title or f"Volumetric {name} {quantity} (Eq. 16) per source error")
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=8, frameon=False)
    return fig


def position_sensitivity_figure(volumetric, **kwargs):
    """The paper's Figure 4: volumetric position sensitivity mu_p (mm/mm, mm/rad).

    See :func:`sensitivity_bars`."""
    kwargs.setdefault("title", "Position sensitivity (Fig. 4): volumetric mu_p = mean |E[dx,dy,dz; n]|")
    return sensitivity_bars(volumetric, "mu_p", **kwargs)


def orientation_sensitivity_figure(volumetric, **kwargs):
    """The paper's Figure 5: volumetric orientation sensitivity mu_o (rad/mm, rad/rad).

    See :func:`sensitivity_bars`."""
    kwargs.setdefault("title", "Orientation sensitivity (Fig. 5): volumetric mu_o = mean |E[da,db,dg; n]|")
    return sensitivity_bars(volumetric, "mu_o", **kwargs)
