"""``pkmerror sweep`` (design sweeps) and ``pkmerror mc`` (resumable, distributed Monte Carlo).

What is an error and what is a result
-------------------------------------
Exit status 2 with one line naming the field: a malformed option, preset, override or tolerance
file; a swept field that does not exist; a ``--resume`` whose settings differ from the
checkpoint's; a pose file that is unreadable or holds NaN / inf; a batch in which *no* pose is
reachable.  A *result*, exit 0: a design point the preset rules reject (recorded in sweep.nc with
its reason), and unreachable, singular or infeasible poses inside a batch (flagged in
montecarlo.nc by ``valid`` / ``feasible`` and ``reason``; their count is printed) -- as
``pkmerror ik`` answers "feasible no: ..." for one pose.
"""

from __future__ import annotations

import time
from pathlib import Path

import click

from ..errors_base import InputError
from .app import finite_float, head_options, load_head, main_group, out_dir


def _executor_spec(workers, scheduler):
    if workers is not None and scheduler is not None:
        raise InputError("--workers and --scheduler: give one of them, not both")
    if workers is None and scheduler is None:
        return None
    return {"workers": workers, "scheduler": scheduler}


def _parse_param(text: str):
    from ..sweep import parse_range

    if "=" not in text:
        raise InputError(f"--param {text}: must be NAME=START:STOP:STEP (or NAME=A,B,C), e.g. ra=280:320:5")
    name, values = text.split("=", 1)
    name = name.strip()
    if not name:
        raise InputError(f"--param {text}: the field name is empty")
    return name, parse_range(values, f"--param {name}")


def _executor_options(func):
    func = click.option("--scheduler", default=None, metavar="ADDRESS",
                        help="Join the Dask cluster at ADDRESS (e.g. tcp://host:8786).")(func)
    func = click.option("--workers", type=click.IntRange(min=1), default=None,
                        help="Start a local Dask cluster of N single-threaded worker processes (loopback only).")(func)
    return func


@main_group.command("sweep")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), metavar="DIR",
              help="Output directory: sweep.nc and figures/sweep.png.")
@click.option("--param", "params", multiple=True, metavar="NAME=START:STOP:STEP",
              help="Preset field to sweep, file units (geometry names, or dotted e.g. limits.revolute); "
                   "STOP included; also NAME=A,B,C. Repeat for a grid.")
@click.option("--tolerance-scale", "tolerance_scale", default=None, metavar="START:STOP:STEP",
              help="Factors on every tolerance (e.g. 0.5:2:0.5).")
@click.option("--samples", type=click.IntRange(min=1), default=None,
              help="Also a Monte-Carlo mean norm per point on --mc-poses poses (default: analytic only).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Monte-Carlo seed.")
@click.option("--mc-poses", type=click.IntRange(min=1), default=64, show_default=True,
              help="Poses of the Monte-Carlo estimate, spread over each workspace.")
@click.option("--model", type=int, default=None, help="Error model of the coupled indices (default: the preset's, 4).")
@click.option("--error-set", type=click.Choice(["paper68", "minimal61"]), default="paper68", show_default=True)
@click.option("--couple-scale", type=float, default=1.0, show_default=True, callback=finite_float("--couple-scale"),
              metavar="MM", help="Weight L (mm) of the couple rows in model 4.")
@click.option("--grid-step", "grid_step_deg", type=click.FloatRange(min=0.1, max=45.0), default=4.0, show_default=True,
              help="Workspace pose grid spacing in psi and theta, deg (the volume does not depend on it).")
@click.option("--rays", type=click.IntRange(min=4), default=72, show_default=True, help="Workspace rays per slice.")
@_executor_options
@click.option("--progress/--no-progress", default=False, show_default=True, help="Progress bar on stderr.")
@click.option("--mechanism", "-m", default="2pru-1prs", show_default=True, metavar="NAME|FILE",
              help="Built-in preset (2pru-1prs, 3prs) or a TOML preset file.")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Fixed override of a preset field at every point, e.g. --set rb=140.")
@click.option("--tolerances", "tolerances_file", type=click.Path(dir_okay=False), default=None,
              help="TOML tolerance file ([tolerances] table) for every point.")
