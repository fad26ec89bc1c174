"""``pkmerror analyze``: the whole study of a head in one command, written to a report folder."""

from __future__ import annotations

import importlib.util

import click

from ..errors_base import InputError
from .app import finite_float, head_options, main_group, out_dir


def _int_at_least(name, minimum=1):
    def check(ctx, param, value):
        if value is not None and value < minimum:
            raise click.BadParameter(f"must be an integer >= {minimum}, got {value}", param_hint=name)
        return value

    return check


def _positive_float(name):
    finite = finite_float(name)

    def check(ctx, param, value):
        value = finite(ctx, param, value)
        if value is not None and value <= 0:
            raise click.BadParameter(f"must be a positive length in mm, got {value}", param_hint=name)
        return value

    return check


def _allocation_spec(ctx, param, value):
    if value is None:
        return None
    from ..synthesis import allocation_spec

    try:
        return allocation_spec(value, "--allocate")
    except InputError as exc:
        raise click.BadParameter(str(exc).split(": ", 1)[1], param_hint="--allocate") from None


@main_group.command("analyze")
@head_options
@click.option("--out", "out", default="pkmerror-report", show_default=True, metavar="DIR",
              help="Report folder: results.nc, report.html, figures/, tables/, run.json.")
@click.option("--samples", default=100_000, show_default=True, type=int, callback=_int_at_least("--samples"),
              help="Monte-Carlo samples per pose (the paper's 10^5).")
@click.option("--seed", default=0, show_default=True, type=int, callback=_int_at_least("--seed", 0),
              help="Seed of the Monte-Carlo sampler (deterministic).")
@click.option("--mc-poses", default=64, show_default=True, type=int, callback=_int_at_least("--mc-poses", 0),
              help="Workspace poses that get the Monte-Carlo check (spread over the workspace; "
                   "0 = none). The analytic (exact RMS) indices cover every pose.")
@click.option("--method", type=click.Choice(["both", "analytic", "montecarlo"]), default="both", show_default=True,
              help="Propagation: exact RMS everywhere, Monte Carlo on --mc-poses, or both.")
@click.option("--error-set", type=click.Choice(["paper68", "minimal61"]), default="paper68", show_default=True)
@click.option("--couple-scale", default=1.0, show_default=True, type=float, callback=_positive_float("--couple-scale"),
              metavar="MM", help="Weight L (mm) of the couple rows in model 4's generalized inverse.")
@click.option("--section", "sections", multiple=True, metavar="NAME",
              help="Optional report section (e.g. allocate, sobol) when its module is installed.")
@click.option("--allocate", "allocate", default=None, metavar="LINEAR_MM,ANGULAR_RAD", callback=_allocation_spec,
              help="Add the tolerance-allocation section for this RMS spec at every pose, e.g. --allocate 0.01,1e-4 "
                   "(mm, rad).")
@click.option("--sobol", is_flag=True, help="Add the Sobol global-sensitivity section (same as --section sobol): "
                                            "every output, per error, limb and kind, on 20 spread poses.")
@click.option("--sobol-samples", type=int, default=None, metavar="N", callback=_int_at_least("--sobol-samples", 64),
              help="N of Saltelli's scheme of the Sobol section, a power of two (default 1024: about 2 s).")
@click.option("--workers", type=int, default=None, callback=_int_at_least("--workers"),
              help="Run the Monte Carlo on a local Dask cluster of N worker processes (same numbers).")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Run the Monte Carlo on the Dask cluster at ADDRESS, e.g. tcp://host:8786 (same numbers).")
@click.option("--no-progress", is_flag=True, help="No progress bars.")
def analyze_command(head, out, samples, seed, mc_poses, method, error_set, couple_scale, sections, allocate, sobol,
                    sobol_samples, workers, scheduler, no_progress):
    """The paper's whole analysis of a head: workspace, error models 1-4, sensitivity and
    identifiability, error propagation (exact RMS on every pose, Monte Carlo on a spread subset),
    tables and figures, written to DIR with a self-contained report.html."""
    from ..study import Study, summary_text

    if workers is not None and scheduler is not None:
        raise InputError("--workers and --scheduler: give one of them, not both")
    executor = None
    if workers is not None or scheduler is not None:
        if importlib.util.find_spec("pkmerror.parallel") is None:
            raise InputError("--workers/--scheduler: parallel execution is not available yet (no pkmerror.parallel); "
                             "run without them")
        executor = {"workers": workers, "scheduler": scheduler}
    # (name, params) items: the hook's way to give a section its parameters (Study.run(sections=...)).
    wanted = {name: {} for name in sections}
    if allocate is not None:
        wanted["allocate"] = {"linear_rms_mm": allocate[0], "angular_rms_rad": allocate[1]}
    if sobol:
        wanted.setdefault("sobol", {})
    if sobol_samples is not None:
        if "sobol" not in wanted:
            raise InputError("--sobol-samples: needs --sobol")
        wanted["sobol"] = {"samples": sobol_samples}
    wanted = tuple(wanted.items())
    folder = out_dir(out)
    study = Study(head, error_set=error_set, couple_scale=couple_scale)
    if executor is None:
        result = study.run(samples=samples, seed=seed, method=method, mc_poses=mc_poses, progress=not no_progress,
                           out=folder, sections=wanted)
    else:
        from ..parallel import using_executor

        # One cluster for the whole run (the Monte Carlo and any section that takes it), closed at the end.
        with using_executor(executor) as ex:
            click.echo(f"executor: {ex.describe()}", err=True)
            result = study.run(samples=samples, seed=seed, method=method, mc_poses=mc_poses,
                               progress=not no_progress, out=folder, sections=wanted,
                               executor=ex)
    click.echo(summary_text(result, study.timings))
    click.echo(f"report: {folder / 'report.html'}")
