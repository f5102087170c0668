"""The files a mesh file is loaded from (mesh, MTL, textures, glTF buffers and images), without loading it.

Behind ``SceneSource.input_files``, which fingerprints a render's inputs (docs/design.md §4): a
resumed render whose mesh or textures changed must not mix old and new geometry. The lists come
from cheap scans: an OBJ's material files (``omnibench.scenes.obj.obj_material_files``) and the
``map_*``/``bump``/``disp``/``norm`` lines of those MTLs; the ``buffers``/``images`` URIs of a glTF (or
of a GLB's JSON chunk). Files that do not exist are left out (the loader reports them).
"""

from __future__ import annotations

import json
import re
import struct
from pathlib import Path
from urllib.parse import unquote

_MAP = re.compile(r"^\s*(?:map_\w+|bump|disp|norm|decal|refl)\s+(.+?)\s*$", re.I | re.M)


def _obj_files(obj: Path) -> list[Path]:
    from omnibench.scenes.obj import obj_material_files

    files = [obj]
    try:
        mtls = obj_material_files(obj)
    except OSError:
        return files
    for mtl in mtls:
        files += _mtl_files(mtl)
    return files


def _mtl_files(mtl: Path) -> list[Path]:
    files = [mtl]
    try:
        text = mtl.read_text(errors="replace")
    except OSError:
        return files
    for m in _MAP.finditer(text):
        value = m.group(1).replace("\\", "/")
        tex = mtl.parent / value
        if not tex.is_file():  # options precede the file name: "-bm 0.5 bump.png"
            tex = mtl.parent / value.split()[-1]
        if tex.is_file():
            files.append(tex)
    return files


def _gltf_json(path: Path) -> dict | None:
    try:
        if path.suffix.lower() == ".gltf":
            return json.loads(path.read_text())
        with open(path, "rb") as f:
            head = f.read(20)
            if len(head) < 20 or head[:4] != b"glTF":
                return None
            length, kind = struct.unpack("<II", head[12:20])
            if kind != 0x4E4F534A:  # "JSON"
                return None
            return json.loads(f.read(length))
    except (OSError, ValueError, UnicodeDecodeError):
        return None


def _gltf_files(path: Path) -> list[Path]:
    files = [path]
    doc = _gltf_json(path)
    if not isinstance(doc, dict):
        return files
    for key in ("buffers", "images"):
        for item in doc.get(key) or []:
            uri = item.get("uri") if isinstance(item, dict) else None
            if isinstance(uri, str) and uri and not uri.startswith("data:"):
                p = path.parent / unquote(uri)
                if p.is_file():
                    files.append(p)
    return files


def mesh_input_files(path: Path) -> list[Path]:
    """The files mesh file ``path`` is read from (itself first), absolute, in a stable order without
    duplicates; [] when ``path`` is not a file."""
    if not path.is_file():
        return []
    ext = path.suffix.lower()
    if ext == ".obj":
        files = _obj_files(path)
    elif ext in (".gltf", ".glb"):
        files = _gltf_files(path)
    else:
        files = [path]
    seen, out = set(), []
    for f in files:
        key = str(f.absolute())
        if key not in seen:
            seen.add(key)
            out.append(Path(key))
    return out


__all__ = ["mesh_input_files"]
