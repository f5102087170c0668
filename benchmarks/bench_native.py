"""Native views (``render --native``) against ERP views of the same pixel count, measured side by side.

    .venv/bin/python benchmarks/bench_native.py [--height 320] [--reps 7] [--scene demo:0]

One scene, one loaded ``MitsubaRenderer``, one group of 4 poses (placed as ``render`` places them).
Per row, median seconds over ``--reps`` rounds that time every row once in turn (after a warm-up
that compiles the kernels and fills the ray-grid cache) and the ratio to the ERP row of the same pixel count:

* ``erp``: ``MitsubaRenderer.render`` of 4 ERP views at H x 2H (the ERP part of ``render``);
* ``native equidistant 360``: ``render_native`` of 4 equidistant fisheyes of 360° FOV, N x N with
  N² ≈ 2H² (every pixel of the inscribed disc is cast, the corners are invalid and cost nothing);
* ``native equidistant 220``: the same at 220° (the 2D-3D-S ring's FOV);
* ``native ds``: a Double Sphere camera (xi -0.2, alpha 0.6, 4:3, 195° across) of ≈ 2H² pixels,
  the camchain case; its ray grid comes from the cache after the first group;
* ``native kb``: a Kannala-Brandt camera (iterative unprojection) of ≈ 2H² pixels;
* per-ray rows: seconds per million cast rays, for ERP and each native row (a native view casts only
  its valid pixels, so its per-view cost can be below the ERP view's).

Whole path: ``render --scenes demo:0 --groups-per-scene G --height H`` with and without
``--native --native-size N`` (wall seconds per group, median of ``--cli-reps``), the ratio of the two.

The issue bound: a native view costs at most 1.5x an ERP view of the same pixel count.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.join(os.path.dirname(__file__), "..")
sys.path.insert(0, ROOT)

from omnibench.geometry.cameras import DoubleSphere, KannalaBrandt  # noqa: E402
from omnibench.render import RenderConfig, make_renderer  # noqa: E402
from omnibench.render.native import equidistant_for_fov, native_rays, render_native  # noqa: E402
from omnibench.rigs import load_rig, sample_group_poses  # noqa: E402
from omnibench.scenes.spec import load_scene  # noqa: E402


def _interleaved_medians(fns: list, reps: int) -> list[float]:
    """Median seconds of each of ``fns`` over ``reps`` rounds, every round timing each once in turn
    (after one warm-up call each), so that a slow spell of a shared machine hits all rows alike."""
    for fn in fns:
        fn()
    times = [[] for _ in fns]
    for _ in range(reps):
        for fn, ts in zip(fns, times):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
    return [statistics.median(ts) for ts in times]


def cameras_of_pixels(pixels: int):
    """Native cameras of about ``pixels`` pixels each: name -> (camera, fov_deg)."""
    n = int(round(math.sqrt(pixels)))
    w = int(round(math.sqrt(pixels * 4 / 3)))
    h = int(round(w * 3 / 4))
    ds = DoubleSphere(0.28 * w, 0.28 * w, (w - 1) / 2, (h - 1) / 2, w, h, -0.2, 0.6)
    kb = KannalaBrandt(0.3 * w, 0.3 * w, (w - 1) / 2, (h - 1) / 2, w, h, 0.02, -0.01, 0.003, -0.0005)
    return {"native equidistant 360": (equidistant_for_fov(360.0, n), 360.0),
            "native equidistant 220": (equidistant_for_fov(220.0, n), 220.0),
            "native ds": (ds, float(ds.max_fov_deg)),
            "native kb": (kb, 360.0)}


def stage_rows(scene_spec: str, H: int, reps: int) -> list[tuple[str, int, int, float]]:
    """(name, pixels per view, rays cast per view, median s per group of 4 views) per row."""
    scene = load_scene(scene_spec)
    renderer = make_renderer("mitsuba", scene)
    poses = sample_group_poses(scene, load_rig("random"), seed=0)
    T = np.asarray(poses.T_world_cam)
    config = RenderConfig(height=H)
    names, sizes, fns = ["erp"], [(2 * H * H, 2 * H * H)], [lambda: renderer.render([T[i] for i in range(4)], config)]
    for name, (camera, fov) in cameras_of_pixels(2 * H * H).items():
        names.append(name)
        sizes.append((camera.width * camera.height, int(native_rays(camera, fov).index.size)))
        fns.append(lambda camera=camera, fov=fov: render_native(renderer, T, [camera] * 4, [fov] * 4, config))
    times = _interleaved_medians(fns, reps)
    renderer.close()
    return [(n, px, nr, t) for n, (px, nr), t in zip(names, sizes, times)]


def cli_rows(H: int, size: int, groups: int, reps: int) -> dict[str, float]:
    """Median wall seconds per group of ``omnibench render`` without and with ``--native``."""
    out = {}
    for label, extra in (("render", []), ("render --native", ["--native", "--native-size", str(size)])):
        times = []
        for _ in range(reps):
            d = tempfile.mkdtemp(prefix="bench-native-")
            cmd = [sys.executable, "-m", "omnibench", "render", "--scenes", "demo:0", "--groups-per-scene",
                   str(groups), "--height", str(H), "--out", os.path.join(d, "ds"), "--quiet"] + extra
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
            times.append((time.perf_counter() - t0) / groups)
            shutil.rmtree(d)
        out[label] = statistics.median(times)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--height", type=int, default=320)
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--scene", default="demo:0")
    ap.add_argument("--cli-groups", type=int, default=8)
    ap.add_argument("--cli-reps", type=int, default=3)
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.2f}; scene {args.scene}; ERP {2 * args.height}x{args.height}")
    rows = stage_rows(args.scene, args.height, args.reps)
    erp_t, erp_rays = rows[0][3], rows[0][2]
    print(f"{'row':26s} {'px/view':>9s} {'rays/view':>9s} {'s/group':>8s} {'x ERP':>6s} {'s/Mray':>7s} {'x ERP':>6s}")
    for name, px, nrays, t in rows:
        per_ray = t / (4 * nrays) * 1e6
        print(f"{name:26s} {px:9d} {nrays:9d} {t:8.4f} {t / erp_t:6.2f} {per_ray:7.3f} "
              f"{per_ray / (erp_t / (4 * erp_rays) * 1e6):6.2f}")
    size = int(round(math.sqrt(2 * args.height ** 2)))
    cli = cli_rows(args.height, size, args.cli_groups, args.cli_reps)
    print(f"whole path, {args.cli_groups} groups, --native-size {size}: render {cli['render']:.3f} s/group, "
          f"render --native {cli['render --native']:.3f} s/group "
          f"(native part {cli['render --native'] - cli['render']:.3f} s/group = "
          f"{(cli['render --native'] - cli['render']) / cli['render']:.2f}x the ERP render)")
    print(f"load after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
