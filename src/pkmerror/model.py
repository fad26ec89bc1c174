"""The geometric error model: assembly ``J t = G eps + Q dq`` and the four models (Eqs. 9-14).

For a wrench row r of limb k, ``r . t_k = r . G_k eps_k`` for a constraint row and
``r . t_k = r . G_k eps_k + (l_k . s_k) dq_k`` for the actuation row (model.md §6): the passive
joint errors are annihilated because each row is reciprocal to the limb's passive twists.
Stacking the three actuation rows and the constraint rows of a model gives (model.md §7)

* models 1-3 (three constraint rows, J square):  ``E = J^-1 G``,     ``E_q = J^-1 Q``;
* model 4 (all five, J 8x6):                      ``E = J^+ G = (J^T J)^-1 J^T G``.

Model 4's generalized inverse is not unit-invariant: force rows are lengths (mm), couple rows
dimensionless.  ``couple_scale = L`` (mm) multiplies the couple rows of the whole equation (J, G, Q);
L = 1 mm is the spec default [A6].

Outputs: rows ``(dx, dy, dz, da, db, dg)`` of o' in world axes (mm, rad), columns in the order of
:func:`pkmerror.errors.source_errors`.
"""

from __future__ import annotations

import os
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from .errors import error_columns, error_table, offset_labels, source_errors
from .errors_base import InputError
from .kinematics import Kinematics, NO_SOLUTION, inverse_kinematics
from .wrenches import actuation_wrenches, constraint_wrenches, wrench_labels

__all__ = ["ErrorModel", "ModelCoefficients", "assemble_rows", "TWIST_LABELS", "OUTPUT_ORDER"]

#: output row labels and their index in an internal (omega; v) twist
TWIST_LABELS = ("dx", "dy", "dz", "da", "db", "dg")
OUTPUT_ORDER = np.array([3, 4, 5, 0, 1, 2])


def assemble_rows(mech, kin: Kinematics, rows, couple_scale: float = 1.0):
    """Stack ``J = [A1; A2; A3; rows]`` (S..., 3 + len(rows), 6), couple rows times ``couple_scale``."""
    constraint = constraint_wrenches(mech, kin)
    actuation = actuation_wrenches(mech, kin)
    stacked = [actuation[..., k, :] for k in range(mech.n_limbs)]
    for label in rows:
        w = constraint[label]
        stacked.append(w * couple_scale if label.startswith("C") else w)
    return np.stack(stacked, axis=-2)


@dataclass(frozen=True)
class ModelCoefficients:
    """E, E_q and the health of every pose.

    E : (S..., 6, n)  error coefficients; Eq : (S..., 6, n_limbs) offset coefficients;
    condition : (S...) 2-norm condition number of the (weighted) J;
    valid : (S...) bool, False where the IK has no real solution or J is singular (E is NaN there).
    """

    E: np.ndarray
    Eq: np.ndarray
    condition: np.ndarray
    valid: np.ndarray


