"""Cost of the content checks a resumed ``omnibench render`` makes, against the render itself.

Measured side by side in one run:

1. fingerprinting a scene's input files the first time (size + mtime + sha256 of every file: what a
   fresh render pays per mesh) against a resume where size and mtime are unchanged (stat only, the
   hash reused), for mesh files of a few sizes;
2. ``omnibench render`` of a small mesh scene end to end, fresh and as a no-op resume, so the
   fingerprint share of a whole run is visible.

Usage: ``python benchmarks/bench_resume_checks.py [--sizes-mb 16,64,256] [--rounds 5]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _median_time(fn, rounds: int) -> float:
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes-mb", default="16,64,256")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    from omnibench.fs.fingerprint import fingerprint_file

    print(f"load average {os.getloadavg()[0]:.2f} (1 min) on {os.cpu_count()} CPUs")
    with tempfile.TemporaryDirectory(prefix="omnibench-bench-resume-") as tmp:
        tmp = Path(tmp)
        print(f"{'file MB':>8} {'hash s':>8} {'reuse ms':>9} {'ratio':>8} {'hash MB/s':>10}")
        for mb in (int(s) for s in args.sizes_mb.split(",")):
            f = tmp / f"mesh_{mb}.ply"
            with open(f, "wb") as fh:
                for _ in range(mb):
                    fh.write(os.urandom(1 << 20))
            first = fingerprint_file(f)
            hashed = _median_time(lambda: fingerprint_file(f), args.rounds)  # no previous: hashes
            reused = _median_time(lambda: fingerprint_file(f, first), args.rounds)
            print(f"{mb:>8} {hashed:>8.3f} {reused * 1e3:>9.3f} {hashed / reused:>8.0f} {mb / hashed:>10.0f}")
            f.unlink()

        env = {**os.environ}
        room = tmp / "room.ply"
        subprocess.run([sys.executable, "-m", "omnibench", "scenes", "export", "demo:0", "--out", str(room)],
                       check=True, stdout=subprocess.DEVNULL, env=env)
        cmd = [sys.executable, "-m", "omnibench", "render", "--scenes", f"mesh:{room}", "--groups-per-scene", "4",
               "--height", "64", "--no-progress"]
        fresh, resume = [], []
        for r in range(max(1, args.rounds // 2)):
            out = tmp / f"ds{r}"
            t0 = time.perf_counter()
            subprocess.run([*cmd, "--out", str(out)], check=True, stdout=subprocess.DEVNULL, env=env)
            fresh.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            subprocess.run([*cmd, "--out", str(out)], check=True, stdout=subprocess.DEVNULL, env=env)
            resume.append(time.perf_counter() - t0)
        fp = _median_time(lambda: fingerprint_file(room), args.rounds)
        print(f"render mesh:room.ply ({room.stat().st_size / 1e6:.2f} MB), 4 groups at 64x128: fresh "
              f"{statistics.median(fresh):.2f} s, no-op resume {statistics.median(resume):.2f} s; hashing the mesh "
              f"{fp * 1e3:.1f} ms = {100 * fp / statistics.median(fresh):.2f}% of the fresh render")
    return 0


if __name__ == "__main__":
    sys.exit(main())
