"""Throughput end to end: placement, encoding + writing and ``omnibench render`` against the render.

Prints, per scene (procedural ``demo:0`` and a >= 1 M-triangle textured GLB), measured side by side
in one run at 4 x W x H views per group (random rig, ``half`` depth):

1. placement / render: ``sample_group_poses`` (with the renderer's lent scene, as the pipeline
   does) against ``renderer.render`` of the same groups' poses, per group, wall and CPU;
2. encode + write / render CPU: ``group_to_row`` + ``ShardWriter`` + the atomic shard write of the
   rendered groups (CPU time of this thread: they are single-threaded) against the render's CPU
   time (process, all Dr.Jit threads);
3. end to end / render: ``omnibench render`` run as a user runs it, at two lengths N1 < N2 groups;
   (T(N2) - T(N1)) / (N2 - N1) is the cost of a group with start-up (imports, scene load, kernel
   cache) removed, against the render alone with poses sampled beforehand. With ``--before DIR``
   (a checkout of older code) the same CLI runs also go through that code: groups/s before / after.

Rounds alternate the variants so machine noise hits all of them; medians are reported, with the
load average before and after. Usage::

    python benchmarks/bench_throughput.py [--groups 8] [--height 320] [--rounds 5] \\
        [--lengths 4,16] [--before /path/to/old/checkout] [--big-triangles 1000000] [--skip-big]

The big scene is demo:0 subdivided 4-way until it has >= ``--big-triangles`` triangles, written
once as a textured GLB (glTF, Y-up) under ``--cache`` and loaded back through ``mesh:PATH``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# --before runs the in-process part of this script again on an older checkout: its code goes first
CODE = Path(os.environ.get("BENCH_THROUGHPUT_CODE", str(ROOT)))
sys.path.insert(0, str(CODE))

from omnibench.data.schema import group_to_row  # noqa: E402
from omnibench.data.writer import ShardWriter, atomic_write_bytes  # noqa: E402
from omnibench.generate.shard_builder import group_seed  # noqa: E402
from omnibench.records import Group, View  # noqa: E402
from omnibench.render import RenderConfig, make_renderer  # noqa: E402
from omnibench.rigs import load_rig, sample_group_poses  # noqa: E402
from omnibench.scenes.base import Scene  # noqa: E402
from synthetic_scenes import subdivide  # noqa: E402
from omnibench.scenes.spec import parse_scene_spec  # noqa: E402

try:  # the lent-scene caster (absent in older code: placement then builds its own scene)
    from omnibench.rigs.raycast import caster_for_renderer  # noqa: E402
except ImportError:  # pragma: no cover - older checkouts
    caster_for_renderer = None


def write_big_glb(path: Path, min_triangles: int) -> int:
    """demo:0 subdivided to >= ``min_triangles`` as a textured GLB (glTF Y-up: (x, y, z)_Z-up ->
    (x, z, -y)); returns its triangle count."""
    import trimesh
    from PIL import Image

    scene = parse_scene_spec("demo:0")[0].load()
    meshes = list(scene.meshes)
    while sum(m.num_triangles for m in meshes) < min_triangles:
        meshes = [subdivide(m) for m in meshes]
    out = trimesh.Scene()
    for k, m in enumerate(meshes):
        V = np.asarray(m.vertices, np.float64)
        V = np.stack([V[:, 0], V[:, 2], -V[:, 1]], axis=1)
        if m.texture is not None and m.uv is not None:
            tex = np.asarray(m.texture)
            visual = trimesh.visual.TextureVisuals(uv=np.asarray(m.uv), image=Image.fromarray(tex[..., :3]))
        elif m.vertex_colors is not None:
            visual = trimesh.visual.ColorVisuals(vertex_colors=np.asarray(m.vertex_colors)[:, :3])
        else:
            visual = trimesh.visual.ColorVisuals(face_colors=np.asarray(m.base_color, np.uint8)[:3])
        out.add_geometry(trimesh.Trimesh(V, np.asarray(m.faces), visual=visual, process=False), geom_name=f"m{k}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.glb")
    out.export(tmp)
    os.replace(tmp, path)
    return int(sum(m.num_triangles for m in meshes))


def _timed(fn):
    """(wall s, process CPU s over all threads, this thread's CPU s) of one call, and its result."""
    c0, t0, th0 = time.process_time(), time.perf_counter(), time.thread_time()
    out = fn()
    c1, t1, th1 = time.process_time(), time.perf_counter(), time.thread_time()
    return (t1 - t0, c1 - c0, th1 - th0), out


def _half_of(rendered_view) -> dict:
    """The renderer's half depth for View(), as the pipeline passes it (older code has none)."""
    if "depth_half" in getattr(View, "__dataclass_fields__", {}):
        return {"depth_half": getattr(rendered_view, "depth_half", None)}
    return {}


def _load() -> str:
    return " / ".join(f"{x:.2f}" for x in os.getloadavg())


def bench_in_process(spec: str, height: int, groups: int, rounds: int, tmpdir: Path) -> dict:
    """Items 1 and 2 on one scene: ms per group (wall, CPU) of placement, render, encode + write."""
    scene = parse_scene_spec(spec)[0].load()
    renderer = make_renderer("mitsuba", scene)
    caster = caster_for_renderer(renderer) if caster_for_renderer is not None else None
    rig = load_rig("random")
    cfg = RenderConfig(height=height)
    seeds = [group_seed(0, scene.scene_id, i) for i in range(groups)]

    def place_all():
        kw = {"caster": caster} if caster is not None else {}
        return [sample_group_poses(scene, rig, s, **kw) for s in seeds]

    # first call on this scene: lending the scene, first kernels (compiled, from Dr.Jit's disk
    # cache, or reused from an earlier scene of this process)
    import drjit as dr

    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history_clear()
    t0 = time.perf_counter()
    kw0 = {"caster": caster} if caster is not None else {}
    sample_group_poses(scene, rig, seeds[0], **kw0)
    first_ms = (time.perf_counter() - t0) * 1e3
    hist = [k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    first = {"ms": first_ms, "kernels": len(hist),
             "compiled": sum(1 for k in hist if not k.get("cache_hit")),
             "from_disk": sum(1 for k in hist if k.get("cache_hit") and k.get("cache_disk")),
             "memory_hits": sum(1 for k in hist if k.get("cache_hit") and not k.get("cache_disk")),
             "compile_ms": sum(k.get("codegen_time", 0) + k.get("backend_time", 0) for k in hist
                               if not k.get("cache_hit"))}
    poses = place_all()                      # warm: kernels, caster, bounds cache
    renderer.render(list(poses[0].T_world_cam), cfg)

    def render_all():
        return [renderer.render(list(p.T_world_cam), cfg, seed=s) for p, s in zip(poses, seeds)]

    def groups_of(rendered):
        return [Group(group_id=f"{scene.scene_id}/{i}", dataset=scene.dataset, scene_id=scene.scene_id,
                      split=scene.split, seed=s, renderer="mitsuba", rig=dict(p.rig),
                      views=[View(rgb=v.rgb, depth=v.depth, valid=v.valid, fov_deg=float(p.fov_deg[k]),
                                  T_world_cam=p.T_world_cam[k], **_half_of(v)) for k, v in enumerate(rv)])
                for i, (p, s, rv) in enumerate(zip(poses, seeds, rendered))]

    def encode_write(gs):
        w = ShardWriter("0" * 64, "bench.parquet")
        for g in gs:
            w.add_row(group_to_row(g, "half"))
        atomic_write_bytes(tmpdir / "bench.parquet", w.finish())

    encode_write(groups_of(render_all()))    # warm: codec imports, writer set-up
    res = {k: [] for k in ("place", "render", "encode")}
    for r in range(rounds):
        order = ["place", "render", "encode"] if r % 2 == 0 else ["encode", "render", "place"]
        for k in order:
            if k == "place":
                t, _ = _timed(place_all)
            elif k == "render":
                t, rendered = _timed(render_all)
            else:
                gs = groups_of(render_all())
                t, _ = _timed(lambda: encode_write(gs))
                del gs
            res[k].append(t)
    med = {k: tuple(statistics.median(x[i] for x in v) / groups * 1e3 for i in range(3)) for k, v in res.items()}
    renderer.close()
    return {"spec": spec, "triangles": scene.num_triangles, "ms": med, "first_placement": first}


def run_cli(pythonpath: str, spec: str, n: int, height: int, out: Path) -> tuple[float, float]:
    """(wall s, CPU s of the child over all its threads) of ``omnibench render`` (a fresh process)
    rendering ``n`` groups of ``spec``."""
    shutil.rmtree(out, ignore_errors=True)
    env = dict(os.environ, PYTHONPATH=pythonpath)
    cmd = [sys.executable, "-m", "omnibench", "render", "--scenes", spec, "--groups-per-scene", str(n),
           "--height", str(height), "--no-progress", "--out", str(out)]
    r0, t0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    # cwd = the code's root: ``python -m`` puts the working directory first on sys.path
    subprocess.run(cmd, env=env, cwd=pythonpath, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    t, r1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN)
    shutil.rmtree(out, ignore_errors=True)
    return t, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def bench_cli(codes: dict[str, str], spec: str, lengths: tuple[int, int], height: int, rounds: int,
              tmpdir: Path) -> dict:
    """Item 3: per-group wall ms of ``omnibench render`` (difference of two run lengths) per code."""
    n1, n2 = lengths
    times = {(c, n): [] for c in codes for n in lengths}
    for r in range(rounds):
        for c in (list(codes) if r % 2 == 0 else list(codes)[::-1]):
            for n in ((n1, n2) if r % 2 == 0 else (n2, n1)):
                times[(c, n)].append(run_cli(codes[c], spec, n, height, tmpdir / f"cli-{c}"))
    out = {}
    for c in codes:
        per = [(b[0] - a[0]) / (n2 - n1) * 1e3 for a, b in zip(times[(c, n1)], times[(c, n2)])]
        cpu = [(b[1] - a[1]) / (n2 - n1) * 1e3 for a, b in zip(times[(c, n1)], times[(c, n2)])]
        wall1 = statistics.median(t[0] for t in times[(c, n1)])
        cpu1 = statistics.median(t[1] for t in times[(c, n1)])
        out[c] = {"per_group_ms": statistics.median(per), "per_group_runs": per,
                  "per_group_cpu_ms": statistics.median(cpu),
                  "startup_s": wall1 - n1 * statistics.median(per) / 1e3,
                  "startup_cpu_s": cpu1 - n1 * statistics.median(cpu) / 1e3}
    return out


def _in_process_before(args, spec: str, tmpdir: Path) -> dict:
    """Placement / render / encode of ``spec`` measured by this script on the ``--before`` code."""
    out = tmpdir / "before.json"
    cmd = [sys.executable, __file__, "--in-process-only", "--skip-big", "--skip-cli", "--json", str(out),
           "--groups", str(args.groups), "--rounds", str(args.rounds), "--height", str(args.height)]
    env = dict(os.environ, BENCH_THROUGHPUT_CODE=str(Path(args.before).resolve()),
               PYTHONPATH=str(Path(args.before).resolve()))
    if spec != "demo:0":
        cmd += ["--spec", spec]
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
    return json.loads(out.read_text())[0]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--groups", type=int, default=8, help="groups per in-process measurement")
    ap.add_argument("--height", type=int, default=320)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--cli-rounds", type=int, default=3)
    ap.add_argument("--lengths", default="4,16", help="the two `omnibench render` run lengths N1,N2")
    ap.add_argument("--before", help="checkout of older code to run `omnibench render` from as well")
    ap.add_argument("--big-triangles", type=int, default=1_000_000)
    ap.add_argument("--skip-big", action="store_true")
    ap.add_argument("--spec", help="measure only this scene spec (instead of demo:0 and the big GLB)")
    ap.add_argument("--skip-cli", action="store_true")
    ap.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "omnibench-bench"))
    ap.add_argument("--json", help="also write the results here")
    ap.add_argument("--in-process-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    lengths = tuple(int(x) for x in args.lengths.split(","))
    if len(lengths) != 2 or not 0 < lengths[0] < lengths[1]:
        ap.error("--lengths needs two increasing positive integers, e.g. 4,16")

    import mitsuba as mi

    print(f"# bench_throughput  {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}  cpus={os.cpu_count()}  "
          f"load before {_load()}")
    specs = [args.spec] if args.spec else ["demo:0"]
    if not args.skip_big and not args.spec:
        glb = Path(args.cache) / f"demo0-subdiv-{args.big_triangles}.glb"
        if not glb.exists():
            t0 = time.perf_counter()
            tris = write_big_glb(glb, args.big_triangles)
            print(f"wrote {glb} ({tris:,} triangles) in {time.perf_counter() - t0:.1f} s")
        specs.append(f"mesh:{glb}")
    codes = {"after": str(ROOT)}
    if args.before:
        codes = {"before": str(Path(args.before).resolve()), **codes}
    results = []
    with tempfile.TemporaryDirectory(prefix="bench-throughput-") as td:
        tmpdir = Path(td)
        if args.in_process_only:
            out = [bench_in_process(spec, args.height, args.groups, args.rounds, tmpdir) for spec in specs]
            Path(args.json).write_text(json.dumps(out))
            return 0
        for spec in specs:
            r = bench_in_process(spec, args.height, args.groups, args.rounds, tmpdir)
            if args.before:
                r["before"] = _in_process_before(args, spec, tmpdir)
            if not args.skip_cli:
                r["cli"] = bench_cli(codes, spec, lengths, args.height, args.cli_rounds, tmpdir)
            results.append(r)
            print(f"  done {spec}  load {_load()}", flush=True)
    print(f"\nmitsuba {mi.__version__} {mi.variant()}; {args.groups} groups x 4 views at {2 * args.height}x"
          f"{args.height}; medians of {args.rounds} rounds (CLI: {args.cli_rounds} rounds, lengths {lengths}); "
          f"load after {_load()}\n")
    print("| scene | triangles | render ms/group wall (CPU) | placement ms (CPU) | placement / render | "
          "encode+write CPU ms | encode+write / render CPU |")
    print("|---|---|---|---|---|---|---|")
    for r in results:
        (rw, rc, _), (pw, pc, _), (_, _, et) = r["ms"]["render"], r["ms"]["place"], r["ms"]["encode"]
        name = "demo:0" if r["spec"] == "demo:0" else "demo:0 subdivided (GLB)"
        print(f"| {name} | {r['triangles']:,} | {rw:.1f} ({rc:.1f}) | {pw:.2f} ({pc:.2f}) | "
              f"**{pw / rw:.3f}** | {et:.1f} | **{et / rc:.3f}** |")
        if "before" in r:
            (rw, rc, _), (pw, pc, _), (_, _, et) = (r["before"]["ms"][k] for k in ("render", "place", "encode"))
            print(f"| {name}, before | {r['triangles']:,} | {rw:.1f} ({rc:.1f}) | {pw:.2f} ({pc:.2f}) | "
                  f"{pw / rw:.3f} | {et:.1f} | {et / rc:.3f} |")
    print("\nFirst placement call per scene, in scene order in one process (the lent scene is built and "
          "the kernels are compiled, loaded from Dr.Jit's disk cache, or reused from the earlier scene):\n")
    print("| scene | first call ms | steady ms | JIT kernels launched | compiled | loaded from disk cache | "
          "reused in memory | codegen + compile/load ms |")
    print("|---|---|---|---|---|---|---|---|")
    for r in results:
        f = r["first_placement"]
        name = "demo:0" if r["spec"] == "demo:0" else "demo:0 subdivided (GLB)"
        print(f"| {name} | {f['ms']:.1f} | {r['ms']['place'][0]:.2f} | {f['kernels']} | {f['compiled']} | "
              f"{f['from_disk']} | {f['memory_hits']} | {f['compile_ms']:.1f} |")
    if not args.skip_cli:
        print("\n| scene | code | `omnibench render` ms/group wall (runs) | CPU ms/group | start-up s wall (CPU) | "
              "end to end / render | groups/s |")
        print("|---|---|---|---|---|---|---|")
        for r in results:
            rw = r["ms"]["render"][0]
            name = "demo:0" if r["spec"] == "demo:0" else "demo:0 subdivided (GLB)"
            for c, v in r["cli"].items():
                runs = ", ".join(f"{x:.0f}" for x in v["per_group_runs"])
                print(f"| {name} | {c} | {v['per_group_ms']:.1f} ({runs}) | {v['per_group_cpu_ms']:.1f} | "
                      f"{v['startup_s']:.1f} ({v['startup_cpu_s']:.1f}) | "
                      f"**{v['per_group_ms'] / rw:.2f}** | {1e3 / v['per_group_ms']:.1f} |")
    print("\ntargets: placement / render <= 0.3 (demo:0), <= 0.5 (big); encode+write / render CPU <= 0.5; "
          "end to end / render <= 2")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
