"""``omnibench verify``: check every shard of a dataset against its manifest and decode every cell."""

from __future__ import annotations

ORDER = 12


def register(sub) -> None:
    p = sub.add_parser("verify", help="check a dataset's shards against its manifest; decode every cell",
                       description="Check every shard (size, sha256, rows, schema, group ids) against "
                                   "manifest.json and decode every PNG/EXR cell. Names corrupt and missing "
                                   "shards; exits 1 when any is found (re-run 'omnibench render' with the "
                                   "same options to repair).")
    p.add_argument("path", help="dataset folder")
    p.add_argument("--no-decode", action="store_true", help="skip decoding cells (hashes and structure only)")
    p.set_defaults(func=run)


def run(args) -> int:
    import sys

    from omnibench.data.verify import verify_dataset

    r = verify_dataset(args.path, decode=not args.no_decode)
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
