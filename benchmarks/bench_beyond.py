"""Run times of tolerance allocation, calibration and Sobol indices on the default head (issue 7).

Run:  .venv/bin/python benchmarks/bench_beyond.py
Each line: what was timed, the best of ``REPEATS`` wall-clock runs, and the key result.
"""

import time

import numpy as np

import pkmerror as pe
from pkmerror.calibration import calibrate, select_poses, simulate_measurements
from pkmerror.synthesis import check_allocation

REPEATS = 3


def best_of(func, repeats=REPEATS):
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = func()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main():
    head = pe.load_mechanism("2pru-1prs")
    t_ws, ws = best_of(lambda: pe.reachable_workspace(head), 1)
    poses = ws.poses
    print(f"workspace grid: {len(poses)} poses in {t_ws:.2f} s")

    t, alloc = best_of(lambda: pe.allocate_tolerances(head, linear_rms_mm=0.01, angular_rms_rad=1e-4, poses=poses))
    print(f"allocate_tolerances, {len(poses)} poses x 2 constraints, 71 tolerances: {t:.2f} s "
          f"({alloc.info['rounds']} cutting-plane rounds, {alloc.info['constraints_used']} constraints used); "
          f"cost {alloc.cost:.4g} vs uniform {alloc.uniform_cost:.4g} ({alloc.saving:.1%} saved)")
    groups = {}
    for e in pe.error_table(head):
        groups.setdefault(f"{e.limb}_{e.slot}_{e.unit}", []).append(e.label)
    t, grouped = best_of(lambda: pe.allocate_tolerances(head, 0.01, 1e-4, poses=poses, groups=groups))
    print(f"allocate_tolerances, per-part groups ({len(groups) + 3} variables): {t:.2f} s; "
          f"{grouped.saving:.1%} saved vs uniform")
    t, check = best_of(lambda: check_allocation(head, alloc, samples=20_000, exact_heads=100, seed=0), 1)
    print(f"check_allocation (20 000 MC heads, 100 exact heads, {check.sizes['pose']} poses): {t:.2f} s; "
          f"exact heads within spec everywhere {check.attrs['exact_heads_within_everywhere']:.0%}")

    labels = pe.source_errors(head) + ("dq_1", "dq_2", "dq_3")
    rng = np.random.default_rng(0)
    truth = dict(zip(labels, rng.standard_normal(71) * head.tolerances.sigma(labels)))
    t, (design, _, _) = best_of(lambda: select_poses(head, 60), 1)
    print(f"select_poses: 60 D-optimal poses of 3000 candidates: {t:.2f} s")
    t, measured = best_of(lambda: simulate_measurements(head, truth, design, noise_mm=0.002, noise_rad=5e-6, seed=1))
    print(f"simulate_measurements (exact mechanism), 60 poses: {t:.3f} s")
    noise = np.array([0.002] * 3 + [5e-6] * 3)
    t, cal_lin = best_of(lambda: calibrate(head, design, measured, weights=1 / noise, method="linear"))
    print(f"calibrate linear, 60 poses: {t:.3f} s; {cal_lin.identifiability.rank} base parameters")
    t, cal = best_of(lambda: calibrate(head, design, measured, weights=1 / noise, method="exact"))
    held = poses[rng.choice(len(poses), 200, replace=False)]
    check = cal.validate(held, simulate_measurements(head, truth, held, noise_mm=0.002, noise_rad=5e-6, seed=2))
    print(f"calibrate exact, 60 poses: {t:.2f} s ({cal.info['nfev']} exact evaluations); held-out RMS / noise "
          f"before {np.round(check.rms_before.values / noise, 1).tolist()} after "
          f"{np.round(check.after_over_noise.values, 2).tolist()}")

    sample = poses[rng.choice(len(poses), 20, replace=False)]
    t, ds = best_of(lambda: pe.sobol_indices(head, sample, output="all", samples=4096, seed=0), 1)
    print(f"sobol_indices: 8 outputs x 20 poses x 71 errors, N = 4096 ({ds.attrs['evaluations']:,} evaluations "
          f"per pose): {t:.2f} s")


if __name__ == "__main__":
    main()
