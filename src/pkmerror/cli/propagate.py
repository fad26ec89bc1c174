"""``pkmerror propagate``: error propagation indices over the workspace (Tables 8, 9; Figures 6-8)."""

from __future__ import annotations

import math

import click

from .app import finite_float, head_options, main_group, out_dir


def _markdown(table, title: str, digits: int = 2) -> str:
    """A DataFrame as a GitHub Markdown table (no extra dependency), NaN shown as "n/a"."""
    index_name = table.index.name or ""
    header = [index_name] + [str(c) for c in table.columns]
    lines = [f"### {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for index, row in table.iterrows():
        cells = [str(index)]
        for value in row.values:
            if isinstance(value, float):
                cells.append("n/a" if math.isnan(value) else f"{value:.{digits}f}")
            else:
                cells.append(str(value))
        lines.append("| " + " | ".join(cells) + " |")
    note = table.attrs.get("note")
    if note:
        lines += ["", f"*{note}*"]
    return "\n".join(lines) + "\n"


def _read_poses(path):
    """Poses from a CSV (pkmerror.posefile rule: psi, theta in deg, or psi_rad, theta_rad); (N, 3) mm, rad."""
    from ..posefile import read_poses_csv

    return read_poses_csv(path, "--poses")[0]


def _summary(ds, method, statistic="index"):
    from ..propagation import limb_deviation_table, terminal_deviation_table

    t8 = limb_deviation_table(ds, method, statistic)
    t9 = terminal_deviation_table(ds, method, statistic)
    means = t8[["rho_l mean %", "rho_a mean %"]]
    terminal = t9.loc[["rho_l (Eq. 20)", "rho_a (Eq. 20)"], "mean %"]
    positive = bool((means.values > 0).all()) and bool((terminal > 0).all())
    limbs = list(t8.index)
    order = all(t8.loc[i, "rho_l mean %"] > t8.loc[limbs[-1], "rho_l mean %"] and
                t8.loc[i, "rho_a mean %"] > t8.loc[limbs[-1], "rho_a mean %"] for i in limbs[:-1])
    return t8, t9, positive, order


@main_group.command("propagate")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), help="Output directory.")
@click.option("--method", type=click.Choice(["analytic", "montecarlo", "both"]), default="both", show_default=True,
              help="analytic: exact RMS (closed form); montecarlo: the paper's mean norm over samples.")
@click.option("--samples", type=click.IntRange(min=1), default=100_000, show_default=True,
              help="Monte-Carlo samples per pose.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Monte-Carlo seed.")
@click.option("--model", type=int, default=None, help="Error model for the coupled indices (default: the preset's, 4).")
@click.option("--couple-scale", type=float, default=1.0, show_default=True, callback=finite_float("--couple-scale"),
              metavar="MM", help="Weight L (mm) of the couple rows in model 4.")
@click.option("--error-set", type=click.Choice(["paper68", "minimal61"]), default="paper68", show_default=True)
@click.option("--poses", "poses_file", type=click.Path(dir_okay=False), default=None,
              help="CSV of poses (columns z [mm], psi, theta [deg]) instead of the reachable workspace.")
@click.option("--truncate/--no-truncate", default=None,
              help="Truncate the normal at +- tolerance / 2 (default: the tolerances' setting).")
@click.option("--chunk-poses", type=click.IntRange(min=1), default=None,
              help="Poses per Monte-Carlo chunk (memory and speed only; the numbers do not change).")
@click.option("--threads", type=click.IntRange(min=1), default=1, show_default=True,
              help="Threads for the Monte Carlo (same numbers; best with OPENBLAS_NUM_THREADS=1).")
@click.option("--slices", type=click.IntRange(min=1), default=3, show_default=True,
              help="Number of (psi, theta) maps at different heights z.")
@click.option("--angle-unit", type=click.Choice(["urad", "arcsec"]), default="urad", show_default=True,
              help="Unit of angular indices in the figures.")
