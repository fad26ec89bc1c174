"""Inverse and forward kinematics, parasitic motion and feasibility (model.md §1, §2).

The user gives the pose ``(z, psi, theta)``.  The limb constraints fix the rest: each P-R-(U|S)
limb keeps its distal joint centre B_i in the plane through its rail normal to its R axis,
``(B_i - A_i) . n_i = 0``.  For the 2PRU-1PRS head (orientation "yx") these equations are linear
in the parasitic translation and give the closed form ``x = -rb sin(psi) sin(theta)``, ``y = 0``;
a head with a parasitic rotation (orientation "zyx", e.g. 3-PRS) is solved by batched
Gauss-Newton.  The same code serves both.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .chains import build_chain, joint_twists, joint_values, slot_frames
from .errors_base import InputError, PresetError
from .screw import rot_x, rot_y, rot_z

__all__ = [
    "Kinematics",
    "ForwardKinematics",
    "inverse_kinematics",
    "forward_kinematics",
    "platform_rotation",
    "home_height",
    "limb_chains",
    "NO_SOLUTION",
    "STROKE",
    "PASSIVE_LIMIT",
    "NOT_CONVERGED",
    "status_reason",
]

#: bits of :attr:`Kinematics.status`
NO_SOLUTION = 1      # no real IK solution: the link cannot reach (discriminant <= 0)
STROKE = 2           # an actuator outside its stroke
PASSIVE_LIMIT = 4    # a passive joint beyond its limit
NOT_CONVERGED = 8    # the parasitic-motion solve did not converge
_REASONS = {NO_SOLUTION: "unreachable", STROKE: "stroke", PASSIVE_LIMIT: "passive joint limit",
            NOT_CONVERGED: "parasitic solve not converged"}


def status_reason(status):
    """Human-readable reasons of status bitmasks: array of str, "" where feasible."""
    status = np.asarray(status)
    out = np.full(status.shape, "", dtype=object)
    for bit, text in _REASONS.items():
        hit = (status & bit) != 0
        out[hit] = np.where(out[hit] == "", text, out[hit] + ", " + text)
    return out.astype(str)


def platform_rotation(orientation: str, psi, theta, phi=0.0):
    """Platform orientation: ``Rot_y(psi) Rot_x(theta)`` ("yx", model.md §2), with ``Rot_z(phi)``
    in front for "zyx".  Angles in rad, broadcast; returns (..., 3, 3)."""
    r = rot_y(psi) @ rot_x(theta)
    if orientation == "zyx":
        r = rot_z(phi) @ r
    return r


@dataclass(frozen=True)
class Kinematics:
    """Result of :func:`inverse_kinematics`, batch shape S.

    Attributes
    ----------
    z, psi, theta, phi : (S...)       pose, mm and rad (phi: parasitic rotation, 0 for "yx")
    position : (S..., 3)               platform centre o' in {O}, mm (x, y parasitic)
    rotation : (S..., 3, 3)            platform orientation R = [u v w]
    q : (S..., 3)                      actuator displacements along the rails, mm
    A, M, B : (S..., 3, 3)             per limb: base point, R-joint centre, distal joint centre, mm
    link : (S..., 3, 3)                per limb: unit link direction l_i = (B_i - M_i) / a
    discriminant : (S..., 3)           mm^2; > 0 for a real IK solution
    limit_angles : (S..., 3, 3)        per limb: |theta_R|, then |U1|, |U2| (PRU) or the S cone angle
                                       and 0 (PRS), rad -- what the passive limits are checked on
    status : (S...) int                bitmask: NO_SOLUTION, STROKE, PASSIVE_LIMIT, NOT_CONVERGED
    frames : tuple of (S..., n_slots, 4, 4)   slot frames per limb (model.md §4.1), computed on use
    twists : tuple of (S..., n_joints, 6)     unit joint twists (omega; v_o') per limb, on use
    passive : tuple of (S..., n_i)     passive joint displacements from home per limb (rad), on use
    """

    mech: object = field(repr=False)
    z: np.ndarray
    psi: np.ndarray
    theta: np.ndarray
    phi: np.ndarray
    position: np.ndarray
    rotation: np.ndarray
    q: np.ndarray
    A: np.ndarray
    M: np.ndarray
    B: np.ndarray
    link: np.ndarray
    discriminant: np.ndarray
    limit_angles: np.ndarray
    status: np.ndarray

    @property
    def feasible(self) -> np.ndarray:
        """(S...) bool: real solution, inside the stroke and the passive joint limits."""
        return self.status == 0

    @property
    def reason(self) -> np.ndarray:
        """(S...) str: why a pose is infeasible ("" where feasible)."""
        return status_reason(self.status)

    @property
    def shape(self) -> tuple:
        return self.z.shape

    @property
    def pose(self) -> np.ndarray:
        """(S..., 3): (z, psi, theta), mm and rad."""
        return np.stack([self.z, self.psi, self.theta], axis=-1)

    @cached_property
    def frames(self) -> tuple:
        return tuple(
            slot_frames(limb, self.rotation, self.position, self.M[..., k, :], self.B[..., k, :], self.link[..., k, :])
            for k, limb in enumerate(self.mech.limbs))

    @cached_property
    def twists(self) -> tuple:
        return tuple(joint_twists(c, f) for c, f in zip(limb_chains(self.mech), self.frames))

    @cached_property
    def passive(self) -> tuple:
        return tuple(joint_values(c, f)[..., 1:] for c, f in zip(limb_chains(self.mech), self.frames))


def _parasitic(mech, z, psi, theta, iterations=30, tol=1e-12, guess=None):
    """Solve ``(p + R b_i - A_i) . n_i = 0`` for (x, y[, phi]); returns x, y, phi, converged."""
    shape = np.broadcast_shapes(np.shape(z), np.shape(psi), np.shape(theta))
    z, psi, theta = (np.broadcast_to(np.asarray(v, dtype=float), shape) for v in (z, psi, theta))
    n = np.stack([limb.revolute_axis for limb in mech.limbs])       # (3, 3)
    A = np.stack([limb.base_point for limb in mech.limbs])
    b = np.stack([limb.platform_point for limb in mech.limbs])
    with_phi = mech.orientation == "zyx"
    unknowns = np.zeros(shape + (3 if with_phi else 2,))
    if guess is not None and guess.shape == unknowns.shape:
        unknowns = np.array(guess, dtype=float)   # warm start (forward kinematics' Newton steps)
    if not with_phi:
        iterations = 1   # linear in (x, y) for a fixed orientation: one Gauss-Newton step is exact
    for _ in range(iterations):
        phi = unknowns[..., 2] if with_phi else 0.0
        R = platform_rotation(mech.orientation, psi, theta, phi)
        Rb = np.einsum("...ij,kj->...ki", R, b)                       # (S, 3 limbs, 3)
        p = np.stack([unknowns[..., 0], unknowns[..., 1], z], axis=-1)
        residual = np.einsum("...kj,kj->...k", p[..., None, :] + Rb - A, n)
        jac_cols = [np.broadcast_to(n[:, 0], shape + (3,)), np.broadcast_to(n[:, 1], shape + (3,))]
        if with_phi:
            jac_cols.append(np.einsum("...kj,kj->...k", np.cross([0.0, 0.0, 1.0], Rb), n))
        jac = np.stack(jac_cols, axis=-1)                             # (S, 3, n_unknowns)
        jt = np.swapaxes(jac, -1, -2)
        step = np.linalg.solve(jt @ jac, (jt @ residual[..., None]))[..., 0]
        unknowns = unknowns - step
        if np.all(np.abs(step) < tol * (1.0 + np.abs(unknowns))):
            break
    phi = unknowns[..., 2] if with_phi else np.zeros(shape)
    R = platform_rotation(mech.orientation, psi, theta, phi)
    p = np.stack([unknowns[..., 0], unknowns[..., 1], z], axis=-1)
    residual = np.einsum("...kj,kj->...k", p[..., None, :] + np.einsum("...ij,kj->...ki", R, b) - A, n)
    converged = np.all(np.abs(residual) < 1e-9 * (1.0 + mech.ra), axis=-1)
    return z, psi, theta, phi, R, p, converged


def _geometry(mech, z, psi, theta, guess=None):
    """Pose, joint points, actuator values and discriminants, without frames."""
    z, psi, theta, phi, R, p, converged = _parasitic(mech, z, psi, theta, guess=guess)
    A = np.stack([limb.base_point for limb in mech.limbs])
    s = np.stack([limb.rail for limb in mech.limbs])
    b = np.stack([limb.platform_point for limb in mech.limbs])
    B = p[..., None, :] + np.einsum("...ij,kj->...ki", R, b)
    d = B - A
    ds = np.einsum("...kj,kj->...k", d, s)
    disc = ds**2 - np.einsum("...kj,...kj->...k", d, d) + mech.a**2
    # Slider on the base side of B_i (model.md §2); a negative discriminant is flagged, not NaN.
    q = ds - np.sqrt(np.maximum(disc, 0.0))
    M = A + q[..., None] * s
    link = (B - M) / mech.a
    return dict(z=z, psi=psi, theta=theta, phi=phi, position=p, rotation=R, q=q,
                A=np.broadcast_to(A, B.shape), M=M, B=B, link=link, discriminant=disc, converged=converged,
                parasitic=np.concatenate([p[..., :2], phi[..., None]], axis=-1) if mech.orientation == "zyx"
                else p[..., :2])


def home_height(mech) -> float:
    """z_home (mm): psi = theta = 0 with actuator 1 at mid-stroke (spec README).

    Raises PresetError if the links cannot reach the platform at psi = theta = 0.
    """
    target = mech.stroke_mid
    limb = mech.limbs[0]
    horizontal = np.linalg.norm((limb.platform_point - limb.base_point)[:2])
    if mech.a <= horizontal * (1 + 1e-9) and abs(limb.rail[2] - 1.0) < 1e-12:
        raise PresetError(f"geometry.a: link length {mech.a:g} mm cannot reach from the rail to the platform "
                          f"joint (must exceed {horizontal:g} mm)")
    z = target + np.sqrt(max(mech.a**2 - horizontal**2, 1.0))
    for _ in range(50):
        g = _geometry(mech, np.array([z, z + 1e-3]), 0.0, 0.0)
        if np.any(g["discriminant"][:, 0] <= 0):
            raise PresetError(f"geometry.a: link length {mech.a:g} mm cannot reach the platform at psi = theta = 0")
        f0, f1 = g["q"][:, 0] - target
        slope = (f1 - f0) / 1e-3
        if abs(slope) < 1e-9:
            break
        step = f0 / slope
        z -= step
        if abs(step) < 1e-12:
            return float(z)
    g = _geometry(mech, np.array([z]), 0.0, 0.0)
    if abs(g["q"][0, 0] - target) > 1e-8:
        raise PresetError("geometry: no home pose with actuator 1 at mid-stroke (check ra, rb, a, rail_tilt)")
    return float(z)


def limb_chains(mech) -> tuple:
    """The limbs of ``mech`` as chains (built once per head, from its home pose)."""
    cached = mech.__dict__.get("_chains")
    if cached is not None:
        return cached
    g = _geometry(mech, np.array(mech.z_home), 0.0, 0.0)
    chains = tuple(
        build_chain(limb, slot_frames(limb, g["rotation"], g["position"], g["M"][k], g["B"][k], g["link"][k]))
        for k, limb in enumerate(mech.limbs))
    object.__setattr__(mech, "_chains", chains)
    return chains


def _signed_angle(a, b, axis):
    """Signed angle (rad) from unit vectors a to b about the unit ``axis`` (right-hand rule)."""
    return np.arctan2(np.sum(axis * np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


def _limit_angles(mech, g):
    """Passive angles the limits apply to, (S..., n_limbs, 3) rad (model.md §1, §2)."""
    chains = limb_chains(mech)
    out = np.zeros(g["q"].shape + (3,))
    R = g["rotation"]
    for k, (limb, chain) in enumerate(zip(mech.limbs, chains)):
        n = np.broadcast_to(limb.revolute_axis, g["position"].shape)
        link = g["link"][..., k, :]
        link_home = chain.home_frames[2, :3, 0]
        theta_r = _signed_angle(np.broadcast_to(link_home, link.shape), link, n)
        out[..., k, 0] = np.abs(theta_r)
        a_p = np.einsum("...ij,j->...i", R, limb.platform_axis)
        home_rotation = chain.home_frames[-1, :3, :3] @ chain.platform_offset[:3, :3]
        if limb.distal == "U":
            # U1 turns the cross about n relative to the link; U2 the platform about a_p relative to the cross.
            cross = np.cross(a_p, n)
            cross_home = chain.home_frames[3, :3, 0]
            out[..., k, 1] = np.abs(_signed_angle(np.broadcast_to(cross_home, cross.shape), cross, n) - theta_r)
            carried = np.einsum("...ij,j->...i", R, home_rotation.T @ cross_home)
            out[..., k, 2] = np.abs(_signed_angle(cross, carried, a_p))
        else:
            carried = np.einsum("...ij,j->...i", R, home_rotation.T @ link_home)
            out[..., k, 1] = np.arccos(np.clip(np.sum(link * carried, axis=-1), -1.0, 1.0))
    return out


def inverse_kinematics(mech, z, psi, theta) -> Kinematics:
    """Inverse kinematics with parasitic motion and feasibility (model.md §2).

    Parameters
    ----------
    mech : Mechanism
    z : array-like (S...), mm
    psi, theta : array-like (S...), rad    (broadcast together)

    Returns
    -------
    Kinematics
        Slot frames, joint twists and passive joint values are computed on first use.
    """
    for name, v in (("z", z), ("psi", psi), ("theta", theta)):
        if not np.all(np.isfinite(np.asarray(v, dtype=float))):
            raise InputError(f"pose.{name}: must be finite (no NaN or inf)")
    g = _geometry(mech, z, psi, theta)
    limit_angles = _limit_angles(mech, g)
    status = np.where(g["converged"], 0, NOT_CONVERGED)
    status = status | np.where(np.any(g["discriminant"] <= 0.0, axis=-1), NO_SOLUTION, 0)
    lo, hi = mech.stroke
    status = status | np.where(np.any((g["q"] < lo - 1e-9) | (g["q"] > hi + 1e-9), axis=-1), STROKE, 0)
    limits = np.array([[mech.limits_rad["revolute"]] + ([mech.limits_rad["universal"]] * 2 if limb.distal == "U"
                       else [mech.limits_rad["spherical"], np.inf]) for limb in mech.limbs])
    passive_bad = np.any(limit_angles > limits + 1e-12, axis=(-1, -2))
    status = status | np.where(passive_bad, PASSIVE_LIMIT, 0)
    return Kinematics(
        mech=mech, z=g["z"], psi=g["psi"], theta=g["theta"], phi=g["phi"], position=g["position"],
        rotation=g["rotation"], q=g["q"], A=g["A"], M=g["M"], B=g["B"], link=g["link"],
        discriminant=g["discriminant"], limit_angles=limit_angles, status=status.astype(int),
    )


@dataclass(frozen=True)
class ForwardKinematics:
    """Result of :func:`forward_kinematics`, batch shape S.

    z, psi, theta : (S...) mm, rad;  position (S..., 3);  rotation (S..., 3, 3);
    converged : (S...) bool;  residual : (S...) max |q_IK - q| in mm;  iterations : int;
    reason : (S...) str ("" where converged, else why not).
    """

    z: np.ndarray
    psi: np.ndarray
    theta: np.ndarray
    position: np.ndarray
    rotation: np.ndarray
    converged: np.ndarray
    residual: np.ndarray
    iterations: int
    reason: np.ndarray


def _pose_twists(mech, g):
    """Twists (omega; v_o') of the six pose coordinates (x, y, z, phi, psi, theta), (S..., 6, 6) columns."""
    shape = g["z"].shape
    ez, ey, ex = np.eye(3)[2], np.eye(3)[1], np.eye(3)[0]
    rz = rot_z(g["phi"])
    omega_psi = rz @ ey
    omega_theta = rz @ rot_y(g["psi"]) @ ex
    cols = np.zeros(shape + (6, 6))
    cols[..., 3:, 0] = ex
    cols[..., 3:, 1] = ey
    cols[..., 3:, 2] = ez
    cols[..., :3, 3] = ez
    cols[..., :3, 4] = omega_psi
    cols[..., :3, 5] = omega_theta
    return cols


def actuator_jacobian(mech, g):
    """dq / d(z, psi, theta), (S..., 3, 3): mm/mm and mm/rad, parasitic motion included.

    The constraint force rows F_i (force along n_i through B_i) are the derivatives of the limb-plane
    conditions, so the parasitic rates follow from F T_par d_par = -F T_free d_free; the actuation
    rows then give dq_i = A_i . t / (l_i . s_i) (model.md §6 with zero errors).
    """
    p, B, link = g["position"], g["B"], g["link"]
    n = np.stack([limb.revolute_axis for limb in mech.limbs])
    s = np.stack([limb.rail for limb in mech.limbs])
    arm = B - p[..., None, :]
    force_rows = np.concatenate([np.cross(arm, np.broadcast_to(n, arm.shape)), np.broadcast_to(n, arm.shape)], -1)
    actuation_rows = np.concatenate([np.cross(arm, link), link], -1)
    twists = _pose_twists(mech, g)
    par = [0, 1, 3] if mech.orientation == "zyx" else [0, 1]
    free = [2, 4, 5]
    fp = force_rows @ twists[..., par]
    ff = force_rows @ twists[..., free]
    fpt = np.swapaxes(fp, -1, -2)
    rates = -np.linalg.solve(fpt @ fp, fpt @ ff)
    t_free = twists[..., free] + twists[..., par] @ rates
    return (actuation_rows @ t_free) / np.einsum("...kj,kj->...k", link, s)[..., None]


def _actuators(mech, pose, guess=None):
    g = _geometry(mech, pose[..., 0], pose[..., 1], pose[..., 2], guess=guess)
    return g["q"], g["discriminant"], g


def forward_kinematics(mech, q, *, initial=None, tol=1e-11, max_iterations=50) -> ForwardKinematics:
    """Forward kinematics: the pose (z, psi, theta) that gives actuator values q (batched Newton).

    Parameters
    ----------
    q : array-like (S..., 3), mm
    initial : array-like (S..., 3), optional   starting (z, psi, theta); default: home tilt 0
    tol : float   convergence on |q_IK - q|, mm

    Returns
    -------
    ForwardKinematics
        Poses that do not converge (no real assembly, or a singular Jacobian) keep their last
        iterate and are reported in ``converged`` / ``reason``: never silent NaN.
    """
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (3,):
        raise InputError(f"q: must have shape (..., 3), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise InputError("q: must be finite (no NaN or inf)")
    if initial is None:
        pose = np.zeros(q.shape)
        pose[..., 0] = mech.z_home + q.mean(axis=-1) - mech.stroke_mid
    else:
        pose = np.array(np.broadcast_to(initial, q.shape), dtype=float)
    active = np.ones(q.shape[:-1], dtype=bool)
    guess = None
    singular = np.zeros(q.shape[:-1], dtype=bool)
    iterations = 0
    for iterations in range(1, max_iterations + 1):
        f0, disc, g = _actuators(mech, pose, guess)
        guess = g["parasitic"]
        residual = f0 - q
        done = np.max(np.abs(residual), axis=-1) < tol
        active = ~done & ~singular
        if not np.any(active):
            break
        jac = actuator_jacobian(mech, g)
        det = np.linalg.det(jac)
        bad = np.abs(det) < 1e-12
        singular |= bad & active
        safe = np.where(bad[..., None, None], np.eye(3), jac)
        step = np.linalg.solve(safe, residual[..., None])[..., 0]
        # Damp steps that would leave the real-solution region.
        step = np.where(active[..., None] & ~bad[..., None], step, 0.0)
        norm = np.abs(step[..., 1:]).max(axis=-1, keepdims=True)
        step = np.where(norm > 0.2, step * 0.2 / np.maximum(norm, 1e-300), step)
        pose = pose - step
    f0, disc, g = _actuators(mech, pose, guess)
    res = np.max(np.abs(f0 - q), axis=-1)
    converged = (res < max(tol * 10, 1e-9)) & np.all(disc > 0, axis=-1)
    reason = np.where(converged, "", np.where(singular, "singular Jacobian", np.where(
        np.any(disc <= 0, axis=-1), "no real assembly", "not converged")))
    return ForwardKinematics(pose[..., 0], pose[..., 1], pose[..., 2], g["position"], g["rotation"], converged, res,
                             iterations, reason.astype(str))
