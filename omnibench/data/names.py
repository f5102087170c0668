"""The names omnibench writes, and the checks that names read back from files are of that form.

Shard names, scene ids and group ids come from manifests and shard cells, which anyone can edit; the
readers build paths from them (``shards/<name>``, ``--save-predictions DIR/<group_id>/``, the
predictions method's ``DIR/<group_id>/view<k>.exr``), so each is validated against the pattern the
writer produces before it is used: no separators, no ``..``, no absolute paths, nothing hidden.
"""

from __future__ import annotations

import os
import re
import stat
from pathlib import Path

from omnibench.errors import InputError

#: One file name ending in ``.parquet`` of letters, digits and ``_ . - ~``, not hidden; what
#: generate.pipeline.shard_name writes (``<safe stem>[~<8 hex>]-<k:05d>.parquet``) is of this form.
SHARD_NAME_RE = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9._~-]{0,240}\.parquet$")
#: scene ids: letters, digits, ``_ . -``, not starting with ``.`` (scenes.spec.safe_scene_id, HM3D folder names).
SCENE_ID_RE = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9._-]{0,200}$")
#: group ids: ``<scene_id>/<index>``.
GROUP_ID_RE = re.compile(r"^(?P<scene>[A-Za-z0-9_-][A-Za-z0-9._-]{0,200})/(?P<index>0|[1-9][0-9]{0,11})$")


def valid_shard_name(name) -> bool:
    return isinstance(name, str) and SHARD_NAME_RE.match(name) is not None


def valid_scene_id(scene_id) -> bool:
    return isinstance(scene_id, str) and SCENE_ID_RE.match(scene_id) is not None


def valid_group_id(group_id) -> bool:
    return isinstance(group_id, str) and GROUP_ID_RE.match(group_id) is not None


def check_shard_name(name, source: str | os.PathLike) -> str:
    """``name`` when it is a shard name omnibench writes; else InputError naming ``source``."""
    if not valid_shard_name(name):
        raise InputError(f"{source}: lists shard {name!r}, which is not an omnibench shard name "
                         f"(a plain <name>.parquet inside shards/); refusing to open it")
    return name


def check_group_id(group_id, source: str | os.PathLike, scene_id=None) -> str:
    """``group_id`` when it is ``<scene_id>/<index>`` (and of ``scene_id`` when given); else InputError."""
    m = GROUP_ID_RE.match(group_id) if isinstance(group_id, str) else None
    if m is None or (scene_id is not None and m.group("scene") != scene_id):
        raise InputError(f"{source}: group id {group_id!r} is not of the form <scene_id>/<index> omnibench "
                         f"writes" + (f" for scene {scene_id!r}" if scene_id is not None else "")
                         + "; refusing to use it (run 'omnibench verify')")
    return group_id


def check_scene_id(scene_id, source: str | os.PathLike) -> str:
    if not valid_scene_id(scene_id):
        raise InputError(f"{source}: scene id {scene_id!r} is not a path-safe omnibench scene id; "
                         f"refusing to use it (run 'omnibench verify')")
    return scene_id


def regular_file_inside(root: str | os.PathLike, name: str, what: str = "file") -> Path:
    """``root/name`` when it is a regular file (devices, FIFOs and folders are refused: reading
    ``/dev/zero`` as a shard would never end). ``name`` must be one path component (validated by the
    caller's pattern), so the path stays inside ``root``; InputError naming the path otherwise."""
    if not name or "/" in name or os.sep in name or name in (".", ".."):
        raise InputError(f"{name!r} would leave {root}; refusing to open it")
    p = Path(root) / name
    try:
        st = p.stat()
    except FileNotFoundError:
        raise InputError(f"{p}: {what} is missing") from None
    except OSError as e:
        raise InputError(f"{p}: cannot open {what} ({e.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{p}: {what} is not a regular file; refusing to read it")
    return p


def path_inside(root: str | os.PathLike, *parts: str) -> Path:
    """``root/parts...``, refused (InputError) unless it stays inside ``root`` lexically."""
    base = Path(os.path.abspath(root))
    p = Path(os.path.abspath(base.joinpath(*parts)))
    if p == base or base not in p.parents:
        raise InputError(f"{'/'.join(parts)!r} would leave {root}; refusing to write there")
    return base.joinpath(*parts)


__all__ = ["GROUP_ID_RE", "SCENE_ID_RE", "SHARD_NAME_RE", "check_group_id", "check_scene_id",
           "check_shard_name", "path_inside", "regular_file_inside", "valid_group_id", "valid_scene_id",
           "valid_shard_name"]
