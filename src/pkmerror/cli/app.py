"""The ``pkmerror`` command group, shared options and the exit-status contract.

Exit status 0 on success, 2 on bad input with one line on stderr naming the field and what is
allowed (never a traceback), 130 when interrupted.  Angles typed on the command line are degrees.
"""

from __future__ import annotations

import functools
import math
import sys
import tomllib
from pathlib import Path

import click

from ..errors_base import InputError, PkmError, PresetError

ANGLE_HELP = "deg"


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(package_name="pkmerror")
def main_group():
    """pkmerror: geometric accuracy design of parallel kinematic machines.

    Units: lengths in mm; angles typed here in degrees, stored and reported in rad.
    """


def _parse_override(text: str):
    if "=" not in text:
        raise InputError(f"--set {text}: must be KEY=VALUE, e.g. ra=320 or limits.revolute=40")
    key, value = text.split("=", 1)
    try:
        parsed = tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        raise InputError(f"--set {key}: value {value!r} is not a TOML number, string, list or boolean") from None
    return key.strip(), parsed


def load_head(mechanism: str, overrides=(), tolerances_file=None):
    """The head named on the command line, with ``--set`` overrides and a tolerance file."""
    from ..mechanism import load_mechanism

    head = load_mechanism(mechanism, **dict(_parse_override(t) for t in overrides))
    if tolerances_file:
        from ..tolerances_io import load_tolerances

        head = head.with_tolerances(load_tolerances(tolerances_file, head))
    return head


def head_options(func):
    """``--mechanism``, ``--set`` and ``--tolerances``; passes ``head`` to the command."""

    @click.option("--mechanism", "-m", default="2pru-1prs", show_default=True, metavar="NAME|FILE",
                  help="Built-in preset (2pru-1prs, 3prs) or a TOML preset file.")
    @click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
                  help="Override a preset field, e.g. --set ra=320 --set limits.revolute=40 (file units).")
    @click.option("--tolerances", "tolerances_file", type=click.Path(dir_okay=False), default=None,
                  help="TOML tolerance file ([tolerances] table, same fields as the preset's).")
    @functools.wraps(func)
    def wrapper(*args, mechanism, overrides, tolerances_file, **kwargs):
        return func(*args, head=load_head(mechanism, overrides, tolerances_file), **kwargs)

    return wrapper


def finite_float(name):
    """A click callback rejecting NaN and inf."""

    def check(ctx, param, value):
        if value is not None and not math.isfinite(value):
            raise click.BadParameter(f"must be finite, got {value}", param_hint=name)
        return value

    return check


def out_dir(path) -> Path:
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--out {out}: cannot create the directory ({exc.strerror or exc})") from None
    return out


def run(argv=None) -> int:
    """Entry point: run the group and map errors to one line and exit status 2."""
    try:
        main_group.main(args=argv, prog_name="pkmerror", standalone_mode=False)
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except click.exceptions.Abort:
        click.echo("pkmerror: interrupted", err=True)
        return 130
    except KeyboardInterrupt:
        click.echo("pkmerror: interrupted", err=True)
        return 130
    except click.ClickException as exc:
        message = " ".join(exc.format_message().split())
        click.echo(f"pkmerror: error: {message}", err=True)
        return 2 if isinstance(exc, click.UsageError) else exc.exit_code
    except (PresetError, InputError) as exc:
        click.echo(f"pkmerror: error: {' '.join(str(exc).split())}", err=True)
        return 2
    except PkmError as exc:
        click.echo(f"pkmerror: error: {' '.join(str(exc).split())}", err=True)
        return 2
    except BrokenPipeError:
        return 0
    except OSError as exc:
        # A file the user named cannot be read or written: one line, not a traceback.
        where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        click.echo(f"pkmerror: error:{where} {exc.strerror or exc}", err=True)
        return 2
    return 0


def main():  # console script
    sys.exit(run())
