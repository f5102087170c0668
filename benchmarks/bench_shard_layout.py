"""Cost of the Hugging Face-readable shard layout (format 2: ``rgb`` cells as ``{bytes, path}`` structs +
``huggingface`` schema metadata) against format 1 (``rgb`` cells as plain ``large_binary``), side by side
on the same encoded groups: shard bytes, ShardWriter time (rows -> Parquet bytes) and read time
(Parquet bytes -> decoded Groups through ``row_to_group``). One warm-up each, then rounds alternate the two layouts; medians.

Usage: ``python benchmarks/bench_shard_layout.py [--groups 16] [--height 320] [--rounds 5]``
"""

from __future__ import annotations

import argparse
import io
import statistics
import time

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq


def _groups(n: int, height: int):
    from omnibench.records import Group, View

    rng = np.random.default_rng(0)
    w = 2 * height
    out = []
    for i in range(n):
        # smooth colour + depth fields (like rendered rooms: compressible, not noise)
        yy, xx = np.mgrid[0:height, 0:w].astype(np.float32)
        views = []
        for k in range(4):
            phase = rng.uniform(0, 6.28)
            rgb = (127 + 120 * np.sin(xx / 37 + phase)[..., None] * np.array([1, 0.6, 0.3])).astype(np.uint8)
            depth = (2 + np.cos(yy / 29 + phase) + xx / w).astype(np.float32)
            views.append(View(rgb, depth, None, 200.0, np.eye(4)))
        out.append(Group(f"s/{i}", "demo", "s", "train", views))
    return out


def _write(rows, layout: str) -> bytes:
    import omnibench.data.writer as writer
    from omnibench.data import schema

    if layout == "format 2":
        w = writer.ShardWriter("cfg", "s-00000.parquet")
        for r in rows:
            w.add_row(r)
        return w.finish()
    saved = writer.SCHEMA
    writer.SCHEMA = schema.SCHEMA_V1  # the same writer, settings and row groups with format 1's column
    try:
        w = writer.ShardWriter("cfg", "s-00000.parquet")
        for r in rows:
            w.add_row({**r, "rgb": [c["bytes"] for c in r["rgb"]]})
        return w.finish()
    finally:
        writer.SCHEMA = saved


def _read(data: bytes) -> int:
    from omnibench.data.schema import row_to_group

    n = 0
    for row in pq.read_table(pa.BufferReader(data)).to_pylist():
        n += row_to_group(row).num_views
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--groups", type=int, default=16)
    ap.add_argument("--height", type=int, default=320)
    ap.add_argument("--rounds", type=int, default=5)
    a = ap.parse_args()
    from omnibench.data.schema import group_to_row

    rows = [group_to_row(g) for g in _groups(a.groups, a.height)]
    layouts = ("format 1", "format 2")
    t_write = {k: [] for k in layouts}
    t_read = {k: [] for k in layouts}
    size = {}
    for k in layouts:  # warm-up: imports, allocator, codec tables
        _read(_write(rows, k))
    for r in range(a.rounds):
        for k in (layouts if r % 2 == 0 else layouts[::-1]):
            t0 = time.perf_counter()
            data = _write(rows, k)
            t1 = time.perf_counter()
            _read(data)
            t2 = time.perf_counter()
            t_write[k].append(t1 - t0)
            t_read[k].append(t2 - t1)
            size[k] = len(data)
    print(f"{a.groups} groups x 4 views at {2 * a.height}x{a.height}, {a.rounds} rounds (medians)")
    print(f"{'layout':<10} {'MB':>8} {'write ms/group':>15} {'read ms/group':>14}")
    for k in layouts:
        print(f"{k:<10} {size[k] / 1e6:>8.3f} {1e3 * statistics.median(t_write[k]) / a.groups:>15.2f} "
              f"{1e3 * statistics.median(t_read[k]) / a.groups:>14.2f}")
    f1, f2 = layouts
    print(f"format 2 / format 1: size {size[f2] / size[f1]:.4f}, write "
          f"{statistics.median(t_write[f2]) / statistics.median(t_write[f1]):.3f}, read "
          f"{statistics.median(t_read[f2]) / statistics.median(t_read[f1]):.3f}")


if __name__ == "__main__":
    main()
