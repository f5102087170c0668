"""Scene specs: the strings every command accepts for ``--scenes``, parsed into ``SceneRef``s.

The parser knows only the grammar; what a ``NAME:ARGS`` item means is up to the scene source
registered as NAME (``omnibench.scenes.sources``; docs/extending.md adds one)::

    ITEM[,ITEM...]            items separated by commas; whitespace around items is ignored
    NAME[:ARGS]               the scene source NAME resolves ARGS (everything after the first ':')
    @FILE                     specs read from FILE, one per line (``#`` starts a comment);
                              relative paths in it are relative to FILE's folder

A bare comma item that the preceding item's source claims (its ``continues(token)``) is appended
to that item's ARGS (``s2d3ds:ROOT:area_1,area_5``). The built-in sources::

    demo                      all 1100 built-in procedural scenes (train + test)
    demo:train | demo:test    the fixed splits: train = indices 0..999, test = 1000..1099
    demo:all                  same as ``demo``
    demo:N | demo:A-B         one index / an inclusive index range; each scene keeps the split
                              its index belongs to
    mesh:PATH                 one mesh file (.obj + .mtl, .ply, .glb, .gltf), a folder of them
                              (not recursive) or a glob pattern; split ``unsplit``
    hm3d:ROOT[:SPLIT]         HM3D v0.2 raw textured GLBs, ROOT/<split>/<NNNNN-id>/<id>.glb;
                              SPLIT in train | val | test | minival; without SPLIT: train + val.
                              HM3D v0.2's test GLBs are withheld, so ``test`` reads ``val`` (and is
                              labelled ``test``): the val scenes serve as the test split.
    s2d3ds:ROOT[:AREAS]       Stanford 2D-3D-S ROOT/area_N/3d/rgb.obj; AREAS is a comma list of
                              area_1, area_2, area_3, area_4, area_5a, area_5b, area_6 (``1``,
                              ``5a`` also work; ``area_5`` = 5a + 5b); default all seven; split ``test``

Parsing is cheap: it checks paths and lists folders but never loads a mesh, so ``render
--dry-run`` can plan a paper-scale job instantly. ``SceneRef.load()`` does the loading.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from omnibench.errors import InputError, OmnibenchError
from omnibench.scenes.base import Scene
from omnibench.scenes.mesh_source import MESH_SUFFIXES, safe_scene_id  # noqa: F401 (public names of this module)
from omnibench.scenes.sources import (UP_AXES, SceneRef, SpecContext, available_scene_sources, check_split_name,
                                      scene_source, source_syntax)

__all__ = ["MESH_SUFFIXES", "UP_AXES", "SceneRef", "load_scene", "parse_scene_spec", "safe_scene_id"]


def _source_of(item: str):
    """The registered source an item names, or None (``@FILE`` and unknown names)."""
    if item.startswith("@"):
        return None
    name = item.partition(":")[0].lower()
    return scene_source(name) if name in available_scene_sources() else None


def _split_items(spec: str) -> list[str]:
    """Split a comma list into items; a bare item the preceding item's source claims continues it."""
    items: list[str] = []
    for raw in spec.split(","):
        tok = raw.strip()
        if not tok:
            raise InputError(f"scene spec {spec!r}: empty item between commas")
        prev = _source_of(items[-1]) if items else None
        if prev is not None and ":" in items[-1] and prev.continues(tok):
            items[-1] = items[-1] + "," + tok
        else:
            items.append(tok)
    return items


