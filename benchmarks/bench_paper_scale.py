"""Paper-scale scenes: load + renderer build vs the decode/BVH floor, peak RSS vs texel bytes,
placement and render per group, end-to-end ``omnibench render`` groups/s, and the projected wall
time of ``--preset hm3d-train``.

Scenes: ``benchmarks/synthetic_scenes.py`` (an HM3D-sized GLB: 985,680 triangles, 40 x 2048^2 PNG;
a 2D-3D-S-sized OBJ: 5,061,888 triangles, 104 x 1024^2 PNG), built into ``--folder`` (default
/tmp/omnibench_paper_scale) and reused. Every case runs in a fresh Python subprocess, so each peak
RSS (``ru_maxrss``) is that case's own; cases alternate over ``--repeats`` rounds and the medians
are printed side by side.

* ``floor``: decode every texture of the scene with PIL, one after another, into a numpy array
  (dropped at once), then build Mitsuba's mesh and BVH from the scene's geometry (already in
  memory): what loading cannot avoid.
* ``load``: the documented API: ``parse_scene_spec("mesh:PATH")[0].load()`` then
  ``MitsubaRenderer(scene)``; then ``--groups`` groups of placement (``sample_group_poses``) and
  render (``renderer.render``), timed separately (the first group, with kernel compilation,
  reported apart).
* ``cli``: ``omnibench render --scenes mesh:PATH --groups-per-scene G --workers 1`` in a
  subprocess: wall time, groups/s including load, peak RSS of the process tree's largest process.
* ``baseline``: the same ``omnibench render`` command on ``demo:0`` (a 6k-triangle procedural room):
  the process's own peak RSS, what any render costs before the scene's bytes.

The two bounds printed for each scene, side by side at the end:

* memory: peak RSS of ``omnibench render`` <= baseline + 2 x decoded texel bytes + 64 B per triangle;
* time: load + renderer build <= 1.5 x the floor (texture decode + Mitsuba BVH build from in-memory
  arrays, as ``floor`` measures it).

The ``load`` case also records whether placement built a second Mitsuba scene (it must not: it
casts in the renderer's, ``omnibench.rigs.raycast.caster_for_renderer``).

Run it alone (GBs of memory): ``python benchmarks/bench_paper_scale.py``; ``--quick`` runs only the
cases the bounds need (floor, load, cli, baseline), e.g. ``--scenes s2d3ds --repeats 1 --quick``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

MB = 1e6


def _rss_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _scene(path: str, texture_max_size: int | None = None):
    from omnibench.scenes.spec import parse_scene_spec
    from omnibench.scenes.texture_image import limit_scene_textures

    scene = parse_scene_spec(f"mesh:{path}")[0].load()
    return limit_scene_textures(scene, texture_max_size)


def _distinct_textures(scene):
    seen, out = set(), []
    for m in scene.meshes:
        if m.texture is not None and id(m.texture) not in seen:
            seen.add(id(m.texture))
            out.append(m.texture)
    return out


def case_floor(path: str, **_) -> dict:
    import numpy as np
    from PIL import Image

    from omnibench.render.mitsuba_import import import_mitsuba
    from omnibench.render.texture_atlas import colour_tables

    mi, dr = import_mitsuba()
    scene = _scene(path)
    textures = _distinct_textures(scene)
    V, F = colour_tables([m for m in scene.meshes if m.num_triangles], scene.scene_id)[:2]
    t0 = time.perf_counter()
    texel_bytes = 0
    for tex in textures:                       # the bare decode: PIL straight to numpy
        with tex._opener() as fh, Image.open(fh) as im:
            arr = np.asarray(im.convert("RGB") if im.mode != "RGB" else im)
        texel_bytes += arr.nbytes
        del arr
    t_decode = time.perf_counter() - t0
    t0 = time.perf_counter()
    mesh = mi.Mesh("scene", len(V), len(F), has_vertex_normals=False, has_vertex_texcoords=False)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(V.ravel())
    params["faces"] = mi.UInt32(F.ravel())
    params.update()
    mi_scene = mi.load_dict({"type": "scene", "mesh": mesh})
    dr.eval()
    t_bvh = time.perf_counter() - t0
    del mi_scene
    return {"decode_s": t_decode, "bvh_s": t_bvh, "floor_s": t_decode + t_bvh, "texel_bytes": texel_bytes,
            "triangles": int(len(F)), "textures": len(textures)}


def case_load(path: str, groups: int = 6, height: int = 320, texture_max_size: int | None = None, **_) -> dict:
    import numpy as np

    from omnibench.render.base import RenderConfig
    from omnibench.render.mitsuba_backend import MitsubaRenderer
    from omnibench.render.mitsuba_import import import_mitsuba
    from omnibench.rigs import load_rig, sample_group_poses
    from omnibench.scenes.texture_image import texture_nbytes

    import_mitsuba()
    import trimesh  # noqa: F401  (a once-per-worker import, not a per-scene cost)

    rss0 = _rss_bytes()
    t0 = time.perf_counter()
    scene = _scene(path, texture_max_size)
    t_load = time.perf_counter() - t0
    rss_load = _rss_bytes()
    t0 = time.perf_counter()
    renderer = MitsubaRenderer(scene)
    t_build = time.perf_counter() - t0
    rss_build = _rss_bytes()
    texel_bytes = sum(texture_nbytes(t) for t in _distinct_textures(scene))
    from omnibench.rigs import raycast

    rig = load_rig("random")
    config = RenderConfig(height=height)
    place, render = [], []
    for g in range(groups):
        t0 = time.perf_counter()
        poses = sample_group_poses(scene, rig, 1000 + g, caster=raycast.caster_for_renderer(renderer))
        t1 = time.perf_counter()
        T = np.asarray(poses.T_world_cam, np.float64)
        views = renderer.render([T[i] for i in range(T.shape[0])], config, seed=g)
        t2 = time.perf_counter()
        assert np.mean([v.valid.mean() for v in views]) > 0.99, "a closed room must be hit everywhere"
        place.append(t1 - t0)
        render.append(t2 - t1)
        del views
    return {"load_s": t_load, "build_s": t_build, "load_build_s": t_load + t_build, "texel_bytes": texel_bytes,
            "rss_start": rss0, "rss_after_load": rss_load, "rss_after_build": rss_build, "rss_peak": _rss_bytes(),
            "place_first_s": place[0], "render_first_s": render[0],
            "place_s": statistics.median(place[1:]), "render_s": statistics.median(render[1:]),
            "triangles": renderer.num_triangles, "second_scene": bool(raycast._CACHE)}


def case_cli(path: str, groups: int = 6, height: int = 320, texture_max_size: int | None = None,
             spec: str | None = None, **_) -> dict:
    with tempfile.TemporaryDirectory(prefix="omnibench-paper-") as out:
        cmd = [sys.executable, "-m", "omnibench", "render", "--scenes", spec or f"mesh:{path}", "--groups-per-scene",
               str(groups), "--height", str(height), "--workers", "1", "--out", out, "--no-progress"]
        if texture_max_size:
            cmd += ["--texture-max-size", str(texture_max_size)]
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if r.returncode != 0:
            raise RuntimeError(f"omnibench render failed: {r.stderr[-2000:]}")
    return {"wall_s": wall, "groups_per_s": groups / wall,
            "rss_peak": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024}


def case_load_1thread(path: str, **kw) -> dict:
    """``load`` with the texture decode on one thread (OMNIBENCH_TEXTURE_THREADS=1)."""
    os.environ["OMNIBENCH_TEXTURE_THREADS"] = "1"
    return case_load(path, **kw)


def case_cli_long(path: str, groups: int = 6, **kw) -> dict:
    """``cli`` with 3x the groups: the difference to ``cli`` is the marginal cost of a group."""
    return case_cli(path, groups=3 * groups, **kw)


def case_baseline(path: str, **kw) -> dict:
    """``cli`` on ``demo:0`` with the same flags: the process baseline of the memory bound."""
    return case_cli(path, spec="demo:0", **kw)


CASES = {"floor": case_floor, "load": case_load, "cli": case_cli, "load_1thread": case_load_1thread,
         "cli_long": case_cli_long, "baseline": case_baseline}
QUICK = ("floor", "load", "cli", "baseline")
RSS_PER_TRIANGLE = 64     # bytes a triangle may add to the peak RSS (the memory bound)
TEXEL_FACTOR = 2          # x decoded texel bytes the peak RSS may add
FLOOR_FACTOR = 1.5        # load + renderer build may take this x the floor


def run_case(name: str, path: str, **kw) -> dict:
    """Run one case in a fresh interpreter and return its JSON result."""
    args = [sys.executable, str(Path(__file__).resolve()), "--case", name, "--path", path,
            "--groups", str(kw.get("groups", 6)), "--height", str(kw.get("height", 320))]
    if kw.get("texture_max_size"):
        args += ["--texture-max-size", str(kw["texture_max_size"])]
    r = subprocess.run(args, capture_output=True, text=True, env=dict(os.environ))
    if r.returncode != 0:
        raise RuntimeError(f"case {name} on {path} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _median(rows: list[dict], key: str) -> float:
    return statistics.median(r[key] for r in rows)


def _report(key: str, path: str, rows: dict[str, list[dict]], a) -> dict:
    """Print one scene's medians and return them (with both bounds)."""
    from omnibench.render.texture_atlas import texture_threads

    fl, ld, cl, bl = rows["floor"], rows["load"], rows["cli"], rows["baseline"]
    texel, tris = ld[0]["texel_bytes"], ld[0]["triangles"]
    floor_s, lb_s = _median(fl, "floor_s"), _median(ld, "load_build_s")
    rss_api, rss_cli, rss_base = _median(ld, "rss_peak"), _median(cl, "rss_peak"), _median(bl, "rss_peak")
    rss_bound = rss_base + TEXEL_FACTOR * texel + RSS_PER_TRIANGLE * tris
    render_s, place_s = _median(ld, "render_s"), _median(ld, "place_s")
    first_extra = (_median(ld, "place_first_s") + _median(ld, "render_first_s") - place_s - render_s)
    print(f"\n== {key}: {path}: {tris:,} triangles, {fl[0]['textures']} textures, "
          f"{texel / MB:.0f} MB decoded texels (RGB)")
    print(f"  floor (PIL decode {_median(fl, 'decode_s'):.2f} s + mesh/BVH {_median(fl, 'bvh_s'):.2f} s): "
          f"{floor_s:.2f} s")
    print(f"  load {_median(ld, 'load_s'):.2f} s + renderer build {_median(ld, 'build_s'):.2f} s = {lb_s:.2f} s"
          f"  -> {lb_s / floor_s:.2f}x the floor (bound <= {FLOOR_FACTOR}x)")
    if "load_1thread" in rows:
        print(f"  texture decode on 1 thread: load + build {_median(rows['load_1thread'], 'load_build_s'):.2f} s "
              f"(default {texture_threads()} threads: {lb_s:.2f} s)")
    if "load_tms1024" in rows:
        t = rows["load_tms1024"][0]
        print(f"  --texture-max-size 1024: load + build {t['load_build_s']:.2f} s, peak RSS {t['rss_peak'] / MB:.0f} MB, "
              f"{t['texel_bytes'] / MB:.0f} MB texels, render {t['render_s'] * 1e3:.0f} ms/group")
    print(f"  peak RSS, API: {rss_api / MB:.0f} MB after load {_median(ld, 'rss_after_load') / MB:.0f} MB, "
          f"after build {_median(ld, 'rss_after_build') / MB:.0f} MB (start {_median(ld, 'rss_start') / MB:.0f} MB)")
    print(f"  peak RSS, omnibench render: {rss_cli / MB:.0f} MB; bound = baseline (demo:0) {rss_base / MB:.0f} MB + "
          f"{TEXEL_FACTOR} x texels + {RSS_PER_TRIANGLE} B x triangles = {rss_bound / MB:.0f} MB -> "
          f"{rss_cli / rss_bound:.2f}x the bound; {(rss_cli - rss_base) / tris:.0f} B a triangle above the "
          f"baseline, (RSS - baseline) / texels = {(rss_cli - rss_base) / texel:.2f}")
    print(f"  placement built a second Mitsuba scene: {any(r['second_scene'] for r in ld)}")
    print(f"  per group: placement {place_s * 1e3:.0f} ms, render {render_s * 1e3:.0f} ms "
          f"(placement/render {place_s / render_s:.2f}); first group: placement "
          f"{_median(ld, 'place_first_s') * 1e3:.0f} ms, render {_median(ld, 'render_first_s') * 1e3:.0f} ms")
    out = {"rows": rows, "floor_s": floor_s, "load_build_s": lb_s, "texel_bytes": texel, "triangles": tris,
           "rss_api": rss_api, "rss_cli": rss_cli, "rss_baseline": rss_base, "rss_bound": rss_bound,
           "place_s": place_s, "render_s": render_s, "first_extra_s": first_extra}
    if "cli_long" in rows:
        per_group_cli = (_median(rows["cli_long"], "wall_s") - _median(cl, "wall_s")) / (2 * a.groups)
        print(f"  omnibench render incl. start-up and load: {a.groups} groups {_median(cl, 'wall_s'):.1f} s = "
              f"{_median(cl, 'groups_per_s'):.2f} groups/s, {3 * a.groups} groups "
              f"{_median(rows['cli_long'], 'wall_s'):.1f} s = {_median(rows['cli_long'], 'groups_per_s'):.2f} groups/s;"
              f" marginal {per_group_cli:.3f} s/group = {1 / per_group_cli:.2f} groups/s (placement + render + "
              f"encode + write)")
        out["per_group_cli_s"] = per_group_cli
    return out


