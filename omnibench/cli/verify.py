"""``omnibench verify``: check every shard of a dataset against its manifest and decode every cell."""

from __future__ import annotations

from omnibench.cli._args import add_dataset_option, dataset_path
from omnibench.cli._style import LazyBar, add_output_options, print_json, show_progress

ORDER = 12


def register(sub) -> None:
    p = sub.add_parser("verify", help="check a dataset's shards against its manifest; decode every cell",
                       description="Check every shard (size, sha256, rows, schema, group ids) against "
                                   "manifest.json and decode every PNG/EXR cell. Prints CORRUPT NAME: WHY for a "
                                   "damaged shard and MISSING NAME for a shard that is planned or recorded but "
                                   "not on disk; exits 1 when any is found (re-run 'omnibench render' with the "
                                   "same options to repair).")
    add_dataset_option(p)
    p.add_argument("--no-decode", action="store_true", help="skip decoding cells (hashes and structure only)")
    p.add_argument("--json", action="store_true", help="print the report as JSON (exit code as without it)")
    add_output_options(p)
    p.set_defaults(func=run)


def run(args) -> int:
    import sys

    from omnibench.data.verify import verify_dataset

    path = dataset_path(args)
    with LazyBar(show_progress(args), desc="verify", unit="shard", file=sys.stderr) as bar:
        r = verify_dataset(path, decode=not args.no_decode, progress=lambda name: bar.update())
    if args.json:
        print_json({"ok": r.ok, "root": r.root, "shards_checked": r.shards_checked, "groups_checked": r.groups_checked,
                    "cells_checked": r.cells_checked, "bytes_checked": r.bytes_checked,
                    "corrupt": [{"shard": p.shard, "problem": p.problem} for p in r.corrupt], "missing": r.missing,
                    "failed_scenes": r.failed_scenes, "extra": r.extra, "stale_temps": r.stale_temps})
        return 0 if r.ok else 1
    if not args.quiet:
        print(f"checked {r.shards_checked} shards, {r.groups_checked} groups, {r.cells_checked} cells, "
              f"{r.bytes_checked / 1e6:.1f} MB")
    for p in r.corrupt:
        print(f"CORRUPT {p.shard}: {p.problem}")
    for n in r.missing:
        print(f"MISSING {n}")
    for f in r.failed_scenes:
        print(f"failed scene {f['scene_id']}: {f['error']}")
    for n in r.extra:
        print(f"warning: {n} is not in the manifest (ignored by readers)", file=sys.stderr)
    for n in r.stale_temps:
        print(f"warning: stale temp file {n} (a re-run of render removes it)", file=sys.stderr)
    if r.ok:
        print("OK")
        return 0
    print(f"FAILED: {len(r.corrupt)} corrupt, {len(r.missing)} missing shard(s); re-run 'omnibench render' "
          f"with the same options to repair")
    return 1
