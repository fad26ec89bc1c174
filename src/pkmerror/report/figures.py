"""The report's figures, each drawn from a result Dataset only (so ``open_result`` + these redraw them).

The paper's figures come from the plotting module of each concept (:mod:`pkmerror.plots.workspace`,
``.sensitivity``, ``.propagation``, ``.drawing``); this module adapts the result Dataset to their
inputs and adds the study's own checks (Monte Carlo vs the closed forms, first-order vs exact).
"""

from __future__ import annotations


__all__ = ["build_figures", "FIGURES", "workspace_figure", "sensitivity_figure", "propagation_figure",
           "terminal_figure", "montecarlo_figure", "exact_figure", "drawing_figure"]


def _new_figure(**kwargs):
    from matplotlib.figure import Figure

    return Figure(**kwargs)


def _workspace(ds):
    from ..workspace import Workspace

    sub = ds[["boundary", "capped", "star_violation", "slice_area", "centre_feasible", "pose_slice"]].copy()
    sub = sub.assign(z=ds["z"].reset_coords(drop=True), psi=ds["psi"].reset_coords(drop=True),
                     theta=ds["theta"].reset_coords(drop=True))
    sub.attrs = {"volume": ds.attrs["workspace_volume"], "settings": ds.attrs["workspace_settings"],
                 "head": ds.attrs.get("head", ""), "preset_hash": ds.attrs.get("preset_hash", "")}
    return Workspace.from_dataset(sub)


def workspace_figure(ds):
    """The reachable workspace: slice boundaries in the (psi, theta) plane (plots.workspace)."""
    from ..plots.workspace import plot_workspace

    fig = plot_workspace(_workspace(ds))
    return fig, (f"Reachable workspace (sliced partition, model.md §8): volume {ds.attrs['workspace_volume']:.1f} "
                 f"mm·rad², {ds.attrs['workspace_n_poses']} grid poses")


def _sensitivity_dataset(ds):
    """Volumetric sensitivities in the layout of :func:`pkmerror.sensitivity.volumetric_indices`."""
    sub = ds[["mu_p", "mu_o", "zero_sensitivity"]]
    keep = ("model", "error", "error_unit", "mu_p_unit", "mu_o_unit")
    return sub.reset_coords([c for c in sub.coords if c not in keep and c not in sub.dims], drop=True)


def sensitivity_figure(ds, which: str):
    """Figure 4 (``which="position"``: mu_p) or Figure 5 (``"orientation"``: mu_o) of every model."""
    name = "mu_p" if which == "position" else "mu_o"
    number = 4 if which == "position" else 5
    caption = (f"Figure {number} equivalent: volumetric {which} sensitivity ({name}, Eq. 16) of every source "
               "error, each model; position errors on the left axis, orientation errors on the right axis; "
               "x marks zero sensitivity over the workspace")
    from ..plots import sensitivity as plots

    function = plots.position_sensitivity_figure if which == "position" else plots.orientation_sensitivity_figure
    return function(_sensitivity_dataset(ds)), caption


def _propagation_dataset(ds):
    """The analytic indices in the layout of :func:`pkmerror.propagation_indices` (pose, limb)."""
    names = [v for v in ("eta_l", "eta_a", "etac_l", "etac_a", "rho_l", "rho_a", "eta_l_total", "eta_a_total",
                         "etac_l_total", "etac_a_total", "rho_l_terminal", "rho_a_terminal", "platform_l",
                         "platform_a", "rho_l_platform", "rho_a_platform") if v in ds]
    sub = ds[names]
    sub = sub.reset_coords([c for c in sub.coords if c not in ("pose", "limb", "z", "psi", "theta")], drop=True)
    sub.attrs = {"method": "exact RMS"}
    return sub


_INDEX_CAPTIONS = {
    "eta_l": "Figure 6 equivalent (a, c, e): linear error propagation index of each limb without interactions "
             "(eta_l, Eq. 17): grows with z, little dependence on psi and theta",
    "etac_l": "Figure 6 equivalent (b, d, f): coupled linear index (etac_l, Eq. 18): driven by psi and theta; "
              "limbs 1 and 2 mirror each other about psi = 0, limb 3 is symmetric",
    "eta_a": "Figure 7 equivalent (a, c, e): angular index without interactions (eta_a, Eq. 17): "
             "pose-independent",
    "etac_a": "Figure 7 equivalent (b, d, f): coupled angular index (etac_a, Eq. 18)",
    "rho_l": "Relative deviation of the linear index (Eq. 19), per limb: positive where the other limbs compensate",
    "rho_a": "Relative deviation of the angular index (Eq. 19), per limb (may be negative pose by pose)",
}


def propagation_figure(ds, name: str):
    """One index map over the workspace slices (plots.propagation.index_figure)."""
    from ..plots.propagation import index_figure

    return index_figure(_propagation_dataset(ds), name), _INDEX_CAPTIONS[name] + "; exact RMS"