def sweep_command(out, params, tolerance_scale, samples, seed, mc_poses, model, error_set, couple_scale,
                  grid_step_deg, rays, workers, scheduler, progress, mechanism, overrides, tolerances_file):
    """Design sweep: workspace volume, mean terminal errors (analytic, model 4) and rho (Eq. 20)
    over a grid of preset overrides and/or tolerance scalings, optionally on a Dask cluster.

    Writes DIR/sweep.nc (dims = the swept fields) and DIR/figures/sweep.png.  A design point the
    preset rules reject (e.g. a link too short to reach) is recorded with its reason, not fatal.
    """
    from ..checkpoint import atomic_to_netcdf
    from ..sweep import parse_range, plot_sweep, sweep
    from .app import _parse_override

    spec = _executor_spec(workers, scheduler)
    grid = dict(_parse_param(p) for p in params)
    if len(grid) != len(params):
        raise InputError("--param: a field is given twice")
    scales = parse_range(tolerance_scale, "--tolerance-scale") if tolerance_scale is not None else None
    if not grid and scales is None:
        raise InputError("--param: give at least one --param NAME=RANGE or --tolerance-scale RANGE")
    fixed = dict(_parse_override(t) for t in overrides)
    template = load_head(mechanism, overrides, tolerances_file)   # validates the base and the files
    tolerances = template.tolerances if tolerances_file else None
    directory = out_dir(out)
    started = time.perf_counter()
    from ..parallel import using_executor

    with using_executor(spec) as ex:
        where = ex.describe()
        ds = sweep(mechanism, grid, tolerance_scale=scales, samples=samples, seed=seed, executor=ex, progress=progress,
                   overrides=fixed, tolerances=tolerances, model=model, error_set=error_set,
                   couple_scale=couple_scale, workspace={"grid_step_deg": grid_step_deg, "rays": rays},
                   mc_poses=mc_poses)
    seconds = time.perf_counter() - started
    ds.attrs["executor"] = where
    ds.attrs["seconds"] = round(seconds, 3)
    path = atomic_to_netcdf(ds, directory / "sweep.nc")
    figures = directory / "figures"
    figures.mkdir(exist_ok=True)
    plot_sweep(ds).savefig(figures / "sweep.png", dpi=130)
    _print_sweep(ds, seconds, where)
    click.echo(f"wrote       {path}, {figures / 'sweep.png'}")


def _print_sweep(ds, seconds, where):
    import numpy as np

    valid = ds["valid"].values
    swept = [d for d in ds.attrs["swept"].split(",") if d]
    click.echo(f"head        {ds.attrs['mechanism']} (base preset {ds.attrs['base_preset_hash']})")
    dims = ", ".join(f"{d} {ds[d].values.min():g}..{ds[d].values.max():g} ({ds.sizes[d]})" for d in swept)
    if "tolerance_scale" in ds.dims:
        dims += (", " if dims else "") + f"tolerance_scale {ds['tolerance_scale'].values.min():g}.." \
                                         f"{ds['tolerance_scale'].values.max():g} ({ds.sizes['tolerance_scale']})"
    click.echo(f"grid        {dims}; {int(valid.size)} design point(s), {int((~valid).sum())} invalid")
    if (~valid).any():
        first = np.flatnonzero(~valid.reshape(-1))[0]
        click.echo(f"invalid     e.g. {ds['reason'].values.reshape(-1)[first]}")
    if valid.any():
        score = ds["platform_l_mean"]
        if "tolerance_scale" in score.dims:
            score = score.sel(tolerance_scale=1.0, method="nearest")
        values = np.where(valid, score.values, np.inf)
        best = np.unravel_index(int(np.argmin(values)), values.shape)
        at = ", ".join(f"{d} = {ds[d].values[i]:g}" for d, i in zip(swept, best))
        click.echo(f"best        mean platform linear RMS {values[best] * 1e3:.4g} um at {at or 'the base'} "
                   f"(volume {float(ds['workspace_volume'].values[best]):.4g} mm rad^2)")
    click.echo(f"time        {seconds:.1f} s ({where})")


@main_group.command("mc")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), metavar="DIR",
              help="Run directory: manifest.json, parts/ (the checkpoint) and montecarlo.nc.")
@click.option("--resume", is_flag=True, help="Continue the interrupted run in DIR (same settings, any workers).")
@click.option("--samples", type=click.IntRange(min=1), default=100_000, show_default=True,
              help="Monte-Carlo samples per pose.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Monte-Carlo seed.")
@click.option("--poses", "poses_file", type=click.Path(dir_okay=False), default=None,
              help="CSV of poses (columns z [mm], psi, theta [deg]) instead of the workspace grid.")
@click.option("--grid-step", "grid_step_deg", type=click.FloatRange(min=0.1, max=45.0), default=2.0,
              show_default=True, help="Workspace pose grid spacing, deg (without --poses).")
@click.option("--slices", type=click.IntRange(min=1), default=15, show_default=True,
              help="Workspace z slices (without --poses).")
