"""Scenes from the wild, measured in one run: (1) OBJ loading, omnibench's own reader against
trimesh's, on a 2D-3D-S-sized synthetic OBJ; (2) the cost of ``--spp 2/4/8`` and ``--normals``
as ratios to the default render, through the whole ``omnibench render`` path.

    .venv/bin/python benchmarks/bench_obj_loader.py \
        [--triangles 5000000] [--textures 100] [--reps 3] [--groups 8] [--height 320] [--skip-obj]

(1) The OBJ is written once into ``--workdir`` (default a temporary folder, deleted afterwards):
``--textures`` materials, each a jittered grid patch of textured triangles (``f v/vt``, like
2D-3D-S's ``rgb.obj``) with its own 256 x 256 JPEG. Each load runs in a fresh subprocess (own
reader and trimesh alternating, ``--reps`` times) that reports wall seconds and its peak resident
memory (``getrusage`` ``ru_maxrss``), and how much of that peak came on top of the imports (both
children import numpy, PIL, trimesh and omnibench's reader, so they share one baseline). Both
paths end with the same arrays: per material float32 vertices, int32 faces, float32 uv and the
decoded uint8 texture (trimesh's ``trimesh.load(..., process=False)`` plus the conversion of its
result to those arrays); the triangle count per material is checked equal.

(2) ``render_dataset`` (in-process executor) of ``--groups`` groups of the ``demo:0`` scene per
setting, 4-view random rig at ``--height``; the settings alternate within each repetition and the
ratio of median seconds per group to the default (``spp 1``, no normals) is printed; then the
same ratios for ``MitsubaRenderer.render`` alone on fixed poses of the same scene.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, ROOT)


def write_obj(folder: str, triangles: int, textures: int, seed: int = 0) -> str:
    """A textured OBJ + MTL + JPEGs in ``folder`` with at least ``triangles`` triangles over
    ``textures`` materials (metres, Z up). Returns the OBJ path."""
    from PIL import Image

    rng = np.random.default_rng(seed)
    per = int(np.ceil(triangles / textures / 2))
    n = int(np.ceil(np.sqrt(per)))                  # n x n quads per material
    tex_dir = os.path.join(folder, "rgb_textures")
    os.makedirs(tex_dir, exist_ok=True)
    with open(os.path.join(folder, "rgb.mtl"), "w") as mtl:
        for k in range(textures):
            img = rng.integers(0, 256, (256, 256, 3), dtype=np.uint8)
            name = f"tex_{k:04d}.jpg"
            Image.fromarray(img).save(os.path.join(tex_dir, name), quality=90)
            mtl.write(f"newmtl mat_{k:04d}\nKa 1 1 1\nKd 1 1 1\nmap_Kd rgb_textures/{name}\n\n")
    path = os.path.join(folder, "rgb.obj")
    g = np.linspace(0.0, 1.0, n + 1)
    gu, gv = np.meshgrid(g, g, indexing="ij")
    q = np.arange(n * n)
    i, j = q // n, q % n
    a = i * (n + 1) + j
    quads = np.stack([a, a + n + 1, a + n + 2, a + 1], axis=1)
    tri = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    nv = (n + 1) ** 2
    with open(path, "w") as f:
        f.write("# synthetic 2D-3D-S-sized scan\nmtllib rgb.mtl\n")
        for k in range(textures):
            ox, oy = (k % 10) * 2.0, (k // 10) * 2.0
            V = np.stack([ox + 2 * gu.ravel(), oy + 2 * gv.ravel(),
                          0.01 * rng.standard_normal(nv)], axis=1)
            UV = np.stack([gu.ravel(), gv.ravel()], axis=1)
            np.savetxt(f, V, fmt="v %.5f %.5f %.5f")
            np.savetxt(f, UV, fmt="vt %.5f %.5f")
            f.write(f"usemtl mat_{k:04d}\n")
            idx = tri + 1 + k * nv
            np.savetxt(f, np.repeat(idx, 2, axis=1), fmt="f %d/%d %d/%d %d/%d")
    return path


_CHILD = r"""
import json, resource, sys, time
sys.path.insert(0, {root!r})
import numpy as np
which, path = sys.argv[1], sys.argv[2]
# both children import both libraries, so the peaks share one baseline
import PIL.Image, trimesh
from omnibench.scenes.obj import load_obj
import omnibench.scenes.mesh_loader
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
if which == "own":
    meshes = load_obj(path)
    out = {{m.name: int(m.num_triangles) for m in meshes}}
else:
    scene = trimesh.load(path, process=False)
    geoms = scene.geometry.values() if hasattr(scene, "geometry") else [scene]
    out = {{}}
    for gm in geoms:
        V = np.asarray(gm.vertices, np.float32)
        F = np.asarray(gm.faces, np.int32)
        uv = np.asarray(gm.visual.uv, np.float32)
        tex = np.asarray(gm.visual.material.image.convert("RGB"), np.uint8)
        name = getattr(gm.visual.material, "name", None) or str(len(out))
        out[name] = out.get(name, 0) + int(len(F))
seconds = time.perf_counter() - t0
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({{"seconds": seconds, "peak_mib": peak / 1024, "over_imports_mib": (peak - base) / 1024,
                  "triangles": sum(out.values()), "per_material": sorted(out.values())}}))
