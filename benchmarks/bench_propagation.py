"""Benchmark of the error propagation indices (run on demand, not in the tests).

    .venv/bin/python benchmarks/bench_propagation.py [--poses 256] [--samples 32768] [--analytic-poses 10000]
    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_propagation.py [--workers 2]

The baseline GEMMs run with the same BLAS threads as the Monte Carlo; numpy's elementwise
post-processing (squares, square roots, sums) is single-threaded, so compare both settings.

1. Monte-Carlo throughput (pose x samples per second) of :func:`pkmerror.propagation.monte_carlo_indices`
   against plain numpy matrix products of the same shapes in the same run:
   (a) the GEMMs the Monte Carlo performs, ``[individual_i; coupled_i] (P*12, m_i) @ (m_i, T)`` per limb;
   (b) the bare platform propagation ``E_stacked (P*6, n_err + 3) @ (n_err + 3, T)``.
   Goal: >= 50 % of (a).
2. The analytic path on a workspace of ``--analytic-poses`` poses (goal < 1 s), with and without
   computing E (IK + error model), and the exact mean norms on their own.
3. The estimated time of the default Monte Carlo (all workspace poses x 10^5 samples).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import pkmerror as pe
from pkmerror import propagation as pr


def best_of(func, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        func()
        times.append(time.perf_counter() - t)
    return min(times)


def workspace_poses(head, n):
    try:
        poses = pe.reachable_workspace(head).poses
    except (ImportError, AttributeError):   # pragma: no cover - before workspace.py existed
        rng = np.random.default_rng(0)
        poses = np.column_stack([head.z_home + rng.uniform(-140, 140, 4 * n), rng.uniform(-0.6, 0.6, 4 * n),
                                 rng.uniform(-0.6, 0.6, 4 * n)])
        poses = poses[head.inverse_kinematics(*poses.T).feasible]
    if len(poses) < n:
        poses = np.resize(poses, (n, 3))
    return poses


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=256, help="poses of the Monte-Carlo throughput run")
    parser.add_argument("--samples", type=int, default=32768, help="samples of the Monte-Carlo throughput run")
    parser.add_argument("--analytic-poses", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--chunk-poses", type=int, default=None)
    parser.add_argument("--workers", type=int, default=1, help="Monte-Carlo threads (use with OPENBLAS_NUM_THREADS=1)")
    args = parser.parse_args()

    head = pe.load_mechanism("2pru-1prs")
    em = pe.ErrorModel(head, 4)
    all_poses = workspace_poses(head, max(args.poses, args.analytic_poses))
    print(f"cores {os.cpu_count()}, load average {os.getloadavg()[0]:.2f}, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}")

    # --- 1. Monte-Carlo throughput ------------------------------------------------------------
    rng = np.random.default_rng(0)
    poses = all_poses[rng.choice(len(all_poses), args.poses, replace=False)]
    kin = head.inverse_kinematics(*poses.T)
    c = em.evaluate(kin)
    maps = pr.propagation_maps(em, kin, c.E, c.Eq)
    work = args.poses * args.samples
    pr.monte_carlo_indices(maps.take(slice(0, 4)), 1024, 0)          # warm up
    t_mc = best_of(lambda: pr.monte_carlo_indices(maps, args.samples, 0, chunk_poses=args.chunk_poses,
                                                  workers=args.workers), args.repeats)

    chunk = args.chunk_poses or pr.DEFAULT_CHUNK_POSES
    tile = pr._TILE
    stacked = [np.concatenate([a, b], axis=1).reshape(-1, a.shape[-1])
               for a, b in zip(maps.individual, maps.coupled)]
    blocks = [np.ascontiguousarray(rng.standard_normal((len(v), args.samples))) for v in maps.limb_variables]

    def same_gemms():
        out = np.empty((chunk * 12, tile))
        for start in range(0, args.poses, chunk):
            rows = slice(12 * start, 12 * min(start + chunk, args.poses))
            for t0 in range(0, args.samples, tile):
                for k in range(3):
                    m = stacked[k][rows]
                    np.matmul(m, blocks[k][:, t0:t0 + tile], out=out[: m.shape[0], : min(tile, args.samples - t0)])

    E_stacked = np.concatenate([c.E, c.Eq], axis=-1).reshape(args.poses * 6, -1)
    X = np.ascontiguousarray(rng.standard_normal((E_stacked.shape[1], args.samples)))

    def bare_product():
        out = np.empty((E_stacked.shape[0], 4096))
        for t0 in range(0, args.samples, 4096):
            x = X[:, t0:t0 + 4096]
            np.matmul(E_stacked, x, out=out[:, : x.shape[1]])

    t_gemm = best_of(same_gemms, args.repeats)
    t_bare = best_of(bare_product, args.repeats)
    print(f"\nMonte Carlo, {args.poses} poses x {args.samples} samples (chunk_poses {chunk}, tile {tile}, "
          f"workers {args.workers}):")
    print(f"  monte_carlo_indices           {t_mc:8.3f} s  {work / t_mc / 1e6:8.2f} M pose.samples/s")
    print(f"  same GEMMs, plain numpy       {t_gemm:8.3f} s  {work / t_gemm / 1e6:8.2f} M pose.samples/s"
          f"   -> Monte Carlo at {100 * t_gemm / t_mc:5.1f} % of it")
    print(f"  bare E (P*6, {E_stacked.shape[1]}) @ X      {t_bare:8.3f} s  {work / t_bare / 1e6:8.2f} M pose.samples/s"
          f"   -> Monte Carlo at {100 * t_bare / t_mc:5.1f} % of it")

    # --- 2. Analytic path ------------------------------------------------------------------------
    n = args.analytic_poses
    poses = all_poses[:n]
    t_total = best_of(lambda: pe.propagation_indices(head, poses, method="analytic"), args.repeats)

    def model_only():
        k = head.inverse_kinematics(*poses.T)
        return k, em.evaluate(k)

    t_model = best_of(model_only, args.repeats)
    k, c = model_only()
    t_maps = best_of(lambda: pr.propagation_maps(em, k, c.E, c.Eq), args.repeats)
    maps = pr.propagation_maps(em, k, c.E, c.Eq)

    def rms_only():
        for limb in range(maps.n_limbs):
            pr.propagation_index(maps, limb)
            pr.coupled_propagation_index(maps, limb)

    t_rms = best_of(rms_only, args.repeats)
    t_indices = best_of(lambda: pr.analytic_indices(maps), args.repeats)
    print(f"\nAnalytic, {n} poses:")
    print(f"  propagation_indices (all)     {t_total:8.3f} s")
    print(f"  of which IK + E               {t_model:8.3f} s")
    print(f"  maps from E (G_i, twists)     {t_maps:8.3f} s")
    print(f"  RMS indices from the maps     {t_rms:8.3f} s")
    print(f"  RMS + exact mean norms        {t_indices:8.3f} s")
    print(f"  without E: maps + indices     {t_maps + t_indices:8.3f} s")

    # --- 3. Estimate of the default Monte Carlo --------------------------------------------------
    n_ws = len(pe.reachable_workspace(head).poses) if hasattr(pe, "reachable_workspace") else 13_534
    default = n_ws * 100_000
    print(f"\nDefault Monte Carlo: {n_ws} poses x 10^5 samples = {default:.3g} pose.samples "
          f"-> about {default / (work / t_mc):.0f} s at the measured rate")


if __name__ == "__main__":
    main()
