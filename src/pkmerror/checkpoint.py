"""Checkpoints of long Monte-Carlo runs: atomic parts on disk, a manifest, refusal of mismatches.

Layout of a checkpoint directory ``DIR``::

    DIR/manifest.json            format, the run's settings and their hash, number of pose chunks,
                                 created / completed times, "complete": true once finished
    DIR/parts/chunk-000000.npz   one part per pose chunk: the chunk's running accumulators
    DIR/parts/chunk-000001.npz   (sums and squares of the norms, float64) after ``blocks_done``
    ...                          sample blocks, its pose range and the settings hash
    DIR/montecarlo.nc            the result (written by ``pkmerror mc`` / the caller when done)

A part is rewritten each time its chunk advances.  Every write is atomic: the bytes go to a
temporary file in the same directory, which is flushed, fsynced and then renamed over the
target with :func:`os.replace` (and the directory is fsynced), so a kill at any instant leaves
either the old part or the new one, never a torn file.  A resumed run loads the parts, checks
that the manifest's settings equal the new run's (head preset hash, tolerances, poses digest,
seed, samples, truncation, chunk size, sampling scheme, pkmerror and numpy versions; the number
of workers is *not* a setting), and continues every chunk from its ``blocks_done``: because the
accumulators are saved exactly (float64) and the remaining tiles are added in the same order,
the resumed result is bit-identical to an uninterrupted run.
"""

from __future__ import annotations

import contextlib
import datetime
import hashlib
import json
import os
import re
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from .errors_base import InputError

__all__ = ["MonteCarloCheckpoint", "atomic_write", "atomic_write_text", "atomic_to_netcdf", "settings_hash",
           "FORMAT"]

FORMAT = "pkmerror-montecarlo-checkpoint"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
PARTS = "parts"
_PART_NAME = re.compile(r"^chunk-(\d{6})\.npz$")
_STATE_KEYS = ("sums", "squares", "platform_sums", "platform_squares")


