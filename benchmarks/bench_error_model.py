"""Throughput of ErrorModel.error_coefficients (model 4) vectorized vs a per-pose Python loop.

Run:  .venv/bin/python benchmarks/bench_error_model.py
Goal (issue 3): >= 1e5 poses/s and >= 100x the loop on 2 cores.
"""

import time

import numpy as np

import pkmerror as pe


def _poses(n, rng):
    return rng.uniform(450, 600, n), rng.uniform(-0.4, 0.4, n), rng.uniform(-0.4, 0.4, n)


def main():
    head = pe.load_mechanism("2pru-1prs")
    em = pe.ErrorModel(head, model=4)
    rng = np.random.default_rng(0)
    em.error_coefficients(*_poses(100, rng))  # warm-up
    for n in (10_000, 100_000):
        z, psi, theta = _poses(n, rng)
        best = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            em.error_coefficients(z, psi, theta)
            best = min(best, time.perf_counter() - t0)
        kin = head.inverse_kinematics(z, psi, theta)
        t0 = time.perf_counter()
        em.evaluate(kin)
        model_only = time.perf_counter() - t0
        print(f"vectorized, {n:>7d} poses: {best:.3f} s -> {n / best:,.0f} poses/s "
              f"(E from a ready Kinematics: {n / model_only:,.0f} poses/s)")
    n_loop = 300
    z, psi, theta = _poses(n_loop, rng)
    t0 = time.perf_counter()
    for i in range(n_loop):
        em.error_coefficients(z[i], psi[i], theta[i])
    loop = time.perf_counter() - t0
    t0 = time.perf_counter()
    em.error_coefficients(*_poses(10_000, rng))
    vec = time.perf_counter() - t0
    print(f"per-pose loop: {n_loop / loop:,.0f} poses/s; vectorized/loop ratio at 1e4 poses: "
          f"{(10_000 / vec) / (n_loop / loop):,.0f}x")


if __name__ == "__main__":
    main()
