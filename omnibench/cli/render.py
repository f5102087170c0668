"""``omnibench render``: render a multi-camera ERP RGB-D dataset to Parquet shards (docs/design.md §4)."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

from omnibench.cli._style import add_output_options, info, print_json, show_progress

ORDER = 10


def register(sub) -> None:
    p = sub.add_parser(
        "render", help="render an omnidirectional RGB-D dataset (Parquet shards, PNG colour, EXR depth)",
        description="Render groups of S ERP views (whole-sphere RGB + range depth) of randomly placed "
                    "rigs in scenes, into DIR/manifest.json + DIR/shards/*.parquet. Deterministic "
                    "(seeds from --seed, scene id and group index), resumable (re-run the same command "
                    "after an interruption) and parallel (--workers, --executor ray).")
    from omnibench.data.codecs import DEPTH_DTYPES
    from omnibench.generate.executors import EXECUTORS
    from omnibench.generate.job import RenderJob, TextureConfig
    from omnibench.render.base import RenderConfig
    from omnibench.render.registry import available_renderers
    from omnibench.scenes.obj import MISSING_TEXTURES
    from omnibench.scenes.sources import UP_AXES

    # defaults come from the job's dataclasses; options a preset may set default to None (not given)
    job = SimpleNamespace(**{f.name: f.default for f in dataclasses.fields(RenderJob)})
    render, textures = RenderConfig(), TextureConfig()
    p.add_argument("--scenes", help="scene spec: demo, demo:train, demo:test, demo:N, mesh:PATH, "
                                    "hm3d:ROOT:val, s2d3ds:ROOT:area_1, comma lists, @FILE")
    p.add_argument("--rig", help=f"rig preset name (rigs/*.yaml), YAML path or Kalibr camchain (default {job.rig})")
    p.add_argument("--groups-per-scene", type=int, help="groups (rig placements) per scene")
    p.add_argument("--out", help="output dataset folder (required unless --list-presets)")
    p.add_argument("--height", type=int,
                   help=f"ERP height in pixels; width = 2 x height (default {render.height})")
    p.add_argument("--seed", type=int, default=job.seed, help="global seed")
    p.add_argument("--workers", type=int, default=job.workers, help="render processes (local) / CPUs (local Ray)")
    p.add_argument("--renderer", choices=list(available_renderers()), default=job.renderer,
                   help="render backend (registered renderers, plugins included)")
    p.add_argument("--depth-dtype", choices=list(DEPTH_DTYPES), default=job.depth_dtype,
                   help="EXR pixel type of depth cells (half: <= 0.025%% relative error, 10x smaller; "
                        "float32: lossless)")
    p.add_argument("--groups-per-shard", type=int, default=job.groups_per_shard, help="groups per Parquet shard")
    p.add_argument("--preset", help="dataset preset (see --list-presets); explicit options override it")
    p.add_argument("--list-presets", action="store_true", help="list the dataset presets and exit")
    p.add_argument("--executor", choices=list(EXECUTORS), default=job.executor,
                   help="local process pool, or one Ray task per shard")
    p.add_argument("--ray-address", help="address of an existing Ray cluster (default: start a local one)")
    p.add_argument("--dry-run", action="store_true",
                   help="check the rig and every scene file's header, print scenes, groups, shards and the "
                        "estimated bytes, time and per-worker memory (warns when --workers x memory exceeds "
                        "RAM); render nothing")
    p.add_argument("--json", action="store_true",
                   help="print the --dry-run plan, the --list-presets table or the render summary as JSON")
    p.add_argument("--up", choices=list(UP_AXES), help=f"up axis of the source meshes (default {job.up})")
    p.add_argument("--max-range", type=float, default=render.max_range,
                   help="range cap in metres (farther = invalid)")
    p.add_argument("--max-scenes", type=int, help="use only the first N scenes of the spec")
    p.add_argument("--force", action="store_true",
                   help="re-render the scenes whose mesh/texture files changed since their shards were "
                        "rendered, and every shard when the rig's YAML or camchain changed (without it "
                        "such a resume stops with an error)")
    p.add_argument("--placement", action="append", metavar="KEY=VALUE",
                   help="rig placement rule, repeatable: indoor=true|false|auto (auto, the default for "
                        "mesh: scenes, probes each scene for a ceiling), clearance=M, height_range=MIN,MAX "
                        "(metres above the surface below), max_tilt_deg=D, max_tries=N, num_directions=N, "
                        "min_enclosed=F, max_backface=F|none; overrides the preset and the rig YAML")
    p.add_argument("--missing-textures", choices=list(MISSING_TEXTURES),
                   help=f"OBJ: a missing MTL or texture file is an error (default {textures.missing_textures}), "
                        "or grey renders the material's Kd colour (recorded in the manifest)")
    _add_content_options(p, render)
    p.add_argument("--texture-max-size", type=int, metavar="N",
                   help="shrink textures whose longer side exceeds N pixels to fit (area filter; less "
                        "memory and load time, less texture detail; recorded in the manifest). Default: off")
    p.add_argument("--extra-scenes", metavar="SPEC", help="scenes added to the preset's or --scenes (any spec, "
                                                          "e.g. mesh:exports/*.glb for your own Blender glTF exports)")
    add_output_options(p)
    p.set_defaults(func=run)


def _add_content_options(p, render) -> None:
    """The flags of what each view holds beyond RGB-D: antialiasing, normals, native views."""
    p.add_argument("--spp", type=int,
                   help="colour samples per pixel (stratified, averaged in linear light); depth, "
                        f"validity and masks stay those of the pixel-centre ray (default {render.spp})")
    p.add_argument("--normals", action="store_true",
                   help="also write a per-view surface-normal cell (camera frame, EXR half X Y Z)")
    p.add_argument("--native", action="store_true",
                   help="also write each camera's own image and depth (columns native_rgb, native_depth, "
                        "native_camera): ray-cast per pixel through its calibrated model, or an equidistant "
                        "fisheye of its FOV for FOV-only rigs (mitsuba renderer)")
    p.add_argument("--native-size", type=int, metavar="N",
                   help=f"--native: the N x N equidistant fisheye of a FOV-only camera (default {render.native_size})")
    p.add_argument("--native-scale", type=float, metavar="F",
                   help="--native: scale a calibrated camera's resolution and intrinsics by F "
                        f"(recorded scaled; default {render.native_scale:g})")


def _fmt_bytes(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB", "TB"):
        if abs(n) < 1024 or unit == "TB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} TB"


def _fmt_seconds(s: float) -> str:
    h, rem = divmod(int(round(s)), 3600)
    m, sec = divmod(rem, 60)
    return f"{h}h{m:02d}m{sec:02d}s" if h else f"{m}m{sec:02d}s"


def _print_dry_run(d) -> None:
    print(f"dry run: {d.num_scenes} scenes, {d.num_groups} groups, {d.num_shards} shards -> {d.out}")
    print(f"  rig={d.rig} views/group={d.views_per_group} height={d.height} width={d.width} "
          f"renderer={d.renderer} depth={d.depth_dtype} seed={d.seed} groups/shard={d.groups_per_shard}"
          + (f" texture-max-size={d.texture_max_size}" if d.texture_max_size else ""))
    for s in d.scenes[:20]:
        eq = "≈" if s.estimated else "="
        print(f"  {s.scene_id:<40} {s.dataset:<8} groups={s.num_groups:<6} triangles{eq}{s.triangles:<9,} "
              f"textures{eq}{s.textures:<4} texels{eq}{_fmt_bytes(s.texel_bytes)}"
              + (" (estimated)" if s.estimated else ""))
    if len(d.scenes) > 20:
        print(f"  ... and {len(d.scenes) - 20} more scenes")
    files = d.num_scenes - d.scenes_estimated
    totals = f"{d.triangles_total:,} triangles, {_fmt_bytes(d.texel_bytes_total)} of decoded textures"
    if not d.scenes_estimated:
        print(f"  every scene file's header read and checked: {totals}")
    else:
        read = (f"{files} scene file header(s) read and checked; " if files else "no scene file to read; ")
        print(f"  {read}{d.scenes_estimated} procedural scene(s) not built, each costed as the largest demo "
              f"room: ≈{totals.replace(', ', ', ≈')} (estimated)")
    if d.native:
        sizes = sorted({f"{w}x{h}" for w, h in d.native_sizes})
        print(f"  native views: {len(d.native_sizes)}/group at {', '.join(sizes)} "
              f"(~{_fmt_bytes(d.native_bytes_per_group)}/group)")
    print(f"  estimated size: {_fmt_bytes(d.bytes)} ({_fmt_bytes(d.bytes_per_group)}/group)")
    print(f"  estimated CPU time: {_fmt_seconds(d.cpu_seconds)} of one core (reference per-core rates), "
          f"~{_fmt_seconds(d.wall_seconds)} wall with --workers {d.workers}")
    machine = f" of this machine's {_fmt_bytes(d.machine_bytes)}" if d.machine_bytes else ""
    print(f"  estimated memory: ~{_fmt_bytes(d.worker_bytes)} per worker (largest scene), "
          f"~{_fmt_bytes(d.workers * d.worker_bytes)} for --workers {d.workers}{machine}")
    for w in d.warnings:
        print(f"  WARNING: {w}")


def plan_json(plan, dry) -> dict:
    """The render plan (job, config, scenes, shards, rig, placement) and its dry-run estimate
    (``DryRunPlan.to_dict()``) as JSON-ready data; it lists every shard, so a plan too large to
    render is refused (``check_size``)."""
    from omnibench.generate.plan import check_size

    check_size(plan)
    return {"job": dataclasses.asdict(plan.job), "config": plan.config, "config_sha256": plan.config_sha256,
            "scenes": [{**dataclasses.asdict(dataclasses.replace(s, shards=())), "shards": list(s.shards)}
                       for s in plan.scenes],
            "shards": [dataclasses.asdict(t) for t in plan.shards],
            "rig": {"name": plan.rig.name, "params": plan.rig.params},
            "placement": dataclasses.asdict(plan.placement), "num_groups": plan.num_groups,
            "estimate": dry.to_dict()}


def run(args) -> int:
    from omnibench.generate.job import RenderJob
    from omnibench.generate.pipeline import render_dataset
    from omnibench.generate.plan import plan_render
    from omnibench.generate.presets import format_presets
    from omnibench.errors import InputError
    from omnibench.cli._args import key_values

    if args.list_presets:
        if args.json:
            from omnibench.generate.presets import PRESETS

            print_json({name: {"description": p.description, "fields": p.fields,
                               "expected_groups": p.expected_groups} for name, p in PRESETS.items()})
        else:
            print(format_presets())
        return 0
    if not args.out:
        raise InputError("pass --out DIR (the dataset folder to write)")
    job = RenderJob.from_options(
        args.out, preset=args.preset, extra_scenes=args.extra_scenes,
        placement=key_values(args.placement, "--placement"), scenes=args.scenes, rig=args.rig,
        groups_per_scene=args.groups_per_scene, height=args.height, seed=args.seed, workers=args.workers,
        renderer=args.renderer, depth_dtype=args.depth_dtype, groups_per_shard=args.groups_per_shard,
        executor=args.executor, ray_address=args.ray_address, up=args.up, max_range=args.max_range,
        max_scenes=args.max_scenes, missing_textures=args.missing_textures, spp=args.spp,
        normals=args.normals or None, texture_max_size=args.texture_max_size, force=args.force or None,
        native=args.native or None, native_size=args.native_size, native_scale=args.native_scale)
    plan = plan_render(job)
    if args.dry_run:
        from omnibench.generate.dryrun import dry_run

        dry = dry_run(plan)
        if args.json:
            print_json(plan_json(plan, dry))
            return 0
        _print_dry_run(dry)
        return 0

    bar, progress = _progress_bar(args)
    try:
        summary = render_dataset(job, progress=progress, plan=plan)
    finally:
        if bar[0] is not None:
            bar[0].close()
    return _report(args, summary)


def _progress_bar(args):
    """(a one-item list holding the tqdm bar once the render starts, the progress callback), or
    ([None], None) without progress output."""
    bar: list = [None]
    if not show_progress(args):
        return bar, None
    from tqdm import tqdm

    def progress(ev):
        b = bar[0]
        if ev.kind == "start":
            bar[0] = tqdm(total=ev.groups_total, unit="group", desc="render", dynamic_ncols=True, smoothing=0.1)
        elif b is not None and ev.kind == "group":
            b.update(ev.groups_done - b.n)
            b.set_postfix_str(f"shards {ev.shards_done}/{ev.shards_total}", refresh=False)
        elif b is not None and ev.kind == "shard":
            b.set_postfix_str(f"shards {ev.shards_done}/{ev.shards_total}")
        elif b is not None and ev.kind == "failed":
            b.n = ev.groups_done
            b.write(f"scene failed: {ev.message}")
        elif b is not None and ev.kind == "end":
            b.close()

    return bar, progress


def _report(args, s) -> int:
    """Print the render summary (text or --json); exit 1 when a scene failed."""
    if args.json:
        print_json(dataclasses.asdict(s))
        return 1 if s.failed_scenes else 0
    info(args, f"rendered {s.groups_rendered} groups in {s.shards_rendered} shards in {_fmt_seconds(s.seconds)} "
          f"({s.groups_per_second:.2f} groups/s); reused {s.groups_reused} groups in {s.shards_reused} shards")
    info(args, f"dataset: {s.out}: {s.groups_total} groups planned, "
          f"{s.shards_total} shards planned, {_fmt_bytes(s.bytes_total)} on disk")
    if s.card_path is None:
        import sys

        print(f"note: {s.out}/README.md was not written by omnibench and was kept; no dataset card written "
              "(move it away and re-run to get one)", file=sys.stderr)
    if s.cleared_temps:
        info(args, f"cleared {len(s.cleared_temps)} stale temp file(s) from an interrupted run")
    if s.rerendered:
        info(args, f"re-rendered {len(s.rerendered)} damaged shard(s): {', '.join(s.rerendered[:10])}")
    if s.outdated:
        info(args, f"re-rendered {len(s.outdated)} shard(s) of scenes whose input files changed, or of a changed rig (--force): "
                   f"{', '.join(s.outdated[:10])}")
    if s.failed_scenes:
        print(f"FAILED {len(s.failed_scenes)} scene(s) (recorded in {s.manifest_path}):")
        for f in s.failed_scenes:
            print(f"  {f['scene_id']}: {f['error']}")
        return 1
    return 0
