"""The same design sweep serial and on a local Dask cluster: the speed-up in one run.

    .venv/bin/python benchmarks/bench_sweep.py [--workers 2] [--ra 280:320:10] [--a 380:420:10]
                                               [--grid-step 4] [--samples N]

Both runs use one BLAS thread per process (set below, before numpy loads; Dask workers get the
same from their nanny), so the ratio measures the work distribution, not BLAS threading.  The
cluster start-up is timed separately and reported, not counted in the ratio.  The two Datasets
must be identical (the script fails otherwise).  Goal: >= 1.6x on 2 otherwise idle cores.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse   # noqa: E402
import json       # noqa: E402
import time       # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--ra", default="280:320:10", help="mm, START:STOP:STEP")
    parser.add_argument("--a", default="380:420:10", help="mm, START:STOP:STEP")
    parser.add_argument("--grid-step", type=float, default=4.0, help="workspace pose grid, deg")
    parser.add_argument("--samples", type=int, default=None, help="also a Monte Carlo per point")
    args = parser.parse_args()

    import pkmerror as pe
    from pkmerror.parallel import get_executor
    from pkmerror.sweep import parse_range

    params = {"ra": parse_range(args.ra, "--ra"), "a": parse_range(args.a, "--a")}
    kwargs = dict(params=params, samples=args.samples, workspace={"grid_step_deg": args.grid_step})
    points = len(params["ra"]) * len(params["a"])

    pe.sweep("2pru-1prs", params={"ra": params["ra"][:1], "a": params["a"][:1]},
             workspace={"grid_step_deg": args.grid_step})          # warm-up: imports, caches

    start, cpu = time.perf_counter(), time.process_time()
    serial = pe.sweep("2pru-1prs", **kwargs)
    serial_s, serial_cpu = time.perf_counter() - start, time.process_time() - cpu

    start = time.perf_counter()
    with get_executor(workers=args.workers) as ex:
        startup_s = time.perf_counter() - start
        where = ex.describe()
        ex.client.run(lambda: __import__("pkmerror.sweep"))      # workers import pkmerror before the clock
        cpu = ex.client.run(time.process_time)
        start = time.perf_counter()
        distributed = pe.sweep("2pru-1prs", executor=ex, **kwargs)
        distributed_s = time.perf_counter() - start
        worker_cpu = sum(t - cpu[w] for w, t in ex.client.run(time.process_time).items())

    if not serial.equals(distributed):
        raise SystemExit("FAIL: serial and distributed sweeps differ")
    poses = int(serial["workspace_poses"].max())
    result = {
        "points": points, "poses_per_point": poses, "samples": args.samples,
        "serial_s": round(serial_s, 2), "distributed_s": round(distributed_s, 2),
        "cluster_startup_s": round(startup_s, 2), "workers": args.workers,
        "speedup": round(serial_s / distributed_s, 3), "identical": True,
        # CPU seconds: if the workers' sum is close to the serial run's, a low speed-up is other
        # load on the cores, not overhead of the distribution
        "serial_cpu_s": round(serial_cpu, 2), "workers_cpu_s": round(worker_cpu, 2),
        "cpu_share_of_workers": round(worker_cpu / (args.workers * distributed_s), 3),
        "load_average": [round(v, 2) for v in os.getloadavg()], "cpu_count": os.cpu_count(),
    }
    print(f"sweep of {points} design points (~{poses} workspace poses each): serial {serial_s:.2f} s, "
          f"{where}: {distributed_s:.2f} s (+ {startup_s:.1f} s start-up) -> speed-up {result['speedup']:.2f}x; "
          f"CPU s serial {serial_cpu:.2f}, workers {worker_cpu:.2f} (they got {result['cpu_share_of_workers']:.0%} "
          f"of {args.workers} cores); Datasets identical")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
