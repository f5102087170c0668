"""Steps of ``benchmarks/gpu_check.sh``: render the same poses with two Mitsuba variants and compare.

Mitsuba's variant is process-wide, so each variant renders in its own process:

* ``poses --groups N --height H --out poses.npz``: sample N groups of ``demo:0`` (random rig,
  the pipeline's group seeds) once, so both variants render exactly the same camera poses;
* ``render --poses poses.npz --out views.npz``: render them with the variant named by
  ``OMNIBENCH_MITSUBA_VARIANT`` (warm-up group first), store depth/rgb/valid and the groups/s;
* ``compare ref.npz test.npz [--rtol 1e-5]``: depth within ``rtol`` relative where both hit, the
  same valid mask and identical colour; prints the numbers and exits 1 when a check fails.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def cmd_poses(args) -> int:
    from omnibench.generate.shard_builder import group_seed
    from omnibench.rigs import load_rig, sample_group_poses
    from omnibench.scenes.spec import parse_scene_spec

    scene = parse_scene_spec(args.scene)[0].load()
    rig = load_rig("random")
    T = np.stack([sample_group_poses(scene, rig, group_seed(0, scene.scene_id, i)).T_world_cam
                  for i in range(args.groups)])
    np.savez(args.out, T_world_cam=T, height=args.height, scene=args.scene)
    print(f"poses: {args.groups} groups x {T.shape[1]} views of {args.scene} -> {args.out}")
    return 0


def cmd_render(args) -> int:
    from omnibench.render import RenderConfig, make_renderer
    from omnibench.scenes.spec import parse_scene_spec

    p = np.load(args.poses)
    T, height, spec = p["T_world_cam"], int(p["height"]), str(p["scene"])
    scene = parse_scene_spec(spec)[0].load()
    t0 = time.perf_counter()
    renderer = make_renderer("mitsuba", scene)
    build = time.perf_counter() - t0
    cfg = RenderConfig(height=height)
    renderer.render(list(T[0]), cfg)                      # warm-up: kernel compilation / cache
    depth, rgb, valid, times = [], [], [], []
    for g in range(len(T)):
        t0 = time.perf_counter()
        views = renderer.render(list(T[g]), cfg)
        times.append(time.perf_counter() - t0)
        depth.append(np.stack([v.depth for v in views]))
        rgb.append(np.stack([v.rgb for v in views]))
        valid.append(np.stack([v.valid for v in views]))
    variant = getattr(renderer, "variant", "?")
    gps = 1.0 / float(np.median(times))
    np.savez(args.out, depth=np.stack(depth), rgb=np.stack(rgb), valid=np.stack(valid), variant=variant,
             groups_per_s=gps, build_s=build)
    print(f"render: {variant}: {len(T)} groups of {T.shape[1]} x {2 * height}x{height}, median "
          f"{np.median(times) * 1e3:.1f} ms/group = {gps:.1f} groups/s (scene build {build:.2f} s)")
    return 0


def compare(ref: dict, test: dict, rtol: float) -> dict:
    """Numbers of the comparison of two ``render`` outputs (see the module docstring)."""
    both = ref["valid"] & test["valid"]
    d_ref, d_test = ref["depth"][both].astype(np.float64), test["depth"][both].astype(np.float64)
    rel = np.abs(d_test - d_ref) / np.maximum(np.abs(d_ref), 1e-12)
    colour_diff = np.any(ref["rgb"] != test["rgb"], axis=-1)
    return {
        "pixels": int(ref["valid"].size),
        "valid_mismatch": int(np.count_nonzero(ref["valid"] != test["valid"])),
        "depth_max_rel": float(rel.max()) if rel.size else 0.0,
        "depth_over_rtol": int(np.count_nonzero(rel > rtol)),
        "colour_mismatch": int(np.count_nonzero(colour_diff)),
        "ok": bool(np.array_equal(ref["valid"], test["valid"]) and not np.any(rel > rtol)
                   and not np.any(colour_diff)),
    }


def cmd_compare(args) -> int:
    ref, test = dict(np.load(args.ref)), dict(np.load(args.test))
    if ref["depth"].shape != test["depth"].shape:
        print(f"compare: shapes differ: {ref['depth'].shape} vs {test['depth'].shape}")
        return 1
    r = compare(ref, test, args.rtol)
    print(f"compare: {ref['variant']} vs {test['variant']}: {r['pixels']:,} pixels; valid mask differs at "
          f"{r['valid_mismatch']}; depth max relative difference {r['depth_max_rel']:.3g} "
          f"({r['depth_over_rtol']} pixels over {args.rtol:g}); colour differs at {r['colour_mismatch']}; "
          f"groups/s {float(ref['groups_per_s']):.1f} vs {float(test['groups_per_s']):.1f} "
          f"({float(test['groups_per_s']) / float(ref['groups_per_s']):.2f}x) -> {'PASS' if r['ok'] else 'FAIL'}")
    return 0 if r["ok"] else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("poses")
    p.add_argument("--scene", default="demo:0")
    p.add_argument("--groups", type=int, default=16)
    p.add_argument("--height", type=int, default=320)
    p.add_argument("--out", required=True)
    r = sub.add_parser("render")
    r.add_argument("--poses", required=True)
    r.add_argument("--out", required=True)
    c = sub.add_parser("compare")
    c.add_argument("ref")
    c.add_argument("test")
    c.add_argument("--rtol", type=float, default=1e-5)
    args = ap.parse_args(argv)
    return {"poses": cmd_poses, "render": cmd_render, "compare": cmd_compare}[args.cmd](args)


if __name__ == "__main__":
    raise SystemExit(main())
