"""``pkmerror draw`` (3D drawing / animation of the head) and ``pkmerror path`` (accuracy along a tool path)."""

from __future__ import annotations

import math
from pathlib import Path

import click

from ..errors_base import InputError
from .app import finite_float, head_options, main_group, out_dir

_FIGURE_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg")


def _positive(name):
    def check(ctx, param, value):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise click.BadParameter(f"must be a positive finite number, got {value}", param_hint=name)
        return value

    return check


def _nonnegative(name):
    def check(ctx, param, value):
        if value is not None and not (math.isfinite(value) and value >= 0):
            raise click.BadParameter(f"must be a finite number >= 0, got {value}", param_hint=name)
        return value

    return check


@main_group.command("draw", context_settings={"ignore_unknown_options": True})
@click.argument("z", type=float, required=False, callback=finite_float("Z"))
@click.argument("psi", type=float, required=False, callback=finite_float("PSI"))
@click.argument("theta", type=float, required=False, callback=finite_float("THETA"))
@click.option("--frames", "frames_limb", type=int, default=None, metavar="LIMB",
              help="Also draw every slot frame {LIMB, j} of this limb (1-based), as the paper's Fig. 2.")
@click.option("--ellipsoid", is_flag=True, help="Draw the 99.73 % position-error ellipsoid of o' (analytic, "
              "sigma = tolerance/6, the preset's default model), magnified and labelled with the factor.")
@click.option("--scale", "ellipsoid_scale", type=float, default=None, callback=_positive("--scale"),
              help="Ellipsoid magnification (default: a 1-2-5 value drawing it about 0.4 rb long).")
@click.option("--tool-length", type=float, default=0.0, show_default=True, callback=_nonnegative("--tool-length"),
              help="Draw a tool of this length (mm) along w; with --animate, the tool length of a tool-tip CSV.")
@click.option("--model", type=int, default=None, help="Error model of the ellipsoid (default: the preset's).")
@click.option("--animate", "animate_csv", type=click.Path(dir_okay=False), default=None, metavar="PATH.csv",
              help="Animate the head along a tool path CSV (as `pkmerror path`) into a GIF; Z PSI THETA not needed.")
@click.option("--fps", type=float, default=8.0, show_default=True, callback=_positive("--fps"))
@click.option("--max-frames", type=click.IntRange(1, 500), default=60, show_default=True,
              help="Animation frames (evenly spaced along the path).")
@click.option("--elev", type=float, default=18.0, show_default=True, help="View elevation, deg.")
@click.option("--azim", type=float, default=-58.0, show_default=True, help="View azimuth, deg.")
@click.option("--out", "out_file", type=click.Path(dir_okay=False), required=True, metavar="FILE",
              help="Figure file (.png, .pdf, .svg) or, with --animate, a .gif.")
@head_options
def draw_command(z, psi, theta, frames_limb, ellipsoid, ellipsoid_scale, tool_length, model, animate_csv, fps,
                 max_frames, elev, azim, out_file, head):
    """3D drawing of the head at pose Z (mm), PSI, THETA (deg), or an animation along a path.

    Draws base, rails, sliders, links, joints by type (P square, R circle, U diamond, S star),
    the platform and the frames O-xyz and o'-uvw.  Negative angles are fine: pkmerror draw 520 -10 5.
    """
    import matplotlib.pyplot as plt

    from ..plots.drawing import animate_head, draw_head

    out = Path(out_file)
    if out.parent and not out.parent.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
    if animate_csv:
        from ..toolpath import read_toolpath

        if out.suffix.lower() != ".gif":
            raise InputError(f"--out {out}: with --animate the output must be a .gif")
        path = read_toolpath(animate_csv, head, tool_length)
        animate_head(head, path.poses, out, fps=fps, max_frames=max_frames, tool_length=tool_length,
                     elev=elev, azim=azim)
        n_bad = int((~path.solved).sum())
        click.echo(f"wrote {out} ({min(max_frames, len(path))} frames of {len(path)} points"
                   + (f"; {n_bad} tool poses not solved" if n_bad else "") + ")")
        return
    if z is None or psi is None or theta is None:
        raise InputError("draw: needs Z PSI THETA (mm, deg, deg), or --animate PATH.csv")
    if out.suffix.lower() not in _FIGURE_SUFFIXES:
        raise InputError(f"--out {out}: must end in one of {', '.join(_FIGURE_SUFFIXES)} (or .gif with --animate)")
    fig = draw_head(head, z, math.radians(psi), math.radians(theta), frames_limb=frames_limb, ellipsoid=ellipsoid,
                    ellipsoid_scale=ellipsoid_scale, tool_length=tool_length, model=model, elev=elev, azim=azim)
    fig.savefig(out, dpi=130)
    plt.close(fig)
    click.echo(f"wrote {out}")


