"""Checkpoint and resume: atomic parts, refusal of other settings, SIGKILL part-way then resume.

The reference of every resumed run is an uninterrupted run computed independently of the
checkpoint code (``propagation_indices`` / ``monte_carlo_indices``).
"""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import xarray as xr

import pkmerror as pe
from pkmerror.checkpoint import MonteCarloCheckpoint, atomic_write, atomic_write_text, settings_hash
from pkmerror.cli import run
from pkmerror.errors_base import InputError
from pkmerror.model import ErrorModel
from pkmerror.parallel import _valid_maps, distributed_monte_carlo
from pkmerror.propagation import SAMPLE_BLOCK, monte_carlo_indices, propagation_indices


@pytest.fixture(scope="module")
def maps(head):
    poses = pe.reachable_workspace(head, slices=2, rays=16, grid_step_deg=12.0).poses[:10]
    return _valid_maps(head, ErrorModel(head, 4), poses, head.tolerances)[0]


def test_atomic_write_leaves_old_or_new_never_torn(tmp_path):
    target = tmp_path / "part.bin"
    atomic_write_text(target, "old")

    def fails_half_way(f):
        f.write(b"new but incomplete")
        raise OSError("disk full")

    with pytest.raises(OSError):
        atomic_write(target, fails_half_way)
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["part.bin"]        # no temporary left behind
    atomic_write(target, lambda f: f.write(b"new"))
    assert target.read_text() == "new"


def test_settings_hash_is_canonical():
    assert settings_hash({"a": 1, "b": np.float64(2.5)}) == settings_hash({"b": 2.5, "a": np.int64(1)})
    assert settings_hash({"a": 1}) != settings_hash({"a": 2})


def test_checkpoint_refuses_what_it_must(tmp_path):
    settings = {"seed": 0, "samples": 10}
    with pytest.raises(InputError, match="nothing to resume"):
        MonteCarloCheckpoint.open(tmp_path / "run", settings, n_chunks=2, resume=True)
    store = MonteCarloCheckpoint.open(tmp_path / "run", settings, n_chunks=2)
    store.save_part(0, {k: np.zeros((3, 3, 4)) for k in ("sums", "squares")} |
                    {k: np.zeros((3, 2)) for k in ("platform_sums", "platform_squares")}, 1)
    with pytest.raises(InputError, match="holds a run already"):
        MonteCarloCheckpoint.open(tmp_path / "run", settings, n_chunks=2)
    with pytest.raises(InputError, match=r"seed 1 \(checkpoint: 0\)"):
        MonteCarloCheckpoint.open(tmp_path / "run", {"seed": 1, "samples": 10}, n_chunks=2, resume=True)
    with pytest.raises(InputError, match="n_chunks"):
        MonteCarloCheckpoint.open(tmp_path / "run", settings, n_chunks=3, resume=True)
    resumed = MonteCarloCheckpoint.open(tmp_path / "run", settings, n_chunks=2, resume=True)
    assert list(resumed.load_parts()) == [0] and resumed.load_parts()[0][1] == 1
    # a part from another run is refused, naming the file
    other = MonteCarloCheckpoint.open(tmp_path / "other", {"seed": 5}, n_chunks=2)
    os.replace(store.part_path(0), other.part_path(1))
    with pytest.raises(InputError, match="chunk-000001.npz: belongs to another run"):
        other.load_parts()
    # a torn part (impossible with atomic writes, but a disk can fail) is named, not a traceback
    other.part_path(1).write_bytes(b"PK\x03\x04 torn")
    with pytest.raises(InputError, match="unreadable part"):
        other.load_parts()


