"""The ``mesh`` scene source: any mesh file, folder of them or glob (``mesh:PATH``), split ``unsplit``
(``sources.UNSPLIT``: the files say nothing about train or test).

Formats: ``.obj`` (+ ``.mtl``), ``.ply``, ``.glb``, ``.gltf`` (``omnibench.scenes.mesh_loader``).
OBJ/PLY use the spec's ``--up`` axis; glTF/GLB are Y-up by their specification.
"""

from __future__ import annotations

import glob
import re
from pathlib import Path

from omnibench.errors import InputError
from omnibench.scenes.base import Scene
from omnibench.scenes.sources import UNSPLIT, MeshFileSource, SceneRef, SpecContext, register_scene_source

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf")
_SAFE_ID = re.compile(r"[^A-Za-z0-9._-]+")


def safe_scene_id(name: str) -> str:
    """A path-safe scene id from a file name: runs of other characters become '_'."""
    sid = _SAFE_ID.sub("_", name).strip("._")
    return sid or "scene"


def _mesh_suffix(f: Path) -> str | None:
    s = f.suffix.lower()
    return s if s in MESH_SUFFIXES else None


def _mesh_files(rest: str, ctx: SpecContext) -> list[Path]:
    item = ctx.item
    if not rest:
        raise InputError(f"scene spec item {item!r}: missing PATH (e.g. 'mesh:room.glb')")
    path = ctx.path(rest)
    if any(ch in rest for ch in "*?["):
        files = [f for f in sorted(Path(p) for p in glob.glob(str(path))) if f.is_file()]
        if not files:
            raise InputError(f"scene spec item {item!r}: no file matches {path}")
        return files
    if path.is_dir():
        files = sorted(f for f in path.iterdir() if f.is_file() and _mesh_suffix(f) is not None)
        if not files:
            raise InputError(f"scene spec item {item!r}: folder {path} holds no mesh file "
                             f"({', '.join(MESH_SUFFIXES)})")
        return files
    if path.is_file():
        return [path]
    raise InputError(f"scene spec item {item!r}: mesh file {path} not found")


@register_scene_source("mesh", syntax="mesh:PATH", help="mesh files: OBJ+MTL, PLY, GLB/glTF (a file, folder or glob)")
class MeshSource(MeshFileSource):
    """One scene per mesh file."""

    licence = "renders of meshes you supplied: their licence is that of those meshes."

    def resolve(self, args: str, ctx: SpecContext) -> list[SceneRef]:
        refs = []
        for f in _mesh_files(args, ctx):
            suffix = _mesh_suffix(f)
            if suffix is None:
                raise InputError(f"mesh file {f}: unknown format {f.suffix or '(no suffix)'!r}; "
                                 f"supported: {', '.join(MESH_SUFFIXES)}")
            if f.name.lower().endswith(".basis.glb"):
                from omnibench.scenes.gltf import basis_error
                raise basis_error(f)
            file_up = "y" if suffix in (".glb", ".gltf") else ctx.up
            stem = f.name[: -len(suffix)]
            refs.append(SceneRef("mesh", safe_scene_id(stem), UNSPLIT, str(f.absolute()), file_up,
                                 {"format": suffix.lstrip(".")}))
        return refs

    def load(self, ref: SceneRef, missing_textures: str = "error") -> Scene:
        """The mesh file as one scene; ``indoor="auto"``: placement probes it for a ceiling."""
        from omnibench.scenes.mesh_loader import load_mesh_file

        meshes = load_mesh_file(ref.source, up=ref.up, missing_textures=missing_textures)
        return Scene(scene_id=ref.scene_id, dataset="mesh", split=ref.split, meshes=meshes,
                     indoor="auto", source=ref.source, meta={"up": ref.up, **dict(ref.meta)})
