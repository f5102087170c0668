"""``manifest.json``: the exact render config, versions, counts, per-shard sha256 + row counts and
the failed scenes of a dataset folder (docs/design.md §4). Written atomically (temp + rename) every time a
shard finishes, so an interrupted render leaves a manifest that describes exactly the finished shards.
"""

from __future__ import annotations

import hashlib
import json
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
    shards = sorted((n, s["sha256"]) for n, s in manifest.get("shards", {}).items())
    return hashlib.sha256(canonical_json([manifest.get("config_sha256", ""), shards])).hexdigest()


def manifest_path(root: Path) -> Path:
    return Path(root) / MANIFEST_NAME


def load_manifest(root: Path) -> dict | None:
    """The manifest of dataset folder ``root``, or None when there is none yet."""
    path = manifest_path(root)
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"{path}: not a readable omnibench manifest ({e})") from e
    if not isinstance(data, dict) or data.get("format") != FORMAT_NAME:
        raise InputError(f"{path}: not an omnibench dataset manifest (missing format={FORMAT_NAME!r})")
    return data


def save_manifest(root: Path, manifest: dict) -> None:
    """Write ``manifest`` to ``root/manifest.json`` atomically (pretty-printed, sorted keys)."""
    data = (json.dumps(manifest, indent=1, sort_keys=True) + "\n").encode()
    atomic_write_bytes(manifest_path(root), data)