def _bounds_table(results: dict) -> None:
    """The two bounds of every scene side by side."""
    keys = list(results)
    print("\nbounds (medians)            " + "".join(f"{k:>34}" for k in keys))
    print("load + build / floor        " + "".join(
        f"{results[k]['load_build_s'] / results[k]['floor_s']:>27.2f}x (<= {FLOOR_FACTOR})" for k in keys))
    print("peak RSS render / bound     " + "".join(
        f"{results[k]['rss_cli'] / MB:>9.0f} / {results[k]['rss_bound'] / MB:.0f} MB = {results[k]['rss_cli'] / results[k]['rss_bound']:.2f}x (<= 1)"
        for k in keys))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--folder", default="/tmp/omnibench_paper_scale", help="where the synthetic scenes go")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--groups", type=int, default=6, help="groups per case (the first is reported apart)")
    ap.add_argument("--height", type=int, default=320, help="ERP height (hm3d-train: 320)")
    ap.add_argument("--texture-max-size", type=int, default=None)
    ap.add_argument("--scenes", default="hm3d,s2d3ds", help="which synthetic scenes: hm3d, s2d3ds")
    ap.add_argument("--quick", action="store_true", help=f"only the cases the bounds need: {', '.join(QUICK)}")
    ap.add_argument("--json", help="also write all results to this file")
    ap.add_argument("--case", choices=sorted(CASES), help=argparse.SUPPRESS)
    ap.add_argument("--path", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.case:
        res = CASES[a.case](a.path, groups=a.groups, height=a.height, texture_max_size=a.texture_max_size)
        print(json.dumps(res))
        return 0

    import synthetic_scenes as ss

    builders = {"hm3d": ss.hm3d_like_glb, "s2d3ds": ss.s2d3ds_like_obj}
    load_avg = os.getloadavg()
    print(f"machine: {os.cpu_count()} CPUs, load average at start {load_avg[0]:.2f} {load_avg[1]:.2f} "
          f"{load_avg[2]:.2f}; {a.repeats} rounds, {a.groups} groups/case at {2 * a.height}x{a.height}")
    results = {}
    for key in a.scenes.split(","):
        path = str(builders[key](a.folder))
        kw = dict(groups=a.groups, height=a.height, texture_max_size=a.texture_max_size)
        rows: dict[str, list[dict]] = {name: [] for name in (QUICK if a.quick else CASES)}
        for _ in range(a.repeats):
            for name in rows:
                rows[name].append(run_case(name, path, **kw))
        if key == "hm3d" and not a.texture_max_size and not a.quick:
            rows["load_tms1024"] = [run_case("load", path, **{**kw, "texture_max_size": 1024})]
        results[key] = _report(key, path, rows, a)
    _bounds_table(results)
    if "hm3d" in results and not a.quick:
        r = results["hm3d"]
        scenes, per_scene = 800, 526
        # per group: placement + render of the API run (encoding runs on a background thread beside
        # the next render); the CLI's marginal group cost (difference of two noisy walls) is printed
        # above for reference only
        scene_s = r["load_build_s"] + r["first_extra_s"] + per_scene * (r["place_s"] + r["render_s"])
        print(f"\n--preset hm3d-train projection (800 scenes x 526 groups; each worker with this machine's "
              f"per-scene cost: load + build + first-group compilation + 526 x (placement + render) = "
              f"{scene_s:.0f} s a scene, {r['rss_cli'] / MB:.0f} MB peak RSS):")
        for w in (1, 2, 4, 8, 16, 32, 64):
            hours = scenes * scene_s / w / 3600
            print(f"  {w:>3} workers: {hours:8.1f} h wall, {w * r['rss_cli'] / 1e9:6.1f} GB RAM "
                  f"(needs {2 * w} vCPUs like this machine's per worker)")
    print(f"\nload average at end {os.getloadavg()[0]:.2f}")
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
