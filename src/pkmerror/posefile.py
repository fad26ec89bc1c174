"""Pose tables from CSV files, with one unit rule for every command.

Columns: ``z`` (mm) and the two tilt angles, either ``psi``, ``theta`` or ``psi_deg``,
``theta_deg`` in **degrees** (what a person types), or ``psi_rad``, ``theta_rad`` in radians.
Any other numeric columns a command needs (e.g. measured twists) are read as they are.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors_base import InputError

__all__ = ["read_numeric_csv", "read_poses_csv", "POSE_COLUMNS_HELP"]

POSE_COLUMNS_HELP = "columns z (mm) and psi, theta in deg (or psi_rad, theta_rad in rad)"


def _frame(path, option):
    import pandas as pd

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{option}: no such file {str(path)!r}")
    try:
        frame = pd.read_csv(path)
    except Exception as exc:   # pandas raises many types for a malformed file
        raise InputError(f"{option}: {path} is not a readable CSV ({type(exc).__name__})") from None
    frame.columns = [str(c).strip() for c in frame.columns]
    if len(frame) == 0:
        raise InputError(f"{option}: {path} has no rows")
    return frame


def _numeric(frame, columns, option, path):
    import pandas as pd

    missing = [c for c in columns if c not in frame.columns]
    if missing:
        raise InputError(f"{option}: {path} lacks column(s) {', '.join(missing)} (need {', '.join(columns)})")
    values = frame[list(columns)].apply(pd.to_numeric, errors="coerce").to_numpy(dtype=float)
    bad = ~np.isfinite(values)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise InputError(f"{option}: {path} row {row + 1} column {columns[col]} is not a finite number "
                         f"({int(bad.any(axis=1).sum())} bad row(s))")
    return values


def read_numeric_csv(path, option: str, columns) -> np.ndarray:
    """The named numeric columns of a CSV, (N, len(columns)); one-line InputError otherwise."""
    return _numeric(_frame(path, option), tuple(columns), option, path)


def read_poses_csv(path, option: str, extra=()):
    """Poses (N, 3) as (z mm, psi rad, theta rad), and the ``extra`` columns (N, k) as they are.

    Angles are degrees in ``psi``/``theta`` or ``psi_deg``/``theta_deg``, radians in
    ``psi_rad``/``theta_rad``; giving both kinds is an error.
    """
    frame = _frame(path, option)
    kinds = [kind for kind, names in (("deg", ("psi", "theta")), ("deg", ("psi_deg", "theta_deg")),
                                      ("rad", ("psi_rad", "theta_rad"))) if any(n in frame.columns for n in names)]
    if not kinds:
        raise InputError(f"{option}: {path} lacks the angle columns ({POSE_COLUMNS_HELP})")
    if len(set(kinds)) > 1:
        raise InputError(f"{option}: {path} has angle columns in both deg and rad; keep one kind")
    if "psi_rad" in frame.columns or "theta_rad" in frame.columns:
        names = ("z", "psi_rad", "theta_rad")
    elif "psi_deg" in frame.columns or "theta_deg" in frame.columns:
        names = ("z", "psi_deg", "theta_deg")
    else:
        names = ("z", "psi", "theta")
    values = _numeric(frame, names + tuple(extra), option, path)
    poses = values[:, :3].copy()
    if kinds[0] == "deg":
        poses[:, 1:] = np.radians(poses[:, 1:])
    return poses, values[:, 3:]
