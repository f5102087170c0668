"""Cost of registry discovery on the CLI's start-up: this tree against another checkout, side by side.

    python benchmarks/bench_registry.py --base /path/to/other/checkout [--runs 15]

Each round runs, in fresh interpreters and alternating between the two trees, ``omnibench --help``
(builds every sub-command's parser: the render parser reads the renderer registry) and
``omnibench scenes list demo:3`` (reads the scene-source registry and parses a spec). Prints the
median wall time of each and the ratio this tree / base.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
COMMANDS = {"--help": ["--help"], "scenes list demo:3": ["scenes", "list", "demo:3"]}


def run_once(tree: Path, argv: list[str]) -> float:
    env = dict(os.environ, PYTHONPATH=str(tree))
    code = f"import sys; from omnibench.cli import main; sys.exit(main({argv!r}))"
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", required=True, help="another omnibench checkout (e.g. `git worktree` of main)")
    ap.add_argument("--runs", type=int, default=15)
    args = ap.parse_args()
    base = Path(args.base).resolve()
    print(f"load average {os.getloadavg()[0]:.2f}; {args.runs} rounds; this tree {HERE}; base {base}")
    for label, argv in COMMANDS.items():
        ours, theirs = [], []
        for _ in range(args.runs):
            theirs.append(run_once(base, argv))
            ours.append(run_once(HERE, argv))
        mo, mb = statistics.median(ours), statistics.median(theirs)
        print(f"omnibench {label:<20} base {mb * 1000:7.1f} ms   this {mo * 1000:7.1f} ms   ratio {mo / mb:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
