"""Scene specs: the strings every command accepts for ``--scenes``, parsed into ``SceneRef``s.

Grammar (items separated by commas; whitespace around items is ignored)::

    demo                      all 1100 built-in procedural scenes (train + test)
    demo:train | demo:test    the fixed splits: train = indices 0..999, test = 1000..1099
    demo:all                  same as ``demo``
    demo:N | demo:A-B         one index / an inclusive index range; each scene keeps the split
                              its index belongs to
    mesh:PATH                 one mesh file (.obj + .mtl, .ply, .glb, .gltf), a folder of them
                              (not recursive) or a glob pattern; split ``all``
    hm3d:ROOT[:SPLIT]         HM3D v0.2 raw textured GLBs, ROOT/<split>/<NNNNN-id>/<id>.glb;
                              SPLIT in train | val | test | minival; without SPLIT: train + val.
                              HM3D v0.2's test GLBs are withheld, so ``test`` reads ``val`` (and is
                              labelled ``test``): the val scenes serve as the test split.
    s2d3ds:ROOT[:AREAS]       Stanford 2D-3D-S ROOT/area_N/3d/rgb.obj; AREAS is a comma list of
                              area_1, area_2, area_3, area_4, area_5a, area_5b, area_6 (``1``,
                              ``5a`` also work; ``area_5`` = 5a + 5b); default all seven; split ``test``
    @FILE                     specs read from FILE, one per line (``#`` starts a comment);
                              relative mesh/ROOT paths are relative to FILE's folder

Parsing is cheap: it checks paths and lists folders but never loads a mesh, so ``render
--dry-run`` can plan a paper-scale job instantly. ``SceneRef.load()`` does the loading.
"""

from __future__ import annotations

import glob
import os
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping

from omnibench.errors import InputError
from omnibench.scenes.base import Scene

DATASETS = ("demo", "mesh", "hm3d", "s2d3ds")
UP_AXES = ("z", "y")
MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf")


@dataclass(frozen=True)
class SceneRef:
    """A scene to load, as resolved from a spec (no geometry loaded yet).

    dataset: ``demo`` | ``mesh`` | ``hm3d`` | ``s2d3ds``.
    scene_id: stable, path-safe id, unique within one parsed spec (group ids are
        ``<scene_id>/<index>``); e.g. ``demo_0003``, ``00800-TEEsavR23oF``, ``s2d3ds_area_1``.
    split: the split its groups carry (docs/design.md §7): ``train`` / ``test`` for demo (by index),
        ``all`` for mesh, ``train`` / ``val`` / ``test`` / ``minival`` for HM3D, ``test`` for 2D-3D-S.
    source: what is loaded: ``demo:<index>`` or the absolute path of the mesh file.
    up: the source's up axis (``z`` or ``y``) for OBJ/PLY files given with ``mesh:``; glTF/GLB
        (and so HM3D) are Y-up by the glTF specification and always converted to Z-up.
    meta: JSON-able extra facts for manifests (e.g. ``{"index": 3}``, the HM3D split folder read
        and why, the 2D-3D-S paper area).
    """

    dataset: str
    scene_id: str
    split: str
    source: str
    up: str = "z"
    meta: Mapping[str, Any] = field(default_factory=dict, compare=False, hash=False)

    def load(self, missing_textures: str = "error") -> Scene:
        """Load the scene (world frame: metres, +Z up); ``missing_textures`` see :func:`load_scene`."""
        return load_scene(self, missing_textures=missing_textures)

    def to_dict(self) -> dict:
        """JSON-able description (for manifests and ``scenes list --json``)."""
        d = asdict(self)
        d["meta"] = dict(self.meta)
        return d


# ----------------------------------------------------------------------------------------------
# Parsing
# ----------------------------------------------------------------------------------------------

_AREA_TOKEN = re.compile(r"^(area_)?(\d)([ab]?)$", re.IGNORECASE)