@click.option("--rays", type=click.IntRange(min=4), default=72, show_default=True,
              help="Workspace rays per slice (without --poses).")
@click.option("--model", type=int, default=None, help="Error model of the coupled indices (default: the preset's, 4).")
@click.option("--error-set", type=click.Choice(["paper68", "minimal61"]), default="paper68", show_default=True)
@click.option("--couple-scale", type=float, default=1.0, show_default=True, callback=finite_float("--couple-scale"),
              metavar="MM", help="Weight L (mm) of the couple rows in model 4.")
@click.option("--truncate/--no-truncate", default=None,
              help="Truncate the normal at +- tolerance / 2 (default: the tolerances' setting).")
@click.option("--chunk-poses", type=click.IntRange(min=1), default=None,
              help="Poses per work item (default: the propagation module's; part of the checkpoint layout, "
                   "never the numbers).")
@click.option("--blocks-per-part", type=click.IntRange(min=1), default=None,
              help="Sample blocks of 4096 per work item (default 8; never the numbers).")
@_executor_options
@click.option("--progress/--no-progress", default=False, show_default=True, help="Progress bar on stderr.")
@head_options
def mc_command(out, resume, samples, seed, poses_file, grid_step_deg, slices, rays, model, error_set, couple_scale,
               truncate, chunk_poses, blocks_per_part, workers, scheduler, progress, head):
    """Monte-Carlo propagation indices (the paper's mean norm, Eqs. 17-20), checkpointed as it
    goes and resumable after a kill with the same numbers; serial or on a Dask cluster.

    Writes DIR/montecarlo.nc (the propagation Dataset, plus valid / feasible / reason per pose).
    """
    import numpy as np

    from ..checkpoint import MANIFEST, PARTS, atomic_to_netcdf
    from ..parallel import distributed_propagation, using_executor

    spec = _executor_spec(workers, scheduler)
    directory = Path(out)
    if resume and not (directory / MANIFEST).is_file():
        raise InputError(f"--resume {directory}: nothing to resume (no {MANIFEST}); run without --resume")
    if not resume and (directory / MANIFEST).exists():
        raise InputError(f"--out {directory}: holds a run already ({MANIFEST}); add --resume to continue it "
                         "or choose another directory")
    directory = out_dir(out)
    if poses_file:
        from ..toolpath import read_toolpath

        poses = read_toolpath(poses_file, head).poses
        source = f"{len(poses)} poses from {poses_file}"
    else:
        from ..workspace import reachable_workspace

        poses = reachable_workspace(head, slices=slices, rays=rays, grid_step_deg=grid_step_deg).poses
        source = f"workspace grid, {len(poses)} poses"
    parts_before = len(list((directory / PARTS).glob("chunk-*.npz"))) if resume else 0
    started = time.perf_counter()
    with using_executor(spec) as ex:
        where = ex.describe()
        ds = distributed_propagation(head, poses, samples, seed, ex, directory, resume=resume, model=model,
                                     error_set=error_set, couple_scale=couple_scale, truncate=truncate,
                                     chunk_poses=chunk_poses, blocks_per_part=blocks_per_part, progress=progress)
    seconds = time.perf_counter() - started
    path = atomic_to_netcdf(ds, directory / "montecarlo.nc")
    valid = ds["valid"].values
    click.echo(f"head        {head.name} (preset {head.preset_hash()}); {source}")
    click.echo(f"samples     {samples} per pose, seed {seed}; model {ds.attrs['model']}, {ds.attrs['error_set']}")
    if resume:
        click.echo(f"resumed     {parts_before} chunk part(s) found in {directory / PARTS}")
    if (~valid).any() or (~ds["feasible"].values).any():
        reasons = sorted({r for r in ds["reason"].values if r})
        click.echo(f"flagged     {int((~valid).sum())} pose(s) without an error model (NaN, valid = False), "
                   f"{int((~ds['feasible'].values).sum())} infeasible: {'; '.join(reasons[:3])}")
    click.echo(f"platform    mean norm {float(np.nanmean(ds['platform_l'].values)) * 1e3:.5g} um, "
               f"{float(np.nanmean(ds['platform_a'].values)) * 1e6:.5g} urad (mean over valid poses)")
    click.echo(f"rho         terminal Eq. 20: linear {100 * float(np.nanmean(ds['rho_l_terminal'].values)):.2f} %, "
               f"angular {100 * float(np.nanmean(ds['rho_a_terminal'].values)):.2f} %")
    click.echo(f"time        {seconds:.1f} s ({where})")
    click.echo(f"wrote       {path}")
