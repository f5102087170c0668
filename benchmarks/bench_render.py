"""Renderer benchmark: groups/s for 4 views at 640x320, Mitsuba vs pyrender, full render vs a bare
ray cast of the same rays, on a demo scene and on a >= 1M-triangle scene, measured in one run.

    .venv/bin/python benchmarks/bench_render.py [--height 320] [--reps 7] [--pyrender-reps 3]

Rows per scene (median seconds per group of 4 views, and the ratio to the bare ray cast):
* ``bare``: ``scene.ray_intersect_preliminary(coherent=True)`` of the 4·H·2H ERP rays (rays built and
  evaluated beforehand, not timed) in the renderer's own Mitsuba scene (all meshes merged into one
  ``mi.Mesh``), range to numpy;
* ``bare_permat``: the same bare cast in a scene with one ``mi.Mesh`` per material (the usual
  layout, also the naive path's), to show the merged mesh does not make the baseline cheaper;
* ``full``: ``MitsubaRenderer.render`` end to end (rays from the poses, one batch, range + colour from
  textures (nearest texel, the default; ``full_bilinear`` with bilinear filtering)/vertex/base colours,
  valid masks, edge-miss re-cast, numpy views);
* stages of ``full`` (same loop, for "where the time goes"): ``rays``: the bare cast of rays that the
  renderer generates in the kernel (``erp_rays``) instead of pre-evaluated ones; ``kernel1``: + face
  records, UV, texel address / vertex or base colour, range cap, valid mask (``shade``);
  ``kernel2``: + the deferred texel fetch and the RGB byte layout (``rgb_words``); the rest of
  ``full`` is numpy (zero-copy views, valid count, miss scan if any, views) and Python;
* ``naive``: the textbook path for comparison: full ``ray_intersect`` + ``bsdf.eval_diffuse_reflectance``
  with one bitmap BSDF (``raw=True``) per material;
* ``pyrender``: ``PyrenderRenderer.render`` (6 cube faces per view, OSMesa/llvmpipe on CPU).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

from omnibench.render import RenderConfig, make_renderer  # noqa: E402
from omnibench.rigs import load_rig, sample_group_poses  # noqa: E402
from omnibench.scenes.base import Scene  # noqa: E402
from synthetic_scenes import subdivide  # noqa: E402


def big_scene(scene: Scene, min_triangles: int = 1_000_000) -> Scene:
    meshes = list(scene.meshes)
    while sum(m.num_triangles for m in meshes) < min_triangles:
        meshes = [subdivide(m) for m in meshes]
    return Scene(scene.scene_id + "-subdiv", scene.dataset, scene.split, meshes, scene.indoor,
                 scene.source + " subdivided", dict(scene.meta))


def naive_scene(mi, scene: Scene):
    """Mitsuba scene with one bitmap/rgb diffuse BSDF per material (the naive colour path)."""
    shapes = {}
    for k, m in enumerate(scene.meshes):
        has_uv = m.texture is not None and m.uv is not None
        mesh = mi.Mesh(f"m{k}", len(m.vertices), len(m.faces), has_vertex_texcoords=has_uv)
        p = mi.traverse(mesh)
        p["vertex_positions"] = mi.Float(m.vertices.astype(np.float32).ravel())
        p["faces"] = mi.UInt32(m.faces.astype(np.uint32).ravel())
        if has_uv:
            p["vertex_texcoords"] = mi.Float(m.uv.astype(np.float32).ravel())
        p.update()
        if has_uv:
            bsdf = {"type": "diffuse", "reflectance": {"type": "bitmap", "bitmap": mi.Bitmap(m.texture), "raw": True}}
        else:
            bsdf = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [c / 255 for c in m.base_color]}}
        mesh.set_bsdf(mi.load_dict(bsdf))
        shapes[f"m{k}"] = mesh
    return mi.load_dict({"type": "scene", **shapes})


def bench_scene(label: str, scene: Scene, H: int, reps: int, pr_reps: int) -> dict:
    import drjit as dr
    import mitsuba as mi

    g = sample_group_poses(scene, load_rig("random"), seed=0)
    T = g.T_world_cam
    cfg = RenderConfig(height=H)
    t0 = time.perf_counter()
    r = make_renderer("mitsuba", scene)                       # default: nearest texel
    build_mi = time.perf_counter() - t0
    r_bil = make_renderer("mitsuba", scene, texture_filter="bilinear")

    ray = r.erp_rays(T, H)          # exactly the rays the renderer casts, built outside the timing
    dr.eval(ray)

    def bare():
        pi = r._scene.ray_intersect_preliminary(ray, coherent=True)
        return pi.t.numpy()

    nscene = naive_scene(mi, scene)

    def bare_permat():
        pi = nscene.ray_intersect_preliminary(ray, coherent=True)
        return pi.t.numpy()

    def naive():
        si = nscene.ray_intersect(ray, mi.RayFlags.All, True)
        rgb = si.bsdf().eval_diffuse_reflectance(si, si.is_valid())
        t = dr.select(si.is_valid(), si.t, 0.0)
        dr.eval(t, rgb)
        return t.numpy(), rgb.numpy()

    def stage_rays():
        return r._scene.ray_intersect_preliminary(r.erp_rays(T, H), coherent=True).t.numpy()

    def stage_kernel1():
        rng, code = r.shade(r.erp_rays(T, H), cfg.max_range)
        valid = rng > 0.0
        dr.eval(rng, code, valid)
        dr.sync_thread()
        return code

    def stage_kernel2():
        words = r.rgb_words(stage_kernel1())
        dr.eval(words)
        dr.sync_thread()

    fns = {"bare": bare, "bare_permat": bare_permat, "rays": stage_rays, "kernel1": stage_kernel1,
           "kernel2": stage_kernel2, "full": lambda: r.render(T, cfg), "full_bilinear": lambda: r_bil.render(T, cfg),
           "naive": naive}
    # Interleaved, in a fresh random order each repetition, so that the (shared, noisy) machine load
    # hits every variant alike; wall-clock and process CPU time (all Dr.Jit threads) are both
    # recorded. Besides the ratio of medians, the median of the per-repetition ratios full/bare
    # pairs measurements taken seconds apart (the steadier statistic under a drifting load).
    wall = {k: [] for k in fns}
    cpu = {k: [] for k in fns}
    for fn in fns.values():
        fn(), fn()
    order = np.random.default_rng(0)
    for _ in range(reps):
        for name in order.permutation(list(fns)):
            c1, t1 = time.process_time(), time.perf_counter()
            fns[name]()
            wall[name].append(time.perf_counter() - t1)
            cpu[name].append(time.process_time() - c1)
    out = {k: statistics.median(v) for k, v in wall.items()}
    out.update({"cpu_" + k: statistics.median(v) for k, v in cpu.items()})
    for base in ("bare", "bare_permat"):
        out[f"paired_{base}"] = statistics.median(a / b for a, b in zip(wall["full"], wall[base]))
        out[f"cpu_paired_{base}"] = statistics.median(a / b for a, b in zip(cpu["full"], cpu[base]))
    t0 = time.perf_counter()
    p = make_renderer("pyrender", scene)
    build_pr = time.perf_counter() - t0
    p.render(T, cfg)
    pw, pc = [], []
    for _ in range(pr_reps):
        c1, t1 = time.process_time(), time.perf_counter()
        p.render(T, cfg)
        pw.append(time.perf_counter() - t1)
        pc.append(time.process_time() - c1)
    out["pyrender"], out["cpu_pyrender"] = statistics.median(pw), statistics.median(pc)
    p.close()
    # sanity: the full render and the bare cast agree on range
    depth = np.stack([v.depth for v in r.render(T, cfg)]).reshape(-1)
    t_bare = bare()
    hit = np.isfinite(t_bare) & (depth > 0)
    assert np.array_equal(depth[hit], t_bare[hit].astype(np.float32))
    out.update(label=label, triangles=scene.num_triangles, materials=len(scene.meshes),
               build_mitsuba_s=build_mi, build_pyrender_s=build_pr)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--height", type=int, default=320)
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--pyrender-reps", type=int, default=3)
    ap.add_argument("--demo-index", type=int, default=0)
    args = ap.parse_args(argv)

    from omnibench.scenes.procedural import generate_demo_scene

    import drjit as dr
    demo = generate_demo_scene(args.demo_index)
    scenes = [("demo:%d" % args.demo_index, demo), ("demo:%d subdivided" % args.demo_index, big_scene(demo))]
    rows = [bench_scene(label, sc, args.height, args.reps, args.pyrender_reps) for label, sc in scenes]
    import mitsuba as mi
    print(f"# render benchmark: 4 views x {2 * args.height}x{args.height}, {mi.variant()}, "
          f"{dr.thread_count()} Dr.Jit threads, {os.cpu_count()} CPUs, median of {args.reps} interleaved "
          f"(pyrender {args.pyrender_reps}); ms per group of 4 views, wall clock (process CPU time)")
    print("| scene | triangles | bare | bare (per-material meshes) | full (nearest) | full (bilinear) | naive | pyrender "
          "| full/bare | full/bare per-material | bilinear/bare | naive/bare | pyrender/full | Mitsuba groups/s "
          "| pyrender groups/s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    ms = lambda r, k: f"{1e3 * r[k]:.1f} ({1e3 * r['cpu_' + k]:.1f})"  # noqa: E731
    ratio = lambda r, a, b: f"{r[a] / r[b]:.2f} ({r['cpu_' + a] / r['cpu_' + b]:.2f})"  # noqa: E731
    for r in rows:
        print(f"| {r['label']} | {r['triangles']:,} | {ms(r, 'bare')} | {ms(r, 'bare_permat')} | {ms(r, 'full')} | "
              f"{ms(r, 'full_bilinear')} | {ms(r, 'naive')} | {ms(r, 'pyrender')} | {ratio(r, 'full', 'bare')} | "
              f"{ratio(r, 'full', 'bare_permat')} | "
              f"{ratio(r, 'full_bilinear', 'bare')} | {ratio(r, 'naive', 'bare')} | {ratio(r, 'pyrender', 'full')} | "
              f"{1 / r['full']:.1f} | {1 / r['pyrender']:.2f} |")
    for r in rows:
        print(f"# {r['label']}: full/bare as the median of per-repetition ratios: {r['paired_bare']:.2f} "
              f"({r['cpu_paired_bare']:.2f}); against the per-material bare cast {r['paired_bare_permat']:.2f} "
              f"({r['cpu_paired_bare_permat']:.2f})")
    print("\n# where the time goes: median ms per group, wall (process CPU), and as a multiple of bare")
    print("| scene | bare | + rays made in the kernel | + shading (kernel 1) | + texel fetch, RGB (kernel 2) | full render |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['label']} | " + " | ".join(f"{ms(r, k)}; {ratio(r, k, 'bare')}" for k in
                                               ("bare", "rays", "kernel1", "kernel2", "full")) + " |")
    for r in rows:
        print(f"# {r['label']}: scene build mitsuba {r['build_mitsuba_s']:.2f} s, pyrender {r['build_pyrender_s']:.2f} s,"
              f" {r['materials']} materials")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
