"""Figures of the beyond-the-paper analyses (issue 7): tolerance allocation and Sobol' indices.

* :func:`allocation_figure` -- allocated tolerance of every source error and actuator offset beside the
  preset's (and the cheapest uniform scaling), log scale; mm labels (dx dy dz dq) and rad labels
  (da db dg) on separate panels, since a bar in mm and a bar in rad share no axis.
* :func:`sobol_error_figure` -- first-order and total Sobol' indices per source error of the linear and
  angular error norms, with the volumetric indices (Eq. 16) beside them as a variance share
  ``(mu sigma)^2 / sum (mu sigma)^2`` (dimensionless, so it sits on the Sobol' axis).
* :func:`sobol_group_figure` -- the same indices per group (by limb, by kind).

Inputs are plain arrays and label lists, so a figure can be drawn from any result Dataset.
"""

from __future__ import annotations

import numpy as np

__all__ = ["allocation_figure", "sobol_error_figure", "sobol_group_figure", "volumetric_share"]

_ALLOCATED = "#3465a4"
_PRESET = "#b8b8b8"
_UNIFORM = "#cc0000"


def volumetric_share(mu, sigma):
    """``(mu_k sigma_k)^2 / sum_k (mu_k sigma_k)^2`` of every error (n,): the volumetric index weighted by
    the error's standard deviation, as a share comparable with a Sobol' index (exact for a linear output
    whose |E_k| is the same at every pose)."""
    part = (np.asarray(mu, dtype=float) * np.asarray(sigma, dtype=float)) ** 2
    return part / part.sum()


def allocation_figure(labels, units, preset, allocated, uniform=None, bound=None, title=None, figsize=None):
    """Allocated vs preset tolerance per error (log scale).

    Parameters
    ----------
    labels : sequence of str (n,)
        ``dx_1_0`` ... ``dq_3``.
    units : sequence of str (n,)
        "mm" or "rad" of each label: the mm labels go on the top panel, the rad labels on the bottom one.
    preset, allocated : array-like (n,)
        Full tolerance widths (sigma = t / 6), mm or rad.
    uniform : array-like (n,), optional
        The cheapest uniform scaling of the preset meeting the spec (drawn as a red tick per label).
    bound : sequence of str (n,), optional
        "upper" / "lower" / "" -- tolerances stopped by the allocation's factor bounds, marked ^ / v.
    title, figsize : optional

    Returns
    -------
    matplotlib.figure.Figure with one axes per unit present (mm first).
    """
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    labels = [str(x) for x in labels]
    units = np.asarray([str(u) for u in units])
    preset = np.asarray(preset, dtype=float)
    allocated = np.asarray(allocated, dtype=float)
    uniform = None if uniform is None else np.asarray(uniform, dtype=float)
    bound = np.asarray([""] * len(labels) if bound is None else [str(b) for b in bound])
    present = [u for u in ("mm", "rad") if np.any(units == u)]
    widest = max(int(np.count_nonzero(units == u)) for u in present)
    fig = Figure(figsize=figsize or (max(10.0, 0.24 * widest + 2.0), 3.6 * len(present)), layout="constrained")
    axes = fig.subplots(len(present), 1, squeeze=False)[:, 0]
    for ax, unit in zip(axes, present):
        cols = np.flatnonzero(units == unit)
        x = np.arange(cols.size)
        ax.bar(x, preset[cols], 0.8, color=_PRESET, label="preset")
        ax.bar(x, allocated[cols], 0.45, color=_ALLOCATED, label="allocated")
        if uniform is not None:
            ax.plot(x, uniform[cols], ls="", marker="_", ms=9, mew=2, color=_UNIFORM)
        for state, marker in (("upper", "^"), ("lower", "v")):
            at = bound[cols] == state
            if np.any(at):
                ax.plot(x[at], allocated[cols][at] * (1.6 if state == "upper" else 0.6), ls="", marker=marker,
                        ms=5, color=_ALLOCATED)
        ax.set_yscale("log")
        ax.set_xticks(x)
        ax.set_xticklabels([labels[c] for c in cols], rotation=90, fontsize=7)
        ax.set_xlim(-0.6, cols.size - 0.4)
        kind = "position errors and actuator offsets" if unit == "mm" else "orientation errors"
        ax.set_ylabel(f"tolerance [{unit}]\n{kind}")
        ax.grid(axis="y", which="both", alpha=0.25)
    handles = [Patch(color=_PRESET, label="preset"), Patch(color=_ALLOCATED, label="allocated")]
    if uniform is not None:
        handles.append(Line2D([], [], ls="", marker="_", ms=9, mew=2, color=_UNIFORM, label="uniform scaling"))
    if np.any(np.isin(bound, ("upper", "lower"))):
        handles.append(Line2D([], [], ls="", marker="^", color=_ALLOCATED, label="at the factor bound"))
    fig.suptitle(title or "Tolerance allocation: allocated vs preset tolerance per source error (full width)")
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=8, frameon=False)
    return fig


