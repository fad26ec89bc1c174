"""``pkmerror sensitivity``: local and volumetric sensitivity (Eqs. 15, 16), identifiability (Table 4),
and the paper's Figures 4 and 5."""

from __future__ import annotations

import csv
import warnings

import click

from .app import finite_float, head_options, main_group, out_dir


def _write_volumetric_csv(path, volumetric):
    models = [int(m) for m in volumetric["model"].values]
    labels = [str(x) for x in volumetric["error"].values]
    units = [str(u) for u in volumetric["error_unit"].values]
    mu_p = volumetric["mu_p"].transpose("error", "model").values
    mu_o = volumetric["mu_o"].transpose("error", "model").values
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["number", "label", "unit", "mu_p_unit", "mu_o_unit"]
                        + [f"mu_p_model{m}" for m in models] + [f"mu_o_model{m}" for m in models])
        for i, label in enumerate(labels):
            p_unit, o_unit = ("mm/rad", "rad/rad") if units[i] == "rad" else ("mm/mm", "rad/mm")
            writer.writerow([i + 1, label, units[i], p_unit, o_unit]
                            + [f"{v:.9g}" for v in mu_p[i]] + [f"{v:.9g}" for v in mu_o[i]])


@main_group.command("sensitivity")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), metavar="DIR",
              help="Output directory: sensitivity.nc, figures/, tables/.")
@click.option("--error-set", type=click.Choice(["paper68", "minimal61"]), default="paper68", show_default=True)
@click.option("--couple-scale", type=click.FloatRange(min=0.0, min_open=True), default=1.0, show_default=True,
              metavar="MM", callback=finite_float("--couple-scale"),
              help="Weight L of the couple rows in model 4's generalized inverse, mm.")
@click.option("--tol", type=click.FloatRange(min=0.0, max=1.0, min_open=True, max_open=True), default=1e-9,
              show_default=True, callback=finite_float("--tol"),
              help="Relative tolerance of the zero-sensitivity, identical and duplicate tests.")
@click.option("--chunk", type=click.IntRange(min=1), default=4096, show_default=True,
              help="Poses per batch (bounds memory).")
@click.option("--progress/--no-progress", default=False, show_default=True, help="Progress bars on stderr.")
@head_options
def sensitivity_command(out, error_set, couple_scale, tol, chunk, progress, head):
    """Sensitivity of the platform error to every source error, every model, over the workspace.

    Computes the reachable workspace and E of each model once, then writes DIR/sensitivity.nc (dims
    model, error, pose), DIR/figures/sensitivity_position.png (Fig. 4), sensitivity_orientation.png
    (Fig. 5), DIR/tables/volumetric_indices.csv and identifiability.csv / .md; prints the errors with
    zero sensitivity per model.
    """
    from ..plots.sensitivity import orientation_sensitivity_figure, position_sensitivity_figure
    from ..sensitivity import analyze_sensitivity
    from ..workspace import reachable_workspace

    directory = out_dir(out)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        ws = reachable_workspace(head, progress=progress)
        result = analyze_sensitivity(head, ws.poses, error_set=error_set, couple_scale=couple_scale,
                                     chunk=chunk, progress=progress, tol=tol)
    for w in caught:
        click.echo(f"pkmerror: warning: {w.message}", err=True)

    ident = result.identifiability
    ds = result.dataset
    ds.attrs.update(workspace_volume=float(ws.volume), workspace_volume_units="mm rad^2",
                    workspace_poses=int(ws.poses.shape[0]))
    path = directory / "sensitivity.nc"
    ds.to_netcdf(path)

    tables = directory / "tables"
    tables.mkdir(exist_ok=True)
    _write_volumetric_csv(tables / "volumetric_indices.csv", result.volumetric)
    ident.to_csv(tables / "identifiability.csv")
    (tables / "identifiability.md").write_text(ident.to_markdown())

    figures = directory / "figures"
    figures.mkdir(exist_ok=True)
    shown = result.volumetric.assign(zero_sensitivity=ds["zero_sensitivity"])
    names = {m: f"model {m} ({' '.join(head.models[m])})" for m in ident.models}
    for figure, name in ((position_sensitivity_figure, "sensitivity_position.png"),
                         (orientation_sensitivity_figure, "sensitivity_orientation.png")):
        figure(shown, model_names=names).savefig(figures / name, dpi=150)

    click.echo(f"head        {head.name} (preset {head.preset_hash()}), error set {error_set} "
               f"({ident.n_errors} errors), couple scale {couple_scale:g} mm")
    click.echo(f"workspace   {ws.poses.shape[0]} poses, volume {ws.volume:.4f} mm rad^2 "
               f"({ident.n_poses} used for identifiability)")
    click.echo(f"zero sensitivity over the workspace (relative tol {tol:g}):")
    for m in ident.models:
        click.echo(f"  model {m} ({' '.join(head.models[m])}): {len(ident.zero[m])}: "
                   f"{' '.join(ident.zero[m]) or 'none'}; rank {ident.rank[m]}/{ident.n_errors}, "
                   f"{len(ident.duplicate_groups[m])} duplicate groups")
    click.echo(f"  union over models {', '.join(map(str, ident.union_over))}: {len(ident.union_zero)}: "
               f"{' '.join(ident.union_zero) or 'none'}")
    click.echo(f"  identical in all models: {len(ident.identical_all)} errors")
    click.echo(f"wrote       {path}, {tables}/volumetric_indices.csv, identifiability.csv/.md, "
               f"{figures}/sensitivity_position.png, sensitivity_orientation.png")
