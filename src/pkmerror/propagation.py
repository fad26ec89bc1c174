"""Error propagation with kinematic interactions: limb and coupled indices (model.md §9, Eqs. 17-20).

Every index is the size of a linear image of independent, zero-mean source errors:

* individual limb i (Eq. 17): the open-chain error twist of limb i alone (Eq. 6),
  ``t_i = G_i eps_i + $_1 dq_i + sum_passive $_k dth_k``;
* coupled (Eq. 18): the platform error twist when only limb i's errors are present,
  ``E[:, limb i] eps_i + E_q[:, i] dq_i`` (passive joint-motion errors never reach the platform);
* the full platform error ``E eps + E_q dq`` = the sum of the three coupled twists.

Two routes give each index (spec README "propagation indices"):

* ``analytic``: the exact RMS ``sqrt(E |t_lin|^2)`` in closed form.  For ``t = A x`` with
  independent ``x_n`` of standard deviation ``sigma_n`` the covariance is ``A diag(sigma^2) A^T``
  and the RMS is ``sqrt(sum_n sigma_n^2 |A_lin[:, n]|^2)``: no sampling.  The exact *mean* of the
  norm of the normal twist is also given (``*_mean``, :func:`gaussian_mean_norm`, an 81-node
  quadrature): the value the paper's Monte Carlo converges to.
* ``montecarlo``: the paper's procedure (Section 3.2), the mean of the norm over samples
  (10^5 by default); the sample RMS and the standard error of the mean are kept as well.

Random-number scheme (reproducible, independent of any chunking of the poses)
----------------------------------------------------------------------------
All poses see the same samples (common random numbers).  Sample ``s`` is the standard-normal
vector (``n_variables``,) at row ``s % SAMPLE_BLOCK`` of block ``b = s // SAMPLE_BLOCK``, drawn as
``Generator(PCG64(SeedSequence(seed, spawn_key=(b,)))).standard_normal((SAMPLE_BLOCK, n_variables))``
-- the same stream as ``SeedSequence(seed).spawn(b + 1)[b]``.  The variables are, in this order,
the source errors of the error set, ``dq_1..dq_n``, and the passive joint-motion errors
(:func:`pkmerror.errors.passive_labels`); each is scaled by its ``sigma = T / 6``.  With truncation
the block holds ``ndtri(Phi(-3) + u (Phi(3) - Phi(-3)))`` of uniforms ``u`` from the same stream,
clipped to [-3, 3].  A run with fewer samples uses a prefix of the same samples.  Each pose's
accumulators are summed tile by tile (``_TILE`` samples, fixed) in sample order, so the numbers are
bit-identical however the poses are chunked, whichever thread or worker computes a chunk, and for
any subset of the poses (tested).

Units: mm for linear indices, rad for angular ones; relative deviations are fractions (1 = 100 %).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from .errors import offset_labels, passive_labels
from .errors_base import InputError
from .kinematics import inverse_kinematics, limb_chains
from .model import OUTPUT_ORDER, ErrorModel

__all__ = [
    "SAMPLE_BLOCK",
    "PropagationMaps",
    "propagation_maps",
    "propagation_index",
    "coupled_propagation_index",
    "relative_deviation",
    "terminal_relative_deviation",
    "platform_covariance",
    "analytic_indices",
    "gaussian_mean_norm",
    "TRUNCATED_VARIANCE",
    "monte_carlo_indices",
    "standard_sample_block",
    "sample_errors",
    "indices_dataset",
    "propagation_from_coefficients",
    "propagation_indices",
    "limb_deviation_table",
    "terminal_deviation_table",
    "PAPER_TABLE8",
    "PAPER_TABLE9",
    "PAPER_NOTE",
]

#: samples per random block (part of the reproducibility scheme: changing it changes the numbers)
SAMPLE_BLOCK = 4096
#: poses per evaluation of E (memory only; no effect on any number)
_MODEL_CHUNK = 2048
#: largest cache of sample blocks kept across pose chunks, bytes (memory only)
_CACHE_BYTES = 512 * 2**20
#: default poses per Monte-Carlo chunk (memory and speed only)
DEFAULT_CHUNK_POSES = 32
#: samples per GEMM tile: fixed, so the summation order is fixed (speed only, never the chunking)
_TILE = 1024
_POSE_TILE = 8   # poses per GEMM, fixed (zero-padded) so the rounding never depends on the chunking

_THREE = 3.0
_PHI_LO = 0.5 * math.erfc(_THREE / math.sqrt(2.0))   # Phi(-3)
_PHI_HI = 1.0 - _PHI_LO                              # Phi(3)
#: variance of a standard normal truncated at +-3: 1 - 2 * 3 phi(3) / (Phi(3) - Phi(-3))
TRUNCATED_VARIANCE = 1.0 - 2.0 * _THREE * math.exp(-0.5 * _THREE**2) / math.sqrt(2.0 * math.pi) / (_PHI_HI - _PHI_LO)

#: the paper's workspace averages (Shen et al. 2024, Section 4), percent, for its own head
PAPER_TABLE8 = {"rho_l_mean": {1: 56.6, 2: 56.6, 3: 43.2}}
PAPER_TABLE9 = {"rho_l_mean": 47.7}
PAPER_NOTE = ("Paper values (Shen, Tang, Fang 2024, Tables 8-9 and conclusions) are for the paper's own "
              "dimensions and tolerances (its Tables 1 and 5-7, lost), which differ from this preset's: "
              "compare sign and order, not magnitude.  Only the paper's linear averages survive.")

_INDEX_NAMES = ("eta_l", "eta_a", "etac_l", "etac_a")


# ----------------------------------------------------------------------------------------------
# Linear maps from the standard-normal variables to the limb twists
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PropagationMaps:
    """Sigma-scaled linear maps from independent standard-normal variables to error twists.

    Attributes
    ----------
    variables : tuple of str (n_var,)
        Labels: source errors of the error set, ``dq_1..dq_n``, passive ``dth_i_J``.
    sigma : ndarray (n_var,)
        Standard deviations (T / 6), mm or rad.
    limb_variables : tuple of int arrays (m_i,)
        Indices into ``variables`` of limb i's source errors, its ``dq_i`` and its passive joints.
    individual : tuple of ndarray (S, 6, m_i)
        Open-chain twist of limb i (Eq. 6), rows dx dy dz da db dg of o' (world axes), columns
        ``limb_variables[i]``, each multiplied by its sigma: ``t_i = individual[i] @ x``.
    coupled : tuple of ndarray (S, 6, m_i)
        Platform twist from limb i's errors only (columns of E and E_q times sigma; zero in the
        passive columns).
    """

    variables: tuple
    sigma: np.ndarray
    limb_variables: tuple
    individual: tuple
    coupled: tuple

    @property
    def n_limbs(self) -> int:
        return len(self.individual)

    @property
    def n_poses(self) -> int:
        return self.individual[0].shape[0]

    def take(self, index) -> "PropagationMaps":
        """The maps of a subset of poses (a slice or index array)."""
        return PropagationMaps(self.variables, self.sigma, self.limb_variables,
                               tuple(a[index] for a in self.individual), tuple(a[index] for a in self.coupled))


def _sigmas(tolerances, labels):
    missing = []
    values = []
    for label in labels:
        try:
            values.append(tolerances.of(label))
        except KeyError:
            missing.append(label)
    if missing:
        raise InputError(f"tolerances: no tolerance for {', '.join(missing[:5])} (give a kind or a per-error value)")
    values = np.array(values, dtype=float)
    bad = ~np.isfinite(values) | (values < 0)
    if np.any(bad):
        first = labels[int(np.flatnonzero(bad)[0])]
        raise InputError(f"tolerances.{first}: must be a finite number >= 0, got {values[bad][0]!r}")
    return values / 6.0


def _limb_variable_indices(error_model: ErrorModel):
    head = error_model.mech
    labels = tuple(error_model.labels)
    offsets = tuple(offset_labels(head))
    passive = tuple(passive_labels(head))
    variables = labels + offsets + passive
    chains = limb_chains(head)
    limb_of = np.array([int(lbl.split("_")[1]) - 1 for lbl in labels])
    out, start = [], len(labels) + len(offsets)
    for k, chain in enumerate(chains):
        if chain.joints[0].kind != "P":
            raise InputError(f"limb {k + 1}: the propagation indices need the actuated P joint first")
        n_passive = len(chain.passive)
        out.append(np.concatenate([np.flatnonzero(limb_of == k), [len(labels) + k],
                                   start + np.arange(n_passive)]).astype(int))
        start += n_passive
    return variables, tuple(out)


def propagation_maps(error_model: ErrorModel, kin, E, Eq, tolerances=None) -> PropagationMaps:
    """Build the sigma-scaled maps of every limb at the poses of ``kin``.

    Parameters
    ----------
    error_model : ErrorModel
        Gives the error set, the labels and the open-chain columns G_i (any model: G_i does not
        depend on the model; E and Eq carry the model).
    kin : Kinematics, batch shape (S,)
    E : ndarray (S, 6, n)    error coefficients of the chosen model, rows dx..dg
    Eq : ndarray (S, 6, n_limbs)   offset coefficients
    tolerances : Tolerances, optional   default ``error_model.mech.tolerances``

    Returns
    -------
    PropagationMaps
    """
    head = error_model.mech
    tolerances = head.tolerances if tolerances is None else tolerances
    variables, limb_vars = _limb_variable_indices(error_model)
    sigma = _sigmas(tolerances, variables)
    E = np.asarray(E, dtype=float)
    Eq = np.asarray(Eq, dtype=float)
    if E.ndim != 3 or E.shape[1:] != (6, len(error_model.labels)) or Eq.shape != E.shape[:1] + (6, head.n_limbs):
        raise InputError(f"E, Eq: must have shapes (S, 6, {len(error_model.labels)}) and (S, 6, {head.n_limbs}), "
                         f"got {E.shape} and {Eq.shape}")
    if not (np.all(np.isfinite(E)) and np.all(np.isfinite(Eq))):
        raise InputError("E, Eq: contain NaN or inf (unreachable or singular poses); pass valid poses only")
    individual, coupled = [], []
    n_err = len(error_model.labels)
    for k, columns in enumerate(limb_vars):
        G, cols = error_model.limb_error_map(kin, k)                   # (S, 6, n_k), (omega; v_o')
        twists = np.swapaxes(kin.twists[k], -1, -2)                    # (S, 6, n_joints): P, then passive
        open_chain = np.concatenate([G, twists], axis=-1)[..., OUTPUT_ORDER, :]   # Eq. 6, rows dx..dg
        individual.append(open_chain * sigma[columns])
        n_k = len(cols)
        platform = np.zeros(E.shape[:1] + (6, len(columns)))
        platform[..., :n_k] = E[..., columns[:n_k]]                    # Eq. 18: limb k's columns of E
        platform[..., n_k] = Eq[..., k]                                # and its actuator offset
        coupled.append(platform * sigma[columns])
        if not (np.array_equal(columns[:n_k], cols) and columns[n_k] == n_err + k):   # pragma: no cover
            raise AssertionError("limb columns of E and of G_i disagree")
    return PropagationMaps(tuple(variables), sigma, limb_vars, tuple(individual), tuple(coupled))


# ----------------------------------------------------------------------------------------------
# Closed forms
# ----------------------------------------------------------------------------------------------
def _rms_parts(scaled_map):
    """RMS of the linear and angular parts of ``A x``, x standard normal: (S...), (S...)."""
    sq = np.square(scaled_map)
    return np.sqrt(sq[..., :3, :].sum(axis=(-2, -1))), np.sqrt(sq[..., 3:, :].sum(axis=(-2, -1)))


def propagation_index(maps: PropagationMaps, limb: int):
    """Individual-limb indices of limb ``limb`` (0-based), exact RMS (Eq. 17).

    Returns (eta_l (S,) mm, eta_a (S,) rad).  ``eta_a`` is pose-independent: the angular part of
    an open-chain twist is a sum of rotated rotation errors.
    """
    return _rms_parts(maps.individual[limb])


def coupled_propagation_index(maps: PropagationMaps, limb: int):
    """Coupled indices of limb ``limb`` (0-based), exact RMS (Eq. 18): (etac_l (S,) mm, etac_a (S,) rad)."""
    return _rms_parts(maps.coupled[limb])


def relative_deviation(eta, etac):
    """Eq. 19: ``(eta - etac) / eta``, elementwise; positive means the other limbs compensate."""
    eta, etac = np.asarray(eta, dtype=float), np.asarray(etac, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = (eta - etac) / eta
    if np.any(eta == 0):
        warnings.warn("relative deviation: an individual-limb index is 0 (all its tolerances 0); rho is NaN there",
                      stacklevel=2)
    return rho


def terminal_relative_deviation(eta, etac, axis=-1):
    """Eq. 20 [A10]: ``(sum_i eta_i - sum_i etac_i) / sum_i eta_i`` over the limb ``axis``."""
    return relative_deviation(np.sum(eta, axis=axis), np.sum(etac, axis=axis))


def platform_covariance(E, Eq, sigma, sigma_q):
    """Covariance of the platform error twist ``E eps + E_q dq``: ``E diag(sigma^2) E^T + E_q diag(sigma_q^2) E_q^T``.

    Parameters
    ----------
    E : (S..., 6, n);  Eq : (S..., 6, n_limbs);  sigma : (n,);  sigma_q : (n_limbs,) or scalar

    Returns
    -------
    ndarray (S..., 6, 6), rows/columns dx..dg (mm^2, mm rad, rad^2)
    """
    a = np.asarray(E) * np.asarray(sigma, dtype=float)
    b = np.asarray(Eq) * np.broadcast_to(np.asarray(sigma_q, dtype=float), np.shape(Eq)[-1:])
    return a @ np.swapaxes(a, -1, -2) + b @ np.swapaxes(b, -1, -2)


def gaussian_mean_norm(covariance):
    """Exact mean norm ``E|x|`` of a zero-mean normal vector with the given covariance (..., k, k).

    With the eigenvalues ``l_j`` of the covariance, ``E|x| = E sqrt(sum_j l_j w_j^2)`` and
    ``sqrt(q) = 1/(2 sqrt(pi)) int_0^inf (1 - exp(-s q)) s^(-3/2) ds``, so
    ``E|x| = 1/(2 sqrt(pi)) int_0^inf (1 - prod_j (1 + 2 s l_j)^(-1/2)) s^(-3/2) ds``.
    In ``u = log(s sum_j l_j)`` the integrand is analytic in a strip about the real axis and decays
    like ``exp(-|u| / 2)``; with ``u = sinh(t)`` it decays double-exponentially, and the trapezoid
    rule with step 1/8 on t in [-5, 5] (81 nodes) is exact to ~1e-15 relative for 1, 2 or 3 equal
    eigenvalues (closed forms) and to 5e-11 over random spectra spanning 8 decades (checked against
    a 32 000-node rule).

    For k = 3 the product is ``1 + 2 s e1 + 4 s^2 e2 + 8 s^3 e3`` with the invariants of the
    covariance (trace, sum of principal 2x2 minors, determinant): no eigen-decomposition and one
    ``log1p`` per node.

    Returns (...) in the unit of x (0 where the covariance is 0).
    """
    cov = np.asarray(covariance, dtype=float)
    total = np.trace(cov, axis1=-2, axis2=-1)
    scale = np.where(total > 0, total, 1.0)
    h = 0.125
    t = np.arange(-5.0, 5.0 + h / 2, h)
    u = np.sinh(t)
    s = np.exp(u)
    if cov.shape[-1] == 3:
        c = cov / scale[..., None, None]
        e2 = (c[..., 0, 0] * c[..., 1, 1] - c[..., 0, 1] * c[..., 1, 0] + c[..., 0, 0] * c[..., 2, 2]
              - c[..., 0, 2] * c[..., 2, 0] + c[..., 1, 1] * c[..., 2, 2] - c[..., 1, 2] * c[..., 2, 1])
        e3 = np.linalg.det(c)
        e2, e3 = np.clip(e2, 0.0, None)[..., None], np.clip(e3, 0.0, None)[..., None]
        # 1 - prod(...) through log1p / expm1: exact where s l_j underflows against 1
        log_product = -0.5 * np.log1p(s * (2.0 + s * (4.0 * e2 + 8.0 * e3 * s)))        # (..., nodes)
    else:
        mu = np.clip(np.linalg.eigvalsh(cov), 0.0, None) / scale[..., None]
        log_product = -0.5 * np.sum(np.log1p(2.0 * s[:, None] * mu[..., None, :]), axis=-1)
    integrand = -np.expm1(log_product) * (np.exp(-0.5 * u) * np.cosh(t))
    integral = h * np.sum(integrand, axis=-1)
    return np.where(total > 0, np.sqrt(scale) * integral / (2.0 * np.sqrt(np.pi)), 0.0)


def _covariances(scaled_map):
    lin, ang = scaled_map[..., :3, :], scaled_map[..., 3:, :]
    return lin @ np.swapaxes(lin, -1, -2), ang @ np.swapaxes(ang, -1, -2)


def analytic_indices(maps: PropagationMaps, truncate: bool = False) -> dict:
    """Exact RMS of every index (Eqs. 17, 18) and of the full platform error.

    ``truncate``: errors truncated at +- T / 2; every variance is then ``TRUNCATED_VARIANCE sigma^2``
    and the RMS stays exact (the ``_mean`` values become those of a normal with that covariance,
    an approximation).

    Returns
    -------
    dict of arrays: ``eta_l, eta_a, etac_l, etac_a`` (S, n_limbs); ``platform_l, platform_a`` (S,);
    the same with suffix ``_rms`` (identical: the index *is* the RMS), ``_sem`` (0: exact) and
    ``_mean``: the exact mean of the norm for normal errors (:func:`gaussian_mean_norm`), the
    quantity the paper's Monte Carlo estimates.
    """
    if truncate:
        factor = math.sqrt(TRUNCATED_VARIANCE)
        maps = PropagationMaps(maps.variables, maps.sigma * factor, maps.limb_variables,
                               tuple(a * factor for a in maps.individual), tuple(a * factor for a in maps.coupled))
    out = {name: np.empty((maps.n_poses, maps.n_limbs)) for name in _INDEX_NAMES}
    means = {name: np.empty((maps.n_poses, maps.n_limbs)) for name in _INDEX_NAMES}
    platform_cov = [0.0, 0.0]
    for k in range(maps.n_limbs):
        out["eta_l"][:, k], out["eta_a"][:, k] = propagation_index(maps, k)          # Eq. 17
        out["etac_l"][:, k], out["etac_a"][:, k] = coupled_propagation_index(maps, k)  # Eq. 18
        for base, scaled in (("eta", maps.individual[k]), ("etac", maps.coupled[k])):
            cov_l, cov_a = _covariances(scaled)
            means[base + "_l"][:, k] = gaussian_mean_norm(cov_l)
            means[base + "_a"][:, k] = gaussian_mean_norm(cov_a)
            if base == "etac":
                # The limbs' variables are disjoint: E Sigma E^T is the sum of the limbs' coupled covariances.
                platform_cov = [platform_cov[0] + cov_l, platform_cov[1] + cov_a]
    out["platform_l"] = np.sqrt(np.sum(np.square(out["etac_l"]), axis=-1))
    out["platform_a"] = np.sqrt(np.sum(np.square(out["etac_a"]), axis=-1))
    means["platform_l"] = gaussian_mean_norm(platform_cov[0])
    means["platform_a"] = gaussian_mean_norm(platform_cov[1])
    for name in _INDEX_NAMES + ("platform_l", "platform_a"):
        out[name + "_rms"] = out[name]
        out[name + "_sem"] = np.zeros_like(out[name])
        out[name + "_mean"] = means[name]
    return out


# ----------------------------------------------------------------------------------------------
# Monte Carlo
# ----------------------------------------------------------------------------------------------
def _check_seed(seed):
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed: must be an integer >= 0, got {seed!r}")
    return int(seed)


def _check_count(value, name):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise InputError(f"{name}: must be an integer >= 1, got {value!r}")
    return int(value)


def standard_sample_block(seed: int, block: int, n_variables: int, size: int = SAMPLE_BLOCK,
                          truncate: bool = False) -> np.ndarray:
    """Block ``block`` of standard samples, shape (size, n_variables) (module docstring scheme).

    ``size`` <= SAMPLE_BLOCK gives the first ``size`` rows of the full block.  ``truncate``: a
    standard normal truncated at +-3 (i.e. +- T / 2 once scaled by sigma = T / 6).
    """
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(_check_seed(seed), spawn_key=(int(block),))))
    if not truncate:
        return rng.standard_normal((size, n_variables))
    from scipy.special import ndtri

    u = rng.random((size, n_variables))
    z = ndtri(_PHI_LO + u * (_PHI_HI - _PHI_LO))   # inverse CDF: exact truncation, no rejection
    return np.clip(z, -_THREE, _THREE, out=z)


def _block_sizes(samples):
    full, rest = divmod(samples, SAMPLE_BLOCK)
    return [SAMPLE_BLOCK] * full + ([rest] if rest else [])


def sample_errors(labels, tolerances, samples: int, seed: int = 0, truncate: bool | None = None) -> np.ndarray:
    """The errors the Monte Carlo draws, in mm / rad: (samples, len(labels)).

    With ``labels = maps.variables`` (or :func:`propagation_indices`' ``variables`` attr) these are
    exactly the samples of :func:`monte_carlo_indices` -- e.g. to feed the exact perturbed mechanism.
    """
    samples = _check_count(samples, "samples")
    labels = tuple(labels)
    sigma = _sigmas(tolerances, labels)
    truncate = tolerances.truncate if truncate is None else bool(truncate)
    blocks = [standard_sample_block(seed, b, len(labels), n, truncate) for b, n in enumerate(_block_sizes(samples))]
    out = np.concatenate(blocks, axis=0) * sigma
    if truncate:
        # sigma * 3 may round one ulp above T / 2
        half = 3.0 * sigma
        np.clip(out, -half, half, out=out)
    return out


class _SampleSource:
    """Per-limb standard sample blocks (m_i, L), cached across pose chunks when they fit."""

    def __init__(self, maps, samples, seed, truncate):
        self.sizes = _block_sizes(samples)
        self.seed, self.truncate = seed, truncate
        self.n_var = len(maps.variables)
        self.limb_vars = maps.limb_variables
        need = 8 * samples * sum(len(v) for v in self.limb_vars)
        self._cache = {} if need <= _CACHE_BYTES else None

    def __len__(self):
        return len(self.sizes)

    def block(self, b):
        if self._cache is not None and b in self._cache:
            return self._cache[b]
        z = standard_sample_block(self.seed, b, self.n_var, self.sizes[b], self.truncate)
        per_limb = tuple(np.ascontiguousarray(z[:, v].T) for v in self.limb_vars)
        if self._cache is not None:
            self._cache[b] = per_limb
        return per_limb


def _accumulate_norms(twists, sums, squares, norm2):
    """Add the norms of the 3-row groups of ``twists`` (P, G, 3, T) over samples to sums, squares (P, G).

    ``norm2`` is a work buffer (P, G, T).
    """
    np.einsum("pgct,pgct->pgt", twists, twists, out=norm2)
    squares += norm2.sum(axis=-1)
    np.sqrt(norm2, out=norm2)
    sums += norm2.sum(axis=-1)


def _chunk_moments(maps, source, start, stop):
    """Sums and sums of squares of the norms over all samples for poses start:stop.

    Returns s, q (P, n_limbs, 4) and ps, pq (P, 2) (groups eta_l, eta_a, etac_l, etac_a; platform l, a).
    """
    if stop - start > _POSE_TILE:
        parts = [_chunk_moments(maps, source, a, min(a + _POSE_TILE, stop)) for a in range(start, stop, _POSE_TILE)]
        return tuple(np.concatenate([part[i] for part in parts]) for i in range(4))
    n_real, n_limbs = stop - start, maps.n_limbs
    # Always _POSE_TILE poses (zero-padded): BLAS may round differently for other matrix shapes,
    # and a fixed shape makes every pose's numbers independent of how the poses are chunked.
    P = _POSE_TILE
    stacked = []
    for ind, cou in zip(maps.individual, maps.coupled):
        rows = np.concatenate([ind[start:stop], cou[start:stop]], axis=1)
        padded = np.zeros((P,) + rows.shape[1:])
        padded[:n_real] = rows
        stacked.append(padded.reshape(P * 12, -1))
    s, q = np.zeros((P, n_limbs, 4)), np.zeros((P, n_limbs, 4))
    ps, pq = np.zeros((P, 2)), np.zeros((P, 2))
    full = (np.empty((P * 12, _TILE)), np.empty((P, 6, _TILE)), np.empty((P, 4, _TILE)))
    for b in range(len(source)):
        blocks = source.block(b)
        # Tiles of fixed width keep the work buffers in cache; their width, like the block's,
        # fixes the summation order, so it never depends on the pose chunk.
        for t0 in range(0, source.sizes[b], _TILE):
            T = min(_TILE, source.sizes[b] - t0)
            twists, platform, norm2 = full if T == _TILE else (np.empty((P * 12, T)), np.empty((P, 6, T)),
                                                                np.empty((P, 4, T)))
            grouped = twists.reshape(P, 12, T)
            for k in range(n_limbs):
                np.matmul(stacked[k], blocks[k][:, t0:t0 + T], out=twists)
                if k == 0:
                    np.copyto(platform, grouped[:, 6:])
                else:
                    platform += grouped[:, 6:]   # the platform twist: the sum of the coupled twists
                _accumulate_norms(twists.reshape(P, 4, 3, T), s[:, k], q[:, k], norm2)
            _accumulate_norms(platform.reshape(P, 2, 3, T), ps, pq, norm2[:, :2])
    return s[:n_real], q[:n_real], ps[:n_real], pq[:n_real]


def monte_carlo_indices(maps: PropagationMaps, samples: int = 100_000, seed: int = 0, truncate: bool = False,
                        chunk_poses: int | None = None, progress: bool = False, workers: int = 1) -> dict:
    """Monte-Carlo indices: the mean of the norm over ``samples`` common samples per pose.

    Vectorized as one GEMM per limb, pose chunk and tile of samples:
    ``[individual_i; coupled_i] (P*12, m_i) @ X_i (m_i, T)``; the platform twist is the sum of the
    coupled twists.  Memory: about ``chunk_poses * _TILE * 8 * 22`` bytes of work buffers per worker
    plus the sample cache (at most 512 MiB), independent of the number of poses.

    Parameters
    ----------
    maps : PropagationMaps (S poses)
    samples, seed : see the module docstring for the random-number scheme
    truncate : standard normals truncated at +-3 (errors within +- T / 2)
    chunk_poses : poses per chunk (speed and memory only: the numbers are bit-identical for any value)
    progress : tqdm bar over the pose chunks
    workers : threads over pose chunks (numpy releases the GIL; the numbers do not change)

    Returns
    -------
    dict of arrays: ``eta_l, eta_a, etac_l, etac_a`` (S, n_limbs) and ``platform_l, platform_a`` (S,):
    mean norms (mm, rad); suffix ``_rms``: sample RMS; ``_sem``: standard error of the mean;
    ``_mean``: the mean norm again (the index itself).
    """
    samples = _check_count(samples, "samples")
    seed = _check_seed(seed)
    chunk = DEFAULT_CHUNK_POSES if chunk_poses is None else _check_count(chunk_poses, "chunk_poses")
    workers = _check_count(workers, "workers")
    source = _SampleSource(maps, samples, seed, bool(truncate))
    n_poses, n_limbs = maps.n_poses, maps.n_limbs
    sums = np.zeros((n_poses, n_limbs, 4))      # groups: eta_l, eta_a, etac_l, etac_a
    squares = np.zeros((n_poses, n_limbs, 4))
    platform_sums = np.zeros((n_poses, 2))
    platform_squares = np.zeros((n_poses, 2))
    from tqdm.auto import tqdm

    ranges = [(start, min(start + chunk, n_poses)) for start in range(0, n_poses, chunk)]
    bar = tqdm(total=len(ranges), desc="Monte Carlo", unit="pose chunk", disable=not progress, leave=False)

    def store(bounds, result):
        start, stop = bounds
        sums[start:stop], squares[start:stop], platform_sums[start:stop], platform_squares[start:stop] = result
        bar.update()

    if workers == 1:
        for bounds in ranges:
            store(bounds, _chunk_moments(maps, source, *bounds))
    else:
        from concurrent.futures import ThreadPoolExecutor

        from threadpoolctl import threadpool_limits

        source.block(0)   # fill the cache's first block before the threads start
        # One BLAS thread per worker thread: our threads already fill the cores, and BLAS threads
        # on top of them oversubscribe (measured: 4.6 instead of 16 M pose.samples/s on 2 cores).
        with threadpool_limits(limits=1, user_api="blas"), ThreadPoolExecutor(max_workers=workers) as pool:
            for bounds, result in zip(ranges, pool.map(lambda b: _chunk_moments(maps, source, *b), ranges)):
                store(bounds, result)
    bar.close()
    out = {}
    for g, name in enumerate(_INDEX_NAMES):
        out.update(_moments(name, sums[..., g], squares[..., g], samples))
    for g, name in enumerate(("platform_l", "platform_a")):
        out.update(_moments(name, platform_sums[:, g], platform_squares[:, g], samples))
    return out


def _moments(name, sums, squares, n):
    mean = sums / n
    mean_square = squares / n
    variance = np.maximum(mean_square - mean**2, 0.0) * (n / max(n - 1, 1))
    return {name: mean, name + "_rms": np.sqrt(mean_square), name + "_sem": np.sqrt(variance / n),
            name + "_mean": mean}


# ----------------------------------------------------------------------------------------------
# Datasets
# ----------------------------------------------------------------------------------------------
_UNITS = {"l": "mm", "a": "rad"}
_DESCRIPTIONS = {
    "eta": "individual-limb propagation index (Eq. 17), open-chain error twist of the limb",
    "etac": "coupled propagation index (Eq. 18), platform error from this limb's errors",
    "platform": "index of the full platform error E eps + E_q dq (all limbs together)",
}


def _suffixes(estimator, method):
    mean = ("exact mean of the norm for normal errors" if method == "analytic"
            else "Monte-Carlo mean of the norm")
    return (("", estimator), ("_rms", "RMS"), ("_sem", "standard error of the mean (0: exact)"), ("_mean", mean))


def indices_dataset(values: dict, poses, *, method: str, attrs: dict | None = None, condition=None, feasible=None):
    """Assemble index arrays into a labelled Dataset with the relative deviations (Eqs. 19, 20).

    Parameters
    ----------
    values : dict from :func:`analytic_indices` or :func:`monte_carlo_indices`
    poses : (S, 3) array of (z mm, psi rad, theta rad)

    Returns
    -------
    xarray.Dataset over (pose, limb).
    """
    import xarray as xr

    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    n_limbs = values["eta_l"].shape[-1]
    coords = {
        "pose": np.arange(len(poses)),
        "limb": np.arange(1, n_limbs + 1),
        "z": ("pose", poses[:, 0], {"units": "mm", "long_name": "platform height z"}),
        "psi": ("pose", poses[:, 1], {"units": "rad", "long_name": "rotation psi about the fixed U1 axes"}),
        "theta": ("pose", poses[:, 2], {"units": "rad", "long_name": "rotation theta about u"}),
    }
    data = {}
    estimator = "exact RMS" if method == "analytic" else "Monte-Carlo mean of the norm"
    for base in ("eta", "etac"):
        for part in ("l", "a"):
            name = f"{base}_{part}"
            what = "linear" if part == "l" else "angular"
            for suffix, how in _suffixes(estimator, method):
                data[name + suffix] = (("pose", "limb"), values[name + suffix],
                                       {"units": _UNITS[part], "long_name": f"{what} {_DESCRIPTIONS[base]}, {how}"})
    for part in ("l", "a"):
        what = "linear" if part == "l" else "angular"
        eta, etac = values[f"eta_{part}"], values[f"etac_{part}"]
        data[f"rho_{part}"] = (("pose", "limb"), relative_deviation(eta, etac),
                               {"units": "1", "long_name": f"{what} relative deviation (Eq. 19), (eta - etac) / eta"})
        data[f"eta_{part}_total"] = ("pose", eta.sum(axis=-1),
                                     {"units": _UNITS[part], "long_name": f"terminal {what} error without "
                                      "interactions, sum over limbs of eta (Eq. 20)"})
        data[f"etac_{part}_total"] = ("pose", etac.sum(axis=-1),
                                      {"units": _UNITS[part], "long_name": f"terminal {what} error with "
                                       "interactions, sum over limbs of etac (Eq. 20)"})
        data[f"rho_{part}_terminal"] = ("pose", terminal_relative_deviation(eta, etac),
                                        {"units": "1", "long_name": f"terminal {what} relative deviation (Eq. 20)"})
        for suffix, how in _suffixes(estimator, method):
            data[f"platform_{part}{suffix}"] = ("pose", values[f"platform_{part}{suffix}"],
                                                {"units": _UNITS[part],
                                                 "long_name": f"{what} {_DESCRIPTIONS['platform']}, {how}"})
        data[f"rho_{part}_platform"] = ("pose", relative_deviation(eta.sum(axis=-1), values[f"platform_{part}"]),
                                        {"units": "1", "long_name": f"{what} relative deviation of the full platform "
                                         "error from the sum of the limb indices: 1 - platform / sum_i eta"})
    if feasible is not None:
        coords["feasible"] = ("pose", np.asarray(feasible, dtype=bool),
                              {"long_name": "inside stroke and passive joint limits (indices are computed anyway)"})
    if condition is not None:
        data["condition"] = ("pose", np.asarray(condition, dtype=float),
                             {"units": "1", "long_name": "condition number of the weighted J"})
    ds = xr.Dataset(data, coords=coords, attrs=dict(attrs or {}))
    ds.attrs["method"] = method
    ds.attrs["estimator"] = estimator
    return ds


def _attrs(head, error_model, tolerances, truncate, method, samples, seed, variables):
    import json

    attrs = {
        "title": "error propagation indices (Shen et al. 2024, Eqs. 17-20; pkmerror model.md §9)",
        "mechanism": head.name,
        "preset_hash": head.preset_hash(),
        "model": error_model.model,
        "model_rows": ",".join(error_model.rows),
        "error_set": error_model.error_set,
        "couple_scale_mm": error_model.couple_scale,
        "tolerances": json.dumps(tolerances.to_dict(), sort_keys=True, default=float),
        "tolerance_units": "mm (position, actuator_offset), rad (orientation, passive_joint); sigma = T / 6",
        "truncate": int(bool(truncate)),
        "variables": ",".join(variables),
        "length_unit": "mm",
        "angle_unit": "rad",
    }
    if method == "analytic":
        attrs["mean_norm"] = ("exact (normal errors)" if not truncate else
                              "approximate: normal errors with the truncated variance")
    if method == "montecarlo":
        attrs.update(samples=int(samples), seed=int(seed), sample_block=SAMPLE_BLOCK,
                     rng_scheme="PCG64(SeedSequence(seed, spawn_key=(block,))), block = sample // sample_block, "
                                "common random numbers over poses")
    return attrs


def _mean_to_rms(ds):
    ratios = {}
    for name in _INDEX_NAMES + ("platform_l", "platform_a"):
        r = (ds[name] / ds[name + "_rms"]).values
        ratios[name] = (float(np.min(r)), float(np.max(r)))
    return ratios


def propagation_from_coefficients(error_model: ErrorModel, kin, E, Eq, *, method="analytic", samples=100_000,
                                  seed=0, tolerances=None, truncate=None, chunk_poses=None, progress=False,
                                  condition=None, workers=1):
    """The propagation Dataset from precomputed E, E_q (so a study computes them once).

    Parameters
    ----------
    error_model : ErrorModel   the model E, Eq belong to (error set, couple scale, labels)
    kin : Kinematics (S,);  E : (S, 6, n);  Eq : (S, 6, n_limbs)
    method : "analytic", "montecarlo" or "both" (a ``method`` dimension, analytic first)
    tolerances : Tolerances, optional (default the head's);  truncate : bool, optional (default theirs)

    Returns
    -------
    xarray.Dataset (see :func:`propagation_indices`)
    """
    _check_method(method)
    head = error_model.mech
    tolerances = head.tolerances if tolerances is None else tolerances
    maps = propagation_maps(error_model, kin, E, Eq, tolerances)
    return _dataset_from_maps(error_model, maps, kin.pose.reshape(-1, 3), method=method, samples=samples, seed=seed,
                              tolerances=tolerances, truncate=truncate, chunk_poses=chunk_poses, progress=progress,
                              condition=condition, feasible=np.ravel(kin.feasible), workers=workers)


def _check_method(method):
    if method not in ("analytic", "montecarlo", "both"):
        raise InputError(f"method: must be analytic, montecarlo or both, got {method!r}")


def _concat_maps(parts):
    first = parts[0]
    return PropagationMaps(first.variables, first.sigma, first.limb_variables,
                           tuple(np.concatenate([p.individual[k] for p in parts]) for k in range(first.n_limbs)),
                           tuple(np.concatenate([p.coupled[k] for p in parts]) for k in range(first.n_limbs)))


def _dataset_from_maps(error_model, maps, poses, *, method, samples, seed, tolerances, truncate, chunk_poses,
                       progress, condition, feasible=None, workers=1):
    head = error_model.mech
    truncate = tolerances.truncate if truncate is None else bool(truncate)
    results = []
    for m in (("analytic", "montecarlo") if method == "both" else (method,)):
        if m == "analytic":
            values = analytic_indices(maps, truncate)
        else:
            values = monte_carlo_indices(maps, samples, seed, truncate, chunk_poses, progress, workers)
        ds = indices_dataset(values, poses, method=m, condition=condition, feasible=feasible,
                             attrs=_attrs(head, error_model, tolerances, truncate, m, samples, seed, maps.variables))
        if m == "montecarlo":
            ratios = _mean_to_rms(ds)
            ds.attrs["mean_to_rms_min"] = min(v[0] for v in ratios.values())
            ds.attrs["mean_to_rms_max"] = max(v[1] for v in ratios.values())
        results.append(ds)
    if len(results) == 1:
        return results[0]
    import xarray as xr

    attrs = dict(results[1].attrs)
    attrs["method"] = "analytic,montecarlo"
    attrs["estimator"] = "analytic: exact RMS; montecarlo: mean of the norm over the samples"
    # Not "method": that name would clash with the `method=` keyword of xarray's .sel().
    both = xr.concat(results, dim="estimator", combine_attrs="override")
    both = both.assign_coords(estimator=("estimator", ["analytic", "montecarlo"],
                                         {"long_name": "estimator of the indices"}))
    for name in _INDEX_NAMES + ("platform_l", "platform_a"):
        both[name].attrs["long_name"] = results[0][name].attrs["long_name"].replace(
            "exact RMS", "analytic: exact RMS, montecarlo: mean of the norm")
    both.attrs = attrs
    return both


def _check_poses(poses):
    poses = np.asarray(poses, dtype=float)
    if poses.ndim == 1:
        poses = poses[None, :]
    if poses.ndim != 2 or poses.shape[1] != 3 or len(poses) == 0:
        raise InputError(f"poses: must have shape (N, 3) of (z mm, psi rad, theta rad), got {poses.shape}")
    if not np.all(np.isfinite(poses)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(poses), axis=1))[0])
        raise InputError(f"poses[{bad}]: must be finite (no NaN or inf), got {poses[bad].tolist()}")
    return poses


def propagation_indices(head, poses, method: str = "analytic", model: int | None = None, samples: int = 100_000,
                        seed: int = 0, error_set: str = "paper68", couple_scale: float = 1.0,
                        chunk_poses: int | None = None, progress: bool = False, tolerances=None,
                        truncate: bool | None = None, workers: int = 1):
    """Error propagation indices at ``poses`` (model.md §9, Eqs. 17-20).

    Parameters
    ----------
    head : Mechanism
    poses : array-like (N, 3) or (3,)   (z mm, psi rad, theta rad), e.g. ``reachable_workspace(head).poses``
    method : "analytic" (exact RMS), "montecarlo" (mean norm over samples) or "both"
    model : int, optional    error model for the coupled indices (default the preset's, 4 = all wrenches)
    samples, seed : Monte-Carlo sample count per pose and seed (module docstring: scheme)
    error_set : "paper68" | "minimal61";  couple_scale : L in mm (model 4's couple-row weight)
    chunk_poses : poses per Monte-Carlo chunk (memory / speed only, never the numbers)
    progress : tqdm progress bars
    tolerances : Tolerances, optional (default ``head.tolerances``); truncate : override their truncation
    workers : threads for the Monte Carlo (bit-identical results; best with OPENBLAS_NUM_THREADS=1)

    Returns
    -------
    xarray.Dataset
        dims ``pose``, ``limb`` (1..n) [, ``method``]; coordinates z (mm), psi, theta (rad);
        ``eta_l, eta_a`` (Eq. 17), ``etac_l, etac_a`` (Eq. 18), ``rho_l, rho_a`` (Eq. 19) over
        (pose, limb); ``eta_*_total, etac_*_total, rho_*_terminal`` (Eq. 20) and ``platform_*``,
        ``rho_*_platform`` (full platform error) over pose; ``*_rms`` and ``*_sem`` alongside;
        ``condition`` of J.  Units in each variable's attrs (mm, rad, 1); method, model, tolerances,
        samples, seed in the Dataset attrs.

    Raises
    ------
    InputError
        Bad options, or a pose that is unreachable or singular (E undefined there).
    """
    poses = _check_poses(poses)
    error_model = ErrorModel(head, model=model, error_set=error_set, couple_scale=couple_scale)
    _check_method(method)
    if method != "analytic":
        _check_count(samples, "samples")
        _check_seed(seed)
    if chunk_poses is not None:
        _check_count(chunk_poses, "chunk_poses")
    _check_count(workers, "workers")
    tolerances = head.tolerances if tolerances is None else tolerances
    from tqdm.auto import tqdm

    parts, conditions, feasible, valid, reasons = [], [], [], [], []
    for start in tqdm(range(0, len(poses), _MODEL_CHUNK), desc="error model", unit="chunk",
                      disable=not progress, leave=False):
        chunk = poses[start:start + _MODEL_CHUNK]
        kin = inverse_kinematics(head, chunk[:, 0], chunk[:, 1], chunk[:, 2])
        c = error_model.evaluate(kin)
        # valid: the numbers exist; a valid pose may still be outside the limits (kin.reason says why).
        reason = np.where(c.valid, kin.reason, np.where((kin.status & 1) != 0, "unreachable", "singular"))
        chunk_valid = np.array(c.valid)
        if not np.all(c.valid):
            # Unreachable or singular poses are flagged (valid / reason) and left out of the numbers.
            ok = c.valid
            kin = inverse_kinematics(head, chunk[ok, 0], chunk[ok, 1], chunk[ok, 2])
            c = error_model.evaluate(kin)
        if kin.shape[0]:
            parts.append(propagation_maps(error_model, kin, c.E, c.Eq, tolerances))
        conditions.append(c.condition)
        feasible.append(kin.feasible)
        valid.append(chunk_valid)
        reasons.append(reason)
    valid = np.concatenate(valid)
    if not parts:
        raise InputError("poses: no pose is reachable and non-singular")
    maps = _concat_maps(parts) if len(parts) > 1 else parts[0]
    ds = _dataset_from_maps(error_model, maps, poses[valid], method=method, samples=samples, seed=seed,
                            tolerances=tolerances, truncate=truncate, chunk_poses=chunk_poses, progress=progress,
                            condition=np.concatenate(conditions), feasible=np.concatenate(feasible),
                            workers=workers)
    if not np.all(valid):
        ds = ds.assign_coords(pose=np.flatnonzero(valid)).reindex(pose=np.arange(len(poses)))
        ds = ds.assign_coords(z=("pose", poses[:, 0], ds["z"].attrs), psi=("pose", poses[:, 1], ds["psi"].attrs),
                              theta=("pose", poses[:, 2], ds["theta"].attrs))
        if "feasible" in ds.coords or "feasible" in ds:
            ds["feasible"] = ds["feasible"].fillna(False).astype(bool)
    ds["valid"] = ("pose", valid, {"long_name": "pose reachable and J non-singular; NaN indices where False"})
    ds["reason"] = ("pose", np.concatenate(reasons).astype(str),
                    {"long_name": "why a pose is not valid or not feasible ('' for a feasible pose)"})
    return ds


# ----------------------------------------------------------------------------------------------
# Tables 8 and 9
# ----------------------------------------------------------------------------------------------
def _select(ds, method):
    if "estimator" in ds.dims:
        methods = list(ds["estimator"].values)
        method = methods[0] if method is None else method
        if method not in methods:
            raise InputError(f"method: must be one of {', '.join(methods)}, got {method!r}")
        return ds.sel(estimator=method).drop_vars("estimator"), method
    if method is not None and method != ds.attrs.get("method"):
        raise InputError(f"method: the Dataset holds {ds.attrs.get('method')}, got {method!r}")
    return ds, ds.attrs.get("method")


def _table_poses(ds):
    """The poses Tables 8 and 9 average over: valid (numbers exist) and feasible (inside the limits).

    Returns the reduced Dataset and how many poses were left out; none left raises InputError.
    """
    keep = np.ones(ds.sizes["pose"], dtype=bool)
    for name in ("valid", "feasible"):
        if name in ds.variables:
            keep &= np.asarray(ds[name].values, dtype=bool)
    if not keep.any():
        raise InputError("tables: no valid, feasible pose to average over")
    return ds.isel(pose=np.flatnonzero(keep)), int((~keep).sum())


def _deviations(ds, statistic):
    """Pointwise rho arrays from the Dataset's indices of ``statistic``: "index", "rms" or "mean"."""
    if statistic not in ("index", "rms", "mean"):
        raise InputError(f"statistic: must be index, rms or mean, got {statistic!r}")
    suffix = "" if statistic == "index" else "_" + statistic
    out = {}
    for part in ("l", "a"):
        eta, etac = ds[f"eta_{part}{suffix}"].values, ds[f"etac_{part}{suffix}"].values
        out[f"rho_{part}"] = relative_deviation(eta, etac)                                   # Eq. 19
        out[f"rho_{part}_terminal"] = terminal_relative_deviation(eta, etac)                 # Eq. 20
        out[f"rho_{part}_platform"] = relative_deviation(eta.sum(axis=-1), ds[f"platform_{part}{suffix}"].values)
    return out


def limb_deviation_table(ds, method: str | None = None, statistic: str = "index"):
    """Table 8: workspace mean and maximum of rho_l,i and rho_a,i (Eq. 19), percent, per limb.

    ``ds``: a :func:`propagation_indices` Dataset over the workspace poses; with a ``method``
    dimension, ``method`` picks one (default the first).  ``statistic``: the indices the deviations
    are taken of -- "index" (the method's own: RMS for analytic, mean norm for Monte Carlo), "rms"
    or "mean" (the mean norm, exact for analytic: what the paper's Monte Carlo converges to).
    The paper's surviving averages are beside ours.

    Returns
    -------
    pandas.DataFrame indexed by limb; ``.attrs`` holds ``note``, ``method`` and ``statistic``.
    """
    import pandas as pd

    ds, method = _select(ds, method)
    ds, excluded = _table_poses(ds)
    rho = _deviations(ds, statistic)
    limbs = [int(v) for v in ds["limb"].values]
    table = pd.DataFrame({
        "rho_l mean %": 100 * rho["rho_l"].mean(axis=0),
        "rho_l max %": 100 * rho["rho_l"].max(axis=0),
        "rho_a mean %": 100 * rho["rho_a"].mean(axis=0),
        "rho_a max %": 100 * rho["rho_a"].max(axis=0),
        "paper rho_l mean %": [PAPER_TABLE8["rho_l_mean"].get(i, np.nan) for i in limbs],
    }, index=pd.Index(limbs, name="limb"))
    table.attrs.update(note=PAPER_NOTE, method=method, statistic=statistic, poses=int(ds.sizes["pose"]),
                       excluded_poses=excluded)
    return table


def terminal_deviation_table(ds, method: str | None = None, statistic: str = "index"):
    """Table 9: workspace mean and maximum of the terminal rho_l, rho_a (Eq. 20), percent.

    Also the rows of the full platform error (all limbs at once), ``1 - platform / sum_i eta_i``.
    ``method``, ``statistic`` as for :func:`limb_deviation_table`.

    Returns
    -------
    pandas.DataFrame indexed by quantity; ``.attrs`` holds ``note``, ``method`` and ``statistic``.
    """
    import pandas as pd

    ds, method = _select(ds, method)
    ds, excluded = _table_poses(ds)
    rho = _deviations(ds, statistic)
    rows = [("rho_l (Eq. 20)", "rho_l_terminal", PAPER_TABLE9["rho_l_mean"]),
            ("rho_a (Eq. 20)", "rho_a_terminal", np.nan),
            ("rho_l platform", "rho_l_platform", np.nan),
            ("rho_a platform", "rho_a_platform", np.nan)]
    table = pd.DataFrame({
        "mean %": [100 * float(np.mean(rho[v])) for _, v, _ in rows],
        "max %": [100 * float(np.max(rho[v])) for _, v, _ in rows],
        "paper mean %": [p for _, _, p in rows],
    }, index=pd.Index([r[0] for r in rows], name="quantity"))
    table.attrs.update(note=PAPER_NOTE, method=method, statistic=statistic, poses=int(ds.sizes["pose"]),
                       excluded_poses=excluded)
    return table
