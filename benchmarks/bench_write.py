"""Cost of encoding + writing shards against rendering alone (issue: "omnibench render" benchmark).

Measured side by side in one run, on the same groups (same seeds, same poses) of one demo scene:

1. ``render only``: ``sample_group_poses`` + ``renderer.render`` per group (what any generator must do);
2. ``render + encode + write``: the pipeline's own ``build_shard`` (render, PNG/EXR cells, Parquet
   bytes) + the atomic shard write, with the same warm scene/renderer;
   rounds alternate between 1 and 2 so machine noise hits both; medians are reported;
   plus the same with encoding inline and with the rgb column uncompressed;
3. a per-stage breakdown (CPU ms per group: PNG cells, EXR cells, row building, pyarrow/Parquet pages,
   file write + fsync) and a codec table (ms and KB per 640x320 view: omnibench's own stored-PNG and
   ISA-L ZIP-EXR writers against cv2 / the OpenEXR binding) on the rendered views;
4. ``omnibench render`` end to end (scene loading included) with 1 vs 2 worker processes.

Usage: ``python benchmarks/bench_write.py [--groups 8] [--height 320] [--rounds 3]``
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _timed(fn):
    """(wall seconds, CPU seconds of this process over all its threads) of one call."""
    c0, t0 = os.times(), time.perf_counter()
    fn()
    c1, t1 = os.times(), time.perf_counter()
    return t1 - t0, (c1.user - c0.user) + (c1.system - c0.system)


def codec_table(views, depth_dtype_default):
    import cv2
    import pyarrow as pa

    from omnibench.data import codecs

    rows = []
    rgbs = [v.rgb for v in views]
    depths = [v.depth for v in views]

    def bench(label, fn, items, note=""):
        fn(items[0])
        t = time.perf_counter()
        sizes = [len(fn(x)) for x in items]
        ms = (time.perf_counter() - t) / len(items) * 1e3
        rows.append((label, ms, float(np.mean(sizes)) / 1e3, note))

    def cv2_stored(x):
        params = [cv2.IMWRITE_PNG_COMPRESSION, 0, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]
        return cv2.imencode(".png", np.ascontiguousarray(x[:, :, ::-1]), params)[1].tobytes()

    bench("PNG stored, omnibench writer (shard cell)", lambda x: codecs.encode_png(x, 0), rgbs,
          "zlib stored blocks + crc32")
    bench("PNG stored, cv2 level 0 no filter (previous)", cv2_stored, rgbs)
    for level in (1, 3, 6):
        bench(f"PNG cv2 level {level} (adaptive filters)", lambda x, lv=level: codecs.encode_png(x, lv), rgbs)
    for lvl in (1, -1, -5):
        zstd = pa.Codec("zstd", lvl)
        bench(f"PNG stored + Parquet zstd level {lvl}" + (" (shard default)" if lvl == -1 else ""),
              lambda x, z=zstd: z.compress(codecs.encode_png(x, 0)).to_pybytes(), rgbs,
              "on disk; the cell read back is the stored PNG")
    lz4 = pa.Codec("lz4")
    bench("PNG stored + Parquet lz4", lambda x: lz4.compress(codecs.encode_png(x, 0)).to_pybytes(), rgbs, "on disk")
    libdeflate = codecs._libdeflate()
    if libdeflate is not None:
        def deflated_png_payload(x, lv):
            # the deflate part of a filter-0 PNG (what a deflated-cell variant would cost)
            h, w, _ = x.shape
            rows_ = np.zeros((h, 1 + 3 * w), np.uint8)
            rows_[:, 1:] = x.reshape(h, -1)
            return libdeflate.zlib_compress(rows_, lv)

        for lv in (1, 2):
            bench(f"PNG filter 0 + libdeflate level {lv} (not used)", lambda x, lv=lv: deflated_png_payload(x, lv),
                  rgbs, "cells would be deflated, not stored")
    for dtype in ("float32", "half"):
        a = [np.asarray(x, dtype=np.float16 if dtype == "half" else np.float32) for x in depths]
        if libdeflate is not None:
            for lv in (1, 2, 3):
                bench(f"EXR {dtype} ZIP, omnibench writer libdeflate level {lv}" + (" (default)" if lv == 1 else ""),
                      lambda x, lv=lv: codecs._zip_exr(x, lv), a, "format: ZIP")
        bench(f"EXR {dtype} ZIP, OpenEXR binding (fallback)", lambda x: codecs._binding_exr(x, "zip"), a,
              "format: ZIP")
        for comp in ("zips", "none", "piz"):
            bench(f"EXR {dtype} {comp.upper()} (binding)", lambda x, c=comp: codecs._binding_exr(x, c), a, "reference")
    d = np.concatenate([x.ravel() for x in depths])
    m = d > 0
    h = d.astype(np.float16).astype(np.float32)
    half_err = {"max_rel": float(np.max(np.abs(h - d)[m] / d[m])), "max_abs_m": float(np.max(np.abs(h - d))),
                "depth_max_m": float(d.max())}
    return rows, half_err


def breakdown(groups, depth_dtype, config_sha256, tmpdir, reps=3):
    """CPU ms per group (this thread) of each stage of encoding + writing, on already rendered groups."""
    import pyarrow as pa

    from omnibench.data import codecs
    from omnibench.data.schema import SCHEMA, group_to_row
    from omnibench.data.writer import ShardWriter, atomic_write_bytes

    n = len(groups)
    stages = {}

    def stage(label, fn):
        fn()
        best = None
        for _ in range(reps):
            c, t = time.thread_time(), time.perf_counter()
            out = fn()
            c, t = time.thread_time() - c, time.perf_counter() - t
            best = (c, t) if best is None or c < best[0] else best
        stages[label] = (best[0] / n * 1e3, best[1] / n * 1e3)
        return out

    views = [v for g in groups for v in g.views]
    stage("PNG cells (stored)", lambda: [codecs.encode_png(v.rgb, codecs.PNG_LEVEL) for v in views])
    stage(f"EXR cells ({depth_dtype} ZIP)", lambda: [codecs.encode_exr(v.depth, depth_dtype) for v in views])
    rows = stage("group_to_row total (cells + Python)", lambda: [group_to_row(g, depth_dtype) for g in groups])
    stage("pyarrow Table.from_pylist", lambda: pa.Table.from_pylist(rows, schema=SCHEMA))

    def shard(rgb_codec):
        def run():
            from omnibench.data import writer

            saved = writer.BLOB_COMPRESSION["rgb"]
            writer.BLOB_COMPRESSION["rgb"] = rgb_codec
            try:
                w = ShardWriter(config_sha256, "bench")
                for r in rows:
                    w.add_row(r)
                return w.finish()
            finally:
                writer.BLOB_COMPRESSION["rgb"] = saved
        return run

    data = stage("ShardWriter: table + Parquet pages (rgb zstd -1) + footer", shard(("zstd", -1)))
    stage("ShardWriter, rgb column uncompressed", shard(("none", None)))
    stage("ShardWriter, rgb column lz4", shard(("lz4", None)))
    stage("file write + fsync + rename", lambda: atomic_write_bytes(tmpdir / "breakdown.parquet", data))
    return stages


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="demo:0")
    ap.add_argument("--groups", type=int, default=8)
    ap.add_argument("--height", type=int, default=320)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scaling-groups", type=int, default=24, help="groups per scene for the 1 vs 2 worker run")
    ap.add_argument("--skip-scaling", action="store_true")
    args = ap.parse_args(argv)

    from omnibench import provenance
    from omnibench.generate.job import RenderJob
    from omnibench.generate.pipeline import render_dataset
    from omnibench.generate.plan import plan_render
    from omnibench.generate.shard_builder import SceneCache, WorkerSettings, build_shard, group_seed
    from omnibench.data.writer import atomic_write_bytes
    from omnibench.render.base import RenderConfig
    from omnibench.rigs import sample_group_poses
    from omnibench.rigs.raycast import caster_for_renderer

    job = RenderJob(out="unused", scenes=args.scene, groups_per_scene=args.groups,
                    render=RenderConfig(height=args.height), seed=args.seed, groups_per_shard=args.groups)
    plan = plan_render(job)
    j = plan.job
    task = plan.shards[0]
    cache = SceneCache(WorkerSettings.for_plan(plan))
    scene, renderer = cache.scene_and_renderer(task)
    rig = plan.rig
    config = j.render
    seeds = [group_seed(j.seed, task.scene_id, i) for i in task.group_indices]

    views_kept = []

    def render_only():
        for s in seeds:
            poses = sample_group_poses(scene, rig, s, caster=caster_for_renderer(renderer))
            vs = renderer.render(list(poses.T_world_cam), config, seed=s)
            if len(views_kept) < 16:
                views_kept.extend(vs)

    tmpdir = Path(tempfile.mkdtemp(prefix="bench_write_"))
    shard_bytes = []

    def render_encode_write():
        data, info = build_shard(cache, task)
        atomic_write_bytes(tmpdir / task.name, data)
        shard_bytes.append(info.bytes)

    def render_encode_write_rgb_raw():
        # the pipeline with the rgb column left uncompressed (stored PNGs as they are)
        from omnibench.data import writer

        saved = writer.BLOB_COMPRESSION["rgb"]
        writer.BLOB_COMPRESSION["rgb"] = ("none", None)
        try:
            data, info = build_shard(cache, task)
            atomic_write_bytes(tmpdir / ("raw-" + task.name), data)
            shard_bytes_raw.append(info.bytes)
        finally:
            writer.BLOB_COMPRESSION["rgb"] = saved

    shard_bytes_raw = []

    def render_encode_inline():
        # the same work without the pipeline's background encoding thread, to show what overlap buys
        from omnibench.data.schema import group_to_row
        from omnibench.generate.shard_builder import render_group
        from omnibench.data.writer import ShardWriter

        w = ShardWriter(plan.config_sha256, task.name)
        for i in task.group_indices:
            w.add_row(group_to_row(render_group(cache, task, i), j.depth_dtype))
        atomic_write_bytes(tmpdir / ("inline-" + task.name), w.finish())

    render_only()  # warm-up: kernels compiled, scene tables built
    render_encode_write()
    load0 = os.getloadavg()[0]
    t_render, t_full, t_inline, t_raw = [], [], [], []
    for _ in range(args.rounds):
        t_render.append(_timed(render_only))
        t_full.append(_timed(render_encode_write))
        t_inline.append(_timed(render_encode_inline))
        t_raw.append(_timed(render_encode_write_rgb_raw))
    r, f, fi, fr = (statistics.median(x[0] for x in ts) for ts in (t_render, t_full, t_inline, t_raw))
    rc, fc, fic, frc = (statistics.median(x[1] for x in ts) for ts in (t_render, t_full, t_inline, t_raw))
    n = args.groups
    S = len(views_kept[0:4])
    print(f"machine: {provenance.machine_info()}")
    print(f"scene {task.scene_id}, {n} groups x {S} views at {2 * j.render.height}x{j.render.height}, renderer {j.renderer}, "
          f"depth {j.depth_dtype}, {args.rounds} alternating rounds (median)")
    print(f"render only            : {r / n * 1e3:7.1f} ms/group  {n / r:6.2f} groups/s")
    print(f"render + encode + write: {f / n * 1e3:7.1f} ms/group  {n / f:6.2f} groups/s")
    print(f"  (same, encoding inline, no overlap: {fi / n * 1e3:7.1f} ms/group, ratio {fi / r:.3f})")
    print(f"overhead of encoding + writing: {100 * (f / r - 1):+.1f} % of render-only time "
          f"(ratio {f / r:.3f}; target <= 1.25)")
    print(f"CPU time (all threads): render only {rc / n * 1e3:.1f} ms/group, full {fc / n * 1e3:.1f} ms/group, "
          f"ratio {fc / rc:.3f}; inline {fic / n * 1e3:.1f} ms/group, ratio {fic / rc:.3f}")
    print(f"  (same, rgb column uncompressed: {fr / n * 1e3:7.1f} ms/group, ratio {fr / r:.3f}; CPU "
          f"{frc / n * 1e3:.1f} ms/group, ratio {frc / rc:.3f}; {shard_bytes_raw[-1] / n / 1e3:.1f} KB/group)")
    print(f"load average (1 min) before / after the timed rounds: {load0:.2f} / {os.getloadavg()[0]:.2f} "
          f"on {os.cpu_count()} cores")
    print(f"bytes per group: {shard_bytes[-1] / n / 1e3:.1f} KB ({shard_bytes[-1] / n / (S * 2 * j.render.height ** 2):.2f} "
          f"B/pixel-view)")

    kept_groups = [views_kept[i:i + S] for i in range(0, len(views_kept), S)]
    from omnibench.records import Group, View

    groups = [Group(f"{task.scene_id}/{i}", task.dataset, task.scene_id, task.split,
                    [View(v.rgb, v.depth, v.valid, 200.0, np.eye(4)) for v in vs], rig={}, seed=i,
                    renderer=j.renderer) for i, vs in enumerate(kept_groups)]
    stages = breakdown(groups, j.depth_dtype, plan.config_sha256, tmpdir)
    print(f"\nper-group breakdown of encoding + writing ({len(groups)} rendered groups, best of 3, this thread; "
          f"render only: {rc / n * 1e3:.1f} CPU-ms/group, 25 % of it = {rc / n * 1e3 / 4:.1f} ms):")
    print("| stage | CPU ms/group | wall ms/group |\n|---|---|---|")
    for label, (c_ms, w_ms) in stages.items():
        print(f"| {label} | {c_ms:.2f} | {w_ms:.2f} |")

    rows, half_err = codec_table(views_kept[:16], j.depth_dtype)
    print(f"\ncodec table ({len(views_kept[:16])} rendered views of {task.scene_id}, ms and KB per view, 1 thread):")
    print(f"| {'codec':<46} | {'ms/view':>8} | {'KB/view':>8} | note |")
    print(f"|{'-' * 48}|{'-' * 10}|{'-' * 10}|------|")
    for label, ms, kb, note in rows:
        print(f"| {label:<46} | {ms:8.2f} | {kb:8.1f} | {note} |")
    print(f"half precision on these views: max relative error {half_err['max_rel']:.2e}, max abs "
          f"{half_err['max_abs_m'] * 1e3:.2f} mm (max range {half_err['depth_max_m']:.2f} m)")
    cache.close()

    if not args.skip_scaling:
        print(f"\nomnibench render end to end (2 scenes x {args.scaling_groups} groups, shards of 8; scene loading and "
              f"worker start-up included):")
        spec = f"{args.scene},{args.scene.split(':')[0]}:{int(args.scene.split(':')[1]) + 1}" \
            if args.scene.split(":")[-1].isdigit() else args.scene
        results = {}
        for workers in (1, 2):
            out = tmpdir / f"w{workers}"
            t = time.perf_counter()
            s = render_dataset(RenderJob(out=str(out), scenes=spec, groups_per_scene=args.scaling_groups,
                                         render=j.render, seed=j.seed, workers=workers, groups_per_shard=8))
            dt = time.perf_counter() - t
            results[workers] = s.groups_rendered / dt
            print(f"  --workers {workers}: {s.groups_rendered} groups in {dt:.1f} s = {results[workers]:.2f} groups/s")
        print(f"  scaling 1 -> 2 workers: x{results[2] / results[1]:.2f}")
    shutil.rmtree(tmpdir, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