def terminal_figure(ds, part: str):
    """Figure 8: terminal error without (sum of eta) and with (sum of etac) interactions, and the full platform's."""
    from ..plots.propagation import terminal_figure as plot_terminal

    what, panels = ("linear", "a, b") if part == "l" else ("angular", "c, d")
    return plot_terminal(_propagation_dataset(ds), part), (
        f"Figure 8 equivalent ({panels}): terminal {what} error without interactions (sum of the limb indices, "
        "Eq. 20), with them (sum of the coupled indices) and of the full platform error; exact RMS")


def montecarlo_figure(ds):
    """Monte Carlo (paper's mean norm and sample RMS) against the exact RMS on the Monte-Carlo poses."""
    if "mc_pose" not in ds.dims:
        return None
    index = ds["mc_pose_index"].values
    fig = _new_figure(figsize=(11, 4.2), layout="constrained")
    axes = fig.subplots(1, 2)
    for ax, part, unit in ((axes[0], "l", "mm"), (axes[1], "a", "rad")):
        for name, marker in ((f"eta_{part}", "o"), (f"etac_{part}", "s"), (f"platform_{part}", "^")):
            exact = ds[name].isel(pose=index).values.ravel()
            ax.scatter(exact, ds[f"{name}_mc"].values.ravel(), s=8, marker=marker, label=f"{name}: MC mean norm")
            ax.scatter(exact, ds[f"{name}_mc_rms"].values.ravel(), s=8, marker=marker, facecolors="none",
                       edgecolors="k", linewidths=0.4, label=f"{name}: MC RMS")
        lo, hi = ax.get_xlim()
        ax.plot([lo, hi], [lo, hi], "k-", lw=0.8, label="= exact RMS")
        ax.set_xlabel(f"exact RMS ({unit})")
        ax.set_ylabel(f"Monte Carlo ({unit})")
        ax.set_title("linear" if part == "l" else "angular", fontsize=10)
        ax.legend(fontsize=6)
    caption = (f"Monte Carlo ({ds.attrs.get('montecarlo_samples', 0)} samples per pose) against the exact RMS "
               f"on {index.size} workspace poses: the sample RMS lies on the diagonal, the paper's mean norm "
               "below it by a near-constant factor")
    return fig, caption


def exact_figure(ds):
    """Relative deviation of the first-order model from the exact closed loop against the error scale."""
    if "exact_deviation" not in ds:
        return None
    fig = _new_figure(figsize=(5.5, 4.0), layout="constrained")
    ax = fig.subplots()
    scales = ds["scale"].values
    for m in ds["model"].values:
        ax.loglog(scales, ds["exact_deviation"].sel(model=m).values, marker="o", label=f"model {int(m)}")
    ax.loglog(scales, scales * ds["exact_deviation"].values.max() / scales.max(), "k--", lw=0.8, label="∝ s")
    ax.set_xlabel("error scale s")
    ax.set_ylabel("max relative deviation")
    ax.legend(fontsize=8)
    return fig, ("First-order model against the exact perturbed mechanism (model.md §10): the deviation "
                 "is proportional to the error scale, i.e. E is the exact first derivative")


def drawing_figure(ds):
    """The head at home, drawn from the stored preset (plots.drawing)."""
    from ..plots.drawing import draw_head
    from ..study import head_from_result

    head = head_from_result(ds)
    fig = draw_head(head, float(ds.attrs["z_home"]), 0.0, 0.0, frames_limb=1)
    return fig, (f"The head {ds.attrs.get('head', '')} at its home pose (z = {float(ds.attrs['z_home']):.2f} mm, "
                 "psi = theta = 0), joints by type, the frames O-xyz and o'-uvw and the slot frames of limb 1 "
                 "(the paper's Fig. 2)")


#: figure name -> function of the Dataset returning (Figure, caption) or None; the names are the PNG stems
FIGURES = {
    "drawing": drawing_figure,
    "workspace": workspace_figure,
    "fig4_position_sensitivity": lambda ds: sensitivity_figure(ds, "position"),
    "fig5_orientation_sensitivity": lambda ds: sensitivity_figure(ds, "orientation"),
    "fig6_eta_l": lambda ds: propagation_figure(ds, "eta_l"),
    "fig6_etac_l": lambda ds: propagation_figure(ds, "etac_l"),
    "fig7_eta_a": lambda ds: propagation_figure(ds, "eta_a"),
    "fig7_etac_a": lambda ds: propagation_figure(ds, "etac_a"),
    "fig8_linear": lambda ds: terminal_figure(ds, "l"),
    "fig8_angular": lambda ds: terminal_figure(ds, "a"),
    "rho_l": lambda ds: propagation_figure(ds, "rho_l"),
    "rho_a": lambda ds: propagation_figure(ds, "rho_a"),
    "montecarlo_check": montecarlo_figure,
    "exact_check": exact_figure,
}


def build_figures(ds, names=None) -> dict:
    """Draw the report's figures from the Dataset: name -> (Figure, caption); absent ones are skipped."""
    out = {}
    for name in FIGURES if names is None else names:
        result = FIGURES[name](ds)
        if result is not None:
            out[name] = result
    return out
