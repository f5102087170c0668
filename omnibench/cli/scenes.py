"""``omnibench scenes``: list the scenes a spec resolves to, and export their geometry as PLY."""

from __future__ import annotations

import json
import sys

from omnibench.cli._style import add_output_options, show_progress

ORDER = 20

SPEC_HELP = ("scene spec: demo, demo:train, demo:test, demo:N, demo:A-B, mesh:PATH, hm3d:ROOT[:split], "
             "s2d3ds:ROOT[:area_1,...], comma lists, @FILE (see docs/scenes.md)")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "scenes", help="list scene sources and export scene meshes",
        description="Inspect what a scene spec resolves to (ids, splits, triangles, bounds, materials) "
                    "and export the exact world-frame geometry (metres, +Z up) with vertex colours.",
        epilog="examples:\n  omnibench scenes list --scenes demo:train\n"
               "  omnibench scenes list --scenes demo:0-4 --triangles\n"
               "  omnibench scenes list --scenes hm3d:/data/hm3d:train --write-list lists/hm3d/train.txt\n"
               "  omnibench scenes export --scenes demo:3 --out demo3.ply\n"
               "  omnibench scenes export --scenes mesh:room.obj --up y --out room.ply")
    sub = p.add_subparsers(dest="scenes_command", metavar="ACTION")

    ls = sub.add_parser("list", help="list scenes: id, dataset, split, source (--triangles: counts, bounds)",
                        description="Resolve SPEC and print each scene's id, dataset, split and source without "
                                    "reading a mesh; with --triangles also load (or, for demo, build) each "
                                    "scene to report its triangle count, materials and world bounds (m).")
    _add_spec(ls)
    ls.add_argument("--up", choices=("z", "y"), default="z",
                    help="up axis of OBJ/PLY sources given with mesh: (default z; glTF is always Y-up)")
    ls.add_argument("--triangles", action="store_true",
                    help="load every mesh file and build every procedural room to report triangles, "
                         "materials and bounds (a fraction of a second to seconds per scene)")
    ls.add_argument("--json", action="store_true", help="print one JSON object per scene")
    ls.add_argument("--write-list", metavar="FILE",
                    help="write the resolved scene ids, one per line (e.g. an HM3D split list)")
    add_output_options(ls)
    ls.set_defaults(func=run_list)

    ex = sub.add_parser("export", help="write scene geometry with vertex colours as binary PLY",
                        description="Write the exact world-frame triangles the renderers trace, with per-vertex "
                                    "colours (vertex colour, else texture sampled at the vertex uv, else base "
                                    "colour). One scene: --out is the file; several: --out is a folder "
                                    "receiving <scene_id>.ply.")
    _add_spec(ex)
    ex.add_argument("--out", required=True, help="output .ply file (one scene) or folder (several)")
    ex.add_argument("--up", choices=("z", "y"), default="z",
                    help="up axis of OBJ/PLY sources given with mesh: (default z)")
    add_output_options(ex)
    ex.set_defaults(func=run_export)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _add_spec(p) -> None:
    """``--scenes SPEC`` as in ``render``; the older positional ``SPEC`` stays accepted (hidden)."""
    import argparse

    p.add_argument("--scenes", metavar="SPEC", help=SPEC_HELP + " (required)")
    p.add_argument("spec", nargs="?", help=argparse.SUPPRESS)


def _spec(args) -> str:
    from omnibench.cli._args import option_or_positional

    return option_or_positional(args.scenes, args.spec, "--scenes", "scene specs",
                                "--scenes SPEC (e.g. demo:0-4, mesh:room.glb, hm3d:ROOT:val)")


def _progress(args, total: int, desc: str):
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit="scene", file=sys.stderr, disable=total <= 1 or not show_progress(args))


def _load_rows(args, refs) -> tuple[list[dict], int]:
    """Each scene loaded for ``--triangles``: its row with triangles, materials and bounds (or its error);
    the progress bar (stderr) is closed before the caller prints a row, so the two never interleave."""
    import numpy as np

    from omnibench.errors import OmnibenchError

    rows, failures = [], 0
    bar = _progress(args, len(refs), "loading")
    try:
        for ref in refs:
            row = ref.to_dict()
            try:
                scene = ref.load()
            except OmnibenchError as e:
                failures += 1
                row["error"] = str(e)
            else:
                row.update(triangles=scene.num_triangles, materials=len(scene.meshes),
                           textured=sum(m.texture is not None for m in scene.meshes),
                           bounds=np.round(scene.bounds(), 3).tolist(),
                           material_names=[m.name for m in scene.meshes])
            rows.append(row)
            bar.update(1)
    finally:
        bar.close()
    return rows, failures