def sobol_error_figure(labels, outputs, s1, st, s1_conf=None, reference=None, reference_label="volumetric share",
                       title=None, figsize=None):
    """Sobol' S1 and ST per source error, one panel per output.

    Parameters
    ----------
    labels : sequence of str (n,)
    outputs : sequence of str (o,)
        Panel names, e.g. ("linear", "angular").
    s1, st : array-like (o, n)
        Indices (1), e.g. means over the workspace poses.
    s1_conf : array-like (o, n), optional
        Half-widths of S1, drawn as error bars.
    reference : array-like (o, n), optional
        A comparable share per error (e.g. :func:`volumetric_share`), drawn as dots.
    title, figsize : optional

    Returns
    -------
    matplotlib.figure.Figure with one axes per output.
    """
    from matplotlib.figure import Figure

    labels = [str(x) for x in labels]
    s1, st = np.atleast_2d(np.asarray(s1, dtype=float)), np.atleast_2d(np.asarray(st, dtype=float))
    x = np.arange(len(labels))
    fig = Figure(figsize=figsize or (max(10.0, 0.2 * len(labels) + 2.0), 3.4 * len(outputs)), layout="constrained")
    axes = fig.subplots(len(outputs), 1, squeeze=False)[:, 0]
    for i, (ax, name) in enumerate(zip(axes, outputs)):
        ax.bar(x, st[i], 0.8, color="#fcaf3e", label="ST (total)")
        yerr = None if s1_conf is None else np.asarray(s1_conf, dtype=float)[i]
        ax.bar(x, s1[i], 0.45, color=_ALLOCATED, yerr=yerr, error_kw={"lw": 0.6, "capsize": 0}, label="S1 (first order)")
        if reference is not None:
            ax.plot(x, np.asarray(reference, dtype=float)[i], ls="", marker=".", ms=5, color="k", label=reference_label)
        ax.set_xticks(x)
        ax.set_xticklabels(labels, rotation=90, fontsize=7)
        ax.set_xlim(-0.6, len(labels) - 0.4)
        ax.set_ylim(bottom=0.0)
        ax.set_ylabel(f"Sobol index [1]\n{name}")
        ax.grid(axis="y", alpha=0.3)
    handles, names = axes[0].get_legend_handles_labels()
    fig.suptitle(title or "Sobol' indices of the terminal error norms per source error")
    fig.legend(handles, names, loc="outside lower center", ncols=len(handles), fontsize=8, frameon=False)
    return fig


def sobol_group_figure(groupings, outputs, title=None, figsize=None):
    """Sobol' S1 and ST per group, one panel per grouping (by limb, by kind).

    Parameters
    ----------
    groupings : mapping title -> (names (g,), s1 (o, g), st (o, g))
    outputs : sequence of str (o,)
        The outputs of the rows of s1 and st, e.g. ("linear", "angular"); side-by-side bars per group.

    Returns
    -------
    matplotlib.figure.Figure with one axes per grouping.
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    n_out = len(outputs)
    fig = Figure(figsize=figsize or (4.0 * len(groupings) + 1.0, 3.8), layout="constrained")
    axes = fig.subplots(1, len(groupings), squeeze=False)[0]
    width = 0.8 / n_out
    for ax, (heading, (names, s1, st)) in zip(axes, groupings.items()):
        s1, st = np.atleast_2d(np.asarray(s1, dtype=float)), np.atleast_2d(np.asarray(st, dtype=float))
        x = np.arange(len(names))
        for i in range(n_out):
            offset = (i - (n_out - 1) / 2) * width
            ax.bar(x + offset, st[i], width, color=f"C{i}", alpha=0.35)
            ax.bar(x + offset, s1[i], width * 0.55, color=f"C{i}")
        ax.set_xticks(x)
        ax.set_xticklabels([str(n) for n in names], fontsize=8)
        ax.set_ylim(0.0, max(1.0, float(np.nanmax(st, initial=0.0)) * 1.05))
        ax.set_title(str(heading), fontsize=10)
        ax.set_ylabel("Sobol index [1]")
        ax.grid(axis="y", alpha=0.3)
    handles = [Patch(color=f"C{i}", label=f"{o}: S1 (narrow), ST (wide, light)") for i, o in enumerate(outputs)]
    fig.suptitle(title or "Sobol' indices of the terminal error norms per group")
    fig.legend(handles=handles, loc="outside lower center", ncols=n_out, fontsize=8, frameon=False)
    return fig
