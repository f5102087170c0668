"""Ray's own costs for the render executor, measured with a local Ray (``--executor ray``'s set-up):

1. ``ray.init`` of a local cluster (``--cpus`` CPUs, 1 GB object store);
2. per-task overhead: N no-op tasks submitted at once (wall per task) and one at a time
   (submit -> get round trip, median);
3. a worker's first omnibench task: importing omnibench + Mitsuba (``import_mitsuba``) in a fresh
   worker process (what each Ray worker pays once);
4. returning a shard's bytes to the driver (``--shard-mb``, default 120 MB: 64 groups of 4 x
   640x320 at ~1.9 MB) through the object store: seconds and MB/s.

Usage: ``python benchmarks/bench_ray.py [--cpus 2] [--tasks 400] [--shard-mb 120]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def noop(x):
    return x


def first_import():
    t0 = time.perf_counter()
    sys.path.insert(0, str(ROOT))
    from omnibench.render.mitsuba_import import import_mitsuba

    import_mitsuba()
    return time.perf_counter() - t0, os.getpid()


def shard_bytes(n_bytes: int) -> bytes:
    return os.urandom(1024) * (n_bytes // 1024)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cpus", type=int, default=2)
    ap.add_argument("--tasks", type=int, default=400)
    ap.add_argument("--shard-mb", type=float, default=120.0)
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args(argv)
    import ray

    print(f"# bench_ray {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())} ray {ray.__version__} "
          f"cpus={args.cpus} load {' / '.join(f'{x:.2f}' for x in os.getloadavg())}")
    t0 = time.perf_counter()
    ray.init(num_cpus=args.cpus, include_dashboard=False, log_to_driver=False,
             object_store_memory=1_000_000_000, runtime_env={"env_vars": {"PYTHONPATH": str(ROOT)}})
    init_s = time.perf_counter() - t0
    r_noop = ray.remote(num_cpus=1)(noop)
    r_import = ray.remote(num_cpus=1)(first_import)
    r_bytes = ray.remote(num_cpus=1)(shard_bytes)
    ray.get([r_noop.remote(i) for i in range(2 * args.cpus)])       # workers up
    batch, single = [], []
    for _ in range(args.reps):
        t0 = time.perf_counter()
        ray.get([r_noop.remote(i) for i in range(args.tasks)])
        batch.append((time.perf_counter() - t0) / args.tasks)
        for i in range(50):
            t0 = time.perf_counter()
            ray.get(r_noop.remote(i))
            single.append(time.perf_counter() - t0)
    imports = ray.get([r_import.remote() for _ in range(args.cpus)])
    n = int(args.shard_mb * 1e6)
    ray.get(r_bytes.remote(1024))
    gets = []
    for _ in range(args.reps):
        ref = r_bytes.remote(n)
        ray.wait([ref])                                             # produced; now time the transfer
        t0 = time.perf_counter()
        data = ray.get(ref)
        gets.append(time.perf_counter() - t0)
        assert len(data) == n // 1024 * 1024
        del data, ref
    ray.shutdown()
    b, s, g = statistics.median(batch), statistics.median(single), statistics.median(gets)
    print(f"\n| what | measured |\n|---|---|\n| ray.init (local, {args.cpus} CPUs) | {init_s:.2f} s |\n"
          f"| no-op task, {args.tasks} submitted at once | {b * 1e3:.2f} ms per task (runs: "
          f"{', '.join(f'{x * 1e3:.2f}' for x in batch)}) |\n"
          f"| no-op task, submit -> get one at a time | {s * 1e3:.2f} ms (median of {len(single)}) |\n"
          f"| first task in a fresh worker: import omnibench + Mitsuba | "
          f"{statistics.median(t for t, _ in imports):.2f} s |\n"
          f"| ray.get of a {args.shard_mb:.0f} MB shard from a worker | {g:.3f} s = {args.shard_mb / g:.0f} MB/s |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