"""


def load_in_child(which: str, path: str) -> dict:
    code = _CHILD.format(root=ROOT)
    r = subprocess.run([sys.executable, "-c", code, which, path], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{which} loader failed: {r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def bench_obj(args) -> None:
    work = args.workdir or tempfile.mkdtemp(prefix="omnibench-objbench-")
    try:
        t0 = time.perf_counter()
        path = os.path.join(work, "rgb.obj")
        if not os.path.exists(path):
            path = write_obj(work, args.triangles, args.textures)
        size = os.path.getsize(path)
        print(f"OBJ: {path}: {size / 2**20:.0f} MiB, >= {args.triangles:,} triangles, {args.textures} textures "
              f"(written in {time.perf_counter() - t0:.0f} s)")
        runs: dict[str, list[dict]] = {"own": [], "trimesh": []}
        for rep in range(args.reps):
            for which in (("own", "trimesh") if rep % 2 == 0 else ("trimesh", "own")):
                r = load_in_child(which, path)
                runs[which].append(r)
                print(f"  rep {rep} {which:<8} {r['seconds']:7.2f} s  peak {r['peak_mib']:7.0f} MiB  "
                      f"(+{r['over_imports_mib']:.0f} over imports)  {r['triangles']:,} triangles", flush=True)
        own, tm = runs["own"], runs["trimesh"]
        same = own[0]["per_material"] == tm[0]["per_material"]
        med = lambda rs, k: statistics.median(r[k] for r in rs)  # noqa: E731
        print(f"same output (triangles per material): {same}")
        print(f"own reader : {med(own, 'seconds'):.2f} s, peak {med(own, 'peak_mib'):.0f} MiB "
              f"(+{med(own, 'over_imports_mib'):.0f})")
        print(f"trimesh    : {med(tm, 'seconds'):.2f} s, peak {med(tm, 'peak_mib'):.0f} MiB "
              f"(+{med(tm, 'over_imports_mib'):.0f})")
        print(f"ratio trimesh/own: time {med(tm, 'seconds') / med(own, 'seconds'):.2f}x, peak memory "
              f"{med(tm, 'peak_mib') / med(own, 'peak_mib'):.2f}x, memory over imports "
              f"{med(tm, 'over_imports_mib') / max(med(own, 'over_imports_mib'), 1.0):.2f}x")
    finally:
        if not args.workdir and not args.keep:
            shutil.rmtree(work, ignore_errors=True)


def bench_render(args) -> None:
    from omnibench.generate.job import RenderJob
    from omnibench.generate.pipeline import render_dataset

    settings = [("default", {}), ("spp 2", {"spp": 2}), ("spp 4", {"spp": 4}), ("spp 8", {"spp": 8}),
                ("normals", {"normals": True})]
    times: dict[str, list[float]] = {k: [] for k, _ in settings}
    with tempfile.TemporaryDirectory(prefix="omnibench-sppbench-") as tmp:
        # warm-up: Dr.Jit compiles each kernel set once per process
        for name, extra in settings:
            render_dataset(RenderJob.from_options(os.path.join(tmp, "warm" + name.replace(" ", "")), scenes="demo:0",
                                                  groups_per_scene=1, height=args.height, **extra))
        for rep in range(args.reps):
            order = settings if rep % 2 == 0 else settings[::-1]
            for name, extra in order:
                out = os.path.join(tmp, f"r{rep}" + name.replace(" ", ""))
                t0 = time.perf_counter()
                render_dataset(RenderJob.from_options(out=out, scenes="demo:0", groups_per_scene=args.groups,
                                                      height=args.height, **extra))
                times[name].append((time.perf_counter() - t0) / args.groups)
    # the renderer alone on the same scene and poses (what the settings add to one group)
    from omnibench.render import RenderConfig, make_renderer
    from omnibench.rigs import load_rig, sample_group_poses
    from omnibench.rigs.raycast import caster_for_renderer
    from omnibench.scenes.spec import parse_scene_spec

    scene = parse_scene_spec("demo:0")[0].load()
    renderer = make_renderer("mitsuba", scene)
    rig = load_rig("random")
    caster = caster_for_renderer(renderer)
    poses = [list(sample_group_poses(scene, rig, 100 + g, caster=caster).T_world_cam) for g in range(args.groups)]
    alone: dict[str, list[float]] = {k: [] for k, _ in settings}
    for name, extra in settings:
        renderer.render(poses[0], RenderConfig(height=args.height, **extra))
    for rep in range(args.reps):
        for name, extra in (settings if rep % 2 == 0 else settings[::-1]):
            cfg = RenderConfig(height=args.height, **extra)
            t0 = time.perf_counter()
            for g, T in enumerate(poses):
                renderer.render(T, cfg, seed=g)
            alone[name].append((time.perf_counter() - t0) / args.groups)
    renderer.close()
    base = statistics.median(alone["default"])
    print(f"renderer alone (MitsubaRenderer.render), demo:0, 4 views, {2 * args.height}x{args.height}:")
    for name, _ in settings:
        m = statistics.median(alone[name])
        print(f"  {name:<8} {m * 1000:8.1f} ms/group   {m / base:5.2f}x default")
    base = statistics.median(times["default"])
    print(f"render (whole path: scene build, placement, render, encode, write), demo:0, 4 views, "
          f"{2 * args.height}x{args.height}, {args.groups} groups x {args.reps} reps:")
    for name, _ in settings:
        m = statistics.median(times[name])
        print(f"  {name:<8} {m * 1000:8.1f} ms/group   {m / base:5.2f}x default")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--triangles", type=int, default=5_000_000)
    ap.add_argument("--textures", type=int, default=100)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--groups", type=int, default=8)
    ap.add_argument("--height", type=int, default=320)
    ap.add_argument("--workdir", help="folder for the synthetic OBJ (kept; reused when it exists)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary OBJ folder")
    ap.add_argument("--skip-obj", action="store_true")
    ap.add_argument("--skip-render", action="store_true")
    args = ap.parse_args()
    import platform

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.2f}")
    if not args.skip_obj:
        bench_obj(args)
    if not args.skip_render:
        bench_render(args)
    print(f"load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
