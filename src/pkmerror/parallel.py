"""The executor seam: serial (the default) or a Dask cluster, and the Monte Carlo on top of it.

Executors
---------
:func:`get_executor` gives an :class:`Executor`: serial (``get_executor()``: a plain loop in this
process), a local cluster (``workers=N``: ``N`` single-threaded worker processes listening on
127.0.0.1 only) or an existing cluster (``scheduler="tcp://host:8786"``).  It is a context
manager that closes what it started (never a cluster it only joined).  :func:`map_chunks` and
:func:`imap_chunks` run a function over a list of work items and give the results **in item
order**, whoever computed them.  Every pkmerror function that takes ``executor=`` accepts
``None`` (serial), an :class:`Executor`, a ``dask.distributed.Client``, or a dict
``{"workers": N}`` / ``{"scheduler": ADDRESS}`` (see :func:`using_executor`).

Determinism
-----------
Work is split into items whose results do not depend on who computes them, and results are
reduced in item order on the caller's side.  :func:`distributed_monte_carlo` goes further and
gives **the same bits as** :func:`pkmerror.propagation.monte_carlo_indices`, whatever the number
of workers, the pose chunk size and the number of sample blocks per work item:

* the random stream is keyed by sample block (``PCG64(SeedSequence(seed, spawn_key=(block,)))``,
  the propagation module's scheme), so a block is the same numbers wherever it is drawn;
* a work item is (pose chunk, range of sample blocks); it runs the propagation module's own
  kernel once per GEMM tile of samples (``propagation._TILE``) and returns each tile's sums of
  the norms and squared norms -- it does *not* add the tiles up;
* the caller adds the tile sums into each pose's accumulators in global tile order, exactly the
  sequence of additions of the serial code.  The per-pose arithmetic does not depend on how the
  poses are chunked (the propagation kernel runs its GEMMs on zero-padded pose tiles of a fixed
  size): checked bit for bit by ``tests/test_parallel.py`` against ``monte_carlo_indices`` with
  other chunk sizes, blocks per item, serial and on a 2-worker cluster.

Units: mm and rad, as everywhere.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from .errors_base import InputError

__all__ = [
    "Executor",
    "get_executor",
    "using_executor",
    "map_chunks",
    "imap_chunks",
    "distributed_monte_carlo",
    "distributed_propagation",
    "DEFAULT_BLOCKS_PER_PART",
]

#: sample blocks (of propagation.SAMPLE_BLOCK samples) per Monte-Carlo work item (speed and
#: checkpoint granularity only, never the numbers)
DEFAULT_BLOCKS_PER_PART = 8
#: poses per error-model evaluation on the caller's side (memory only)
_MODEL_CHUNK = 2048
#: glibc mmap threshold of local-cluster workers, bytes (speed only; see get_executor)
WORKER_MMAP_THRESHOLD = 64 * 2**20
#: largest per-process cache of standard sample blocks, bytes (memory only)
_BLOCK_CACHE_BYTES = 64 * 2**20


# Dask ships heads to its workers: pkmerror.mechanism registers the pickling of their read-only
# mappings (copyreg), so importing it here is all that is needed.
from . import mechanism as _mechanism  # noqa: E402,F401


# ----------------------------------------------------------------------------------------------
# Executors
# ----------------------------------------------------------------------------------------------
class Executor:
    """Where work items run: this process (serial) or a Dask cluster.

    Attributes
    ----------
    kind : "serial" | "local" | "scheduler"
        serial loop; a local cluster this object started; an existing cluster it joined.
    client : dask.distributed.Client or None
    address : str or None   the scheduler address (tcp://127.0.0.1:port for a local cluster)
    """

    def __init__(self, kind="serial", client=None, cluster=None, owns_client=False):
        self.kind = kind
        self.client = client
        self._cluster = cluster
        self._owns_client = owns_client

    @property
    def address(self):
        return None if self.client is None else self.client.scheduler.address

    @property
    def n_workers(self) -> int:
        """Worker processes (1 for serial)."""
        if self.client is None:
            return 1
        return max(1, len(self.client.scheduler_info().get("workers", {})))

    @property
    def n_threads(self) -> int:
        """Worker threads in all (1 for serial): how many work items run at once."""
        if self.client is None:
            return 1
        workers = self.client.scheduler_info().get("workers", {})
        return max(1, sum(int(w.get("nthreads", 1)) for w in workers.values()))

    def describe(self) -> str:
        """One line for logs and run records: "serial", "local cluster, 2 workers at tcp://...", ..."""
        if self.client is None:
            return "serial"
        what = "local cluster" if self.kind == "local" else "cluster"
        return f"{what}, {self.n_workers} workers ({self.n_threads} threads) at {self.address}"

    def close(self):
        """Close the client and the local cluster if this object started them; idempotent."""
        client, cluster = self.client, self._cluster
        self.client, self._cluster = None, None
        if client is not None and self._owns_client:
            with contextlib.suppress(Exception):
                client.close()
        if cluster is not None:
            with contextlib.suppress(Exception):
                cluster.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def __repr__(self):
        return f"Executor({self.describe()})"


def _import_distributed(option):
    try:
        import distributed
    except ImportError:   # pragma: no cover - dask is a declared extra
        raise InputError(f"{option}: needs dask.distributed (pip install 'pkmerror[distributed]')") from None
    return distributed


def get_executor(workers: int | None = None, scheduler: str | None = None, *, timeout: float = 30.0) -> Executor:
    """Serial (default), a local Dask cluster of ``workers`` processes, or the cluster at ``scheduler``.

    Parameters
    ----------
    workers : int >= 1, optional
        Start ``LocalCluster(n_workers=workers, threads_per_worker=1, processes=True)`` listening
        on 127.0.0.1 only (scheduler, workers and the status page on random loopback ports).
    scheduler : str, optional
        Address of a running scheduler, e.g. ``"tcp://10.0.0.5:8786"`` (``dask scheduler`` /
        ``dask worker ADDRESS``); its workers need pkmerror installed.
    timeout : float
        Seconds to wait for the cluster.

    Returns
    -------
    Executor
        A context manager: ``with get_executor(workers=2) as ex: ...`` closes the local cluster.

    Raises
    ------
    InputError
        Both options, a bad count, or a scheduler that cannot be reached.
    """
    if workers is not None and scheduler is not None:
        raise InputError("workers, scheduler: give one of them, not both")
    if workers is None and scheduler is None:
        return Executor("serial")
    if scheduler is not None:
        if not isinstance(scheduler, str) or not scheduler.strip():
            raise InputError(f"scheduler: must be an address like tcp://host:8786, got {scheduler!r}")
        distributed = _import_distributed("scheduler")
        try:
            client = distributed.Client(scheduler.strip(), timeout=f"{timeout}s", set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            message = " ".join(str(exc).split())[:160] or type(exc).__name__
            raise InputError(f"scheduler {scheduler}: cannot connect ({message})") from None
        return Executor("scheduler", client=client, owns_client=True)
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise InputError(f"workers: must be an integer >= 1, got {workers!r}")
    distributed = _import_distributed("workers")
    import dask

    # Dask starts workers with MALLOC_TRIM_THRESHOLD_=65536, which freezes glibc's mmap threshold
    # at 128 kB: every large numpy temporary is then mmapped and unmapped, and these workloads
    # run ~1.7x slower than in a plain process.  A 64 MiB mmap threshold restores the speed
    # (an explicit MALLOC_MMAP_THRESHOLD_ in the environment takes precedence).
    with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_MMAP_THRESHOLD_": WORKER_MMAP_THRESHOLD}):
        cluster = distributed.LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                                           host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                           silence_logs=logging.ERROR)
    try:
        client = distributed.Client(cluster, timeout=f"{timeout}s", set_as_default=False)
        client.wait_for_workers(int(workers), timeout=timeout)
    except BaseException:
        cluster.close()
        raise
    return Executor("local", client=client, cluster=cluster, owns_client=True)


@contextlib.contextmanager
def using_executor(executor=None):
    """An :class:`Executor` for any accepted ``executor=`` value; closes only what it opened.

    ``None`` -> serial; an :class:`Executor` -> itself; a ``dask.distributed.Client`` -> wrapped
    (not closed); a dict with ``workers`` and/or ``scheduler`` (``None`` values allowed: serial)
    -> :func:`get_executor` (closed on exit).
    """
    if executor is None:
        yield Executor("serial")
        return
    if isinstance(executor, Executor):
        yield executor
        return
    if isinstance(executor, dict):
        unknown = set(executor) - {"workers", "scheduler"}
        if unknown:
            raise InputError(f"executor: unknown key {sorted(unknown)[0]!r} (allowed: workers, scheduler)")
        with get_executor(executor.get("workers"), executor.get("scheduler")) as ex:
            yield ex
        return
    if hasattr(executor, "submit") and hasattr(executor, "scheduler_info"):   # a dask Client
        yield Executor("scheduler", client=executor, owns_client=False)
        return
    raise InputError(f"executor: must be None, an Executor, a dask Client or a dict, got {type(executor).__name__}")


def imap_chunks(func, items, executor=None, progress: bool = False, desc: str = "chunks", window: int | None = None):
    """Apply ``func`` to every item; yield the results in item order as they become available.

    Parameters
    ----------
    func : callable(item) -> result
        A module-level function (it is shipped to the workers).
    items : iterable   (consumed lazily: at most ``window`` items are in flight)
    executor : see :func:`using_executor`
    progress : bool   a tqdm bar over items
    window : int, optional
        Items submitted ahead of the one being consumed (Dask only; default 4 per worker thread,
        at least 8): bounds the memory of results waiting to be consumed.

    Yields
    ------
    the results, ``func(items[0]), func(items[1]), ...``
    """
    from tqdm.auto import tqdm

    total = len(items) if hasattr(items, "__len__") else None
    with using_executor(executor) as ex, tqdm(total=total, desc=desc, unit="chunk", disable=not progress,
                                              leave=False) as bar:
        if ex.client is None:
            for item in items:
                result = func(item)
                bar.update()
                yield result
            return
        window = max(8, 4 * ex.n_threads) if window is None else max(1, int(window))
        source = iter(items)
        pending = []
        exhausted = False
        try:
            while True:
                while not exhausted and len(pending) < window:
                    try:
                        item = next(source)
                    except StopIteration:
                        exhausted = True
                        break
                    pending.append(ex.client.submit(func, item, pure=False))
                if not pending:
                    break
                future = pending.pop(0)
                result = future.result()
                future.release()
                bar.update()
                yield result
        finally:
            for future in pending:
                with contextlib.suppress(Exception):
                    future.cancel()


def map_chunks(func, items, executor=None, progress: bool = False, desc: str = "chunks") -> list:
    """``[func(item) for item in items]``, computed on ``executor``; results in item order."""
    return list(imap_chunks(func, items, executor, progress=progress, desc=desc))


# ----------------------------------------------------------------------------------------------
# Distributed Monte Carlo (bit-identical to propagation.monte_carlo_indices)
# ----------------------------------------------------------------------------------------------
_block_cache: OrderedDict = OrderedDict()


def _limb_blocks(seed, block, n_var, size, truncate, limb_variables):
    """Standard sample block ``block``, split per limb as (m_i, size) C arrays (cached per process)."""
    from .propagation import standard_sample_block

    key = (seed, block, n_var, size, truncate, tuple(tuple(int(i) for i in v) for v in limb_variables))
    if key in _block_cache:
        _block_cache.move_to_end(key)
        return _block_cache[key]
    z = standard_sample_block(seed, block, n_var, size, truncate)
    # Exactly the propagation module's split (``_SampleSource.block``), so the GEMM operands match.
    per_limb = tuple(np.ascontiguousarray(z[:, v].T) for v in limb_variables)
    _block_cache[key] = per_limb
    while _block_cache and sum(a.nbytes for b in _block_cache.values() for a in b) > _BLOCK_CACHE_BYTES:
        _block_cache.popitem(last=False)
    return per_limb


@dataclass(frozen=True)
class _MonteCarloPart:
    """One work item: a pose chunk and a range of sample blocks."""

    chunk: int
    maps: object            # PropagationMaps of the chunk's P poses
    seed: int
    truncate: bool
    blocks: tuple           # block indices, ascending
    block_sizes: tuple      # samples in each of those blocks


class _TileSource:
    """One GEMM tile of samples, in the sample-source protocol of ``propagation._chunk_moments``
    (``len``, ``sizes``, ``block(b)``): the per-limb views of the tile's columns of its block."""

    def __init__(self, views, size):
        self._views = views
        self.sizes = [size]

    def __len__(self):
        return 1

    def block(self, b):
        return self._views


def _monte_carlo_part(part: _MonteCarloPart) -> dict:
    """Tile sums of one work item: the addends of the serial code, in its order, not yet added.

    The propagation module's own kernel (``_chunk_moments``) runs once per tile of samples, on the
    very operands the serial run uses (views of the same sample block), starting from zero: what
    it returns is exactly the tile's addend to the serial accumulators.

    Returns dict of arrays: ``sums``, ``squares`` (n_tiles, P, n_limbs, 4) over the groups
    eta_l, eta_a, etac_l, etac_a; ``platform_sums``, ``platform_squares`` (n_tiles, P, 2).
    """
    from .propagation import _TILE, _chunk_moments

    maps = part.maps
    P = maps.n_poses
    out = {name: [] for name in _STATE_KEYS}
    for block, size in zip(part.blocks, part.block_sizes):
        per_limb = _limb_blocks(part.seed, block, len(maps.variables), size, part.truncate, maps.limb_variables)
        for t0 in range(0, size, _TILE):
            T = min(_TILE, size - t0)
            tile = _TileSource(tuple(a[:, t0:t0 + T] for a in per_limb), T)
            for name, addend in zip(_STATE_KEYS, _chunk_moments(maps, tile, 0, P)):
                out[name].append(addend)
    return {name: np.stack(values) for name, values in out.items()}


_STATE_KEYS = ("sums", "squares", "platform_sums", "platform_squares")


def _empty_state(P, n_limbs):
    return {"sums": np.zeros((P, n_limbs, 4)), "squares": np.zeros((P, n_limbs, 4)),
            "platform_sums": np.zeros((P, 2)), "platform_squares": np.zeros((P, 2))}


def _fold(state, tile_sums):
    """Add a part's tile sums into a chunk's accumulators, tile by tile (the serial order)."""
    for name, acc in state.items():
        for addend in tile_sums[name]:
            acc += addend


def maps_digest(maps) -> str:
    """SHA-256 (16 hex digits) of the sigma-scaled maps: what a Monte-Carlo run samples through."""
    h = hashlib.sha256()
    h.update(json.dumps([list(maps.variables), [list(map(int, v)) for v in maps.limb_variables]]).encode())
    for array in (maps.sigma, *maps.individual, *maps.coupled):
        a = np.ascontiguousarray(array, dtype=float)
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def _check_count(value, name):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise InputError(f"{name}: must be an integer >= 1, got {value!r}")
    return int(value)


def _check_seed(seed):
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed: must be an integer >= 0, got {seed!r}")
    return int(seed)


def distributed_monte_carlo(maps, samples: int = 100_000, seed: int = 0, truncate: bool = False, executor=None,
                            checkpoint=None, *, resume: bool = False, settings: dict | None = None,
                            chunk_poses: int | None = None, blocks_per_part: int | None = None,
                            progress: bool = False) -> dict:
    """:func:`pkmerror.propagation.monte_carlo_indices`, spread over an executor, with checkpoints.

    Same arguments and the same result, bit for bit (module docstring), plus:

    Parameters
    ----------
    maps : PropagationMaps (S poses)
    executor : None | Executor | dask Client | dict   (:func:`using_executor`)
    checkpoint : path, optional
        Directory for a resumable run (:mod:`pkmerror.checkpoint`): a manifest of the settings and
        one part per pose chunk, rewritten atomically each time the chunk advances.
    resume : bool
        Continue the run in ``checkpoint`` (its settings must match, else InputError).
    settings : dict, optional
        Extra settings recorded in (and checked against) the manifest, e.g. the head's preset hash.
    chunk_poses : int    poses per work item (default ``propagation.DEFAULT_CHUNK_POSES``)
    blocks_per_part : int   sample blocks per work item (default 8; any value, same numbers)

    Returns
    -------
    dict of arrays, as :func:`~pkmerror.propagation.monte_carlo_indices`: ``eta_l, eta_a, etac_l,
    etac_a`` (S, n_limbs), ``platform_l, platform_a`` (S,) mean norms (mm, rad), with ``_rms``,
    ``_sem`` and ``_mean``.
    """
    from . import propagation as prop

    samples = _check_count(samples, "samples")
    seed = _check_seed(seed)
    truncate = bool(truncate)
    chunk = prop.DEFAULT_CHUNK_POSES if chunk_poses is None else _check_count(chunk_poses, "chunk_poses")
    per_part = DEFAULT_BLOCKS_PER_PART if blocks_per_part is None else _check_count(blocks_per_part,
                                                                                    "blocks_per_part")
    n_poses, n_limbs = maps.n_poses, maps.n_limbs
    sizes = prop._block_sizes(samples)
    n_blocks = len(sizes)
    starts = list(range(0, n_poses, chunk))

    store = None
    states, done = {}, {}
    if checkpoint is not None:
        from .checkpoint import MonteCarloCheckpoint

        record = dict(settings or {})
        record.update(scheme="pkmerror-montecarlo-1", maps_digest=maps_digest(maps), samples=samples, seed=seed,
                      truncate=truncate, chunk_poses=chunk, n_poses=n_poses, n_limbs=n_limbs,
                      sample_block=prop.SAMPLE_BLOCK, tile=prop._TILE)
        store = MonteCarloCheckpoint.open(checkpoint, record, n_chunks=len(starts), resume=resume)
        for c, (state, blocks_done) in store.load_parts().items():
            states[c], done[c] = state, blocks_done
    elif resume:
        raise InputError("resume: needs a checkpoint directory")

    for c, start in enumerate(starts):
        P = min(start + chunk, n_poses) - start
        states.setdefault(c, _empty_state(P, n_limbs))
        done.setdefault(c, 0)
        expected = _empty_state(P, n_limbs)
        if any(states[c][k].shape != expected[k].shape for k in expected) or not 0 <= done[c] <= n_blocks:
            raise InputError(f"checkpoint {checkpoint}: part of chunk {c} does not fit this run (shape or blocks_done)")

    # Round-major order: round r holds every chunk's r-th range of blocks, so each chunk's ranges
    # are consumed in block order (the fold order) while the workers share the same sample blocks.
    plan = []
    remaining = {c: list(range(done[c], n_blocks)) for c in range(len(starts))}
    rounds = max((math.ceil(len(r) / per_part) for r in remaining.values()), default=0)
    for r in range(rounds):
        for c in range(len(starts)):
            blocks = tuple(remaining[c][r * per_part:(r + 1) * per_part])
            if blocks:
                plan.append((c, blocks))

    class _Items:
        # lazy, with a length for the progress bar
        def __len__(self):
            return len(plan)

        def __iter__(self):
            for c, blocks in plan:
                chunk_maps = maps.take(slice(starts[c], min(starts[c] + chunk, n_poses)))
                yield _MonteCarloPart(c, chunk_maps, seed, truncate, blocks, tuple(sizes[b] for b in blocks))

    for (c, blocks), tile_sums in zip(plan, imap_chunks(_monte_carlo_part, _Items(), executor, progress=progress,
                                                        desc="Monte Carlo")):
        if blocks[0] != done[c]:   # pragma: no cover - the plan guarantees it
            raise AssertionError("Monte-Carlo parts folded out of order")
        _fold(states[c], tile_sums)
        done[c] = blocks[-1] + 1
        if store is not None:
            store.save_part(c, states[c], done[c], (starts[c], starts[c] + len(states[c]["sums"])))

    sums = np.concatenate([states[c]["sums"] for c in range(len(starts))]) if starts else np.zeros((0, n_limbs, 4))
    squares = np.concatenate([states[c]["squares"] for c in range(len(starts))]) if starts else sums.copy()
    psums = np.concatenate([states[c]["platform_sums"] for c in range(len(starts))]) if starts else np.zeros((0, 2))
    psquares = np.concatenate([states[c]["platform_squares"] for c in range(len(starts))]) if starts else psums.copy()
    out = {}
    for g, name in enumerate(prop._INDEX_NAMES):
        out.update(prop._moments(name, sums[..., g], squares[..., g], samples))
    for g, name in enumerate(("platform_l", "platform_a")):
        out.update(prop._moments(name, psums[:, g], psquares[:, g], samples))
    if store is not None:
        store.mark_complete()
    return out


# ----------------------------------------------------------------------------------------------
# The propagation Dataset, distributed, with unreachable / singular poses flagged
# ----------------------------------------------------------------------------------------------
def pose_health(head, error_model, poses):
    """Which poses have an error model, and why not.

    Returns
    -------
    valid : (N,) bool        reachable and J non-singular: E, E_q defined (the indices are computed)
    feasible : (N,) bool     also inside the stroke and the passive joint limits
    condition : (N,)         condition number of the weighted J (inf where unreachable / singular)
    reason : (N,) str        "" where valid and feasible; else e.g. "unreachable", "stroke",
                             "passive joint limit", "singular (condition 3e+12)"
    """
    from .kinematics import NO_SOLUTION, inverse_kinematics

    n = len(poses)
    valid = np.empty(n, dtype=bool)
    feasible = np.empty(n, dtype=bool)
    condition = np.empty(n)
    reason = np.empty(n, dtype=object)
    for start in range(0, n, _MODEL_CHUNK):
        sl = slice(start, start + _MODEL_CHUNK)
        chunk = poses[sl]
        kin = inverse_kinematics(head, chunk[:, 0], chunk[:, 1], chunk[:, 2])
        c = error_model.evaluate(kin)
        valid[sl], feasible[sl] = c.valid, kin.feasible
        # no J without a real IK solution: report inf there, not whatever the NaN-free parts gave
        condition[sl] = np.where(np.isnan(c.condition) | ((kin.status & NO_SOLUTION) != 0), np.inf, c.condition)
        texts = kin.reason.astype(object)
        singular = ~c.valid & ((kin.status & NO_SOLUTION) == 0)
        for i in np.flatnonzero(singular):
            note = f"singular (condition {c.condition[i]:.3g})"
            texts[i] = note if not texts[i] else f"{texts[i]}, {note}"
        reason[sl] = texts
    return valid, feasible, condition, reason.astype(str)


def _valid_maps(head, error_model, poses, tolerances):
    from .kinematics import inverse_kinematics
    from .propagation import _concat_maps, propagation_maps

    parts, conditions = [], []
    # The chunks of propagation_indices (E does not depend on the batch either way).
    for start in range(0, len(poses), _MODEL_CHUNK):
        chunk = poses[start:start + _MODEL_CHUNK]
        kin = inverse_kinematics(head, chunk[:, 0], chunk[:, 1], chunk[:, 2])
        c = error_model.evaluate(kin)
        parts.append(propagation_maps(error_model, kin, c.E, c.Eq, tolerances))
        conditions.append(c.condition)
    return (_concat_maps(parts) if len(parts) > 1 else parts[0]), np.concatenate(conditions)


def poses_digest(poses) -> str:
    """SHA-256 (16 hex digits) of the poses as float64 (N, 3)."""
    return hashlib.sha256(np.ascontiguousarray(poses, dtype=float).tobytes()).hexdigest()[:16]


def distributed_propagation(head, poses, samples: int = 100_000, seed: int = 0, executor=None, checkpoint=None, *,
                            resume: bool = False, model: int | None = None, error_set: str = "paper68",
                            couple_scale: float = 1.0, tolerances=None, truncate: bool | None = None,
                            chunk_poses: int | None = None, blocks_per_part: int | None = None,
                            progress: bool = False):
    """``propagation_indices(head, poses, method="montecarlo", ...)`` on an executor, resumable.

    The same Dataset and the same numbers at every valid pose, plus ``valid``, ``feasible`` and
    ``reason`` over ``pose``.  Poses that are unreachable or singular (no error model) are
    *flagged, not refused*: their indices are NaN -- only theirs, marked by ``valid == False``
    and a ``reason`` -- and the valid poses get exactly the numbers they would get alone.
    Reachable poses outside the stroke or the joint limits are computed (as propagation_indices
    does) and flagged by ``feasible == False``.

    Parameters
    ----------
    head : Mechanism
    poses : array-like (N, 3) or (3,)   (z mm, psi rad, theta rad)
    samples, seed : Monte-Carlo samples per pose and seed (propagation module's scheme)
    executor : None | Executor | dask Client | dict   (:func:`using_executor`)
    checkpoint : path, optional   resumable run directory (:mod:`pkmerror.checkpoint`)
    resume : bool                 continue the run in ``checkpoint`` (settings must match)
    model, error_set, couple_scale, tolerances, truncate : as :func:`pkmerror.propagation.propagation_indices`
    chunk_poses, blocks_per_part : work-item size (never the numbers)

    Returns
    -------
    xarray.Dataset over (pose, limb): the variables of ``propagation_indices(method="montecarlo")``
    and ``valid``, ``feasible`` (bool), ``reason`` (str) over pose; attrs as there, plus
    ``invalid_poses`` and ``executor``.

    Raises
    ------
    InputError
        Malformed poses or options, no valid pose at all, or a checkpoint of other settings.
    """
    from . import __version__
    from .model import ErrorModel
    from .propagation import DEFAULT_CHUNK_POSES, _attrs, _check_poses, _mean_to_rms, indices_dataset

    poses = _check_poses(poses)
    error_model = ErrorModel(head, model=model, error_set=error_set, couple_scale=couple_scale)
    samples = _check_count(samples, "samples")
    seed = _check_seed(seed)
    tolerances = head.tolerances if tolerances is None else tolerances
    truncate = tolerances.truncate if truncate is None else bool(truncate)
    valid, feasible, condition, reason = pose_health(head, error_model, poses)
    if not np.any(valid):
        raise InputError(f"poses: none of the {len(poses)} poses is reachable and non-singular "
                         f"(first: {reason[0] or 'invalid'})")
    index = np.flatnonzero(valid)
    maps, valid_condition = _valid_maps(head, error_model, poses[index], tolerances)
    settings = dict(head=head.name, preset_hash=head.preset_hash(), poses_digest=poses_digest(poses[index]),
                    model=error_model.model, error_set=error_model.error_set, couple_scale=error_model.couple_scale,
                    tolerances=json.dumps(tolerances.to_dict(), sort_keys=True, default=float),
                    pkmerror_version=__version__, numpy_version=np.__version__)
    with using_executor(executor) as ex:
        values = distributed_monte_carlo(maps, samples, seed, truncate, ex, checkpoint, resume=resume,
                                         settings=settings, chunk_poses=chunk_poses,
                                         blocks_per_part=blocks_per_part, progress=progress)
        where = ex.describe()
    attrs = _attrs(head, error_model, tolerances, truncate, "montecarlo", samples, seed, maps.variables)
    ds = indices_dataset(values, poses[index], method="montecarlo", condition=valid_condition, attrs=attrs)
    ratios = _mean_to_rms(ds)
    ds.attrs["mean_to_rms_min"] = min(v[0] for v in ratios.values())
    ds.attrs["mean_to_rms_max"] = max(v[1] for v in ratios.values())
    if index.size < len(poses):
        ds = ds.drop_vars(["z", "psi", "theta"]).assign_coords(pose=index).reindex(pose=np.arange(len(poses)))
        ds = ds.assign_coords(
            z=("pose", poses[:, 0], {"units": "mm", "long_name": "platform height z"}),
            psi=("pose", poses[:, 1], {"units": "rad", "long_name": "rotation psi about the fixed U1 axes"}),
            theta=("pose", poses[:, 2], {"units": "rad", "long_name": "rotation theta about u"}))
        ds["condition"] = ("pose", condition, ds["condition"].attrs)
    ds["valid"] = ("pose", valid, {"long_name": "reachable and non-singular: indices computed (NaN where False)"})
    ds["feasible"] = ("pose", feasible, {"long_name": "inside the stroke and the passive joint limits"})
    ds["reason"] = ("pose", reason.astype(str), {"long_name": "why a pose is invalid or infeasible ('' if neither)"})
    ds.attrs.update(invalid_poses=int(len(poses) - index.size), infeasible_poses=int(np.count_nonzero(~feasible)),
                    executor=where, chunk_poses=int(chunk_poses) if chunk_poses else DEFAULT_CHUNK_POSES,
                    blocks_per_part=int(blocks_per_part) if blocks_per_part else DEFAULT_BLOCKS_PER_PART,
                    determinism="bit-identical to propagation.monte_carlo_indices whatever the workers and chunking")
    return ds
