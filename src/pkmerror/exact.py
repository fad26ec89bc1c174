"""The exact nonlinear check (model.md §10): the perturbed closed loop, solved to round-off.

Every limb is the exact perturbed serial chain of :func:`pkmerror.chains.chain_transform`, each
source error in its slot, the actuator at ``q_nominal + dq``.  The constraint directions that a
model omits are released by *virtual screw joints* appended in the limb's platform frame {o'};
their twists are dual to the limb's wrench rows (actuation row, then the limb's constraint rows),
``r_k' . S_k = delta_kk'``, computed at the nominal pose.

One formulation serves every model.  Each limb gets a virtual joint for *every* one of its
constraint wrenches and a free actuator deviation ``d_a``; it then has exactly 6 joint variables
(P-R-U: 1 + 3 passive + 2 virtual, P-R-S: 1 + 4 + 1), so for a trial platform pose X it closes
exactly by a 6x6 Newton solve.  The platform pose is then found from the limbs' virtual values:

* models with a square J (models 1-3, the 3-PRS head's single model): the virtual joints of the
  kept constraint rows and every ``d_a`` must vanish -- 6 equations in the 6 unknowns of X,
  solved by Newton.  This is exactly the released, not over-constrained mechanism of model.md
  §10 (18 unknowns: pose 6, passive 10, virtual 2, and 18 closure equations for the 2PRU-1PRS
  head): a virtual joint with value 0 is no joint, and eliminating each limb's variables by its
  own 6x6 closure leaves the same solution set;
* the over-determined model 4: X minimises ``sum (L v_C)^2 + sum v_F^2 + sum (l.s d_a)^2`` by
  Gauss-Newton, the nonlinear counterpart of ``J^+`` with couple weight L (model.md §7 [A6]).

To first order the result is ``E eps + E_q dq`` of :class:`pkmerror.model.ErrorModel`:
linearising a limb closure gives ``v_c = r_c . (t - G eps)`` and ``(l.s) d_a = A . (t - G eps)
- (l.s) dq``, which are the rows of ``J t = G eps + Q dq``.

The limb Jacobians are analytic (unit joint twists of the perturbed chain at the limb's end
point); the outer Jacobian is the implicit derivative ``d u_k / d X = J_limb,k^-1``.  Newton
iterations are vectorised over poses; the loops run over iterations and limbs only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .chains import chain_transform, joint_values
from .errors import error_columns, offset_labels, source_errors
from .errors_base import InputError, PresetError
from .kinematics import NO_SOLUTION, Kinematics, inverse_kinematics, limb_chains
from .model import OUTPUT_ORDER, ErrorModel, TWIST_LABELS
from .screw import pose_difference, rotation_exp, skew
from .wrenches import actuation_wrenches, constraint_wrenches, limb_wrench_labels

__all__ = ["ExactPlatform", "perturbed_platform", "linearization_check", "screw_exp"]


@dataclass(frozen=True)
class ExactPlatform:
    """Result of :func:`perturbed_platform`, batch shape S (the shape of the poses).

    Attributes
    ----------
    twist : (S..., 6)
        Exact platform pose error ``(dx, dy, dz, da, db, dg)`` of o' in world axes, mm and rad:
        ``dp = p_actual - p_nominal`` and ``dphi = log(R_actual R_nominal^T)``.
    frame : (S..., 4, 4)        the actual platform frame {o'} in {O}, mm.
    converged : (S...) bool     the limbs close and the pose iteration has settled (see ``tol``).
    closure_residual : (S...)   max over limbs of the closure error, ``max(|dphi| (rad), |dp| (mm) / a)``.
    pose_residual : (S...)      the pose equations: max |r| (mm) for square models (0 at the solution);
                                for model 4 the size of the last Gauss-Newton step, mm / a and rad.
    iterations : int            pose iterations used.
    actuator_deviation : (S..., n_limbs)   ``d_a`` (mm): 0 in square models, free in model 4.
    virtual : (S..., n_virtual)            values of the released virtual joints (``virtual_labels``);
                                           ``v_C`` in rad, ``v_F`` in mm.
    virtual_labels : tuple of str          "C1", "F1", ... -- the constraint each virtual joint releases.
    passive : tuple of (S..., n_passive_k) passive joint values from home per limb (rad).
    reason : (S...) str                    "" where converged, else why not.
    """

    twist: np.ndarray
    frame: np.ndarray
    converged: np.ndarray
    closure_residual: np.ndarray
    pose_residual: np.ndarray
    iterations: int
    actuator_deviation: np.ndarray
    virtual: np.ndarray
    virtual_labels: tuple
    passive: tuple
    reason: np.ndarray

    def raise_if_not_converged(self):
        """Raise :class:`InputError` if any pose did not converge (one line, naming the first)."""
        bad = np.flatnonzero(~np.ravel(self.converged))
        if bad.size:
            raise InputError(f"errors: the perturbed closed loop did not converge at {bad.size} pose(s), "
                             f"first flat index {bad[0]} ({np.ravel(self.reason)[bad[0]]}); errors too large?")
        return self


def screw_exp(twist):
    """Exponential of body twists ``(omega; v)`` (..., 6): the screw motion, (..., 4, 4).

    ``omega`` (rad) and ``v`` (mm) are the joint twist times its value; the translation is
    ``V(omega) v`` with ``V = I + (1 - cos a)/a^2 [w]x + (a - sin a)/a^3 [w]x^2``, ``a = |omega|``.
    """
    t = np.asarray(twist, dtype=float)
    w, v = t[..., :3], t[..., 3:]
    angle = np.linalg.norm(w, axis=-1)[..., None, None]
    small = angle < 1e-6
    safe = np.where(small, 1.0, angle)
    # Taylor series near 0 keeps full precision where the closed forms cancel.
    b = np.where(small, 0.5 - angle**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    c = np.where(small, 1.0 / 6.0 - angle**2 / 120.0, (safe - np.sin(safe)) / safe**3)
    k = skew(w)
    V = np.eye(3) + b * k + c * (k @ k)
    out = np.zeros(t.shape[:-1] + (4, 4))
    out[..., :3, :3] = rotation_exp(w)
    out[..., :3, 3] = np.einsum("...ij,...j->...i", V, v)
    out[..., 3, 3] = 1.0
    return out


def _solve(matrix, rhs):
    """Batched ``matrix^-1 rhs`` (N, m, m), (N, m); singular poses get NaN and a flag, not an exception."""
    try:
        return np.linalg.solve(matrix, rhs[..., None])[..., 0], np.zeros(matrix.shape[0], dtype=bool)
    except np.linalg.LinAlgError:
        singular = np.linalg.matrix_rank(matrix) < matrix.shape[-1]
        safe = np.where(singular[:, None, None], np.eye(matrix.shape[-1]), matrix)
        out = np.linalg.solve(safe, rhs[..., None])[..., 0]
        return np.where(singular[:, None], np.nan, out), singular


def _inverse(matrix):
    """Batched inverse (N, m, m); singular poses get NaN and a flag."""
    eye = np.broadcast_to(np.eye(matrix.shape[-1]), matrix.shape)
    cols = [_solve(matrix, eye[..., :, j]) for j in range(matrix.shape[-1])]
    return np.stack([c[0] for c in cols], axis=-1), cols[0][1]


#: largest Newton step, rad (or mm / a): far from the solution, long steps leave the assembly branch
MAX_STEP = 0.1


def _damped(step, inverse_units):
    """Scale each pose's step (N, m) down so that no component exceeds MAX_STEP (rad, mm / a)."""
    size = np.max(np.abs(step) * inverse_units, axis=-1, keepdims=True)
    return step * np.minimum(1.0, MAX_STEP / np.maximum(size, 1e-300))


def _as_poses(poses):
    arr = np.asarray(poses, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != 3:
        raise InputError(f"poses: must have shape (..., 3) of (z mm, psi rad, theta rad), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError("poses: must be finite (no NaN or inf)")
    return arr


def _error_arrays(head, errors, dq, error_set, batch):
    """Source errors (N, n) and actuator offsets (N, n_limbs) from an array or a dict label -> value."""
    labels = source_errors(head, error_set)
    offsets = offset_labels(head)
    n, n_limbs = len(labels), head.n_limbs
    dq_from_dict = None
    if errors is None:
        eps = np.zeros(n)
    elif isinstance(errors, dict):
        known = set(labels) | set(offsets)
        unknown = [k for k in errors if k not in known]
        if unknown:
            raise InputError(f"errors: unknown label(s) {', '.join(map(str, unknown[:5]))} for error set {error_set} "
                             "(see `pkmerror errors`)")
        eps = np.array([errors.get(lbl, 0.0) for lbl in labels], dtype=float)
        if any(lbl in errors for lbl in offsets):
            dq_from_dict = np.array([errors.get(lbl, 0.0) for lbl in offsets], dtype=float)
    else:
        eps = np.asarray(errors, dtype=float)
        if eps.shape[-1:] != (n,):
            raise InputError(f"errors: last dimension must be {n} (the {error_set} labels), got shape {eps.shape}")
    if dq is not None and dq_from_dict is not None:
        raise InputError("dq: given twice (as the dq argument and as dq_ labels in errors)")
    dq = dq_from_dict if dq is None else np.asarray(dq, dtype=float)
    if dq is None:
        dq = np.zeros(n_limbs)
    if dq.shape[-1:] != (n_limbs,):
        raise InputError(f"dq: last dimension must be {n_limbs} (dq_1..dq_{n_limbs}, mm), got shape {dq.shape}")
    for name, arr in (("errors", eps), ("dq", dq)):
        if not np.all(np.isfinite(arr)):
            raise InputError(f"{name}: must be finite (no NaN or inf)")
    try:
        eps = np.broadcast_to(eps, batch + (n,)).reshape(-1, n)
        dq = np.broadcast_to(dq, batch + (n_limbs,)).reshape(-1, n_limbs)
    except ValueError:
        raise InputError(f"errors/dq: batch shape does not broadcast with the poses {batch}") from None
    return eps, dq


class _ClosedLoop:
    """The perturbed mechanism at a flat batch of N poses: data and the two nested solves."""

    def __init__(self, head, kin: Kinematics, eps, dq, model, error_set, couple_scale):
        self.head = head
        self.chains = limb_chains(head)
        self.N = kin.z.shape[0]
        self.length = float(head.a)   # scale of the positional residuals, mm
        # 1 / unit of every limb variable (P joint and F virtual joints in mm, the rest in rad),
        # so that Newton steps can be damped in a unit-consistent way.
        self.inverse_units = []
        for chain, limb in zip(limb_chains(head), head.limbs):
            joints = [1.0 / self.length if j.kind == "P" else 1.0 for j in chain.joints]
            virtual = [1.0 / self.length if lbl.startswith("F") else 1.0 for lbl in limb_wrench_labels(limb)]
            self.inverse_units.append(np.array(joints + virtual))
        self.R0, self.p0 = kin.rotation, kin.position
        rows = head.models[model]
        self.square = head.n_limbs + len(rows) == 6

        # Slot errors of every limb: body twists (omega; v) per slot (chains.chain_transform).
        limb_of, slot_of, comp_of = error_columns(head, error_set)
        self.slot_errors = []
        for k, chain in enumerate(self.chains):
            se = np.zeros((self.N, chain.n_slots, 6))
            cols = np.flatnonzero(limb_of == k)
            se[:, slot_of[cols], comp_of[cols]] = eps[:, cols]
            self.slot_errors.append(se)

        constraint = constraint_wrenches(head, kin)
        actuation = actuation_wrenches(head, kin)
        link_rail = np.einsum("nkj,kj->nk", kin.link, np.stack([lb.rail for lb in head.limbs]))
        self.u0, self.virtual_body = [], []
        # Outer residual: (limb, index into u_k, target (N,), weight (N,)), in the row order of J.
        self.outer = []
        for k, (chain, limb) in enumerate(zip(self.chains, head.limbs)):
            labels = limb_wrench_labels(limb)
            if chain.n_joints + len(labels) != 6:
                raise PresetError(f"limbs[{limb.index}].joints: the exact check needs 6 joint and constraint "
                                  f"variables per limb, {limb.joints} has {chain.n_joints + len(labels)}")
            wrench = np.stack([actuation[:, k]] + [constraint[lbl] for lbl in labels], axis=1)   # (N, 1+m, 6)
            # Twists dual to the limb's rows: W S = I; S_j releases row j (a column of W^+).
            dual = np.swapaxes(wrench, -1, -2) @ np.linalg.inv(wrench @ np.swapaxes(wrench, -1, -2))
            S = dual[:, :, 1:]                                                                # (N, 6, m)
            # Appended in {o'}: body twists of the platform frame (S is at o', world axes).
            Rt = np.swapaxes(self.R0, -1, -2)
            body = np.concatenate([Rt @ S[:, :3], Rt @ S[:, 3:]], axis=1)                     # (N, 6, m)
            self.virtual_body.append(np.swapaxes(body, -1, -2))                               # (N, m, 6)
            nominal = joint_values(chain, kin.frames[k])                                     # (N, n_joints)
            u0 = np.concatenate([nominal, np.zeros((self.N, len(labels)))], axis=1)
            u0[:, 0] += dq[:, k]
            self.u0.append(u0)
            self.outer.append((k, 0, u0[:, 0].copy(), link_rail[:, k]))
        for lbl in rows:
            k = next(i for i, lb in enumerate(head.limbs) if lbl in limb_wrench_labels(lb))
            j = self.chains[k].n_joints + limb_wrench_labels(head.limbs[k]).index(lbl)
            weight = couple_scale if lbl.startswith("C") else 1.0
            self.outer.append((k, j, np.zeros(self.N), np.full(self.N, weight)))
        # Released virtual joints: those whose constraint the model omits (model 4: every one).
        self.released = [(k, self.chains[k].n_joints + i, lbl)
                         for k, lb in enumerate(head.limbs) for i, lbl in enumerate(limb_wrench_labels(lb))
                         if lbl not in rows or not self.square]

    def limb_closure(self, k, u, R, p):
        """Closure of limb k at trial pose (R, p): residual (N, 6) (dphi; dp) and joint twists (N, 6, 6).

        Columns of the twist matrix: the limb's joints (P first) then its virtual joints, each the
        unit twist (omega; v) at the limb's end point, world axes.
        """
        chain = self.chains[k]
        nj = chain.n_joints
        platform, frames = chain_transform(chain, u[:, :nj], self.slot_errors[k], return_frames=True)
        # The frame each joint moves in: slot frame before it times its nominal offset N_k.
        before = frames[:, :-1] @ chain.offsets                                        # (N, nj, 4, 4)
        axes = np.stack([j.axis for j in chain.joints])
        direction = np.einsum("nkij,kj->nki", before[..., :3, :3], axes)
        points = before[..., :3, 3]
        prismatic = np.array([j.kind == "P" for j in chain.joints])[:, None]
        end = platform
        virtual = []
        for j, body in enumerate(np.swapaxes(self.virtual_body[k], 0, 1)):             # body (N, 6)
            rot = end[:, :3, :3]
            virtual.append(((rot @ body[:, :3, None])[..., 0], (rot @ body[:, 3:, None])[..., 0], end[:, :3, 3]))
            end = end @ screw_exp(body * u[:, nj + j, None])
        tip = end[:, :3, 3]
        omega = np.where(prismatic, 0.0, direction)
        v = np.where(prismatic, direction, np.cross(points - tip[:, None], direction))
        columns = [np.concatenate([omega, v], axis=-1)]
        if virtual:
            w = np.stack([x[0] for x in virtual], axis=1)
            v_origin = np.stack([x[1] for x in virtual], axis=1)
            origin = np.stack([x[2] for x in virtual], axis=1)
            # Velocity of the tip point from the twist given at the frame origin where the joint sits.
            columns.append(np.concatenate([w, v_origin + np.cross(w, tip[:, None] - origin)], axis=-1))
        twists = np.swapaxes(np.concatenate(columns, axis=1), -1, -2)                 # (N, 6, 6)
        target = np.zeros((self.N, 4, 4))
        target[:, :3, :3], target[:, :3, 3], target[:, 3, 3] = R, p, 1.0
        return pose_difference(end, target), twists

    @property
    def _pose_inverse_units(self):
        return np.array([1.0, 1.0, 1.0, 1.0 / self.length, 1.0 / self.length, 1.0 / self.length])

    def _size(self, residual):
        return np.maximum(np.abs(residual[..., :3]).max(axis=-1), np.abs(residual[..., 3:]).max(axis=-1) / self.length)

    def solve(self, tol, max_iterations, inner_iterations=30):
        """Nested Newton: every limb closed at the trial pose, then a (Gauss-)Newton step of the pose."""
        N = self.N
        R, p = self.R0.copy(), self.p0.copy()
        u = [x.copy() for x in self.u0]
        failed = np.zeros(N, dtype=bool)
        step_size = np.full(N, np.inf)
        steps = 0
        while True:
            inverses, closure = [], np.zeros(N)
            for k in range(len(self.chains)):
                for inner in range(inner_iterations + 1):
                    residual, twists = self.limb_closure(k, u[k], R, p)
                    size = self._size(residual)
                    if np.all((size < tol) | failed) or inner == inner_iterations:
                        break
                    du, singular = _solve(twists, residual)
                    failed |= singular
                    u[k] = u[k] - np.where(failed[:, None], 0.0, _damped(du, self.inverse_units[k]))
                inverse, singular = _inverse(twists)
                failed |= singular
                inverses.append(inverse)
                closure = np.maximum(closure, size)
            if np.all((step_size < tol) | failed) or steps == max_iterations:
                break
            # Pose equations: weighted actuator deviations and kept virtual values (the rows of J).
            r = self._pose_equations(u)                                                              # (N, m)
            jac = np.stack([w[:, None] * inverses[k][:, j, :] for k, j, _, w in self.outer], axis=1)  # (N, m, 6)
            if self.square:
                step, singular = _solve(jac, r)
            else:
                jt = np.swapaxes(jac, -1, -2)
                step, singular = _solve(jt @ jac, (jt @ r[..., None])[..., 0])
            failed |= singular
            step = -np.where(failed[:, None], 0.0, _damped(step, self._pose_inverse_units))
            R = rotation_exp(step[:, :3]) @ R
            p = p + step[:, 3:]
            # Predictor: keep every limb closed to first order at the new pose (d u_k / d X = J_limb^-1).
            for k in range(len(self.chains)):
                u[k] = u[k] + np.where(failed[:, None], 0.0, (inverses[k] @ step[..., None])[..., 0])
            step_size = self._size(step)
            steps += 1
        frame = np.zeros((N, 4, 4))
        frame[:, :3, :3], frame[:, :3, 3], frame[:, 3, 3] = R, p, 1.0
        pose_residual = np.abs(self._pose_equations(u)).max(axis=1) if self.square else step_size
        return dict(frame=frame, u=u, closure=closure, pose_residual=pose_residual, failed=failed,
                    iterations=steps, last_step=step_size)

    def _pose_equations(self, u):
        return np.stack([w * (u[k][:, j] - target) for k, j, target, w in self.outer], axis=1)


def perturbed_platform(head, poses, errors=None, dq=None, *, model=None, error_set="paper68", couple_scale=1.0,
                       tol=1e-13, max_iterations=50) -> ExactPlatform:
    """Exact platform pose error of the perturbed closed-loop mechanism (model.md §10).

    The nominal pose ``(z, psi, theta)`` fixes the nominal actuator values q by the inverse
    kinematics; the perturbed head (source errors in their slots, actuators at ``q + dq``) is
    then assembled exactly, with the constraints the model omits released (module docstring).

    Parameters
    ----------
    head : Mechanism
    poses : array-like (S..., 3)
        Nominal poses (z mm, psi rad, theta rad); each must have a real IK solution.
    errors : array-like (S..., n) or (n,), or dict label -> value, optional
        Source errors in the order of ``source_errors(head, error_set)`` (mm for dx dy dz, rad for
        da db dg).  A dict may also hold ``dq_1..dq_3``; missing labels are zero.
    dq : array-like (S..., n_limbs) or (n_limbs,), optional
        Actuator zero offsets, mm: the actuators stand at ``q_nominal + dq``.
    model : int, optional
        Key of ``head.models`` (1-4 for the 2PRU-1PRS head); default ``head.default_model``.
    error_set : {"paper68", "minimal61"}
    couple_scale : float
        L, mm: weight of the couple virtual values in model 4's least squares (as in ErrorModel).
    tol : float
        Convergence of the Newton and Gauss-Newton steps and of the limb closures: rad, and
        mm relative to the link length ``head.a``.
    max_iterations : int
        Pose iterations (each with up to 30 Newton steps per limb).

    Returns
    -------
    ExactPlatform
        ``.twist`` (S..., 6) in the E row order (dx dy dz da db dg of o', mm, rad) plus the
        convergence report.  Poses that do not converge keep their last iterate and are flagged
        in ``.converged`` / ``.reason`` (``.raise_if_not_converged()`` to insist).

    Raises
    ------
    InputError
        Bad shapes, unknown labels, non-finite values, or a pose without a real IK solution.

    Examples
    --------
    >>> from pkmerror import load_mechanism
    >>> head = load_mechanism("2pru-1prs")
    >>> out = perturbed_platform(head, [520.0, 0.1, -0.2], {"dx_1_0": 0.01}, model=1)
    >>> out.twist.shape, bool(out.converged)
    ((6,), True)
    """
    model = head.default_model if model is None else model
    if model not in head.models:
        raise InputError(f"model: must be one of {sorted(head.models)} for {head.name}, got {model!r}")
    if not (np.isfinite(couple_scale) and couple_scale > 0):
        raise InputError(f"couple_scale: must be a positive length in mm, got {couple_scale!r}")
    if not (np.isfinite(tol) and tol > 0):
        raise InputError(f"tol: must be a positive number, got {tol!r}")
    if int(max_iterations) < 1:
        raise InputError(f"max_iterations: must be >= 1, got {max_iterations!r}")
    pose_array = _as_poses(poses)
    batch = pose_array.shape[:-1]
    flat = pose_array.reshape(-1, 3)
    eps, dq = _error_arrays(head, errors, dq, error_set, batch)
    kin = inverse_kinematics(head, flat[:, 0], flat[:, 1], flat[:, 2])
    unreachable = np.flatnonzero(kin.status & NO_SOLUTION)
    if unreachable.size:
        i = unreachable[0]
        raise InputError(f"poses: {unreachable.size} pose(s) have no real inverse kinematics, first "
                         f"(z, psi, theta) = ({flat[i, 0]:g} mm, {flat[i, 1]:g} rad, {flat[i, 2]:g} rad)")
    loop = _ClosedLoop(head, kin, eps, dq, model, error_set, float(couple_scale))
    sol = loop.solve(float(tol), int(max_iterations))
    nominal = np.zeros_like(sol["frame"])
    nominal[:, :3, :3], nominal[:, :3, 3], nominal[:, 3, 3] = kin.rotation, kin.position, 1.0
    twist = pose_difference(sol["frame"], nominal)[:, OUTPUT_ORDER]

    finite = np.all(np.isfinite(twist), axis=-1) & np.isfinite(sol["closure"]) & np.isfinite(sol["pose_residual"])
    # Round-off floor: positions of ~|p| mm carry ~1e-16 |p| of noise, hence the margin on tol.
    closed = sol["closure"] < 100 * tol
    settled = sol["last_step"] < 100 * tol
    if loop.square:
        settled &= sol["pose_residual"] < 100 * tol * loop.length
    converged = finite & closed & settled & ~sol["failed"]
    reason = np.where(converged, "", np.where(sol["failed"] | ~finite, "singular limb or pose Jacobian",
                      np.where(~closed, "limb closure not converged", "pose iteration not converged")))

    u = sol["u"]
    deviation = np.stack([u[k][:, 0] - loop.u0[k][:, 0] for k in range(head.n_limbs)], axis=-1)
    virtual = np.stack([u[k][:, j] for k, j, _ in loop.released], axis=-1) if loop.released else np.zeros((loop.N, 0))
    passive = tuple(u[k][:, 1:loop.chains[k].n_joints].reshape(batch + (-1,)) for k in range(head.n_limbs))
    return ExactPlatform(
        twist=twist.reshape(batch + (6,)),
        frame=sol["frame"].reshape(batch + (4, 4)),
        converged=converged.reshape(batch),
        closure_residual=sol["closure"].reshape(batch),
        pose_residual=sol["pose_residual"].reshape(batch),
        iterations=sol["iterations"],
        actuator_deviation=deviation.reshape(batch + (head.n_limbs,)),
        virtual=virtual.reshape(batch + (virtual.shape[-1],)),
        virtual_labels=tuple(lbl for _, _, lbl in loop.released),
        passive=passive,
        reason=reason.reshape(batch).astype(str),
    )


def linearization_check(head, poses, model=None, scales=(1e-3, 1e-4, 1e-5, 1e-6), seed=0, *, error_set="paper68",
                        couple_scale=1.0, unit_errors=None, offsets=True, tol=1e-13, max_iterations=50):
    """Relative deviation of the exact platform error from the first-order model, per scale and pose.

    At each pose a random direction ``eps_hat`` (standard normal per error, times ``unit_errors``:
    1 mm or 1 rad by default) and ``dq_hat`` (standard normal, 1 mm) is drawn; for every scale s
    the exact error ``t`` of ``eps = s eps_hat``, ``dq = s dq_hat`` is compared with
    ``t_lin = E eps + E_q dq``.  Position (mm) and orientation (rad) rows are compared with
    separate norms, so the units never mix::

        deviation_position    = |t_p - t_lin,p| / |t_lin,p|        (rows dx dy dz)
        deviation_orientation = |t_o - t_lin,o| / |t_lin,o|        (rows da db dg)
        deviation             = max of the two

    For a correct model the deviation is proportional to s (the neglected terms are second order).

    Parameters
    ----------
    head : Mechanism
    poses : array-like (P, 3)     nominal (z mm, psi rad, theta rad)
    model : int, optional         default ``head.default_model``
    scales : sequence of float    the factors s
    seed : int                    seeds ``numpy.random.default_rng``: the directions are reproducible
    unit_errors : array-like (n,), optional
        Size of each component of ``eps_hat`` (mm or rad), e.g. ``head.tolerances.vector(labels)``
        for tolerance-shaped errors; default 1 for every error.
    offsets : bool                also perturb the actuator zero offsets (default True)

    Returns
    -------
    xarray.Dataset
        dims (scale, pose): ``deviation``, ``deviation_position``, ``deviation_orientation``
        (dimensionless), ``converged``; coords ``scale``, ``z`` (mm), ``psi``, ``theta`` (rad);
        dims (pose, output): ``linear_unit`` -- ``t_lin`` for s = 1 (mm, rad); attrs: head, model,
        error_set, couple_scale, seed, iterations.
    """
    import xarray as xr

    model = head.default_model if model is None else model
    pose_array = _as_poses(poses).reshape(-1, 3)
    scales = np.atleast_1d(np.asarray(scales, dtype=float))
    if scales.ndim != 1 or not np.all(np.isfinite(scales) & (scales > 0)):
        raise InputError(f"scales: must be positive finite numbers, got {scales!r}")
    labels = source_errors(head, error_set)
    shape = np.ones(len(labels)) if unit_errors is None else np.asarray(unit_errors, dtype=float)
    if shape.shape != (len(labels),) or not np.all(np.isfinite(shape)):
        raise InputError(f"unit_errors: must be {len(labels)} finite numbers (mm, rad), got shape {shape.shape}")
    rng = np.random.default_rng(seed)
    n_poses = pose_array.shape[0]
    eps_hat = rng.standard_normal((n_poses, len(labels))) * shape
    dq_hat = rng.standard_normal((n_poses, head.n_limbs)) * (1.0 if offsets else 0.0)

    em = ErrorModel(head, model=model, error_set=error_set, couple_scale=couple_scale)
    coeffs = em.evaluate(inverse_kinematics(head, pose_array[:, 0], pose_array[:, 1], pose_array[:, 2]))
    if not np.all(coeffs.valid):
        raise InputError(f"poses: {np.count_nonzero(~coeffs.valid)} pose(s) unreachable or singular for model {model}")
    linear = (coeffs.E @ eps_hat[..., None])[..., 0] + (coeffs.Eq @ dq_hat[..., None])[..., 0]   # (P, 6)

    # One batched solve over (scale, pose).
    exact = perturbed_platform(
        head, np.broadcast_to(pose_array, (scales.size, n_poses, 3)), scales[:, None, None] * eps_hat,
        scales[:, None, None] * dq_hat, model=model, error_set=error_set, couple_scale=couple_scale, tol=tol,
        max_iterations=max_iterations)
    predicted = scales[:, None, None] * linear
    gap = exact.twist - predicted
    dev_p = np.linalg.norm(gap[..., :3], axis=-1) / np.linalg.norm(predicted[..., :3], axis=-1)
    dev_o = np.linalg.norm(gap[..., 3:], axis=-1) / np.linalg.norm(predicted[..., 3:], axis=-1)
    dims = ("scale", "pose")
    return xr.Dataset(
        {
            "deviation": (dims, np.maximum(dev_p, dev_o), {"units": "1", "long_name": "max of the position and orientation relative deviations"}),
            "deviation_position": (dims, dev_p, {"units": "1", "long_name": "|dp_exact - dp_linear| / |dp_linear|"}),
            "deviation_orientation": (dims, dev_o, {"units": "1", "long_name": "|dphi_exact - dphi_linear| / |dphi_linear|"}),
            "converged": (dims, exact.converged),
            "linear_unit": (("pose", "output"), linear, {"units": "mm (dx dy dz), rad (da db dg)",
                                                           "long_name": "E eps_hat + E_q dq_hat"}),
        },
        coords={
            "scale": ("scale", scales),
            "pose": ("pose", np.arange(n_poses)),
            "output": ("output", list(TWIST_LABELS)),
            "z": ("pose", pose_array[:, 0], {"units": "mm"}),
            "psi": ("pose", pose_array[:, 1], {"units": "rad"}),
            "theta": ("pose", pose_array[:, 2], {"units": "rad"}),
        },
        attrs={"head": head.name, "preset_hash": head.preset_hash(), "model": int(model), "error_set": error_set,
               "couple_scale": float(couple_scale), "couple_scale_units": "mm", "seed": int(seed),
               "iterations": int(exact.iterations), "offsets": int(bool(offsets)),
               "errors": "eps = scale * N(0, 1) * unit_errors (mm, rad); dq = scale * N(0, 1) mm"},
    )