@main_group.command("path")
@click.argument("toolpath_csv", type=click.Path(dir_okay=False), metavar="FILE.csv")
@click.option("--out", "out_path", type=click.Path(file_okay=False), default="path-accuracy", show_default=True,
              metavar="DIR", help="Output directory: path_accuracy.csv, .png and .nc.")
@click.option("--spec-linear", type=float, default=None, callback=_positive("--spec-linear"), metavar="MM",
              help="Flag points whose 99.73 % terminal linear error exceeds this (mm).")
@click.option("--spec-angular", type=float, default=None, callback=_positive("--spec-angular"), metavar="RAD",
              help="Flag points whose 99.73 % terminal angular error exceeds this (rad).")
@click.option("--tool-length", type=float, default=0.0, show_default=True, callback=_nonnegative("--tool-length"),
              metavar="MM", help="Tool length along w: errors are those of the tool tip o' + L w; also converts "
              "a tool-tip CSV (x, y, z, ax, ay, az) to poses.")
@click.option("--model", type=int, default=None, help="Error model (default: the preset's, 4 = all five wrenches).")
@click.option("--error-set", type=click.Choice(["paper68", "minimal61"]), default="paper68", show_default=True)
@click.option("--couple-scale", type=float, default=1.0, show_default=True, callback=_positive("--couple-scale"),
              metavar="MM", help="Weight L of the couple rows (model 4).")
@click.option("--max-condition", type=float, default=1e4, show_default=True, callback=_positive("--max-condition"),
              help="2-norm condition number of J above which a point is flagged near-singular (no numbers).")
@click.option("--progress/--no-progress", default=False, help="Progress bar over chunks of points.")
@head_options
def path_command(toolpath_csv, out_path, spec_linear, spec_angular, tool_length, model, error_set, couple_scale,
                 max_condition, progress, head):
    """Accuracy along a tool path FILE.csv, point by point (analytic).

    FILE.csv has columns z, psi, theta (mm, DEGREES) or x, y, z, ax, ay, az (tool tip in mm and tool
    axis; the head sets the axis and the tip height, external x-y axes the rest).  Writes, per point:
    feasibility and reason, condition number of J, RMS and 99.73 % terminal linear (mm) / angular (rad)
    error, the coupled RMS contribution of each limb, and spec flags.  Masked points (unreachable,
    near-singular) have empty fields and a flag.
    """
    import matplotlib.pyplot as plt

    from ..plots.drawing import plot_path_accuracy
    from ..toolpath import path_accuracy, read_toolpath, write_path_csv

    tool = read_toolpath(toolpath_csv, head, tool_length)
    ds = path_accuracy(head, tool.z, tool.psi, tool.theta, model=model, error_set=error_set,
                       couple_scale=couple_scale, tool_length=tool_length, spec_linear=spec_linear,
                       spec_angular=spec_angular, max_condition=max_condition, solved=tool.solved, progress=progress)
    out = out_dir(out_path)
    csv = write_path_csv(ds, out / "path_accuracy.csv", tool)
    ds.to_netcdf(out / "path_accuracy.nc")
    fig = plot_path_accuracy(ds)
    fig.savefig(out / "path_accuracy.png", dpi=120)
    plt.close(fig)
    n = ds.sizes["point"]
    n_infeasible = int((~ds.feasible).sum())
    n_masked = int((~ds.valid).sum())
    n_lin, n_ang = int(ds.exceeds_linear.sum()), int(ds.exceeds_angular.sum())
    click.echo(f"{n} points of {toolpath_csv} on {head.name}, model {ds.attrs['model']}, at the {ds.attrs['evaluated_at']}")
    click.echo(f"not feasible      {n_infeasible}")
    click.echo(f"no numbers        {n_masked} (unreachable, near-singular or tool pose not solved)")
    if ds.valid.any():
        click.echo(f"RMS linear        {float(ds.rms_linear.min()) * 1000:.3f} .. {float(ds.rms_linear.max()) * 1000:.3f} µm")
        click.echo(f"99.73 % linear    max {float(ds.p9973_linear.max()) * 1000:.3f} µm")
        click.echo(f"RMS angular       {float(ds.rms_angular.min()):.3e} .. {float(ds.rms_angular.max()):.3e} rad")
        click.echo(f"99.73 % angular   max {float(ds.p9973_angular.max()):.3e} rad")
    if spec_linear:
        click.echo(f"over linear spec  {n_lin} (> {spec_linear:g} mm)")
    if spec_angular:
        click.echo(f"over angular spec {n_ang} (> {spec_angular:g} rad)")
    click.echo(f"wrote {csv}, {out / 'path_accuracy.png'}, {out / 'path_accuracy.nc'}")
