"""``pkmerror allocate`` (tolerance allocation) and ``pkmerror calibrate`` (kinematic calibration)."""

from __future__ import annotations

from dataclasses import asdict

import click

from ..errors_base import InputError
from ..posefile import read_poses_csv
from .app import finite_float, head_options, main_group, out_dir

MEASUREMENT_COLUMNS = ("z", "psi", "theta", "dx", "dy", "dz", "da", "db", "dg")


def _part_groups(head):
    """One tolerance per part: the position errors of a slot frame, its orientation errors, each dq."""
    from ..errors import error_table

    groups = {}
    for e in error_table(head, "paper68"):
        groups.setdefault(f"limb{e.limb}_{e.slot_name}_{e.slot}_{e.unit}", []).append(e.label)
    return groups


@main_group.command("allocate")
@click.option("--linear-rms", "linear_rms", type=float, required=True, callback=finite_float("--linear-rms"),
              metavar="MM", help="Spec: RMS linear error of o' at every pose, mm.")
@click.option("--angular-rms", "angular_rms", type=float, required=True, callback=finite_float("--angular-rms"),
              metavar="RAD", help="Spec: RMS angular error of the platform at every pose, rad.")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), help="Output directory.")
@click.option("--poses", "poses_file", type=click.Path(dir_okay=False), default=None,
              help="Task poses CSV with columns z (mm), psi, theta (deg) -- or psi_rad, theta_rad; default the reachable "
                   "workspace.")
@click.option("--group-by", type=click.Choice(["none", "part"]), default="none", show_default=True,
              help="part: one tolerance per slot frame and unit (position / orientation of each part).")
@click.option("--max-factor", type=float, default=100.0, show_default=True, callback=finite_float("--max-factor"),
              help="Each tolerance stays within [1/max-factor, max-factor] x its preset value.")
@click.option("--samples", type=click.IntRange(min=100), default=20_000, show_default=True,
              help="Monte-Carlo heads for the first-order check.")
@click.option("--exact-heads", type=click.IntRange(min=0), default=100, show_default=True,
              help="Heads for the exact perturbed-mechanism check (0 skips it).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--progress/--no-progress", default=False, help="Progress bar.")