@click.option("--figures/--no-figures", default=True, show_default=True, help="Write the PNG maps.")
@click.option("--progress/--no-progress", default=True, show_default=True, help="Progress bars on stderr.")
@head_options
def propagate_command(out, method, samples, seed, model, couple_scale, error_set, poses_file, truncate, chunk_poses,
                      threads, slices, angle_unit, figures, progress, head):
    """Error propagation indices (Eqs. 17-20) over the workspace: Tables 8, 9 and Figures 6-8.

    Writes DIR/propagation.nc (labelled Dataset, units in attrs), DIR/tables/*.csv and *.md,
    and DIR/figures/*.png.  Lengths in mm (figures: um), angles in rad (figures: urad or arcsec).
    """
    from ..propagation import propagation_indices
    from ..tolerances import tolerance_table

    from ..model import ErrorModel

    ErrorModel(head, model, error_set, couple_scale)   # validates --model, --error-set, --couple-scale first
    model = head.default_model if model is None else model
    directory = out_dir(out)
    if poses_file:
        poses = _read_poses(poses_file)
        source = f"{len(poses)} poses from {poses_file}"
    else:
        from ..workspace import reachable_workspace

        poses = reachable_workspace(head).poses
        source = f"reachable workspace, {len(poses)} grid poses"
    click.echo(f"{head.name}: {source}; method {method}, model {model}, "
               f"error set {error_set}, L = {couple_scale:g} mm" +
               (f", {samples} samples, seed {seed}" if method != "analytic" else ""), err=True)
    ds = propagation_indices(head, poses, method=method, model=model, samples=samples, seed=seed,
                             error_set=error_set, couple_scale=couple_scale, chunk_poses=chunk_poses,
                             progress=progress, truncate=truncate, workers=threads)

    left_out = int((~(ds["valid"].values & ds["feasible"].values.astype(bool))).sum())
    if left_out:
        click.echo(f"warning: {left_out} pose(s) unreachable, singular or outside the limits: flagged in "
                   "propagation.nc (valid, feasible, reason) and left out of Tables 8-9", err=True)
    path = directory / "propagation.nc"
    ds.to_netcdf(path)
    tables = directory / "tables"
    tables.mkdir(exist_ok=True)
    tolerance_table(head, error_set).to_csv(tables / "tolerances.csv", index=False)
    methods = list(ds["estimator"].values) if "estimator" in ds.dims else [ds.attrs["method"]]
    # analytic: the exact RMS (spec) and the exact mean norm (the limit of the paper's Monte Carlo)
    variants = [(m, "index") for m in methods] + ([("analytic", "mean")] if "analytic" in methods else [])
    for m, statistic in variants:
        t8, t9, positive, order = _summary(ds, m, statistic)
        stem = m if statistic == "index" else f"{m}_meannorm"
        what = {("analytic", "index"): "exact RMS", ("analytic", "mean"): "exact mean norm",
                ("montecarlo", "index"): "Monte-Carlo mean norm"}[(m, statistic)]
        t8.to_csv(tables / f"table8_{stem}.csv")
        t9.to_csv(tables / f"table9_{stem}.csv")
        (tables / f"table8_{stem}.md").write_text(
            _markdown(t8, f"Table 8 — relative deviations per limb (Eq. 19), {what}"))
        (tables / f"table9_{stem}.md").write_text(
            _markdown(t9, f"Table 9 — terminal relative deviations (Eq. 20), {what}"))
        click.echo(f"\nTable 8 ({what}, {ds.sizes['pose']} poses)\n{t8.round(2).to_string()}")
        click.echo(f"\nTable 9 ({what})\n{t9.round(2).to_string()}")
        click.echo(f"every mean rho positive: {'yes' if positive else 'no'}; "
                   f"limbs 1, 2 above limb 3: {'yes' if order else 'no'}")
        if figures and statistic == "index":
            from ..plots.propagation import propagation_figures

            fig_dir = directory / "figures"
            fig_dir.mkdir(exist_ok=True)
            for stem, fig in propagation_figures(ds, slices=slices, method=m, angle_unit=angle_unit).items():
                fig.savefig(fig_dir / f"{stem}_{m}.png", dpi=110)
    if "montecarlo" in methods:
        attrs = ds.attrs
        click.echo(f"Monte-Carlo mean / RMS of the norms: {attrs['mean_to_rms_min']:.3f} .. "
                   f"{attrs['mean_to_rms_max']:.3f}")
    click.echo(f"\n{t8.attrs['note']}")
    click.echo(f"wrote {path}, {tables}/" + (f", {directory / 'figures'}/" if figures else ""))
