"""``manifest.json``: the exact render config, versions, counts, per-shard sha256 + row counts and
the failed scenes of a dataset folder (docs/design.md §4). Written atomically (temp + rename) every time a
shard finishes, so an interrupted render leaves a manifest that describes exactly the finished shards.
"""

from __future__ import annotations

import hashlib
import json
import stat
from pathlib import Path
from typing import Any

from omnibench.data.writer import atomic_write_bytes
from omnibench.errors import InputError

MANIFEST_NAME = "manifest.json"
SHARDS_DIR = "shards"
FORMAT_NAME = "omnibench-dataset"


def canonical_json(obj: Any) -> bytes:
    """Stable JSON bytes (sorted keys, no whitespace) for hashing."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True).encode()


def config_sha256(config: dict) -> str:
    """Hash of the data-defining render config (what must match for a run to resume)."""
    return hashlib.sha256(canonical_json(config)).hexdigest()


def content_sha256(manifest: dict) -> str:
    """Hash of what the data *is*: the config hash plus every finished shard's name and sha256.

    Unlike the file hash it ignores timestamps and versions, so a resumed render and an
    uninterrupted one of the same config get the same value.
    """
    shards = sorted((n, s.get("sha256", "")) for n, s in manifest.get("shards", {}).items())
    return hashlib.sha256(canonical_json([manifest.get("config_sha256", ""), shards])).hexdigest()


def manifest_path(root: Path) -> Path:
    return Path(root) / MANIFEST_NAME


def dataset_inputs(root) -> dict[str, Path]:
    """The parts of dataset folder ``root`` no output may overwrite (label → path, for
    :func:`omnibench.fs.guard.refuse_overlap`): its manifest and its shards folder."""
    root = Path(root)
    return {"dataset manifest": root / MANIFEST_NAME, "dataset shards": root / SHARDS_DIR}


#: A manifest larger than this is not one omnibench wrote (a 6000-scene render's is a few MB).
MANIFEST_MAX_BYTES = 256 * 1024 * 1024


def load_manifest(root: Path) -> dict | None:
    """The manifest of dataset folder ``root``, or None when there is none yet.

    The file must be a regular file of sane size holding the fields omnibench writes; every shard
    name, scene id and count in it is checked (:func:`check_manifest`), so nothing read from it can
    point a reader outside ``root/shards`` or at a device file."""
    path = manifest_path(root)
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    except OSError as e:
        raise InputError(f"{path}: cannot read the manifest ({e.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{path}: not a regular file; not an omnibench manifest")
    if st.st_size > MANIFEST_MAX_BYTES:
        raise InputError(f"{path}: {st.st_size} B, too large for an omnibench manifest")
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        raise InputError(f"{path}: not a readable omnibench manifest ({type(e).__name__}: {e})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT_NAME:
        raise InputError(f"{path}: not an omnibench dataset manifest (missing format={FORMAT_NAME!r})")
    check_manifest(data, path)
    return data


def _bad(path, what: str) -> InputError:
    return InputError(f"{path}: {what}; not a manifest omnibench wrote (run 'omnibench verify', or "
                      f"re-render into a new --out)")


def check_manifest(data: dict, path) -> None:
    """Refuse a manifest whose shard records, scene list or config are not of the types and forms
    omnibench writes (InputError naming ``path``)."""
    from omnibench.data.names import valid_scene_id, valid_shard_name

    def is_int(v, lo=0):
        return isinstance(v, int) and not isinstance(v, bool) and v >= lo

    shards = data.get("shards", {})
    if not isinstance(shards, dict):
        raise _bad(path, "'shards' is not a mapping")
    for name, rec in shards.items():
        if not valid_shard_name(name):
            raise _bad(path, f"shard name {name!r} is not a plain <name>.parquet file name")
        if not isinstance(rec, dict):
            raise _bad(path, f"shard {name}: record is not a mapping")
        for key in ("rows", "bytes"):
            if key in rec and not is_int(rec[key]):
                raise _bad(path, f"shard {name}: {key!r} is {rec[key]!r}, not a count")
        if not isinstance(rec.get("sha256", ""), str):
            raise _bad(path, f"shard {name}: 'sha256' is not a string")
        if "scene_id" in rec and not valid_scene_id(rec["scene_id"]):
            raise _bad(path, f"shard {name}: scene id {rec['scene_id']!r} is not path-safe")
        if rec.get("first_group") is not None and not is_int(rec["first_group"]):
            raise _bad(path, f"shard {name}: 'first_group' is {rec['first_group']!r}")
        if "split" in rec and not isinstance(rec["split"], str):
            raise _bad(path, f"shard {name}: 'split' is not a string")
    scenes = data.get("scenes", [])
    if not isinstance(scenes, list) or not all(isinstance(s, dict) for s in scenes):
        raise _bad(path, "'scenes' is not a list of records")
    for s in scenes:
        names = s.get("shards", [])
        if not isinstance(names, list) or not all(valid_shard_name(n) for n in names):
            raise _bad(path, f"scene {s.get('scene_id')!r}: 'shards' holds a name that is not a shard name")
    for key in ("config", "counts", "scene_inputs", "rig_inputs"):
        if key in data and not isinstance(data[key], dict):
            raise _bad(path, f"{key!r} is not a mapping")
    if not isinstance(data.get("failed_scenes", []), list):
        raise _bad(path, "'failed_scenes' is not a list")


def save_manifest(root: Path, manifest: dict) -> None:
    """Write ``manifest`` to ``root/manifest.json`` atomically (pretty-printed, sorted keys)."""
    data = (json.dumps(manifest, indent=1, sort_keys=True) + "\n").encode()
    atomic_write_bytes(manifest_path(root), data)
