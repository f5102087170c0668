"""``omnibench inspect``: summary, contact sheet and loose files of a rendered dataset."""

from __future__ import annotations

from omnibench.cli._args import add_dataset_option, dataset_path
from omnibench.cli._style import add_output_options, info

ORDER = 11


def register(sub) -> None:
    p = sub.add_parser("inspect", help="summarise a dataset, write a contact sheet, dump loose PNG/EXR/JSON",
                       description="Print a dataset's scenes, groups, views, FOV histogram, depth range and "
                                   "bytes per group; write a contact-sheet PNG (colour, colour-mapped range, "
                                   "FOV-masked colour per view); with --dump, write loose files per group.")
    add_dataset_option(p)
    p.add_argument("--sheet", help="write a contact sheet PNG here (default: none; the dataset folder is "
                                   "never written unless you name a path in it)")
    p.add_argument("--groups", type=int, default=4, help="groups on the contact sheet / dumped (>= 1)")
    p.add_argument("--dump", metavar="OUTDIR", help="write loose PNG/EXR/JSON files of groups here")
    p.add_argument("--group", action="append", metavar="ID", help="group id to dump (repeatable)")
    p.add_argument("--sample", type=int, default=32, help="groups decoded for depth statistics (0 = all)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_output_options(p, progress=False)
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    from pathlib import Path

    from omnibench.data.inspect import contact_sheet, dump_groups, summarize_dataset
    from omnibench.data.reader import DatasetReader
    from omnibench.errors import InputError
    from omnibench.data.manifest import dataset_inputs
    from omnibench.fs.guard import output_file, output_folder, refuse_overlap

    path = dataset_path(args)
    if args.groups < 1:
        raise InputError(f"--groups {args.groups}: must be at least 1")
    if args.sample < 0:
        raise InputError(f"--sample {args.sample}: must be >= 0 (0 = every group)")
    sheet_path = args.sheet if (args.sheet or "").lower() != "none" else None
    refuse_overlap({"--sheet": sheet_path, "--dump": args.dump}, dataset_inputs(path))
    if sheet_path is not None:
        output_file(sheet_path, "--sheet", suffixes=(".png",))
    if args.dump:
        output_folder(args.dump, "--dump", create=False)
    s = summarize_dataset(path, sample=args.sample)
    if args.json:
        print(json.dumps(s, indent=1))
    else:
        print(f"dataset {s['path']}: {s['scenes']} scenes, {s['groups']} groups, {s['views']} views "
              f"({s['views_per_group']:.1f}/group), sizes {', '.join(f'{h}x{w}' for h, w in s['sizes'])}, "
              f"{'complete' if s['complete'] else 'INCOMPLETE'}")
        print(f"  splits: {', '.join(f'{k}={v}' for k, v in s['groups_by_split'].items())}; renderer "
              f"{s['renderer']}, rig {s['rig']}, depth {s['depth_dtype']}")
        if s["scenes_failed"]:
            print(f"  failed scenes: {', '.join(s['scenes_failed'])}")
        if s["fov_min"] is not None:
            print(f"  FOV {s['fov_min']:.1f}-{s['fov_max']:.1f} deg; histogram:")
            top = max(c for _, c in s["fov_histogram"])
            for label, c in s["fov_histogram"]:
                print(f"    {label:>9} {c:6d} {'#' * max(1, round(30 * c / top))}")
        if s["depth_min"] is not None:
            print(f"  range {s['depth_min']:.3f}-{s['depth_max']:.3f} m (mean {s['depth_mean']:.2f} m), "
                  f"valid {100 * s['valid_fraction']:.1f}% of pixels ({s['depth_sampled_groups']} groups sampled)")
        if s["native"] is not None:
            _print_native(s["native"])
        print(f"  {s['bytes'] / 1e6:.2f} MB on disk, {s['bytes_per_group'] / 1e3:.1f} KB/group "
              f"(PNG {s['rgb_bytes_per_group'] / 1e3:.1f} KB, EXR {s['depth_bytes_per_group'] / 1e3:.1f} KB)")
    reader = DatasetReader(path)
    if args.dump:
        folders = dump_groups(reader, args.dump, group_ids=args.group, max_groups=args.groups)
        info(args, f"dumped {len(folders)} group(s) to {args.dump} (+ contact_sheet.png)")
    if sheet_path is not None and len(reader):
        sheet = Path(sheet_path)
        contact_sheet(reader, sheet, max_groups=args.groups)
        info(args, f"contact sheet: {sheet}")
    return 0


def _print_native(native: dict) -> None:
    cams = ", ".join(f"{c['model']} {c['resolution'][0]}x{c['resolution'][1]} ({c['views']} views)"
                     for c in native["cameras"])
    valid = "" if native["valid_fraction"] is None else f", valid {100 * native['valid_fraction']:.1f}% of pixels"
    print(f"  native views: {native['views']}: {cams}{valid}; {native['bytes_per_group'] / 1e3:.1f} KB/group")
