"""glTF 2.0 / GLB reader (via trimesh) with base-colour textures, and Basis/KTX2 detection.

Frame: returned in the glTF frame (Y-up, metres) with every node transform applied;
``mesh_loader`` turns it Z-up. Grouping: one ``SceneMesh`` per material (primitives sharing a
material are concatenated). Texture coordinates: glTF stores v *down* (origin top-left); trimesh
flips them to v up on load, which is the ``SceneMesh.uv`` convention (checked by the tests
against a GLB written byte by byte). ``baseColorFactor`` multiplies the texture (glTF) — it is
baked into the texture, so a textured SceneMesh shows its texture unchanged; without a texture it
is the base colour. ``COLOR_0`` vertex colours are kept (on primitives without a material).
Not interpreted: ``KHR_texture_transform``, texture sets other than ``TEXCOORD_0``, alpha.

Basis Universal / KTX2 textures (HM3D's ``*.basis.glb``, ``KHR_texture_basisu``) cannot be
decoded here (trimesh skips ``image/ktx2``, PIL cannot read Basis): such files are rejected with
an InputError, never rendered untextured. Texture images are checked before trimesh sees them:
a missing external image file or an image that is not PNG/JPEG/... is an InputError naming it.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from omnibench.errors import InputError
from omnibench.scenes.base import SceneMesh

_BASIS_EXTENSIONS = {"KHR_texture_basisu", "GOOGLE_texture_basis"}
_GLB_MAGIC = b"glTF"


def basis_error(path: Path | str, detail: str = "") -> InputError:
    """The error for a glTF whose textures are Basis Universal / KTX2."""
    return InputError(
        f"mesh file {path}: textures are Basis Universal / KTX2{(' (' + detail + ')') if detail else ''}, "
        "which omnibench cannot decode, and it will not render a scene untextured. For HM3D use the raw "
        "textured GLBs of the hm3d-<split>-glb-v0.2 packages (<id>.glb), not the habitat *.basis.glb; "
        "for another file re-export it with PNG/JPEG textures (e.g. gltf-transform or Blender)")


def read_gltf_json(path: Path) -> tuple[dict, bytes | None]:
    """The JSON document of a .gltf / .glb and, for a GLB, its binary chunk."""
    data = path.read_bytes()
    if data[:4] == _GLB_MAGIC:
        if len(data) < 20:
            raise InputError(f"mesh file {path}: truncated GLB header")
        _, version, length = struct.unpack_from("<4sII", data, 0)
        if version != 2:
            raise InputError(f"mesh file {path}: GLB version {version} (only glTF 2.0 is supported)")
        clen, ctype = struct.unpack_from("<II", data, 12)
        if ctype != 0x4E4F534A:  # 'JSON'
            raise InputError(f"mesh file {path}: GLB does not start with a JSON chunk")
        try:
            doc = json.loads(data[20:20 + clen].decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise InputError(f"mesh file {path}: malformed GLB JSON chunk ({e})") from e
        binary = None
        off = 20 + clen
        if off + 8 <= len(data):
            blen, btype = struct.unpack_from("<II", data, off)
            if btype == 0x004E4942:  # 'BIN\0'
                binary = data[off + 8: off + 8 + blen]
        return doc, binary
    try:
        return json.loads(data.decode("utf-8")), None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"mesh file {path}: neither a GLB nor glTF JSON ({e})") from e


def _image_kind(head: bytes) -> str | None:
    if head[:8] == b"\x89PNG\r\n\x1a\n":
        return "png"
    if head[:3] == b"\xff\xd8\xff":
        return "jpeg"
    if head[:4] == b"RIFF" and head[8:12] == b"WEBP":
        return "webp"
    if head[:12] == b"\xabKTX 20\xbb\r\n\x1a\n":
        return "ktx2"
    if head[:2] == b"sB":
        return "basis"
    return None


def check_gltf_textures(path: Path) -> None:
    """Raise InputError for Basis/KTX2 textures, missing external images or undecodable images."""
    if path.name.lower().endswith(".basis.glb"):
        raise basis_error(path)
    doc, binary = read_gltf_json(path)
    used = set(doc.get("extensionsUsed", [])) | set(doc.get("extensionsRequired", []))
    if used & _BASIS_EXTENSIONS:
        raise basis_error(path, "uses " + ", ".join(sorted(used & _BASIS_EXTENSIONS)))
    views = doc.get("bufferViews", [])
    for i, img in enumerate(doc.get("images", [])):
        mime = str(img.get("mimeType", "")).lower()
        uri = img.get("uri")
        label = f"image {i}" + (f" ({img['name']})" if img.get("name") else "")
        if mime in ("image/ktx2", "image/basis") or (uri or "").lower().endswith((".ktx2", ".basis")):
            raise basis_error(path, f"{label} is {mime or uri}")
        head = b""
        if uri is not None and not uri.startswith("data:"):
            from urllib.parse import unquote
            f = path.parent / unquote(uri)
            if not f.is_file():
                raise InputError(f"texture file {f} not found (image {i} of mesh file {path})")
            with open(f, "rb") as fh:
                head = fh.read(16)
        elif uri is None and "bufferView" in img and binary is not None:
            bv = views[img["bufferView"]]
            off = int(bv.get("byteOffset", 0))
            head = binary[off: off + 16]
        else:
            continue  # data: URIs are decoded by trimesh
        kind = _image_kind(head)
        if kind in ("ktx2", "basis"):
            raise basis_error(path, f"{label} holds {kind} data")
        if kind is None:
            raise InputError(f"mesh file {path}: texture {label} is not a PNG/JPEG/WebP image "
                             f"(mimeType {mime or 'unset'})")


def image_regions(path: Path) -> list[tuple[Path, int, int]]:
    """(file, byte offset, length) of every image of a .glb/.gltf stored in a file: a bufferView of
    the GLB binary chunk or an external ``uri`` file (``data:`` URIs have none)."""
    from urllib.parse import unquote

    data_start = None
    with open(path, "rb") as fh:
        head = fh.read(20)
        if head[:4] == _GLB_MAGIC and len(head) == 20:
            clen = struct.unpack_from("<I", head, 12)[0]
            data_start = 20 + clen + 8                      # JSON chunk, then the BIN chunk's header
            try:
                doc = json.loads(fh.read(clen).decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as e:
                raise InputError(f"mesh file {path}: malformed GLB JSON chunk ({e})") from e
        else:
            doc, _ = read_gltf_json(path)
    views = doc.get("bufferViews", [])
    out = []
    for img in doc.get("images", []):
        uri = img.get("uri")
        if uri is not None and not uri.startswith("data:"):
            f = path.parent / unquote(uri)
            if f.is_file():
                out.append((f, 0, f.stat().st_size))
        elif uri is None and "bufferView" in img and data_start is not None:
            bv = views[img["bufferView"]]
            if int(bv.get("buffer", 0)) == 0 and "uri" not in (doc.get("buffers") or [{}])[0]:
                out.append((path, data_start + int(bv.get("byteOffset", 0)), int(bv["byteLength"])))
    return out


def _lazy_image(tex_img, path: Path, regions, factor) -> "TextureImage | np.ndarray":
    """A TextureImage for the (still undecoded) PIL image trimesh made: read back from the file
    region holding the same bytes when there is one, else from its compressed bytes in memory.
    An image PIL has already decoded is converted now (no source to re-read)."""
    from omnibench.scenes.texture_image import TextureImage

    fp = getattr(tex_img, "fp", None)
    blob = fp.getbuffer() if hasattr(fp, "getbuffer") else None
    label = f"a texture of mesh file {path}"
    if blob is None:
        try:
            arr = np.asarray(tex_img.convert("RGB"), dtype=np.uint8)
        except Exception as e:
            raise InputError(f"mesh file {path}: cannot decode a texture ({type(e).__name__}: {e})") from e
        if factor is not None and np.any(factor < 254.5):
            arr = np.clip(np.rint(arr.astype(np.float32) * (factor / 255.0)), 0, 255).astype(np.uint8)
        return np.ascontiguousarray(arr)
    n = blob.nbytes
    candidates = [r for r in regions or () if r[2] == n]
    for f, off, length in candidates:
        with open(f, "rb") as fh:
            if len(candidates) == 1:   # the only image of this length: its ends must match
                k = min(n, 4096)
                fh.seek(off)
                same = fh.read(k) == blob[:k]
                fh.seek(off + n - k)
                same = same and fh.read(k) == blob[n - k:]
            else:
                fh.seek(off)
                same = fh.read(length) == blob
        if same:
            where = f"image at byte {off} of mesh file {f}" if f == path else f"texture file {f}"
            return TextureImage.from_region(f, off, length, where, factor)
    return TextureImage.from_bytes(blob, label, factor)


def material_texture(material, path: Path, regions=None) -> tuple[object | None, tuple[int, int, int]]:
    """(texture with the base colour factor baked in, or None; base colour). The texture is a
    :class:`~omnibench.scenes.texture_image.TextureImage` decoded on demand (``regions``: see
    :func:`image_regions`), or a uint8 [h, w, 3] array when trimesh had already decoded it."""
    tex_img, factor = None, None
    if material is None:
        return None, (180, 180, 180)
    if hasattr(material, "baseColorTexture"):  # PBRMaterial (glTF)
        tex_img = material.baseColorTexture
        factor = material.baseColorFactor
    else:  # SimpleMaterial (OBJ-style, e.g. a textured PLY)
        tex_img = getattr(material, "image", None)
        factor = getattr(material, "diffuse", None)
    f = np.array([255, 255, 255], np.float64) if factor is None else np.asarray(factor, np.float64)[:3]
    if f.max() <= 1.0 and np.issubdtype(np.asarray(factor if factor is not None else [0]).dtype, np.floating):
        f = f * 255.0
    base = tuple(int(c) for c in np.clip(np.rint(f), 0, 255))
    if tex_img is None:
        return None, base  # type: ignore[return-value]
    return _lazy_image(tex_img, path, regions, f if np.any(f < 254.5) else None), (255, 255, 255)


def load_gltf(path: str | Path) -> list[SceneMesh]:
    """All primitives of a glTF/GLB, node transforms applied, grouped by material (Y-up frame)."""
    import trimesh
    from omnibench.scenes.colors import colors_to_u8

    path = Path(path)
    check_gltf_textures(path)
    try:
        scene = trimesh.load(str(path), force="scene", process=False)
    except Exception as e:
        raise InputError(f"mesh file {path}: cannot read glTF ({type(e).__name__}: {e})") from e
    regions = image_regions(path)
    groups: dict = {}
    order: list = []
    for node in scene.graph.nodes_geometry:
        T, gname = scene.graph[node]
        geom = scene.geometry.get(gname)
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        V = np.asarray(geom.vertices, np.float64)
        T = np.asarray(T, np.float64)
        V = V @ T[:3, :3].T + T[:3, 3]
        F = np.asarray(geom.faces, np.int64)
        if np.linalg.det(T[:3, :3]) < 0:  # a mirroring node transform flips the winding
            F = F[:, ::-1]
        visual = geom.visual
        kind = getattr(visual, "kind", None)
        if isinstance(visual, trimesh.visual.texture.TextureVisuals):
            material = visual.material
            uv = visual.uv
            key = ("mat", id(material))
            if key not in groups:
                tex, base = material_texture(material, path, regions)
                groups[key] = dict(name=getattr(material, "name", None) or f"material{len(order)}",
                                   tex=tex, base=base, parts=[], vc=None)
                order.append(key)
            g = groups[key]
            if g["tex"] is not None and uv is None:
                raise InputError(f"mesh file {path}: mesh {gname!r} has a textured material but no TEXCOORD_0")
            g["parts"].append((V, F, None if g["tex"] is None else np.asarray(uv, np.float64), None))
        else:
            key = ("geom", gname, node)
            vc = None
            if kind == "vertex":
                vc = colors_to_u8(visual.vertex_colors)
            elif kind == "face":
                fc = colors_to_u8(visual.face_colors)
                V, F = V[F.reshape(-1)], np.arange(F.size).reshape(-1, 3)
                vc = np.repeat(fc, 3, axis=0)
            groups[key] = dict(name=str(gname), tex=None, base=(180, 180, 180), parts=[(V, F, None, vc)], vc=vc)
            order.append(key)
    meshes = []
    for key in order:
        g = groups[key]
        parts = g["parts"]
        offs = np.cumsum([0] + [len(p[0]) for p in parts[:-1]])
        V = np.concatenate([p[0] for p in parts])
        F = np.concatenate([p[1] + o for p, o in zip(parts, offs)])
        mesh = SceneMesh(str(g["name"]), V.astype(np.float32), F.astype(np.int32), base_color=g["base"])
        if g["tex"] is not None:
            mesh.uv = np.concatenate([p[2] for p in parts]).astype(np.float32)
            mesh.texture = g["tex"]
        if g["vc"] is not None:
            mesh.vertex_colors = g["vc"]
        meshes.append(mesh)
    names = [m.name for m in meshes]
    if len(set(names)) != len(names):  # keep names unique for listings and exports
        for i, m in enumerate(meshes):
            m.name = f"{m.name}#{i}"
    return meshes