@head_options
def allocate_command(linear_rms, angular_rms, out, poses_file, group_by, max_factor, samples, exact_heads, seed,
                     progress, head):
    """Tolerances of least cost sum(1/t) meeting an RMS spec (model 4) at every pose.

    Writes allocation.csv (allocated beside preset and uniform scaling), binding.csv,
    tolerances.toml (usable with --tolerances), check.csv (Monte Carlo and exact heads),
    allocation.nc and summary.txt into OUT.
    """
    import numpy as np
    import pandas as pd

    from ..synthesis import allocate_tolerances, check_allocation

    if linear_rms <= 0 or angular_rms <= 0:
        raise InputError("--linear-rms / --angular-rms: must be > 0 (mm, rad)")
    if max_factor < 1:
        raise InputError(f"--max-factor: must be >= 1, got {max_factor}")
    directory = out_dir(out)
    poses = read_poses_csv(poses_file, "--poses")[0] if poses_file else None
    groups = _part_groups(head) if group_by == "part" else None
    alloc = allocate_tolerances(head, linear_rms, angular_rms, poses=poses, groups=groups,
                                factor_bounds=(1.0 / max_factor, max_factor), progress=progress)
    ds = alloc.to_dataset()
    table = pd.DataFrame({"label": ds.error.values, "unit": ds.unit.values, "group": ds.group.values,
                          "preset": ds.preset.values, "uniform": ds.uniform.values,
                          "allocated": ds.allocated.values, "ratio": ds.ratio.values, "bound": ds.bound.values})
    table.to_csv(directory / "allocation.csv", index=False)
    pd.DataFrame([asdict(b) for b in alloc.binding]).to_csv(directory / "binding.csv", index=False)
    check = check_allocation(head, alloc, samples=samples, exact_heads=exact_heads, seed=seed)
    check.to_dataframe().to_csv(directory / "check.csv")
    ds.to_netcdf(directory / "allocation.nc")
    (directory / "tolerances.toml").write_text(_tolerance_file(head, alloc))
    lines = [
        f"head {head.name}: spec RMS linear {linear_rms:g} mm, angular {angular_rms:g} rad at {len(alloc.poses)} poses",
        f"cost sum(c/t): allocated {alloc.cost:.6g}, cheapest uniform scaling {alloc.uniform_cost:.6g} "
        f"(factor {alloc.uniform_factor:.4g}), preset {alloc.preset_cost:.6g}; saving vs uniform {alloc.saving:.1%}",
        f"max RMS over the poses: linear {alloc.rms_linear.max():.6g} mm, angular {alloc.rms_angular.max():.6g} rad",
        "binding constraints:",
        *[f"  {b.quantity:8s} pose {b.pose_index} (z {b.z:.2f} mm, psi {np.degrees(b.psi):.1f} deg, theta "
          f"{np.degrees(b.theta):.1f} deg) multiplier {b.multiplier:.3g}" for b in alloc.binding],
        f"at the factor bounds: {', '.join(f'{k} ({v})' for k, v in alloc.at_bounds.items()) or 'none'}",
        f"Monte Carlo ({samples} heads): max RMS / spec linear "
        f"{float((check.rms_mc_linear / linear_rms).max()):.4f}, angular {float((check.rms_mc_angular / angular_rms).max()):.4f}",
    ]
    if exact_heads:
        lines.append(f"exact mechanism ({exact_heads} heads): max RMS / spec linear "
                     f"{float((check.rms_exact_linear / linear_rms).max()):.4f}, angular "
                     f"{float((check.rms_exact_angular / angular_rms).max()):.4f}; heads within spec at every checked "
                     f"pose {check.attrs['exact_heads_within_everywhere']:.1%}; max |exact - linear| / |linear| "
                     f"{check.attrs['exact_vs_linear_max_relative']:.3g}")
    (directory / "summary.txt").write_text("\n".join(lines) + "\n")
    click.echo("\n".join(lines))
    click.echo(f"wrote {directory}")


def _tolerance_file(head, alloc) -> str:
    """A tolerance file (tolerances_io schema) with every allocated value, angles in rad."""
    import tomli_w

    base = head.tolerances
    doc = {"units": {"tolerance_angle": "rad"},
           "tolerances": {"position": base.position_mm, "orientation": base.orientation_rad,
                          "actuator_offset": base.actuator_offset_mm, "passive_joint": base.passive_joint_rad,
                          "truncate": base.truncate, "errors": dict(alloc.tolerances)}}
    return (f"# Allocated tolerances for {head.name} (pkmerror allocate): RMS linear {alloc.linear_rms_mm:g} mm, "
            f"angular {alloc.angular_rms_rad:g} rad.\n# Full widths; sigma = tolerance / 6. mm and rad.\n"
            + tomli_w.dumps(doc))


@main_group.command("calibrate")
@click.argument("measurements", type=click.Path(dir_okay=False))
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), help="Output directory.")
@click.option("--noise-mm", type=float, default=0.002, show_default=True, callback=finite_float("--noise-mm"),
              help="Std of the measured dx dy dz, mm (weights = 1/std).")
@click.option("--noise-rad", type=float, default=5e-6, show_default=True, callback=finite_float("--noise-rad"),
              help="Std of the measured da db dg, rad.")
@click.option("--holdout", type=click.FloatRange(0.0, 0.9), default=0.25, show_default=True,
              help="Fraction of the rows (every k-th) held out for validation.")
@click.option("--method", type=click.Choice(["exact", "linear"]), default="exact", show_default=True,
              help="exact: nonlinear least squares on the exact perturbed mechanism after the first-order fit.")
@click.option("--snr-floor", type=float, default=1.0, show_default=True, callback=finite_float("--snr-floor"),
              help="Identify a combination only if its estimate std is below tolerance/6 divided by this.")
