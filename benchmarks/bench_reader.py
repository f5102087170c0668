"""Reading for training: ``OmniDataset`` decode throughput per worker and through a ``DataLoader``.

Renders (once, cached under ``--cache``) a dataset of demo scenes at 640x320 and at 64x128 with
``omnibench render`` defaults, then measures, in one run:

1. one worker in this process (torch on 1 thread, as in a DataLoader worker): ``dataset[i]`` over a
   shuffled order, views/s (median of ``--rounds`` epochs), with the per-stage split (Parquet row
   group read, PNG cells, EXR cells, tensors);
2. ``DataLoader(shuffle=True, batch_size=--batch, persistent_workers=True)`` with 1, 2, 4 workers:
   views/s over ``--epochs`` epochs after a warm-up epoch (worker start-up excluded), total and per
   worker;
3. what a training step needs: the paper's batch is 20 groups x 4 views = 80 views, so a GPU taking
   t seconds per step needs 80 / t views/s (printed for a few step times; no GPU here).

Usage: ``python benchmarks/bench_reader.py [--groups 48] [--rounds 3] [--epochs 3] [--batch 4]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from omnibench.data import codecs  # noqa: E402
from omnibench.data.torch_dataset import OmniDataset, group_to_tensors  # noqa: E402
from omnibench.data.schema import cell_bytes, row_to_group  # noqa: E402
from omnibench.generate.job import RenderJob  # noqa: E402
from omnibench.generate.pipeline import render_dataset  # noqa: E402


def dataset(cache: Path, height: int, groups: int) -> Path:
    out = cache / f"reader-demo0-3-h{height}-g{groups}"
    if not (out / "manifest.json").exists():
        per_scene = -(-groups // 4)
        s = render_dataset(RenderJob.from_options(str(out), scenes="demo:0-3", groups_per_scene=per_scene,
                                                  height=height))
        if not s.ok:
            raise SystemExit(f"rendering {out} failed: {s.failed_scenes}")
    return out


def one_worker(path: Path, rounds: int) -> dict:
    torch.set_num_threads(1)
    ds = OmniDataset(path)
    n = len(ds)
    views = n * ds.reader[0].num_views
    ds[0]
    rates, stages = [], {"row group read": 0.0, "PNG cells": 0.0, "EXR cells": 0.0, "tensors": 0.0}
    for r in range(rounds):
        order = np.random.default_rng(r).permutation(n)
        t0 = time.perf_counter()
        for i in order:
            ds[int(i)]
        rates.append(views / (time.perf_counter() - t0))
    # the split, on one more shuffled epoch (same work as __getitem__, stage by stage)
    reader = ds.reader
    for i in np.random.default_rng(99).permutation(n):
        t0 = time.perf_counter()
        row = reader.row(int(i))
        t1 = time.perf_counter()
        [codecs.decode_png(cell_bytes(c)) for c in row["rgb"]]
        t2 = time.perf_counter()
        [codecs.decode_exr(c) for c in row["depth"]]
        t3 = time.perf_counter()
        g = row_to_group(row)
        t4 = time.perf_counter()
        group_to_tensors(g)
        t5 = time.perf_counter()
        stages["row group read"] += t1 - t0
        stages["PNG cells"] += t2 - t1
        stages["EXR cells"] += t3 - t2
        stages["tensors"] += t5 - t4
    per_view = {k: v / views * 1e3 for k, v in stages.items()}
    return {"views_per_s": statistics.median(rates), "runs": rates, "ms_per_view": per_view, "groups": n}


def loader(path: Path, workers: int, epochs: int, batch: int) -> dict:
    ds = OmniDataset(path)
    views_per_epoch = len(ds) * ds.reader[0].num_views
    dl = torch.utils.data.DataLoader(ds, batch_size=batch, shuffle=True, num_workers=workers,
                                     persistent_workers=True, drop_last=False)
    t0 = time.perf_counter()
    for _ in dl:            # warm-up epoch: worker start-up, imports, file opening
        pass
    warm = time.perf_counter() - t0
    rates = []
    for _ in range(epochs):
        t0 = time.perf_counter()
        for _ in dl:
            pass
        rates.append(views_per_epoch / (time.perf_counter() - t0))
    del dl
    return {"views_per_s": statistics.median(rates), "runs": rates, "warmup_s": warm}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--groups", type=int, default=48, help="groups per dataset (4 demo scenes)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--workers", default="1,2,4")
    ap.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "omnibench-bench"))
    args = ap.parse_args(argv)
    cache = Path(args.cache)
    workers = [int(w) for w in args.workers.split(",")]
    print(f"# bench_reader {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())} cpus={os.cpu_count()} "
          f"load {' / '.join(f'{x:.2f}' for x in os.getloadavg())}")
    results = {}
    for h in (320, 64):
        path = dataset(cache, h, args.groups)
        r = one_worker(path, args.rounds)
        r["loader"] = {w: loader(path, w, args.epochs, args.batch) for w in workers}
        results[h] = r
    print(f"\n{args.groups} groups x 4 views per dataset (demo:0-3, default render settings); load after "
          f"{' / '.join(f'{x:.2f}' for x in os.getloadavg())}\n")
    print("| size | one worker views/s (runs) | ms/view: row group read / PNG / EXR / tensors | "
          + " | ".join(f"DataLoader {w} worker{'s' if w > 1 else ''} views/s (per worker)" for w in workers) + " |")
    print("|---|---|---|" + "---|" * len(workers))
    for h, r in results.items():
        st = r["ms_per_view"]
        cells = " | ".join(f"{v['views_per_s']:.0f} ({v['views_per_s'] / w:.0f})" for w, v in r["loader"].items())
        print(f"| {2 * h}x{h} | **{r['views_per_s']:.0f}** ({', '.join(f'{x:.0f}' for x in r['runs'])}) | "
              f"{st['row group read']:.2f} / {st['PNG cells']:.2f} / {st['EXR cells']:.2f} / {st['tensors']:.2f} | "
              f"{cells} |")
    print("\nA training step of the paper's batch (20 groups x 4 views = 80 views) taking t s on the GPU needs "
          "80 / t views/s: " + ", ".join(f"t = {t} s -> {80 / t:.0f} views/s" for t in (0.25, 0.5, 1.0, 2.0)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
