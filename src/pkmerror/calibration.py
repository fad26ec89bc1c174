"""Kinematic calibration of the closed chain: identification of the source errors (issue 7).

Measurements: the platform error twist ``(dx, dy, dz, da, db, dg)`` of o' (mm, rad; world axes, as
a laser tracker and inclinometers give) at N nominal poses, with the actuators at their nominal
values.  The model is model 4, the physical over-constrained head:

    y_i = E(x_i) eps + E_q(x_i) dq  (+ higher order)  =  Phi(x_i) theta,   theta = (eps; dq) (n + 3)

Stacked over the poses and weighted by the inverse measurement standard deviations ``W``,
``W y = W Phi theta``.  The columns are scaled by each error's preset sigma (tolerance / 6), so
that the numbers below are in "noise per sigma" and mm and rad can be compared:

* **base parameters** (identifiable combinations): column-pivoted (rank-revealing) QR of
  ``A = W Phi S``.  A pivot is kept if ``|R_ii|`` exceeds ``rcond |R_11|`` (numeric rank) and
  ``snr_floor`` (its estimate would be better than its own tolerance: std < sigma_k / snr_floor).
  Each dropped error j is expressed by the base errors, ``A_j ~ A_base K_j``: it is *merged*
  into them (an exact duplicate such as dz_1_2 / dz_1_3 and dy translations of limbs 1-2, or a
  combination), or *unobservable* when its column is itself below the floor (e.g. da_1_2,
  da_2_2, seen only through the couples, which model 4 with L = 1 mm weighs 1 against forces in
  mm -- invisible at the numeric tolerance of a realistic measurement).
* **identification**: weighted least squares on the base parameters (first order), then
  nonlinear least squares on the exact perturbed mechanism (``scipy.optimize.least_squares`` with
  the first-order matrix as the Jacobian; the non-base errors stay 0).
* **observability indices** of the scaled base matrix (singular values s_1 >= ... >= s_r, m poses;
  Sun & Hollerbach 2008): O1 = (s_1 ... s_r)^(1/r) / sqrt(m), O2 = s_r / s_1, O3 = s_r,
  O4 = s_r^2 / s_1, O5 = 1 / sum(1 / s_i).
* **pose selection**: greedy D-optimal choice of measurement poses (maximise log det A^T A).

Caveat (in every docstring that simulates): model 4's least-squares closure of the over-constrained
loop (model.md §10) is the spec's stand-in for the real elastic closure; measured data of a real
head reflect its stiffnesses, which the spec does not model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

import numpy as np

from .errors_base import InputError
from .model import TWIST_LABELS
from .synthesis import as_poses, stacked_coefficients, workspace_poses

__all__ = [
    "Calibration",
    "Identifiability",
    "simulate_measurements",
    "calibrate",
    "identifiability",
    "observability_indices",
    "select_poses",
    "calibration_toml",
    "load_calibration",
    "DEFAULT_NOISE",
]

#: default measurement standard deviations of dx dy dz (mm) and da db dg (rad): a laser tracker and
#: inclinometers (api.md's example values); weights default to their inverses
DEFAULT_NOISE = np.array([0.002, 0.002, 0.002, 5e-6, 5e-6, 5e-6])


# --------------------------------------------------------------------------------------------
# simulated measurements

def simulate_measurements(head, errors, poses, noise_mm: float = 0.0, noise_rad: float = 0.0, seed: int = 0, *,
                          model: int | None = None, error_set: str = "paper68", couple_scale: float = 1.0,
                          method: str = "exact") -> np.ndarray:
    """Measured platform error twists of a head with the given errors: (N, 6) dx..dg of o' (mm, rad).

    Parameters
    ----------
    head : Mechanism
    errors : mapping label -> value
        Source errors of ``error_set`` and ``dq_1..dq_3`` (mm, rad); missing labels are 0.
    poses : array-like (N, 3)
        Nominal poses (z mm, psi rad, theta rad); the actuators stand at their nominal values.
    noise_mm, noise_rad : float
        Standard deviations of the Gaussian measurement noise added to dx dy dz (mm) and
        da db dg (rad).
    seed : int
        Seed of the noise.
    model : int
        Default the preset's (4 for 2pru-1prs: the physical over-constrained head).  Caveat: model 4's least-squares closure
        of the over-constrained loop (model.md §10, couple weight ``couple_scale``) is the spec's
        stand-in for the real elastic closure of a built head.
    method : {"exact", "linear"}
        "exact": the exact perturbed closed loop (:func:`pkmerror.exact.perturbed_platform`);
        "linear": the first-order model ``E eps + E_q dq`` (for tests that need round-off accuracy).

    Returns
    -------
    ndarray (N, 6)
    """
    poses = as_poses(poses, head)
    for name, value in (("noise_mm", noise_mm), ("noise_rad", noise_rad)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
            raise InputError(f"{name}: must be a finite number >= 0, got {value!r}")
    theta, labels = _parameter_vector(head, errors, error_set)
    twist = _platform_twists(head, poses, theta, labels, model, error_set, couple_scale, method)
    rng = np.random.default_rng(seed)
    sigma = np.array([noise_mm] * 3 + [noise_rad] * 3, dtype=float)
    return twist + rng.standard_normal(twist.shape) * sigma


def _parameter_vector(head, errors, error_set):
    from .errors import offset_labels, source_errors

    labels = tuple(source_errors(head, error_set)) + tuple(offset_labels(head))
    if errors is None:
        return np.zeros(len(labels)), labels
    if not isinstance(errors, Mapping):
        raise InputError("errors: must be a mapping label -> value (mm, rad)")
    unknown = [k for k in errors if k not in labels]
    if unknown:
        raise InputError(f"errors: unknown label(s) {', '.join(map(str, unknown[:5]))} for error set {error_set}")
    theta = np.array([float(errors.get(lbl, 0.0)) for lbl in labels])
    if not np.all(np.isfinite(theta)):
        raise InputError("errors: values must be finite (no NaN or inf)")
    return theta, labels


def _platform_twists(head, poses, theta, labels, model, error_set, couple_scale, method):
    """Platform error twists (N, 6) at the poses for the parameter vector theta (n + 3)."""
    n_src = len(labels) - head.n_limbs
    if method == "exact":
        from .exact import perturbed_platform

        out = perturbed_platform(head, poses, theta[:n_src], theta[n_src:], model=model, error_set=error_set,
                                 couple_scale=couple_scale)
        out.raise_if_not_converged()
        return np.asarray(out.twist)
    if method == "linear":
        coefficients, _ = stacked_coefficients(head, poses, model, error_set, couple_scale)
        return coefficients @ theta
    raise InputError(f"method: must be 'exact' or 'linear', got {method!r}")


# --------------------------------------------------------------------------------------------
# identifiability: base parameters, merges, observability

@dataclass(frozen=True)
class Identifiability:
    """Which combinations of the errors a set of measurements identifies.

    Attributes
    ----------
    labels : tuple            all parameters (source errors, then dq_1..dq_3)
    base : tuple              the base parameters (pivot order of the rank-revealing QR)
    merged : mapping          label -> {independent label: coefficient} for the errors that are exact
                              combinations of others (numeric rank ``rcond``): the error acts as
                              ``sum_b coefficient * b`` (units of b per unit of the error)
    unobservable : tuple      independent errors below the noise floor whose own column is below it too
                              (invisible in these measurements)
    weak : tuple              independent errors below the noise floor (seen, but their estimate would
                              be worse than their tolerance); kept at 0, like the unobservable ones
    transfer : (r, n)         base values = transfer @ theta (first order): what a head shows
    pivots : (n,)             |R_ii| of the pivoted QR in pivot order (noise per sigma)
    singular_values : (n,)    of the scaled, weighted stacked matrix (noise per sigma)
    observability : mapping   O1..O5 of the base columns
    scale : (n,)              the column scaling (preset sigma, mm or rad)
    """

    labels: tuple
    base: tuple
    merged: Mapping
    unobservable: tuple
    weak: tuple
    pivots: np.ndarray = field(repr=False)
    singular_values: np.ndarray = field(repr=False)
    observability: Mapping = field(default_factory=dict)
    scale: np.ndarray = field(default=None, repr=False)
    transfer: np.ndarray = field(default=None, repr=False)   # (n_base, n): base value = transfer @ theta

    @property
    def rank(self) -> int:
        return len(self.base)

    def base_values(self, errors) -> np.ndarray:
        """The base-parameter values (n_base,) that a head with ``errors`` (mapping or (n,)) shows:
        ``beta = theta_base + K theta_nonbase`` (first order)."""
        theta = np.array([float(errors.get(lbl, 0.0)) for lbl in self.labels]) if isinstance(errors, Mapping) \
            else np.asarray(errors, dtype=float)
        return self.transfer @ theta

    def explain(self) -> list:
        """One line per non-base error: why it is not identified."""
        lines = []
        for lbl in self.labels:
            if lbl in self.base:
                continue
            if lbl in self.unobservable:
                lines.append(f"{lbl}: unobservable (its effect is below the noise floor: invisible in these measurements)")
            elif lbl in self.weak:
                lines.append(f"{lbl}: weakly observable (independent, but its estimate would be worse than its tolerance)")
            else:
                parts = " ".join(f"{c:+.6g}*{b}" for b, c in self.merged[lbl].items())
                lines.append(f"{lbl}: merged, acts as {parts}")
        return lines


def observability_indices(singular_values, n_poses: int) -> dict:
    """O1..O5 (Sun & Hollerbach 2008) from the singular values of the scaled base matrix.

    O1 = (prod s)^(1/r) / sqrt(m) (Borm & Menq), O2 = s_min / s_max (inverse condition number),
    O3 = s_min (minimum singular value), O4 = s_min^2 / s_max (noise amplification index),
    O5 = 1 / sum(1 / s_i).
    """
    s = np.sort(np.asarray(singular_values, dtype=float))[::-1]
    s = s[s > 0]
    if s.size == 0:
        return {f"O{i}": 0.0 for i in range(1, 6)}
    return {
        "O1": float(np.exp(np.mean(np.log(s))) / math.sqrt(n_poses)),
        "O2": float(s[-1] / s[0]),
        "O3": float(s[-1]),
        "O4": float(s[-1] ** 2 / s[0]),
        "O5": float(1.0 / np.sum(1.0 / s)),
    }


def _weights(weights):
    if weights is None:
        return 1.0 / DEFAULT_NOISE
    w = np.asarray(weights, dtype=float)
    if w.ndim == 0:
        w = np.full(6, float(w))
    if w.shape != (6,) or not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise InputError(f"weights: must be 6 finite positive numbers (1 / std of dx dy dz mm, da db dg rad), got {weights!r}")
    return w


def _scaled_matrix(coefficients, weights, scale):
    """A = W Phi S stacked: (6N, n)."""
    scaled = coefficients * weights[None, :, None] * scale[None, None, :]
    return scaled.reshape(scaled.shape[0] * scaled.shape[1], scaled.shape[-1])


def identifiability(head, poses, weights=None, *, model: int | None = None, error_set: str = "paper68",
                    couple_scale: float = 1.0, rcond: float = 1e-10, snr_floor: float = 1.0,
                    coefficients=None) -> Identifiability:
    """Base parameters, merged and unobservable errors, and O1..O5 of a measurement set.

    Parameters
    ----------
    head : Mechanism
    poses : array-like (N, 3)
        Measurement poses (z mm, psi rad, theta rad).
    weights : (6,), optional
        Inverse standard deviations of the measured dx dy dz (1/mm) and da db dg (1/rad); default
        ``1 / DEFAULT_NOISE``.
    rcond : float
        Numeric rank: pivots below ``rcond * |R_11|`` are dependent columns.
    snr_floor : float
        A pivot below this (noise per sigma) is not worth identifying: its estimate's standard
        deviation would exceed ``sigma_k / snr_floor``.  0 keeps every numerically independent column.
    """
    from scipy.linalg import qr, solve_triangular

    poses = as_poses(poses, head)
    w = _weights(weights)
    if coefficients is None:
        coefficients, labels = stacked_coefficients(head, poses, model, error_set, couple_scale)
    else:
        labels = _parameter_vector(head, None, error_set)[1]
    scale = head.tolerances.sigma(labels)
    if np.any(scale <= 0):
        scale = np.where(scale > 0, scale, 1.0)
    A = _scaled_matrix(coefficients, w, scale)
    _, R, perm = qr(A, mode="economic", pivoting=True)
    pivots = np.abs(np.diag(R))
    pivots = np.concatenate([pivots, np.zeros(A.shape[1] - pivots.size)])
    # Two cuts of the same pivot order: the numeric rank (structural dependencies: merges), then the
    # noise floor (identified vs weakly observable among the structurally independent ones).
    numeric = rcond * (pivots[0] if pivots.size else 0.0)
    structural = int(np.sum(pivots > numeric))
    rank = int(np.sum(pivots[:structural] > snr_floor))
    independent, rest_idx = perm[:structural], perm[structural:]
    # K: A_rest = A_independent K, i.e. R11 K = R12 of the pivoted QR.
    K = (solve_triangular(R[:structural, :structural], R[:structural, structural:])
         if structural and rest_idx.size else np.zeros((structural, rest_idx.size)))
    # Physical units: A = Phi S, so Phi_rest = Phi_ind S_ind K S_rest^-1: a merged error x_j acts as
    # independent error b += sigma_b K_bj / sigma_j x_j.
    K_phys = K * scale[independent][:, None] / scale[rest_idx][None, :]
    transfer_all = np.zeros((structural, len(labels)))
    transfer_all[np.arange(structural), independent] = 1.0
    transfer_all[:, rest_idx] = K_phys
    transfer = transfer_all[:rank]
    column = np.linalg.norm(A, axis=0)
    merged = {}
    for j, idx in enumerate(rest_idx):
        keep = np.flatnonzero(np.abs(K[:, j]) > 1e-9 * max(1.0, np.abs(K[:, j]).max()))
        order = keep[np.argsort(-np.abs(K[keep, j]))]
        merged[labels[idx]] = {labels[independent[b]]: float(K_phys[b, j]) for b in order}
    below = independent[rank:]
    unobservable = tuple(labels[i] for i in below if column[i] <= snr_floor)
    weak = tuple(labels[i] for i in below if column[i] > snr_floor)
    base_idx = independent[:rank]
    singular = np.linalg.svd(A, compute_uv=False)
    base_singular = np.linalg.svd(A[:, base_idx], compute_uv=False) if rank else np.zeros(0)
    return Identifiability(
        labels=tuple(labels), base=tuple(labels[i] for i in base_idx),
        merged=MappingProxyType(merged), unobservable=unobservable, weak=weak,
        pivots=pivots, singular_values=singular,
        observability=MappingProxyType(observability_indices(base_singular, len(poses))),
        scale=scale, transfer=transfer,
    )


# --------------------------------------------------------------------------------------------
# pose selection

def select_poses(head, n: int, candidates=None, weights=None, *, model: int | None = None, error_set: str = "paper68",
                 couple_scale: float = 1.0, max_candidates: int = 3000, rcond: float = 1e-10, snr_floor: float = 0.0,
                 progress: bool = False):
    """Greedy D-optimal measurement poses: maximise ``log det(A_b^T A_b)`` one pose at a time.

    Parameters
    ----------
    head : Mechanism
    n : int
        Number of poses to select.
    candidates : array-like (M, 3), optional
        Candidate poses; default the reachable workspace grid, thinned evenly to ``max_candidates``.
    weights : (6,), optional
        Measurement weights (1 / std), as :func:`calibrate`.
    snr_floor, rcond
        Which parameters count (the base parameters of all candidates; see :func:`identifiability`).
    progress : bool
        tqdm bar over the picks.

    Returns
    -------
    (poses (n, 3), indices (n,) into the candidates, log det (n,) after each pick)

    Each step adds the pose with the largest ``log det(I_6 + A_p M^-1 A_p^T)`` (the determinant
    lemma), M starting at a small ridge so that the first picks are well defined.
    """
    from scipy.linalg import solve_triangular

    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise InputError(f"n: must be a positive integer, got {n!r}")
    if candidates is None:
        candidates = workspace_poses(head)
        if len(candidates) > max_candidates:
            candidates = candidates[np.linspace(0, len(candidates) - 1, max_candidates).round().astype(int)]
    candidates = as_poses(candidates, head, name="candidates")
    if n > len(candidates):
        raise InputError(f"n: {n} exceeds the {len(candidates)} candidate poses")
    w = _weights(weights)
    coefficients, labels = stacked_coefficients(head, candidates, model, error_set, couple_scale)
    ident = identifiability(head, candidates, w, model=model, error_set=error_set, couple_scale=couple_scale,
                            rcond=rcond, snr_floor=snr_floor, coefficients=coefficients)
    cols = np.array([labels.index(b) for b in ident.base])
    A = coefficients[..., cols] * w[None, :, None] * ident.scale[cols][None, None, :]      # (M, 6, r)
    r = len(cols)
    info = np.eye(r) * 1e-9 * np.mean(np.sum(A ** 2, axis=(0, 1)))
    chosen, logdets = [], []
    available = np.ones(len(candidates), dtype=bool)
    steps = range(n)
    if progress:
        from tqdm import tqdm

        steps = tqdm(steps, desc="D-optimal poses", unit="pose")
    for _ in steps:
        L = np.linalg.cholesky(info)
        X = solve_triangular(L, A.reshape(-1, r).T, lower=True).T.reshape(len(candidates), 6, r)   # A_p L^-T
        gain = np.linalg.slogdet(np.eye(6) + X @ np.swapaxes(X, -1, -2))[1]
        gain[~available] = -np.inf
        best = int(np.argmax(gain))
        chosen.append(best)
        available[best] = False
        info = info + A[best].T @ A[best]
        logdets.append(float(np.linalg.slogdet(info)[1]))
    idx = np.array(chosen)
    return candidates[idx], idx, np.array(logdets)


# --------------------------------------------------------------------------------------------
# identification

@dataclass(frozen=True)
class Calibration:
    """Result of :func:`calibrate`.

    Attributes
    ----------
    errors : mapping label -> value
        Identified errors (mm for dx dy dz and dq, rad for da db dg): the base parameters carry
        their identified values, every other error is 0 (it is merged into them or unobservable).
    base_values, base_std : (r,)
        The base parameters and their standard deviations (first-order covariance, mm or rad).
    identifiability : Identifiability
    poses : (N, 3); measured : (N, 6)
    residual_before, residual_after : (6,)
        RMS of the measured twists, and of measured minus predicted, per component (mm, rad).
    method : "exact" or "linear"
    info : mapping               solver diagnostics
    """

    errors: Mapping[str, float]
    base_values: np.ndarray
    base_std: np.ndarray
    identifiability: Identifiability
    poses: np.ndarray = field(repr=False)
    measured: np.ndarray = field(repr=False)
    weights: np.ndarray = field(repr=False)
    residual_before: np.ndarray = field(repr=False)
    residual_after: np.ndarray = field(repr=False)
    method: str = "exact"
    model: int = 4
    error_set: str = "paper68"
    couple_scale: float = 1.0
    head_name: str = ""
    preset_hash: str = ""
    info: Mapping = field(default_factory=dict, repr=False)
    _head: object = field(default=None, repr=False, compare=False)

    @property
    def base(self) -> tuple:
        return self.identifiability.base

    def predict(self, poses) -> np.ndarray:
        """Predicted platform error twists (N, 6) dx..dg of o' (mm, rad) at ``poses`` (N, 3), from the
        identified errors, by the same route as the identification (exact or first order)."""
        poses = as_poses(poses, self._head)
        theta = np.array([self.errors[lbl] for lbl in self.identifiability.labels])
        return _platform_twists(self._head, poses, theta, self.identifiability.labels, self.model, self.error_set,
                                self.couple_scale, self.method)

    def validate(self, poses, measured):
        """Residuals on (held-out) poses: xarray Dataset with RMS before (the measured twists) and after
        (measured - predicted) per component, and their ratio to the measurement noise (1/weights)."""
        import xarray as xr

        poses = as_poses(poses, self._head)
        measured = _as_measured(measured, len(poses))
        after = measured - self.predict(poses)
        before_rms = np.sqrt(np.mean(measured ** 2, axis=0))
        after_rms = np.sqrt(np.mean(after ** 2, axis=0))
        units = ["mm"] * 3 + ["rad"] * 3
        return xr.Dataset(
            {"rms_before": ("component", before_rms), "rms_after": ("component", after_rms),
             "noise": ("component", 1.0 / self.weights),
             "after_over_noise": ("component", after_rms * self.weights)},
            coords={"component": list(TWIST_LABELS), "unit": ("component", units)},
            attrs={"poses": len(poses), "title": "calibration residuals (dx dy dz mm, da db dg rad)"})

    def to_dataset(self):
        """xarray Dataset over ``error``: identified value, base flag, status; plus the residuals."""
        import xarray as xr

        ident = self.identifiability
        labels = list(ident.labels)
        status = ["base" if lbl in ident.base else "unobservable" if lbl in ident.unobservable
                  else "weak" if lbl in ident.weak else "merged" for lbl in labels]
        std = np.full(len(labels), np.nan)
        for b, s in zip(ident.base, self.base_std):
            std[labels.index(b)] = s
        return xr.Dataset(
            {"identified": ("error", np.array([self.errors[lbl] for lbl in labels]), {"units": "mm or rad"}),
             "std": ("error", std, {"units": "mm or rad", "long_name": "standard deviation (base parameters only)"}),
             "residual_before": ("component", self.residual_before), "residual_after": ("component", self.residual_after),
             "singular_value": ("index", ident.singular_values, {"long_name": "scaled weighted stacked matrix"})},
            coords={"error": labels, "status": ("error", status),
                    "unit": ("error", ["rad" if lbl[:2] in ("da", "db", "dg") else "mm" for lbl in labels]),
                    "component": list(TWIST_LABELS), "index": np.arange(len(ident.singular_values))},
            attrs={"method": self.method, "model": self.model, "error_set": self.error_set,
                   "couple_scale_mm": self.couple_scale, "head": self.head_name, "preset_hash": self.preset_hash,
                   "rank": ident.rank, "poses": len(self.poses),
                   **{k: v for k, v in ident.observability.items()}})


def _as_measured(measured, n):
    try:
        arr = np.asarray(measured, dtype=float)
    except (TypeError, ValueError):
        raise InputError("measured_twists: must be numbers of shape (N, 6) = dx dy dz (mm) da db dg (rad)") from None
    if arr.ndim == 1:
        arr = arr[None]
    if arr.shape != (n, 6):
        raise InputError(f"measured_twists: must have shape ({n}, 6) to match the poses, got {np.shape(measured)}")
    bad = ~np.all(np.isfinite(arr), axis=-1)
    if np.any(bad):
        raise InputError(f"measured_twists: row {int(np.flatnonzero(bad)[0])} is not finite ({int(bad.sum())} row(s))")
    return arr


def calibrate(head, poses, measured_twists, weights=None, *, model: int | None = None, error_set: str = "paper68",
              couple_scale: float = 1.0, method: str = "exact", rcond: float = 1e-10, snr_floor: float = 1.0,
              max_nfev: int = 30) -> Calibration:
    """Identify the source errors of a head from measured platform error twists.

    Parameters
    ----------
    head : Mechanism
        The nominal head.
    poses : array-like (N, 3)
        Nominal poses (z mm, psi rad, theta rad) of the measurements.
    measured_twists : array-like (N, 6)
        Measured platform error twists dx dy dz (mm) da db dg (rad) of o' (world axes).
    weights : (6,), optional
        Inverse standard deviations of the six measured components (1/mm, 1/rad); default
        ``1 / DEFAULT_NOISE`` (0.002 mm, 5e-6 rad).
    model, error_set, couple_scale
        Default the preset's model (4 for 2pru-1prs, the physical head), paper68, L = 1 mm.
    method : {"exact", "linear"}
        "exact": first-order weighted least squares, then nonlinear least squares on the exact
        perturbed mechanism (model 4's least-squares closure -- the spec's stand-in for the real
        elastic closure); "linear": first order only.
    rcond, snr_floor
        Base-parameter selection (see :func:`identifiability`); ``snr_floor = 0`` identifies every
        numerically independent combination (for noise-free data).
    max_nfev : int
        Exact-mechanism evaluations of the nonlinear least squares.

    Returns
    -------
    Calibration
        ``.errors`` (label -> value), ``.predict(poses)`` (N, 6), ``.validate(poses, measured)``.
    """
    from scipy.optimize import least_squares

    poses = as_poses(poses, head)
    measured = _as_measured(measured_twists, len(poses))
    w = _weights(weights)
    if method not in ("exact", "linear"):
        raise InputError(f"method: must be 'exact' or 'linear', got {method!r}")
    coefficients, labels = stacked_coefficients(head, poses, model, error_set, couple_scale)
    ident = identifiability(head, poses, w, model=model, error_set=error_set, couple_scale=couple_scale,
                            rcond=rcond, snr_floor=snr_floor, coefficients=coefficients)
    cols = np.array([labels.index(b) for b in ident.base], dtype=int)
    scale = ident.scale[cols]
    A = _scaled_matrix(coefficients[..., cols], w, scale)                                 # (6N, r)
    y = (measured * w).ravel()

    # First order: weighted least squares in sigma units (QR-based lstsq: well conditioned columns).
    p_linear = np.linalg.lstsq(A, y, rcond=None)[0] if cols.size else np.zeros(0)
    p = p_linear
    info = {"rank": ident.rank}

    def full(p):
        theta = np.zeros(len(labels))
        theta[cols] = p * scale
        return theta

    if method == "exact" and cols.size:
        def residual(p):
            return (_platform_twists(head, poses, full(p), labels, model, error_set, couple_scale, "exact") * w).ravel() - y

        # The first-order matrix as the Jacobian: the exact one differs by O(|eps|), so the chord
        # iteration converges linearly at that rate, in a few exact evaluations.
        sol = least_squares(residual, p_linear, jac=lambda p: A, method="trf", x_scale=1.0,
                            ftol=1e-15, xtol=1e-13, gtol=1e-15, max_nfev=max_nfev, verbose=0)
        p = sol.x
        info.update({"nfev": int(sol.nfev), "status": int(sol.status), "message": str(sol.message),
                     "cost_linear_start": float(0.5 * np.sum(residual(p_linear) ** 2)), "cost": float(sol.cost)})
    theta = full(p)
    # First-order covariance of the base parameters: (A^T A)^-1 in sigma units.
    if cols.size:
        _, s, vt = np.linalg.svd(A, full_matrices=False)
        cov = (vt.T / s ** 2) @ vt
        base_std = np.sqrt(np.diag(cov)) * scale
    else:
        base_std = np.zeros(0)
    cal = Calibration(
        errors=MappingProxyType(dict(zip(labels, theta.tolist()))),
        base_values=theta[cols], base_std=base_std, identifiability=ident,
        poses=poses, measured=measured, weights=w,
        residual_before=np.sqrt(np.mean(measured ** 2, axis=0)), residual_after=np.zeros(6),
        method=method, model=head.default_model if model is None else int(model), error_set=error_set, couple_scale=float(couple_scale),
        head_name=head.name, preset_hash=head.preset_hash(), info=MappingProxyType(info), _head=head,
    )
    after = measured - cal.predict(poses)
    object.__setattr__(cal, "residual_after", np.sqrt(np.mean(after ** 2, axis=0)))
    return cal


# --------------------------------------------------------------------------------------------
# export

def calibration_toml(calibration: Calibration) -> str:
    """The identified errors as a ``[calibration]`` TOML document (mm for dx dy dz and dq, rad for
    da db dg).  The preset schema has no section for errors, so this is a separate file that
    names the head by preset hash; :func:`load_calibration` reads it back."""
    import tomli_w

    ident = calibration.identifiability
    doc = {"calibration": {
        "schema": 1,
        "head": calibration.head_name,
        "preset_hash": calibration.preset_hash,
        "model": calibration.model,
        "error_set": calibration.error_set,
        "couple_scale_mm": calibration.couple_scale,
        "method": calibration.method,
        "poses": len(calibration.poses),
        "units": "mm for dx dy dz and dq; rad for da db dg",
        "rank": ident.rank,
        "observability": dict(ident.observability),
        "residual_rms_before": dict(zip(TWIST_LABELS, calibration.residual_before.tolist())),
        "residual_rms_after": dict(zip(TWIST_LABELS, calibration.residual_after.tolist())),
        "errors": {lbl: float(calibration.errors[lbl]) for lbl in ident.base},
        "std": {lbl: float(s) for lbl, s in zip(ident.base, calibration.base_std)},
        "merged": {lbl: {b: float(c) for b, c in parts.items()} for lbl, parts in ident.merged.items()
                   if lbl not in ident.weak},
        "weak": list(ident.weak),
        "unobservable": list(ident.unobservable),
    }}
    header = ("# Identified source errors (pkmerror calibrate).  Values of the base parameters; every other\n"
              "# error of the set is 0 (merged into them or unobservable).  Load with\n"
              "# pkmerror.calibration.load_calibration(path, head).\n")
    return header + tomli_w.dumps(doc)


def load_calibration(path, head) -> dict:
    """Read a ``[calibration]`` TOML file for ``head``: dict label -> value (mm, rad).

    Raises :class:`InputError` if the file is not valid, or was made for another preset.
    """
    import tomllib
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise InputError(f"calibration: no such file {str(path)!r}")
    try:
        doc = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"calibration: {path} is not valid TOML: {exc}".splitlines()[0]) from None
    table = doc.get("calibration")
    if not isinstance(table, dict) or not isinstance(table.get("errors"), dict):
        raise InputError("calibration: missing [calibration] table with calibration.errors")
    if table.get("preset_hash") != head.preset_hash():
        raise InputError(f"calibration.preset_hash: {table.get('preset_hash')!r} does not match the head "
                         f"{head.name} ({head.preset_hash()})")
    theta, labels = _parameter_vector(head, table["errors"], table.get("error_set", "paper68"))
    return {lbl: float(v) for lbl, v in zip(labels, theta) if v != 0.0}