def test_interrupted_run_resumes_to_the_uninterrupted_numbers(maps, tmp_path, monkeypatch):
    import pkmerror.parallel as par

    samples = 3 * SAMPLE_BLOCK + 100
    reference = monte_carlo_indices(maps, samples, 7)
    original, calls = par._monte_carlo_part, {"n": 0}

    def dies(part):
        calls["n"] += 1
        if calls["n"] == 6:
            raise KeyboardInterrupt      # the run stops with 5 of 12 parts folded
        return original(part)

    monkeypatch.setattr(par, "_monte_carlo_part", dies)
    with pytest.raises(KeyboardInterrupt):
        distributed_monte_carlo(maps, samples, 7, checkpoint=tmp_path, chunk_poses=4, blocks_per_part=1)
    monkeypatch.setattr(par, "_monte_carlo_part", original)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["complete"] is False
    with pytest.raises(InputError, match="samples"):
        distributed_monte_carlo(maps, samples + 1, 7, checkpoint=tmp_path, resume=True, chunk_poses=4)
    with pytest.raises(InputError, match="chunk_poses"):
        distributed_monte_carlo(maps, samples, 7, checkpoint=tmp_path, resume=True, chunk_poses=5)
    resumed = distributed_monte_carlo(maps, samples, 7, checkpoint=tmp_path, resume=True, chunk_poses=4,
                                      blocks_per_part=3)
    for key in reference:
        assert np.array_equal(resumed[key], reference[key]), key
    assert json.loads((tmp_path / "manifest.json").read_text())["complete"] is True


def _poses_csv(path, head, n):
    ws = pe.reachable_workspace(head, slices=3, rays=16, grid_step_deg=6.0)
    poses = ws.poses[:: max(1, ws.n_poses // n)][:n]
    rows = ["z,psi,theta"] + [f"{float(z)!r},{float(np.degrees(p))!r},{float(np.degrees(t))!r}" for z, p, t in poses]
    path.write_text("\n".join(rows) + "\n")
    from pkmerror.toolpath import read_toolpath

    return read_toolpath(path, head).poses     # exactly the poses the CLI will read


def _cli(args):
    # A separate process, as a user would run it; one BLAS thread (small GEMMs, shared cores).
    code = "import sys; from pkmerror.cli import run; sys.exit(run(sys.argv[1:]))"
    return subprocess.Popen([sys.executable, "-c", code, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1"))


def test_sigkill_part_way_then_resume_is_bit_identical(head, tmp_path):
    started = time.perf_counter()
    csv = tmp_path / "poses.csv"
    poses = _poses_csv(csv, head, 32)
    blocks, seed = 16, 3
    samples = blocks * SAMPLE_BLOCK
    run_dir = tmp_path / "run"
    args = ["mc", "--out", str(run_dir), "--poses", str(csv), "--samples", str(samples), "--seed", str(seed),
            "--chunk-poses", "8", "--blocks-per-part", "1"]
    n_chunks = -(-len(poses) // 8)
    child = _cli(args)
    parts = run_dir / "parts"
    try:
        deadline = time.time() + 60
        # Round-major order: every chunk's part exists once the first round of blocks is folded.
        while len(list(parts.glob("chunk-*.npz"))) < n_chunks:
            assert child.poll() is None, child.stderr.read().decode()
            assert time.time() < deadline, "the run wrote no parts"
            time.sleep(0.01)
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    killed_at = time.perf_counter() - started
    assert child.returncode == -signal.SIGKILL
    manifest = json.loads((run_dir / "manifest.json").read_text())
    assert manifest["complete"] is False                       # killed part-way, not after the end
    done = [int(np.load(p)["blocks_done"]) for p in sorted(parts.glob("chunk-*.npz"))]
    assert min(done) >= 1 and max(done) < blocks
    assert not (run_dir / "montecarlo.nc").exists()

    assert run(args) == 2                                       # without --resume: refused
    assert run(args + ["--seed", "4", "--resume"]) == 2         # other settings: refused
    resume_started = time.perf_counter()
    child = _cli(args + ["--resume"])
    out, err = child.communicate(timeout=120)
    resume_seconds = time.perf_counter() - resume_started
    assert child.returncode == 0, err.decode()
    assert f"resumed     {n_chunks} chunk part(s)" in out.decode()
    resumed = xr.open_dataset(run_dir / "montecarlo.nc")
    uninterrupted = propagation_indices(head, poses, method="montecarlo", samples=samples, seed=seed)
    for name in uninterrupted.data_vars:
        assert np.array_equal(resumed[name].values, uninterrupted[name].values), name
    assert resumed["valid"].values.all()
    resumed.close()
    print(f"\nSIGKILL after {killed_at:.1f} s (blocks done {min(done)}..{max(done)} of {blocks}); resume "
          f"{resume_seconds:.1f} s; whole test {time.perf_counter() - started:.1f} s")