def _split_items(spec: str) -> list[str]:
    """Split a comma list into items; bare area names continue the preceding ``s2d3ds:`` item."""
    items: list[str] = []
    for raw in spec.split(","):
        tok = raw.strip()
        if not tok:
            raise InputError(f"scene spec {spec!r}: empty item between commas")
        if items and items[-1].startswith("s2d3ds:") and _AREA_TOKEN.match(tok):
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

    Raises InputError with the offending item for an unknown dataset, a bad index or split, a
    missing path, or two different sources with the same scene id. Identical repeats are dropped.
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
    name, _, rest = item.partition(":")
    name = name.lower()
    if name == "demo":
        return _parse_demo(rest, item)
    if name == "mesh":
        return _parse_mesh(rest, item, up, base)
    if name == "hm3d":
        from omnibench.scenes import hm3d
        root, split = _root_and_tail(rest, item, hm3d.SPLITS)
        return hm3d.resolve(_resolve_path(root, base), split, strict=strict, item=item)
    if name == "s2d3ds":
        from omnibench.scenes import s2d3ds
        root, areas = _root_and_areas(rest, item)
        return s2d3ds.resolve(_resolve_path(root, base), areas, item=item)
    raise InputError(f"scene spec item {item!r}: unknown source {name!r}; expected one of "
                     "demo, demo:train, demo:test, demo:N, mesh:PATH, hm3d:ROOT[:split], "
                     "s2d3ds:ROOT[:area_1,...] or @FILE")


def _parse_file(path_str: str, up: str, strict: bool, base: Path, stack: tuple[str, ...]) -> list[SceneRef]:
    if not path_str:
        raise InputError("scene spec '@': missing file name after '@'")
    path = _resolve_path(path_str, base)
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


def _resolve_path(p: str, base: Path) -> Path:
    if not p:
        raise InputError("scene spec: missing path")
    path = Path(os.path.expanduser(p))
    return path if path.is_absolute() else (base / path)


def _root_and_tail(rest: str, item: str, tails: tuple[str, ...]) -> tuple[str, str | None]:
    if not rest:
        raise InputError(f"scene spec item {item!r}: missing ROOT (e.g. 'hm3d:/data/hm3d:val')")
    head, sep, tail = rest.rpartition(":")
    if sep and tail.lower() in tails:
        return head, tail.lower()
    return rest, None


def _root_and_areas(rest: str, item: str) -> tuple[str, list[str] | None]:
    if not rest:
        raise InputError(f"scene spec item {item!r}: missing ROOT (e.g. 's2d3ds:/data/2d3ds:area_1')")
    head, sep, tail = rest.rpartition(":")
    if sep and all(_AREA_TOKEN.match(t.strip()) for t in tail.split(",")):
        return head, [t.strip() for t in tail.split(",")]
    if "," in rest:
        raise InputError(f"scene spec item {item!r}: unknown 2D-3D-S area in {rest!r}; areas are "
                         "area_1, area_2, area_3, area_4, area_5a, area_5b, area_6 (or area_5)")
    return rest, None


def _parse_demo(rest: str, item: str) -> list[SceneRef]:
    from omnibench.scenes.procedural import DEMO_NUM_SCENES, DEMO_SPLITS, demo_scene_id, demo_split_of

    rest = rest.strip().lower()
    if rest in ("", "all"):
        indices = range(DEMO_NUM_SCENES)
    elif rest in DEMO_SPLITS:
        indices = DEMO_SPLITS[rest]
    elif re.fullmatch(r"\d+", rest):
        indices = [int(rest)]
    elif m := re.fullmatch(r"(\d+)-(\d+)", rest):
        a, b = int(m.group(1)), int(m.group(2))
        if b < a:
            raise InputError(f"scene spec item {item!r}: empty index range {a}-{b}")
        indices = range(a, b + 1)
    else:
        raise InputError(f"scene spec item {item!r}: expected demo, demo:train, demo:test, "
                         f"demo:N or demo:A-B (indices 0..{DEMO_NUM_SCENES - 1})")
    refs = []
    for i in indices:
        try:
            split = demo_split_of(i)
        except InputError as e:
            raise InputError(f"scene spec item {item!r}: {e}") from None
        refs.append(SceneRef("demo", demo_scene_id(i), split, f"demo:{i}", "z", {"index": i}))
    return refs


