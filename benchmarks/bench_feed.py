"""Feeding a training step: ``OmniDataset`` views/s per reader process, uint8 vs float, and the share of
a simulated step spent waiting for data.

Renders (once, cached under ``--cache``) ``omnibench render --scenes demo:0-3 --groups-per-scene 8
--height 320`` (640x320, render defaults: half depth), then measures, each for ``image_dtype`` "float32"
(the default item) and "uint8" (the item ``omnibench train`` reads; ``to_device`` makes it float on the
GPU):

1. in process, one reader (torch on 1 thread, as in a DataLoader worker): ``dataset[i]`` over a shuffled
   order, views/s (median of ``--rounds`` epochs);
2. through a ``DataLoader`` with one worker and nothing else to do (``--batch`` groups a batch,
   persistent workers, a warm-up epoch excluded): views/s of that one reader process, with
   ``collate_fn=omnibench.data.collate_groups`` (what ``omnibench train`` passes: the batch the worker
   decoded into shared memory is handed on as it is) and with torch's default collate (which stacks
   the same items into a second shared buffer);
3. the feed: a ``DataLoader`` with ``--workers`` (2) workers and ``collate_groups``, batches of 20 groups
   (the paper's 20 x 4 views), and a simulated step of ``sleep(t)`` per batch for t in ``--steps``:
   the share of the time the loop waits for its next batch, ``wait / (wait + steps)``, over
   ``--n-steps`` steps after ``--warm-steps`` (worker start-up excluded). The float conversion of
   ``to_device`` is part of the simulated step (on a GPU it takes microseconds); it is not run here.

Before these, the per-view floor of one reader, bare (median ms per view over the dataset, uint8 item):
the Parquet row-group read, the PNG and EXR decodes, ``omnibench.data.schema.view_problems`` (the
checks every decoded view passes), building the item from the decoded group (into a reused segment of
``omnibench.data.shared_batch``, as a worker's batches are), and, for comparison, the extra cost of
writing the item into fresh shared memory (torch's own worker -> main route).

Usage: ``python benchmarks/bench_feed.py [--rounds 3] [--n-steps 12] [--cache DIR]``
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
import torch.utils.data  # noqa: E402

from omnibench.data import codecs, schema  # noqa: E402
from omnibench.data.reader import _row_views  # noqa: E402
from omnibench.data.torch_dataset import OmniDataset, collate_groups, group_to_tensors  # noqa: E402
from omnibench.generate.job import RenderJob  # noqa: E402
from omnibench.generate.pipeline import render_dataset  # noqa: E402

DTYPES = ("float32", "uint8")
GROUPS_PER_STEP = 20


def dataset(cache: Path) -> Path:
    out = cache / "feed-demo0-3-g8-h320"
    if not (out / "manifest.json").exists():
        s = render_dataset(RenderJob.from_options(str(out), scenes="demo:0-3", groups_per_scene=8, height=320))
        if not s.ok:
            raise SystemExit(f"rendering {out} failed: {s.failed_scenes}")
    return out


def in_process(path: Path, image_dtype: str, rounds: int) -> dict:
    torch.set_num_threads(1)
    ds = OmniDataset(path, image_dtype=image_dtype)
    n = len(ds)
    views = n * ds.reader[0].num_views
    ds[0]
    rates = []
    for r in range(rounds):
        order = np.random.default_rng(r).permutation(n)
        t0 = time.perf_counter()
        for i in order:
            ds[int(i)]
        rates.append(views / (time.perf_counter() - t0))
    return {"views_per_s": statistics.median(rates), "runs": rates}


def floor(path: Path, rounds: int) -> dict:
    """Median ms per view of each stage of one uint8 item, each stage timed alone over all groups."""
    torch.set_num_threads(1)
    reader = OmniDataset(path, image_dtype="uint8").reader
    n = len(reader)
    tables = [reader._row_group(reader._locs[i]) for i in range(n)]
    rows = [_row_views(tables[i], reader._locs[i].row) for i in range(n)]
    groups = [schema.row_to_group(r, depth_as_stored=True) for r in rows]
    h, w = groups[0].height, 2 * groups[0].height
    depths = [[v.depth for v in g.views] for g in groups]
    stages = {
        "Parquet read": lambda i: reader._file(reader._locs[i].shard).read_row_group(reader._locs[i].row_group,
                                                                                     use_threads=False),
        "PNG": lambda i: [codecs.decode_png(schema.cell_bytes(c)) for c in rows[i]["rgb"]],
        "EXR": lambda i: [codecs.decode_exr(c, as_stored=True) for c in rows[i]["depth"]],
        "view checks": lambda i: [schema.view_problems("g", k, h, w, v.rgb, d)
                                  for k, (v, d) in enumerate(zip(groups[i].views, depths[i]))],
        "item": lambda i: group_to_tensors(groups[i], image_dtype="uint8"),
        # torch's worker -> main route: a view's item bytes written into fresh shared memory (what a
        # worker's batch buffers would be without the reused segments)
        "shared memory": lambda i: _fresh_shared(group_to_tensors(groups[i], image_dtype="uint8")),
    }
    views = sum(len(g.views) for g in groups)
    out = {}
    for name, f in stages.items():
        runs = []
        for _ in range(rounds):
            t0 = time.perf_counter()
            for i in range(n):
                f(i)
            runs.append((time.perf_counter() - t0) / views * 1e3)
        out[name] = statistics.median(runs)
    return out


def _fresh_shared(item: dict) -> None:
    """Copy the item's tensors into one fresh shared-memory buffer (a 4-group batch of the 1-worker
    loader has 6 buffers for 16 views; this has 1 for 4)."""
    tensors = [v for v in item.values() if isinstance(v, torch.Tensor)]
    buf = torch.empty(0, dtype=torch.uint8).set_(torch.UntypedStorage._new_shared(sum(t.nbytes for t in tensors)))
    at = 0
    for t in tensors:
        buf[at:at + t.nbytes].copy_(t.reshape(-1).view(torch.uint8))
        at += t.nbytes


def one_loader_worker(path: Path, image_dtype: str, epochs: int, batch: int, collate) -> dict:
    ds = OmniDataset(path, image_dtype=image_dtype)
    views_per_epoch = len(ds) * ds.reader[0].num_views
    dl = torch.utils.data.DataLoader(ds, batch_size=batch, shuffle=True, num_workers=1, persistent_workers=True,
                                     **({"collate_fn": collate_groups} if collate else {}))
    for _ in dl:            # warm-up epoch: worker start-up, imports, file opening
        pass
    rates = []
    for _ in range(epochs):
        t0 = time.perf_counter()
        for _ in dl:
            pass
        rates.append(views_per_epoch / (time.perf_counter() - t0))
    del dl
    return {"views_per_s": statistics.median(rates), "runs": rates}


class _Cycle(torch.utils.data.Sampler):
    """``n`` indices: shuffled passes over ``range(size)`` one after another (seeded)."""

    def __init__(self, size: int, n: int, seed: int = 0):
        rng = np.random.default_rng(seed)
        idx = np.concatenate([rng.permutation(size) for _ in range(-(-n // size))])[:n]
        self.idx = [int(i) for i in idx]

    def __iter__(self):
        return iter(self.idx)

    def __len__(self):
        return len(self.idx)


def feed(path: Path, image_dtype: str, step_s: float, workers: int, n_steps: int, warm_steps: int) -> dict:
    ds = OmniDataset(path, image_dtype=image_dtype)
    views = GROUPS_PER_STEP * ds.reader[0].num_views
    total = n_steps + warm_steps
    dl = torch.utils.data.DataLoader(ds, batch_size=GROUPS_PER_STEP, num_workers=workers, collate_fn=collate_groups,
                                     sampler=_Cycle(len(ds), total * GROUPS_PER_STEP), drop_last=True)
    it = iter(dl)
    waits = []
    t_start = None
    for k in range(total):
        t0 = time.perf_counter()
        next(it)
        if k == warm_steps:
            t_start = t0
        if k >= warm_steps:
            waits.append(time.perf_counter() - t0)
        time.sleep(step_s)  # the simulated step (forward, backward, optimiser, to_device's conversion)
    elapsed = time.perf_counter() - t_start
    del it, dl
    wait = sum(waits)
    return {"wait_share": wait / elapsed, "views_per_s": n_steps * views / elapsed,
            "median_wait_ms": statistics.median(waits) * 1e3}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=3, help="epochs of the in-process loop")
    ap.add_argument("--epochs", type=int, default=3, help="epochs through the one-worker DataLoader")
    ap.add_argument("--batch", type=int, default=4, help="groups a batch of the one-worker DataLoader")
    ap.add_argument("--workers", type=int, default=2, help="DataLoader workers of the feed")
    ap.add_argument("--steps", default="0.25,0.1", help="simulated step times (s), comma-separated")
    ap.add_argument("--n-steps", type=int, default=12)
    ap.add_argument("--warm-steps", type=int, default=2)
    ap.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "omnibench-bench"))
    args = ap.parse_args(argv)
    steps = [float(s) for s in args.steps.split(",")]
    print(f"# bench_feed {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())} cpus={os.cpu_count()} "
          f"load {' / '.join(f'{x:.2f}' for x in os.getloadavg())}")
    path = dataset(Path(args.cache))
    bare = floor(path, args.rounds)
    res = {}
    for dt in DTYPES:
        res[dt] = {"in_process": in_process(path, dt, args.rounds),
                   "loader": one_loader_worker(path, dt, args.epochs, args.batch, collate=True),
                   "loader_default": one_loader_worker(path, dt, args.epochs, args.batch, collate=False),
                   "feed": {t: feed(path, dt, t, args.workers, args.n_steps, args.warm_steps) for t in steps}}
    n = len(OmniDataset(path))
    print(f"\n{n} groups x 4 views at 640x320 (demo:0-3, render defaults); load after "
          f"{' / '.join(f'{x:.2f}' for x in os.getloadavg())}\n")
    hand_over = bare.pop("shared memory") - bare["item"]
    total = sum(bare.values())
    print("one reader, bare, ms per view (uint8 item): " + ", ".join(f"{k} {v:.2f}" for k, v in bare.items())
          + f"; sum {total:.2f} ms = {1e3 / total:.0f} views/s; writing the item into fresh shared memory "
          f"instead (torch's route) would add {hand_over:.2f} ms = {1e3 / (total + hand_over):.0f} views/s\n")
    print("| image_dtype | in process views/s (runs) | DataLoader, 1 worker, collate_groups: views/s (runs) | "
          "DataLoader, 1 worker, default collate: views/s (runs) | "
          + " | ".join(f"{args.workers} workers, {t} s step / {GROUPS_PER_STEP} groups: data-wait share "
                       f"(views/s, median wait ms)" for t in steps) + " |")
    print("|---|---|---|---|" + "---|" * len(steps))
    for dt, r in res.items():
        rates = " | ".join(f"**{m['views_per_s']:.0f}** ({', '.join(f'{x:.0f}' for x in m['runs'])})"
                           for m in (r["in_process"], r["loader"], r["loader_default"]))
        cells = " | ".join(f"**{f['wait_share'] * 100:.1f} %** ({f['views_per_s']:.0f}, {f['median_wait_ms']:.0f})"
                           for f in r["feed"].values())
        print(f"| {dt} | {rates} | {cells} |")
    print("\nneeded: " + ", ".join(f"a {t} s step of {GROUPS_PER_STEP} x 4 views -> {GROUPS_PER_STEP * 4 / t:.0f} "
                                   f"views/s" for t in steps))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