class ErrorModel:
    """One of the error models of a head, batched over poses.

    Parameters
    ----------
    mech : Mechanism
    model : int, optional
        A key of the preset's ``[models]`` (1-4 for the 2PRU-1PRS head); default the preset's default.
    error_set : {"paper68", "minimal61"}
    couple_scale : float
        L, mm: weight of the couple rows (model 4 only matters; models 1-3 are invariant to it).
    singular_condition : float
        Poses whose J has a larger condition number are flagged invalid.

    Examples
    --------
    >>> em = ErrorModel(load_mechanism("2pru-1prs"), model=4)
    >>> E = em.error_coefficients(520.0, 0.1, -0.2)     # (6, 68)
    """

    def __init__(self, mech, model: int | None = None, error_set: str = "paper68", couple_scale: float = 1.0,
                 singular_condition: float = 1e10):
        model = mech.default_model if model is None else model
        if model not in mech.models:
            raise InputError(f"model: must be one of {sorted(mech.models)} for {mech.name}, got {model!r}")
        if not (np.isfinite(couple_scale) and couple_scale > 0):
            raise InputError(f"couple_scale: must be a positive length in mm, got {couple_scale!r}")
        self.mech = mech
        self.model = int(model)
        self.error_set = error_set
        self.couple_scale = float(couple_scale)
        self.singular_condition = singular_condition
        self.rows = mech.models[model]
        self.labels = source_errors(mech, error_set)
        self.errors = error_table(mech, error_set)
        self.offset_labels = offset_labels(mech)
        self._limb_of, self._slot_of, self._comp_of = error_columns(mech, error_set)
        # Rows of J that belong to each limb: its actuation row, then its constraint rows.
        self._limb_rows = []
        for k, limb in enumerate(mech.limbs):
            own = [k] + [3 + r for r, lbl in enumerate(self.rows) if lbl[1:] == str(limb.index)]
            self._limb_rows.append(np.array(own))
        self._slot_columns = []
        for k in range(mech.n_limbs):
            cols = np.flatnonzero(self._limb_of == k)
            self._slot_columns.append([(slot, cols[self._slot_of[cols] == slot], self._comp_of[cols][self._slot_of[cols] == slot])
                                       for slot in np.unique(self._slot_of[cols])])
        self.overconstrained = len(self.rows) + mech.n_limbs > 6
        all_labels = wrench_labels(mech)
        self.unused_wrenches = tuple(lbl for lbl in all_labels if lbl not in self.rows)

    def __repr__(self):
        return (f"ErrorModel({self.mech.name!r}, model={self.model}, error_set={self.error_set!r}, "
                f"couple_scale={self.couple_scale:g})")

    @property
    def n_errors(self) -> int:
        return len(self.labels)

    def jacobian(self, kin: Kinematics):
        """Weighted J (S..., m, 6) with columns (omega; v) of o'."""
        return assemble_rows(self.mech, kin, self.rows, self.couple_scale)

    def limb_error_map(self, kin: Kinematics, limb: int):
        """Columns of G_k (Eq. 6) for the errors of limb ``limb`` (0-based): (S..., 6, n_k), and their indices.

        Each column is the twist ``(omega; v_o')`` (world axes, at o') of a unit source error.
        """
        cols = np.flatnonzero(self._limb_of == limb)
        frames = kin.frames[limb]
        slots, comps = self._slot_of[cols], self._comp_of[cols]
        axes = np.swapaxes(frames[..., :3, :3], -1, -2)[..., slots, comps % 3, :]   # (S, n_k, 3)
        offset = frames[..., :3, 3][..., slots, :] - kin.position[..., None, :]
        rotational = (comps < 3)[:, None]
        omega = np.where(rotational, axes, 0.0)
        v = np.where(rotational, np.cross(offset, axes), axes)
        return np.swapaxes(np.concatenate([omega, v], axis=-1), -1, -2), cols

    def limb_error_twists(self, kin: Kinematics, eps, dq=None, passive=None):
        """Open-chain error twist of every limb at o' (Eq. 6), before any closure.

        Parameters
        ----------
        kin : Kinematics (S...)
        eps : (..., n)  source errors in label order (mm, rad)
        dq : (..., n_limbs), optional   actuator zero offsets, mm
        passive : sequence of (..., n_passive_i), optional   passive joint-motion errors per limb, rad

        Returns
        -------
        ndarray (S..., n_limbs, 6)  rows dx dy dz da db dg of o' (world axes, mm and rad)
        """
        eps = np.asarray(eps, dtype=float)
        out = []
        for k in range(self.mech.n_limbs):
            G, cols = self.limb_error_map(kin, k)
            twist = np.einsum("...ij,...j->...i", G, eps[..., cols])
            if dq is not None:
                twist = twist + kin.twists[k][..., 0, :] * np.asarray(dq, dtype=float)[..., k, None]
            if passive is not None:
                twist = twist + np.einsum("...ji,...j->...i", kin.twists[k][..., 1:, :], np.asarray(passive[k], float))
            out.append(twist[..., OUTPUT_ORDER])
        return np.stack(out, axis=-2)

    def evaluate(self, kin: Kinematics) -> ModelCoefficients:
        """E, E_q, condition numbers and validity at the poses of ``kin`` (Eqs. 12-14).

        ``condition`` is the Frobenius-norm condition number ``|J|_F |J^+|_F`` of the weighted J
        (an upper bound of the 2-norm one, within a factor 6).
        """
        shape = kin.shape
        E_t = np.empty(shape + (self.n_errors, 6))
        Eq = np.empty(shape + (6, self.mech.n_limbs))
        condition = np.empty(shape)
        valid = np.empty(shape, dtype=bool)
        self._evaluate_into(kin, E_t, Eq, condition, valid)
        return _finish(E_t, Eq, condition, valid)

    def evaluate_poses(self, z, psi, theta, chunk: int = 4096, workers: int | None = None) -> ModelCoefficients:
        """Like :meth:`evaluate` from poses, in chunks of ``chunk`` poses on ``workers`` threads.

        Chunks keep the working set in cache and numpy releases the GIL, so threads use both
        cores; the numbers do not depend on ``chunk`` or ``workers``.
        """
        z, psi, theta = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (z, psi, theta)))
        shape = z.shape
        flat = [v.reshape(-1) for v in (z, psi, theta)]
        n = flat[0].size
        E_t = np.empty((n, self.n_errors, 6))
        Eq = np.empty((n, 6, self.mech.n_limbs))
        condition = np.empty(n)
        valid = np.empty(n, dtype=bool)

        def work(start):
            sl = slice(start, min(start + chunk, n))
            kin = inverse_kinematics(self.mech, flat[0][sl], flat[1][sl], flat[2][sl])
            self._evaluate_into(kin, E_t[sl], Eq[sl], condition[sl], valid[sl])

        starts = range(0, n, chunk)
        workers = workers or min(os.cpu_count() or 1, 4)
        if workers > 1 and n > chunk:
            with ThreadPoolExecutor(workers) as pool:
                list(pool.map(work, starts))
        else:
            for start in starts:
                work(start)
        return _finish(E_t.reshape(shape + (self.n_errors, 6)), Eq.reshape(shape + (6, self.mech.n_limbs)),
                       condition.reshape(shape), valid.reshape(shape))

    def _evaluate_into(self, kin: Kinematics, E_t, Eq, condition, valid):
        jac = self.jacobian(kin)
        reachable = (kin.status & NO_SOLUTION) == 0
        pseudo, singular = _generalized_inverse(jac)
        condition[...] = np.where(singular, np.inf,
                                  np.linalg.norm(jac, axis=(-2, -1)) * np.linalg.norm(pseudo, axis=(-2, -1)))
        condition[...] = np.where(reachable, condition, np.inf)   # no J without a real assembly
        valid[...] = reachable & (condition < self.singular_condition)
        pseudo = pseudo[..., OUTPUT_ORDER, :]   # output rows dx..dg
        # E is built column-major, (S, n, 6), so each slot writes contiguous rows.
        for k, rows in enumerate(self._limb_rows):
            # J^+ restricted to limb k's rows, times those rows: maps a limb twist (omega; v_o') to the platform.
            limb_map = pseudo[..., :, rows] @ jac[..., rows, :]
            map_omega, map_v = limb_map[..., :, :3], limb_map[..., :, 3:]
            frames = kin.frames[k]
            for slot, cols, comps in self._slot_columns[k]:
                R = frames[..., slot, :3, :3]
                offset = frames[..., slot, :3, 3] - kin.position
                # Eq. 6 with Eq. 14: a unit body error of this slot is the twist Ad_o'(R, o) e_c.
                translation = comps >= 3
                if np.any(translation):
                    block = map_v @ R
                    E_t[..., cols[translation], :] = np.swapaxes(block[..., :, comps[translation] - 3], -1, -2)
                if not np.all(translation):
                    block = (map_omega + np.cross(map_v, offset[..., None, :])) @ R
                    E_t[..., cols[~translation], :] = np.swapaxes(block[..., :, comps[~translation]], -1, -2)
        lengths = np.einsum("...kj,kj->...k", kin.link, np.stack([lb.rail for lb in self.mech.limbs]))
        Eq[...] = pseudo[..., :, : self.mech.n_limbs] * lengths[..., None, :]

    def _checked(self, coeffs):
        if not np.all(coeffs.valid):
            warnings.warn(f"{np.size(coeffs.valid) - np.count_nonzero(coeffs.valid)} pose(s) unreachable or singular: "
                          "their coefficients are NaN (see ErrorModel.evaluate(...).valid)", stacklevel=3)
        return coeffs

    def error_coefficients(self, z, psi, theta) -> np.ndarray:
        """Error coefficient matrix E (S..., 6, n): platform twist per unit source error.

        Parameters
        ----------
        z : array-like (S...), mm;  psi, theta : array-like (S...), rad

        Returns
        -------
        ndarray (S..., 6, n)
            Rows dx dy dz (mm per unit) and da db dg (rad per unit); columns in label order.
        """
        return self._checked(self.evaluate_poses(z, psi, theta)).E

    def offset_coefficients(self, z, psi, theta) -> np.ndarray:
        """Offset coefficient matrix E_q (S..., 6, 3): platform twist per mm of actuator zero offset."""
        return self._checked(self.evaluate_poses(z, psi, theta)).Eq

    def platform_error(self, z, psi, theta, errors: dict) -> np.ndarray:
        """First-order platform error twist (S..., 6), dx..dg of o', from a dict label -> value.

        Labels of the error set and ``dq_1..dq_3``; missing labels are zero.
        """
        eps, dq = self.error_vectors(errors)
        c = self._checked(self.evaluate_poses(z, psi, theta))
        return c.E @ eps + c.Eq @ dq

    def error_vectors(self, errors: dict):
        """Split a dict label -> value into (eps (n,), dq (n_limbs,)); unknown labels are an error."""
        known = set(self.labels) | set(self.offset_labels)
        unknown = [k for k in errors if k not in known]
        if unknown:
            raise InputError(f"errors: unknown label(s) {', '.join(unknown[:5])} for error set {self.error_set}")
        eps = np.array([float(errors.get(lbl, 0.0)) for lbl in self.labels])
        dq = np.array([float(errors.get(lbl, 0.0)) for lbl in self.offset_labels])
        return eps, dq


