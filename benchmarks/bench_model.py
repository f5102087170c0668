"""Latency and peak memory of the FastViDAR variants (window, no-global, aha, full), same preset,
batch 1, measured side by side in one run over heights and view counts.

Each (variant, height, S) runs in a fresh subprocess so its peak memory is its own: on CUDA
``torch.cuda.max_memory_allocated``; on CPU the rise of the process's peak RSS (``ru_maxrss``)
over its RSS after building the model and the input (activations + workspace). Latency: median of
``--iters`` timed forward passes (eval, no grad) after one warm-up. Usage:

    nice -n 10 python benchmarks/bench_model.py --preset tiny --grid 320:2,320:4,320:8,640:4,1024:2 --iters 3
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time


def _one(variant: str, preset: str, height: int, frames: int, iters: int, device: str, threads: int) -> dict:
    import resource

    import torch

    from omnibench.model import build_model

    if threads:
        torch.set_num_threads(threads)
    dev = torch.device(device)
    model = build_model(preset, variant).eval().to(dev)
    x = torch.rand(1, frames, 3, height, 2 * height, device=dev)
    m = torch.ones(1, frames, height, 2 * height, dtype=torch.bool, device=dev)
    base_kb = _rss_kb()
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats(dev)
        base_alloc = torch.cuda.memory_allocated(dev)
    times, cpu = [], []
    with torch.no_grad():
        for i in range(iters + 1):
            if dev.type == "cuda":
                torch.cuda.synchronize(dev)
            t0, c0 = time.perf_counter(), time.process_time()
            model(x, m)
            if dev.type == "cuda":
                torch.cuda.synchronize(dev)
            if i:
                times.append((time.perf_counter() - t0) * 1000)
                cpu.append((time.process_time() - c0) * 1000)
    if dev.type == "cuda":
        peak_mb = (torch.cuda.max_memory_allocated(dev) - base_alloc) / 2 ** 20
    else:
        peak_mb = max(0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base_kb) / 1024
    return {"variant": variant, "preset": preset, "height": height, "width": 2 * height, "frames": frames,
            "median_ms": statistics.median(times), "min_ms": min(times), "cpu_median_ms": statistics.median(cpu),
            "iters": iters, "peak_mb": peak_mb,
            "device": device, "threads": torch.get_num_threads()}


def _rss_kb() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="tiny")
    ap.add_argument("--variants", nargs="+", default=["window", "no-global", "aha", "full"])
    ap.add_argument("--grid", default="320:2,320:4,320:8,512:4,640:4,1024:2,1024:4",
                    help="comma list of HEIGHT:S")
    ap.add_argument("--iters", type=int, default=3)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--_child", nargs=4, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._child:
        v, h, s, it = args._child
        print(json.dumps(_one(v, args.preset, int(h), int(s), int(it), args.device, args.threads)))
        return 0
    grid = [tuple(int(t) for t in g.split(":")) for g in args.grid.split(",")]
    rows = []
    print(f"FastViDAR-{args.preset}, batch 1, {args.device}, median of {args.iters} (after 1 warm-up)")
    key = "cpu_median_ms" if args.device == "cpu" else "median_ms"
    print(f"columns: {key} and peak MB per variant")
    print(f"{'H':>5} {'S':>2} " + " ".join(f"{v + ' ms':>13} {'MB':>7}" for v in args.variants)
          + f" {'aha/window':>10} {'full/aha':>9}", flush=True)
    for h, s in grid:
        res = {}
        for v in args.variants:  # the variants of one size run back to back
            out = subprocess.run([sys.executable, __file__, "--preset", args.preset, "--device", args.device,
                                  "--threads", str(args.threads), "--_child", v, str(h), str(s), str(args.iters)],
                                 capture_output=True, text=True)
            if out.returncode:
                res[v] = {"error": out.stderr.strip().splitlines()[-1] if out.stderr.strip() else "failed"}
                continue
            res[v] = json.loads(out.stdout.strip().splitlines()[-1])
            rows.append(res[v])
        cells = []
        for v in args.variants:
            r = res[v]
            cells.append(f"{r[key]:>13.1f} {r['peak_mb']:>7.0f}" if "error" not in r else f"{'error':>21}")
        ratio = (res["aha"][key] / res["window"][key]) if all(
            "error" not in res.get(k, {"error": 1}) for k in ("aha", "window")) else float("nan")
        fr = (res["full"][key] / res["aha"][key]) if all(
            "error" not in res.get(k, {"error": 1}) for k in ("aha", "full")) else float("nan")
        print(f"{h:>5} {s:>2} " + " ".join(cells) + f" {ratio:>10.3f} {fr:>9.3f}", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
