"""Throughput of inverse_kinematics and forward_kinematics on 10^5 random feasible poses, and the
FK o IK round-trip error; optionally a profile of forward_kinematics.

Run:  .venv/bin/python benchmarks/bench_kinematics.py [--poses N] [--preset NAME] [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import time

import numpy as np

import pkmerror as pe


def feasible_poses(head, n, rng):
    """n poses drawn uniformly from z_home +- 150 mm x (psi, theta) in [-45, 45] deg, kept if feasible."""
    chunks, have = [], 0
    while have < n:
        m = 2 * n
        z = head.z_home + rng.uniform(-150.0, 150.0, m)
        psi, theta = rng.uniform(-np.pi / 4, np.pi / 4, (2, m))
        ok = head.inverse_kinematics(z, psi, theta).feasible
        chunks.append(np.stack([z[ok], psi[ok], theta[ok]], axis=-1))
        have += int(ok.sum())
    return np.concatenate(chunks)[:n]


def best_of(fn, repeats):
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=100_000)
    parser.add_argument("--preset", default="2pru-1prs")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--profile", action="store_true", help="cProfile one forward_kinematics call")
    args = parser.parse_args(argv)

    head = pe.load_mechanism(args.preset)
    poses = feasible_poses(head, args.poses, np.random.default_rng(0))
    z, psi, theta = poses.T
    n = poses.shape[0]
    head.inverse_kinematics(z[:100], psi[:100], theta[:100])          # warm-up (chains, caches)

    t_ik, kin = best_of(lambda: head.inverse_kinematics(z, psi, theta), args.repeats)
    assert np.all(kin.feasible)
    print(f"{head.name}: {n} random feasible poses (z_home +- 150 mm, |psi|, |theta| <= 45 deg)")
    print(f"inverse_kinematics  {t_ik:8.3f} s  {n / t_ik:12,.0f} poses/s")

    t_fk, fk = best_of(lambda: head.forward_kinematics(kin.q), args.repeats)
    print(f"forward_kinematics  {t_fk:8.3f} s  {n / t_fk:12,.0f} poses/s  ({fk.iterations} Newton iterations, "
          f"{int(fk.converged.sum())}/{n} converged)")
    error_z = np.max(np.abs(fk.z - z))
    error_angle = np.max(np.abs(np.stack([fk.psi - psi, fk.theta - theta])))
    print(f"FK o IK max error   z {error_z:.2e} mm, psi/theta {error_angle:.2e} rad, "
          f"max |q_IK(FK) - q| {np.max(fk.residual):.2e} mm")

    if args.profile:
        profiler = cProfile.Profile()
        profiler.enable()
        head.forward_kinematics(kin.q)
        profiler.disable()
        text = io.StringIO()
        pstats.Stats(profiler, stream=text).sort_stats("cumulative").print_stats(15)
        print(text.getvalue())


if __name__ == "__main__":
    main()
