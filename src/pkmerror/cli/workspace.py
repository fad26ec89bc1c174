"""``pkmerror workspace``: the reachable workspace by the sliced-partition search (model.md §8)."""

from __future__ import annotations

import math
import warnings

import click

from .app import finite_float, head_options, main_group, out_dir


@main_group.command("workspace")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), metavar="DIR",
              help="Output directory: workspace.nc and figures/workspace.png.")
@click.option("--slices", type=click.IntRange(min=1), default=15, show_default=True, help="Number of z slices.")
@click.option("--slice-width", type=float, default=20.0, show_default=True, callback=finite_float("--slice-width"),
              help="Slice width dz, mm (slices are centred on z_home).")
@click.option("--rays", type=click.IntRange(min=4), default=72, show_default=True,
              help="Polar (psi, theta) rays per slice.")
@click.option("--cap", "cap_deg", type=click.FloatRange(min=0.0, max=90.0, min_open=True), default=45.0,
              show_default=True, help="Bisection cap and sample-grid half width, deg.")
@click.option("--grid-step", "grid_step_deg", type=float, default=2.0, show_default=True,
              callback=finite_float("--grid-step"), help="Sample grid spacing in psi and theta, deg.")
@click.option("--progress/--no-progress", default=False, show_default=True, help="Progress bar on stderr.")
@head_options
def workspace_command(out, slices, slice_width, rays, cap_deg, grid_step_deg, progress, head):
    """Reachable workspace: z slices, polar (psi, theta) rays, bisection on feasibility.

    Writes DIR/workspace.nc (xarray/netCDF) and DIR/figures/workspace.png; prints the volume
    (mm rad^2), the number of grid poses and the boundary of the middle slice.
    """
    from ..plots.workspace import plot_workspace
    from ..workspace import WorkspaceWarning, reachable_workspace

    directory = out_dir(out)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", WorkspaceWarning)
        ws = reachable_workspace(head, slices=slices, slice_width=slice_width, rays=rays, cap_deg=cap_deg,
                                 grid_step_deg=grid_step_deg, progress=progress)
    for w in caught:
        click.echo(f"pkmerror: warning: {w.message}", err=True)
    path = ws.save(directory / "workspace.nc")
    figures = directory / "figures"
    figures.mkdir(exist_ok=True)
    plot_workspace(ws).savefig(figures / "workspace.png", dpi=150)

    mid = ws.mid_slice
    along_psi, along_theta = (math.degrees(float(r)) for r in ws.boundary_along([0.0, math.pi / 2])[mid])
    click.echo(f"head        {head.name} (preset {ws.preset_hash})")
    click.echo(f"slices      {slices} x {ws.slice_width:g} mm, z = {ws.z_slices[0]:.3f} ... {ws.z_slices[-1]:.3f} mm; "
               f"{rays} rays, cap {cap_deg:g} deg ({int(ws.capped.sum())} rays capped)")
    click.echo(f"volume      {ws.volume:.4f} mm rad^2")
    click.echo(f"grid poses  {ws.n_poses} ({grid_step_deg:g} deg grid)")
    click.echo(f"mid-height  z = {ws.z_slices[mid]:.3f} mm: boundary {along_psi:.3f} deg along psi, "
               f"{along_theta:.3f} deg along theta")
    if not ws.star_shaped:
        click.echo("star-shape  BROKEN in some slices (see centre_feasible / star_violation in workspace.nc)")
    click.echo(f"wrote       {path}, {figures / 'workspace.png'}")