def _finish(E_t, Eq, condition, valid) -> ModelCoefficients:
    E = np.swapaxes(E_t, -1, -2)
    if not np.all(valid):
        # Unreachable or singular poses are flagged in `valid`; NaN only there, never elsewhere.
        E = np.where(valid[..., None, None], E, np.nan)
        Eq = np.where(valid[..., None, None], Eq, np.nan)
    return ModelCoefficients(E, Eq, condition, valid)


def _generalized_inverse(jac):
    """J^-1 (square, Eq. 13) or (J^T J)^-1 J^T (Eq. 14), batched; singular poses flagged, not raised."""
    square = jac.shape[-2] == 6
    normal = jac if square else np.swapaxes(jac, -1, -2) @ jac
    singular = np.zeros(jac.shape[:-2], dtype=bool)
    try:
        inverse = np.linalg.inv(normal)
    except np.linalg.LinAlgError:
        # Only then pay for per-pose ranks: one exactly singular pose must not fail the batch.
        singular = np.linalg.matrix_rank(normal) < 6
        inverse = np.linalg.inv(np.where(singular[..., None, None], np.eye(6), normal))
    # inv() does not raise on a numerically singular matrix; its product with the matrix then
    # drifts far from I, which is a cheap and reliable flag (cond >~ 1e10 for J^T J).
    residual = np.abs(normal @ inverse - np.eye(6)).max(axis=(-2, -1))
    singular = singular | (residual > 1e-6)
    pseudo = inverse if square else inverse @ np.swapaxes(jac, -1, -2)
    return pseudo, singular