@head_options
def calibrate_command(measurements, out, noise_mm, noise_rad, holdout, method, snr_floor, head):
    """Identify the source errors from measured platform error twists (model 4).

    MEASUREMENTS.csv has columns z (mm), psi, theta (deg; or psi_rad, theta_rad in rad), and the measured
    platform error twist dx, dy, dz (mm), da, db, dg (rad) of o'.  Writes identified_errors.csv,
    calibration.toml (the identified errors; [calibration] schema), calibrated_head.toml (the
    preset the errors belong to), residuals.csv, identifiability.txt, calibration.nc and
    summary.txt into OUT.
    """
    import numpy as np
    import pandas as pd

    from ..calibration import calibrate, calibration_toml
    from ..model import TWIST_LABELS

    if noise_mm <= 0 or noise_rad <= 0:
        raise InputError("--noise-mm / --noise-rad: must be > 0")
    if snr_floor < 0:
        raise InputError(f"--snr-floor: must be >= 0, got {snr_floor}")
    poses, measured = read_poses_csv(measurements, "MEASUREMENTS", extra=MEASUREMENT_COLUMNS[3:])
    n = len(poses)
    held = np.zeros(n, dtype=bool)
    if holdout > 0 and n >= 2:
        step = max(2, int(round(1.0 / holdout)))
        held[step - 1::step] = True
    noise = np.array([noise_mm] * 3 + [noise_rad] * 3)
    directory = out_dir(out)
    cal = calibrate(head, poses[~held], measured[~held], weights=1.0 / noise, method=method, snr_floor=snr_floor)
    ident = cal.identifiability
    std = dict(zip(ident.base, cal.base_std))
    rows = []
    for lbl in ident.labels:
        status = ("base" if lbl in ident.base else "unobservable" if lbl in ident.unobservable
                  else "weak" if lbl in ident.weak else "merged")
        merged = " ".join(f"{c:+.6g}*{b}" for b, c in ident.merged.get(lbl, {}).items())
        rows.append({"label": lbl, "unit": "rad" if lbl[:2] in ("da", "db", "dg") else "mm", "status": status,
                     "value": cal.errors[lbl], "std": std.get(lbl, float("nan")), "acts_as": merged})
    pd.DataFrame(rows).to_csv(directory / "identified_errors.csv", index=False)
    (directory / "calibration.toml").write_text(calibration_toml(cal))
    (directory / "calibrated_head.toml").write_text(
        f"# The preset of the calibrated head (hash {head.preset_hash()}); its identified errors are in\n"
        "# calibration.toml (the preset schema has no section for source errors).\n" + head.preset_toml())
    residuals = {"component": list(TWIST_LABELS), "unit": ["mm"] * 3 + ["rad"] * 3, "noise": noise,
                 "fit_rms_before": cal.residual_before, "fit_rms_after": cal.residual_after}
    if held.any():
        check = cal.validate(poses[held], measured[held])
        residuals["holdout_rms_before"] = check.rms_before.values
        residuals["holdout_rms_after"] = check.rms_after.values
    table = pd.DataFrame(residuals)
    table.to_csv(directory / "residuals.csv", index=False)
    cal.to_dataset().to_netcdf(directory / "calibration.nc")
    (directory / "identifiability.txt").write_text("\n".join(
        [f"{len(ident.base)} base parameters of {len(ident.labels)}: {', '.join(ident.base)}"] + ident.explain()) + "\n")
    obs = ", ".join(f"{k} {v:.4g}" for k, v in ident.observability.items())
    lines = [f"head {head.name}: {n} measurements, {int((~held).sum())} used, {int(held.sum())} held out; method {method}",
             f"base parameters {ident.rank} of {len(ident.labels)} ({len(ident.merged)} merged, {len(ident.weak)} weak, "
             f"{len(ident.unobservable)} unobservable); {obs}"]
    for _, r in table.iterrows():
        line = f"  {r.component}: noise {r.noise:.3g} {r.unit}; fit RMS {r.fit_rms_before:.4g} -> {r.fit_rms_after:.4g}"
        if "holdout_rms_after" in table:
            line += f"; held-out RMS {r.holdout_rms_before:.4g} -> {r.holdout_rms_after:.4g}"
        lines.append(line)
    (directory / "summary.txt").write_text("\n".join(lines) + "\n")
    click.echo("\n".join(lines))
    click.echo(f"wrote {directory}")
