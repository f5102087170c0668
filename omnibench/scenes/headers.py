"""Header facts of mesh files: triangles, texture sizes and bytes read from a file's headers without
building the scene (``SceneSource.header_facts``, the dry run's input).

``mesh_file_header`` reads GLB/glTF (JSON chunk and image headers), OBJ (a streaming face count,
its MTL files and their textures' headers: ``omnibench.scenes.obj.obj_header``) and PLY (its
header). It fails with an InputError naming the file on what loading would fail on: a missing or
malformed file, Basis/KTX2 or Draco/meshopt glTF, a missing MTL or texture, a texture that is not
an image, a file without triangles. ``procedural_header`` is what a scene with no file is costed
as: the largest demo room (building one takes about a second, so none is built).
"""

from __future__ import annotations

import math
from pathlib import Path

from omnibench.errors import InputError
from omnibench.scenes.base import HeaderFacts

#: the demo rooms, measured (benchmarks/RESULTS.md "Dry-run estimates"): 6.7k triangles and 3.9 MB of
#: texels on average; the maxima are used because a render worker's peak is its largest scene
PROCEDURAL_TRIANGLES = 11_000
PROCEDURAL_TEXEL_BYTES = 4_915_200


def procedural_header() -> HeaderFacts:
    """The costs a procedural scene is estimated at (``estimated=True``, no file)."""
    side = int(math.sqrt(PROCEDURAL_TEXEL_BYTES / 3))
    return HeaderFacts(PROCEDURAL_TRIANGLES, [(side, side)], 0, estimated=True)


def mesh_file_header(path: Path, scene_id: str) -> HeaderFacts:
    """The header facts of mesh file ``path`` (scene ``scene_id``, for the message when it is missing)."""
    from omnibench.scenes.obj import obj_header

    if not path.is_file():
        raise InputError(f"mesh file {path}: not found (scene {scene_id})")
    suffix = path.suffix.lower()
    try:
        if suffix in (".glb", ".gltf"):
            return gltf_header(path)
        if suffix == ".obj":
            return obj_header(path)
        if suffix == ".ply":
            return ply_header(path)
    except OSError as e:
        raise InputError(f"mesh file {path}: cannot read it ({e})") from e
    raise InputError(f"mesh file {path}: unknown format {suffix or '(no suffix)'!r}")


def gltf_header(path: Path) -> HeaderFacts:
    """Triangles (instanced by the node tree) and image sizes of a GLB/glTF from its JSON and image
    headers; refuses what the loader refuses (Basis/KTX2 textures, Draco/meshopt compression)."""
    from urllib.parse import unquote

    from omnibench.scenes.gltf import _BASIS_EXTENSIONS, _image_kind, basis_error, check_compression, \
        read_gltf_document
    from omnibench.scenes.texture_image import TextureImage

    if path.name.lower().endswith(".basis.glb"):
        raise basis_error(path)
    doc, data_start = read_gltf_document(path)
    if not isinstance(doc, dict):
        raise InputError(f"mesh file {path}: glTF JSON is not an object")
    used = set(doc.get("extensionsUsed", [])) | set(doc.get("extensionsRequired", []))
    if used & _BASIS_EXTENSIONS:
        raise basis_error(path, "uses " + ", ".join(sorted(used & _BASIS_EXTENSIONS)))
    check_compression(path, doc)   # the loader's own refusal, so the dry run fails as the render would
    accessors, views = doc.get("accessors", []), doc.get("bufferViews", [])
    try:
        instances: dict[int, int] = {}
        for node in doc.get("nodes", []):
            if "mesh" in node:
                instances[int(node["mesh"])] = instances.get(int(node["mesh"]), 0) + 1
        triangles = 0
        for mi_, mesh in enumerate(doc.get("meshes", [])):
            for prim in mesh.get("primitives", []):
                mode = int(prim.get("mode", 4))
                acc = prim.get("indices", prim.get("attributes", {}).get("POSITION"))
                n = int(accessors[acc]["count"]) if acc is not None else 0
                per = n // 3 if mode == 4 else max(0, n - 2) if mode in (5, 6) else 0
                triangles += per * instances.get(mi_, 0)
    except (KeyError, IndexError, TypeError, ValueError) as e:
        raise InputError(f"mesh file {path}: malformed glTF meshes/accessors ({type(e).__name__}: {e})") from e
    if triangles == 0:
        raise InputError(f"mesh file {path}: empty mesh (no triangles)")
    sizes = []
    for i, img in enumerate(doc.get("images", [])):
        label = f"image {i} of mesh file {path}"
        mime = str(img.get("mimeType", "")).lower()
        uri = img.get("uri")
        if mime in ("image/ktx2", "image/basis") or (uri or "").lower().endswith((".ktx2", ".basis")):
            raise basis_error(path, f"image {i} is {mime or uri}")
        if uri is not None and not uri.startswith("data:"):
            f = path.parent / unquote(uri)
            if not f.is_file():
                raise InputError(f"texture file {f} not found (image {i} of mesh file {path})")
            tex = TextureImage.from_file(f)
        elif uri is None and "bufferView" in img and data_start is not None:
            bv = views[img["bufferView"]]
            off, length = data_start + int(bv.get("byteOffset", 0)), int(bv["byteLength"])
            with open(path, "rb") as fh:
                fh.seek(off)
                kind = _image_kind(fh.read(16))
            if kind in ("ktx2", "basis"):
                raise basis_error(path, f"image {i} holds {kind} data")
            if kind is None:
                raise InputError(f"mesh file {path}: texture image {i} is not a PNG/JPEG/WebP image "
                                 f"(mimeType {mime or 'unset'})")
            tex = TextureImage.from_region(path, off, length, label)
        else:
            continue   # data: URIs are decoded at load; not counted
        sizes.append(tex.size)
    return HeaderFacts(triangles, sizes, path.stat().st_size)


def ply_header(path: Path) -> HeaderFacts:
    """Face count and ``TextureFile`` image sizes of a PLY from its header."""
    from omnibench.scenes.texture_image import TextureImage

    faces, sizes = None, []
    with open(path, "rb") as fh:
        if fh.readline().strip() != b"ply":
            raise InputError(f"mesh file {path}: not a PLY file (no 'ply' magic)")
        for _ in range(10_000):
            line = fh.readline()
            if not line:
                break
            words = line.split()
            if words[:1] == [b"end_header"]:
                break
            if words[:2] == [b"element", b"face"] and len(words) > 2:
                faces = int(words[2])
            if words[:2] == [b"comment", b"TextureFile"] and len(words) > 2:
                f = path.parent / b" ".join(words[2:]).decode("utf-8", "replace")
                if not f.is_file():
                    raise InputError(f"texture file {f} not found (TextureFile of mesh file {path})")
                sizes.append(TextureImage.from_file(f).size)
        else:
            raise InputError(f"mesh file {path}: PLY header has no end_header")
    if not faces:
        raise InputError(f"mesh file {path}: empty mesh (no faces; a point cloud is not a mesh)")
    return HeaderFacts(faces, sizes, path.stat().st_size)