def parse_scene_spec(spec: str, up: str = "z", *, strict: bool = False,
                     base_dir: str | os.PathLike | None = None) -> list[SceneRef]:
    """Parse a scene spec (grammar in this module's docstring) into SceneRefs, in spec order.

    up: source up axis (``z`` default, or ``y``) applied to OBJ/PLY files of ``mesh:`` items;
        Y-up sources are turned Z-up by (x, y, z) -> (x, -z, y) (``poses.R_ZUP_FROM_YUP``).
    strict: for HM3D with a scene list in ``scenes/hm3d/``, raise when listed scenes are missing
        under ROOT (otherwise the refs found are returned and ``hm3d.check_split`` reports the gap).
    base_dir: folder that relative paths are resolved against (default: the working directory).

    Raises InputError with the offending item for an unknown source, a bad index or split, a
    ref whose split label ``check_split_name`` refuses (a plugin's ``all``), a missing path, or
    two different sources with the same scene id. Identical repeats are dropped.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise InputError("scene spec is empty: use e.g. 'demo:train', 'mesh:room.glb', "
                         "'hm3d:ROOT:val', 's2d3ds:ROOT:area_1' or '@scenes.txt'")
    up = (up or "z").lower()
    if up not in UP_AXES:
        raise InputError(f"--up {up!r}: the source up axis must be 'z' or 'y'")
    base = Path(base_dir) if base_dir is not None else Path.cwd()
    refs: list[SceneRef] = []
    for item in _split_items(spec.strip()):
        refs.extend(_parse_item(item, up, strict, base, stack=()))
    return _dedupe(refs)


def _parse_item(item: str, up: str, strict: bool, base: Path, stack: tuple[str, ...]) -> list[SceneRef]:
    if item.startswith("@"):
        return _parse_file(item[1:], up, strict, base, stack)
    name, _, args = item.partition(":")
    name = name.lower()
    if name not in available_scene_sources():
        raise InputError(f"scene spec item {item!r}: unknown source {name!r}; expected one of "
                         f"{source_syntax()} or @FILE")
    refs = scene_source(name).resolve(args, SpecContext(item=item, up=up, strict=strict, base=base))
    for r in refs:
        if r.dataset != name:
            raise InputError(f"scene spec item {item!r}: source {name!r} returned a ref of {r.dataset!r}")
        check_split_name(r.split, f"scene spec item {item!r}: source {name!r}, scene {r.scene_id!r}")
    return list(refs)


def _parse_file(path_str: str, up: str, strict: bool, base: Path, stack: tuple[str, ...]) -> list[SceneRef]:
    if not path_str:
        raise InputError("scene spec '@': missing file name after '@'")
    path = SpecContext("@" + path_str, base=base).path(path_str)
    key = str(path.resolve()) if path.exists() else str(path)
    if key in stack:
        raise InputError(f"scene list {path}: includes itself (via {' -> '.join(stack)})")
    if not path.is_file():
        raise InputError(f"scene list {path}: file not found")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"scene list {path}: cannot read it ({e})") from e
    refs: list[SceneRef] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        line = re.sub(r"(^|\s)#.*$", "", line).strip()
        if not line:
            continue
        try:
            for item in _split_items(line):
                refs.extend(_parse_item(item, up, strict, path.parent, stack + (key,)))
        except InputError as e:
            raise InputError(f"scene list {path}, line {lineno}: {e}") from e
    if not refs:
        raise InputError(f"scene list {path}: no scene specs in it")
    return refs


def _dedupe(refs: list[SceneRef]) -> list[SceneRef]:
    seen: dict[str, SceneRef] = {}
    out = []
    for r in refs:
        prev = seen.get(r.scene_id)
        if prev is None:
            seen[r.scene_id] = r
            out.append(r)
        elif (prev.dataset, prev.source, prev.split, prev.up) != (r.dataset, r.source, r.split, r.up):
            raise InputError(f"scene id {r.scene_id!r} is used by two different scenes: "
                             f"{prev.dataset}:{prev.source} ({prev.split}) and {r.dataset}:{r.source} "
                             f"({r.split}); rename one of the files or list only one")
    return out


def load_scene(ref: SceneRef | str, up: str = "z", missing_textures: str = "error") -> Scene:
    """Load one scene: a SceneRef, or a spec string that resolves to exactly one scene.

    missing_textures: ``"error"`` or ``"grey"`` (OBJ: a missing MTL / texture renders the
    material's Kd colour; ``omnibench.scenes.obj``).

    The result is in the omnibench world frame (metres, +Z up), meshes grouped by material,
    validated (finite vertices, face indices in range, textures decoded). Raises InputError
    naming the file for a broken or unsupported input.
    """
    if isinstance(ref, str):
        refs = parse_scene_spec(ref, up=up)
        if len(refs) != 1:
            raise InputError(f"scene spec {ref!r} names {len(refs)} scenes; load_scene needs one")
        ref = refs[0]
    try:
        source = scene_source(ref.dataset)
    except OmnibenchError as e:
        raise InputError(f"scene {ref.scene_id}: {e}") from None
    from omnibench.scenes.sources import load_with_options

    return load_with_options(source, ref, missing_textures)