_SAFE_ID = re.compile(r"[^A-Za-z0-9._-]+")


def safe_scene_id(name: str) -> str:
    """A path-safe scene id from a file name: runs of other characters become '_'."""
    sid = _SAFE_ID.sub("_", name).strip("._")
    return sid or "scene"


def _parse_mesh(rest: str, item: str, up: str, base: Path) -> list[SceneRef]:
    if not rest:
        raise InputError(f"scene spec item {item!r}: missing PATH (e.g. 'mesh:room.glb')")
    path = _resolve_path(rest, base)
    if any(ch in rest for ch in "*?["):
        files = sorted(Path(p) for p in glob.glob(str(path)))
        files = [f for f in files if f.is_file()]
        if not files:
            raise InputError(f"scene spec item {item!r}: no file matches {path}")
    elif path.is_dir():
        files = sorted(f for f in path.iterdir() if f.is_file() and _mesh_suffix(f) is not None)
        if not files:
            raise InputError(f"scene spec item {item!r}: folder {path} holds no mesh file "
                             f"({', '.join(MESH_SUFFIXES)})")
    elif path.is_file():
        files = [path]
    else:
        raise InputError(f"scene spec item {item!r}: mesh file {path} not found")
    refs = []
    for f in files:
        suffix = _mesh_suffix(f)
        if suffix is None:
            raise InputError(f"mesh file {f}: unknown format {f.suffix or '(no suffix)'!r}; "
                             f"supported: {', '.join(MESH_SUFFIXES)}")
        if f.name.lower().endswith(".basis.glb"):
            from omnibench.scenes.gltf import basis_error
            raise basis_error(f)
        file_up = "y" if suffix in (".glb", ".gltf") else up
        stem = f.name[: -len(suffix)]
        refs.append(SceneRef("mesh", safe_scene_id(stem), "all", str(f.absolute()), file_up,
                             {"format": suffix.lstrip(".")}))
    return refs


def _mesh_suffix(f: Path) -> str | None:
    s = f.suffix.lower()
    return s if s in MESH_SUFFIXES else None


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


# ----------------------------------------------------------------------------------------------
# Loading
# ----------------------------------------------------------------------------------------------

def load_scene(ref: SceneRef | str, up: str = "z", missing_textures: str = "error") -> Scene:
    """Load one scene: a SceneRef, or a spec string that resolves to exactly one scene.

    missing_textures: ``"error"`` or ``"grey"`` for OBJ files of ``mesh:`` scenes (a missing MTL or
    texture renders the material's Kd colour; ``omnibench.scenes.obj``).

    The result is in the omnibench world frame (metres, +Z up), meshes grouped by material,
    validated (finite vertices, face indices in range, textures decoded). Raises InputError
    naming the file for a broken or unsupported input.
    """
    if isinstance(ref, str):
        refs = parse_scene_spec(ref, up=up)
        if len(refs) != 1:
            raise InputError(f"scene spec {ref!r} names {len(refs)} scenes; load_scene needs one")
        ref = refs[0]
    if ref.dataset == "demo":
        from omnibench.scenes.procedural import generate_demo_scene
        scene = generate_demo_scene(int(ref.meta.get("index", ref.source.split(":")[-1])), ref.split)
    elif ref.dataset == "mesh":
        from omnibench.scenes.mesh_loader import load_mesh_file
        meshes = load_mesh_file(ref.source, up=ref.up, missing_textures=missing_textures)
        scene = Scene(scene_id=ref.scene_id, dataset="mesh", split=ref.split, meshes=meshes,
                      indoor="auto", source=ref.source, meta={"up": ref.up, **dict(ref.meta)})
    elif ref.dataset == "hm3d":
        from omnibench.scenes.hm3d import load_hm3d_scene
        scene = load_hm3d_scene(ref)
    elif ref.dataset == "s2d3ds":
        from omnibench.scenes.s2d3ds import load_s2d3ds_area
        scene = load_s2d3ds_area(ref)
    else:
        raise InputError(f"scene {ref.scene_id}: unknown dataset {ref.dataset!r}")
    return scene