def run_list(args) -> int:
    from omnibench.scenes import parse_scene_spec

    spec = _spec(args)
    refs = parse_scene_spec(spec, up=args.up)
    if args.write_list is not None:
        from omnibench.fs.atomic import atomic_write_text
        from omnibench.fs.guard import given_path, output_file, refuse_overlap

        out = given_path(args.write_list, "--write-list")
        for label, path in _list_inputs(spec, refs):
            refuse_overlap({"--write-list": out}, {label: path})
        output_file(out, "--write-list", create=True)
        atomic_write_text(out, "".join(f"{r.scene_id}\n" for r in refs))
        print(f"wrote {len(refs)} scene ids to {out}", file=sys.stderr)
    _print_source_notes(refs)
    # resolving a spec reads no mesh: only --triangles builds (procedural) or loads (files) each scene
    rows, failures = _load_rows(args, refs) if args.triangles else ([r.to_dict() for r in refs], 0)
    if not args.json:
        head = f"{'scene_id':<22} {'dataset':<7} {'split':<6}"
        if args.triangles:
            head += f" {'triangles':>10} {'materials':>9} {'textured':>8}  bounds min -> max (m)"
        else:
            head += "  source"
        print(head)
    for row in rows:
        first = f"{row['scene_id']:<22} {row['dataset']:<7} {row['split']:<6}"
        if args.json:
            print(json.dumps(row))
        elif "error" in row:
            print(f"{first} ERROR: {row['error']}")
        elif not args.triangles:
            print(f"{first}  {row['source']}")
        else:
            lo, hi = row["bounds"]
            print(f"{first} {row['triangles']:>10} {row['materials']:>9} {row['textured']:>8}  "
                  f"({lo[0]:.2f}, {lo[1]:.2f}, {lo[2]:.2f}) -> ({hi[0]:.2f}, {hi[1]:.2f}, {hi[2]:.2f})")
    if not args.quiet:
        print(f"{len(refs)} scene(s)" + (f", {failures} failed to load" if failures else ""), file=sys.stderr)
    return 1 if failures else 0


def _list_files(spec: str, base, seen: set) -> list:
    """The ``@FILE`` scene lists ``spec`` reads, nested lists included (relative to the including file's
    folder, as the spec parser resolves them); a list that cannot be read was already refused by it."""
    import os
    import re
    from pathlib import Path

    found = []
    for item in (t.strip() for t in spec.split(",")):
        if not item.startswith("@") or len(item) < 2:
            continue
        path = Path(os.path.expanduser(item[1:]))
        path = path if path.is_absolute() else base / path
        key = os.path.realpath(path)
        if key in seen or not path.is_file():
            continue
        seen.add(key)
        found.append(path)
        for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
            found.extend(_list_files(re.sub(r"(^|\s)#.*$", "", line), path.parent, seen))
    return found


def _list_inputs(spec: str, refs) -> list[tuple[str, object]]:
    """Every file a ``scenes list`` reads, as (label, path), which ``--write-list`` must not replace:
    the ``@FILE`` lists and each scene's input files (as its source lists them)."""
    from pathlib import Path

    from omnibench.scenes.sources import scene_source

    inputs: list[tuple[str, object]] = [("scene list", p) for p in _list_files(spec, Path.cwd(), set())]
    for r in refs:
        inputs += [(f"scene {r.scene_id}", Path(f)) for f in scene_source(r.dataset).input_files(r)]
    return inputs


def _print_source_notes(refs) -> None:
    """What each source has to say about its resolved refs (HM3D: the scene lists compared with ROOT)."""
    from omnibench.scenes.sources import scene_source

    by_source: dict[str, list] = {}
    for r in refs:
        by_source.setdefault(r.dataset, []).append(r)
    for name, group in by_source.items():
        for line in scene_source(name).list_notes(group):
            print(line, file=sys.stderr)


def run_export(args) -> int:
    from pathlib import Path

    from omnibench.errors import InputError, OmnibenchError
    from omnibench.scenes import parse_scene_spec
    from omnibench.fs.guard import given_path, refuse_overlap
    from omnibench.scenes.export import export_ply
    from omnibench.scenes.sources import scene_source

    out = given_path(args.out, "--out")
    refs = parse_scene_spec(_spec(args), up=args.up)
    if len(refs) > 1 and out.suffix.lower() == ".ply":
        raise InputError(f"--out {out}: the spec names {len(refs)} scenes; give a folder for <scene_id>.ply files")
    from tqdm import tqdm

    failures = 0
    bar = _progress(args, len(refs), "exporting")
    # tqdm.write clears the bar (stderr) before a line and redraws it after, so lines never break into it
    try:
        for ref in refs:
            target = out if len(refs) == 1 and out.suffix.lower() == ".ply" else out / f"{ref.scene_id}.ply"
            if target.exists() and len(refs) > 1:
                bar.update(1)
                tqdm.write(f"{ref.scene_id}: {target} exists, kept", file=sys.stderr)
                continue
            inputs = scene_source(ref.dataset).input_files(ref)
            refuse_overlap({"--out": target}, {f"scene file {p.name}": p for p in inputs})
            try:
                stats = export_ply(ref.load(), target)
            except OmnibenchError as e:
                failures += 1
                bar.update(1)
                tqdm.write(f"{ref.scene_id}: ERROR: {e}", file=sys.stderr)
                continue
            bar.update(1)
            tqdm.write(f"{ref.scene_id}: {stats['triangles']} triangles, {stats['vertices']} vertices, "
                       f"{stats['materials']} materials -> {stats['path']}", file=sys.stdout)
    finally:
        bar.close()
    return 1 if failures else 0
