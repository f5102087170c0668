"""Stanford 2D-3D-Semantics (2D-3D-S) areas as scenes: the textured ``rgb.obj`` meshes.

Layout (per area, as in the dataset's ``noXYZ`` / ``withXYZ`` downloads)::

    ROOT/area_N/3d/rgb.obj  +  rgb.mtl  +  rgb_textures/*.jpg

Areas: area_1, area_2, area_3, area_4, area_5a, area_5b, area_6. 5a and 5b together are the
paper's area 5, so the seven folders are the paper's "6 large scenes"; each ref records its
``paper_area`` in meta. Frame: already Z-up (Blender), metres: loaded unchanged.

The meshes are large (millions of triangles, hundreds of textures); they go through omnibench's
vectorized OBJ reader (``omnibench.scenes.obj``): one SceneMesh per material, textures decoded
once each, no per-face Python work for triangle-only files. Split: ``test`` (zero-shot use).
"""

from __future__ import annotations

import re
from pathlib import Path

from omnibench.errors import InputError
from omnibench.scenes.base import Scene
from omnibench.scenes.sources import MeshFileSource, SceneRef, SpecContext, register_scene_source

AREAS = ("area_1", "area_2", "area_3", "area_4", "area_5a", "area_5b", "area_6")
SPLIT = "test"


def normalize_area(token: str) -> list[str]:
    """``area_1`` / ``1`` -> [area_1]; ``area_5`` / ``5`` -> [area_5a, area_5b]; ``5a`` -> [area_5a]."""
    t = token.strip().lower()
    if not t.startswith("area_"):
        t = "area_" + t
    if t == "area_5":
        return ["area_5a", "area_5b"]
    if t not in AREAS:
        raise InputError(f"2D-3D-S area {token!r} is unknown; areas are {', '.join(AREAS)} (area_5 = 5a + 5b)")
    return [t]


def paper_area(area: str) -> str:
    return "area_5" if area in ("area_5a", "area_5b") else area


def area_mesh_path(root: Path, area: str) -> Path:
    return root / area / "3d" / "rgb.obj"


def resolve(root: Path, areas: list[str] | None, *, item: str = "") -> list[SceneRef]:
    """SceneRefs for ``s2d3ds:ROOT[:areas]`` (cheap: checks that the files exist)."""
    where = f"scene spec item {item!r}" if item else f"2D-3D-S root {root}"
    if not root.is_dir():
        raise InputError(f"{where}: 2D-3D-S root folder {root} not found")
    names: list[str] = []
    explicit = areas is not None
    for tok in (areas or list(AREAS)):
        for a in normalize_area(tok):
            if a not in names:
                names.append(a)
    present = [a for a in names if area_mesh_path(root, a).is_file()]
    if not present:
        raise InputError(f"{where}: no area mesh found under {root} (expected e.g. "
                         f"{area_mesh_path(root, names[0])}; see scenes/README.md)")
    if not explicit:
        names = present  # 'all areas' = those present; a partial download is fine
    refs = []
    for a in names:
        path = area_mesh_path(root, a)
        # an explicitly requested area that is missing still becomes a ref: it fails at load with
        # a clear message, and the render manifest records it
        refs.append(SceneRef("s2d3ds", f"s2d3ds_{a}", SPLIT, str(path.absolute()), "z",
                             {"area": a, "paper_area": paper_area(a)}))
    return refs


def load_s2d3ds_area(ref, missing_textures: str = "error") -> Scene:
    """Load one area's ``rgb.obj`` (Z-up, metres) with its textures (``missing_textures``: see
    ``omnibench.scenes.obj``)."""
    from omnibench.scenes.mesh_loader import load_mesh_file

    path = Path(ref.source)
    if not path.is_file():
        raise InputError(f"2D-3D-S {ref.meta.get('area', ref.scene_id)}: mesh {path} not found "
                         "(expected ROOT/area_N/3d/rgb.obj with rgb.mtl and rgb_textures/)")
    meshes = load_mesh_file(path, up="z", missing_textures=missing_textures)
    return Scene(scene_id=ref.scene_id, dataset="s2d3ds", split=ref.split, meshes=meshes, indoor=True,
                 source=str(path), meta={"up": "z", **dict(ref.meta)})


_AREA_TOKEN = re.compile(r"^(area_)?(\d)([ab]?)$", re.IGNORECASE)


@register_scene_source("s2d3ds", syntax="s2d3ds:ROOT[:AREAS]",
                       help="Stanford 2D-3D-S areas (ROOT/area_N/3d/rgb.obj); AREAS a comma list, default all")
class S2D3DSSource(MeshFileSource):
    """``s2d3ds:ROOT[:area_1,area_5a,...]``; ``1``, ``5a`` and ``area_5`` (= 5a + 5b) also work."""

    licence = ("renders of Stanford 2D-3D-Semantics areas: derived from 2D-3D-S, so the terms of use under which "
               "you obtained it apply to them.")
    #: the paper's zero-shot test set (Table III): never training data
    test_only = True

    def continues(self, token: str) -> bool:
        """A bare area name after a comma belongs to the preceding ``s2d3ds:`` item's AREAS."""
        return bool(_AREA_TOKEN.match(token))

    def resolve(self, args: str, ctx: SpecContext) -> list[SceneRef]:
        if not args:
            raise InputError(f"scene spec item {ctx.item!r}: missing ROOT (e.g. 's2d3ds:/data/2d3ds:area_1')")
        root, areas = args, None
        head, sep, tail = args.rpartition(":")
        if sep and all(_AREA_TOKEN.match(t.strip()) for t in tail.split(",")):
            root, areas = head, [t.strip() for t in tail.split(",")]
        elif "," in args:
            raise InputError(f"scene spec item {ctx.item!r}: unknown 2D-3D-S area in {args!r}; areas are "
                             "area_1, area_2, area_3, area_4, area_5a, area_5b, area_6 (or area_5)")
        return resolve(ctx.path(root), areas, item=ctx.item)

    def load(self, ref: SceneRef, missing_textures: str = "error") -> Scene:
        return load_s2d3ds_area(ref, missing_textures)

    def paper_data(self, splits: set[str], rig: str) -> str:
        """``s2d3ds-zeroshot`` (the paper's Table III) when rendered with the paper's ``s2d3ds-ring`` rig."""
        return "s2d3ds-zeroshot" if Path(rig).stem == "s2d3ds-ring" else ""
