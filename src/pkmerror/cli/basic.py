"""``pkmerror ik`` and ``pkmerror errors``."""

from __future__ import annotations

import math

import click

from .app import finite_float, head_options, main_group


@main_group.command("ik", context_settings={"ignore_unknown_options": True})
@click.argument("z", type=float, callback=finite_float("Z"))
@click.argument("psi", type=float, callback=finite_float("PSI"))
@click.argument("theta", type=float, callback=finite_float("THETA"))
@head_options
def ik_command(z, psi, theta, head):
    """Inverse kinematics at pose Z (mm), PSI, THETA (deg): actuators, o', feasibility."""
    k = head.inverse_kinematics(z, math.radians(psi), math.radians(theta))
    click.echo(f"head        {head.name}")
    click.echo(f"pose        z = {z:.6f} mm, psi = {psi:.6f} deg, theta = {theta:.6f} deg")
    for i in range(head.n_limbs):
        click.echo(f"q_{i + 1}         {k.q[i]:.6f} mm")
    p = k.position
    click.echo(f"o'          ({p[0]:.6f}, {p[1]:.6f}, {p[2]:.6f}) mm")
    if head.orientation == "zyx":
        click.echo(f"phi         {math.degrees(float(k.phi)):.6f} deg (parasitic)")
    click.echo(f"feasible    {'yes' if bool(k.feasible) else 'no: ' + str(k.reason)}")


@main_group.command("errors")
@click.option("--error-set", type=click.Choice(["paper68", "minimal61"]), default="paper68", show_default=True)
@click.option("--csv", "as_csv", is_flag=True, help="Write CSV instead of an aligned table.")
@head_options
def errors_command(error_set, as_csv, head):
    """The numbered list of source errors with unit, kind and meaning."""
    from ..errors import error_table

    table = error_table(head, error_set)
    if as_csv:
        click.echo("number,label,display,unit,kind,limb,slot,slot_name,meaning")
        for e in table:
            click.echo(f'{e.number},{e.label},{e.display},{e.unit},{e.kind},{e.limb},{e.slot},{e.slot_name},"{e.meaning}"')
        return
    click.echo(f"{len(table)} source errors of {head.name} (rule set {error_set}); units mm (dx dy dz) and rad (da db dg)")
    for e in table:
        click.echo(f"{e.number:3d}  {e.label:8s} {e.display:8s} {e.unit:3s}  limb {e.limb} slot {e.slot} "
                   f"({e.slot_name}): {e.meaning}")