# ----------------------------------------------------------------------------------------------
# Atomic writes
# ----------------------------------------------------------------------------------------------
def _fsync_directory(directory: Path):
    with contextlib.suppress(OSError):   # not every file system lets a directory be opened
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def _replacing(path, suffix):
    """Yield a temporary path beside ``path``; on success fsync it, rename it over ``path``, fsync the folder."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    _fsync_directory(path.parent)


def atomic_write(path, write) -> Path:
    """Write a file atomically: ``write(binary_file)`` fills a temporary file in the same
    directory, which is fsynced and renamed over ``path`` (:func:`os.replace`)."""
    with _replacing(path, ".tmp") as tmp, open(tmp, "wb") as f:
        write(f)
    return Path(path)


def atomic_write_text(path, text: str) -> Path:
    """:func:`atomic_write` of UTF-8 text."""
    return atomic_write(path, lambda f: f.write(text.encode("utf-8")))


def atomic_to_netcdf(ds, path) -> Path:
    """``ds.to_netcdf(path)``, atomically (temporary ``.nc`` in the same directory, fsync, rename)."""
    with _replacing(path, ".tmp.nc") as tmp:
        ds.to_netcdf(tmp)
    return Path(path)


# ----------------------------------------------------------------------------------------------
# Settings
# ----------------------------------------------------------------------------------------------
def _canonical(settings: dict) -> dict:
    """Settings as plain JSON values (what the manifest stores and compares)."""
    def plain(v):
        if isinstance(v, (np.integer,)):
            return int(v)
        if isinstance(v, (np.floating,)):
            return float(v)
        if isinstance(v, np.bool_):
            return bool(v)
        if isinstance(v, np.ndarray):
            return v.tolist()
        raise TypeError(f"not JSON: {type(v).__name__}")

    return json.loads(json.dumps(settings, sort_keys=True, default=plain))


def settings_hash(settings: dict) -> str:
    """SHA-256 (16 hex digits) of the canonical JSON of ``settings``."""
    return hashlib.sha256(json.dumps(_canonical(settings), sort_keys=True).encode()).hexdigest()[:16]


def _short(value) -> str:
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _differences(old: dict, new: dict) -> list:
    keys = sorted(set(old) | set(new))
    return [f"{k} {_short(new.get(k))} (checkpoint: {_short(old.get(k))})" for k in keys if old.get(k) != new.get(k)]


# ----------------------------------------------------------------------------------------------
# The Monte-Carlo checkpoint
# ----------------------------------------------------------------------------------------------
class MonteCarloCheckpoint:
    """A checkpoint directory of one Monte-Carlo run (module docstring: layout).

    Use :meth:`open`; then :meth:`load_parts`, :meth:`save_part` per advance, :meth:`mark_complete`.
    """

    def __init__(self, directory: Path, settings: dict, n_chunks: int, manifest: dict):
        self.directory = directory
        self.settings = settings
        self.n_chunks = n_chunks
        self.hash = settings_hash(settings)
        self._manifest = manifest

    @property
    def parts_directory(self) -> Path:
        return self.directory / PARTS

    def part_path(self, chunk: int) -> Path:
        return self.parts_directory / f"chunk-{chunk:06d}.npz"

    @classmethod
    def open(cls, directory, settings: dict, n_chunks: int, resume: bool = False) -> "MonteCarloCheckpoint":
        """Start a checkpointed run in ``directory`` or, with ``resume``, continue the one there.

        Raises
        ------
        InputError
            A fresh run into a directory that holds a run; ``resume`` without a run, or with
            settings that differ (the message names the fields).
        """
        directory = Path(directory)
        if directory.exists() and not directory.is_dir():
            raise InputError(f"checkpoint {directory}: exists and is not a directory")
        settings = _canonical(dict(settings))
        settings["n_chunks"] = int(n_chunks)
        manifest_path = directory / MANIFEST
        if resume:
            if not manifest_path.is_file():
                raise InputError(f"checkpoint {directory}: nothing to resume (no {MANIFEST}); run without --resume")
            try:
                manifest = json.loads(manifest_path.read_text())
            except (OSError, ValueError) as exc:
                raise InputError(f"checkpoint {manifest_path}: unreadable ({type(exc).__name__})") from None
            if manifest.get("format") != FORMAT or manifest.get("format_version") != FORMAT_VERSION:
                raise InputError(f"checkpoint {manifest_path}: not a {FORMAT} v{FORMAT_VERSION} manifest")
            old = manifest.get("settings", {})
            if old != settings:
                diffs = _differences(old, settings)
                raise InputError(f"checkpoint {directory}: settings differ from the run to resume: "
                                 + "; ".join(diffs[:4]) + (f"; and {len(diffs) - 4} more" if len(diffs) > 4 else ""))
            store = cls(directory, settings, int(n_chunks), manifest)
            store._clean_temporaries()
            return store
        if manifest_path.exists():
            raise InputError(f"checkpoint {directory}: holds a run already ({MANIFEST}); resume it (--resume) "
                             "or choose another directory")
        parts = directory / PARTS
        if parts.is_dir() and any(parts.iterdir()):
            raise InputError(f"checkpoint {directory}: {PARTS}/ is not empty but has no {MANIFEST}; "
                             "choose another directory")
        parts.mkdir(parents=True, exist_ok=True)
        manifest = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "settings": settings,
            "settings_hash": settings_hash(settings),
            "n_chunks": int(n_chunks),
            "layout": "parts/chunk-NNNNNN.npz: running accumulators of pose chunk NNNNNN (sums, squares, "
                      "platform_sums, platform_squares; float64) after blocks_done sample blocks",
            "created": _now(),
            "complete": False,
        }
        store = cls(directory, settings, int(n_chunks), manifest)
        store._write_manifest()
        return store

    def _write_manifest(self):
        atomic_write_text(self.directory / MANIFEST, json.dumps(self._manifest, indent=1, sort_keys=True) + "\n")

    def _clean_temporaries(self):
        for folder in (self.directory, self.parts_directory):
            if folder.is_dir():
                for leftover in folder.glob(".*.tmp*"):   # from a write that a kill interrupted
                    with contextlib.suppress(OSError):
                        leftover.unlink()
        self.parts_directory.mkdir(parents=True, exist_ok=True)

    def load_parts(self) -> dict:
        """The saved parts: ``{chunk: (state dict of arrays, blocks_done)}``.

        Raises InputError for a part of other settings or an unreadable part (naming the file).
        """
        out = {}
        if not self.parts_directory.is_dir():
            return out
        for path in sorted(self.parts_directory.iterdir()):
            match = _PART_NAME.match(path.name)
            if not match:
                continue
            chunk = int(match.group(1))
            try:
                with np.load(path, allow_pickle=False) as data:
                    arrays = {k: np.array(data[k]) for k in data.files}
            except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
                raise InputError(f"checkpoint {path}: unreadable part ({type(exc).__name__}); delete it to "
                                 "recompute that chunk") from None
            if str(arrays.get("settings_hash", "")) != self.hash or chunk >= self.n_chunks:
                raise InputError(f"checkpoint {path}: belongs to another run (settings hash)")
            missing = [k for k in _STATE_KEYS + ("blocks_done",) if k not in arrays]
            if missing:
                raise InputError(f"checkpoint {path}: part lacks {', '.join(missing)}")
            out[chunk] = ({k: arrays[k].astype(float, copy=False) for k in _STATE_KEYS}, int(arrays["blocks_done"]))
        return out

    def save_part(self, chunk: int, state: dict, blocks_done: int, pose_range=(0, 0)):
        """Write (atomically) chunk ``chunk``'s accumulators after ``blocks_done`` sample blocks."""
        arrays = {k: np.asarray(state[k], dtype=float) for k in _STATE_KEYS}
        arrays.update(blocks_done=np.int64(blocks_done), settings_hash=np.str_(self.hash),
                      pose_range=np.asarray(pose_range, dtype=np.int64))
        atomic_write(self.part_path(chunk), lambda f: np.savez(f, **arrays))

    def mark_complete(self):
        """Record in the manifest that every chunk is done."""
        if not self._manifest.get("complete"):
            self._manifest.update(complete=True, completed=_now())
            self._write_manifest()

    @property
    def complete(self) -> bool:
        return bool(self._manifest.get("complete"))


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
