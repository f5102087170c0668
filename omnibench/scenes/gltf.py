"""glTF 2.0 / GLB reader (via trimesh) with base-colour textures, and Basis/KTX2 detection.

Frame: returned in the glTF frame (Y-up, metres) with every node transform applied;
``mesh_loader`` turns it Z-up. Grouping: one ``SceneMesh`` per material (primitives sharing a
material are concatenated). Texture coordinates: glTF stores v *down* (origin top-left); trimesh
flips them to v up on load, which is the ``SceneMesh.uv`` convention (checked by the tests
against a GLB written byte by byte). ``baseColorFactor`` multiplies the texture (glTF) — it is
baked into the texture, so a textured SceneMesh shows its texture unchanged; without a texture it
is the base colour. ``COLOR_0`` vertex colours are kept (on primitives without a material).
Node hierarchies, one mesh instanced by several nodes, embedded (bufferView / data URI) and external
images, 8/16/32-bit indices and ``NORMAL`` (shading normals, transformed by each node's inverse
transpose) come through trimesh. Before trimesh sees a file, :func:`prepare_gltf` rewrites what
it would get wrong: sparse accessors are densified; ``KHR_texture_transform`` (offset, rotation,
scale, texCoord) on a base-colour texture is baked into a new ``TEXCOORD_0``; a
``KHR_materials_pbrSpecularGlossiness`` material renders its diffuse texture / factor as the base
colour. ``COLOR_0`` (float, normalized uint8 / uint16) is kept on untextured primitives, times the
base colour factor; on textured ones the texture alone shows. Draco
(``KHR_draco_mesh_compression``) and meshopt (``EXT_meshopt_compression``) compressed files are
refused with an InputError naming the extension. Not interpreted: alpha, texture sets other than
the one a base-colour texture names.

Basis Universal / KTX2 textures (HM3D's ``*.basis.glb``, ``KHR_texture_basisu``) cannot be
decoded here (trimesh skips ``image/ktx2``, PIL cannot read Basis): such files are rejected with
an InputError, never rendered untextured. Texture images are checked before trimesh sees them:
a missing external image file or an image that is not PNG/JPEG/... is an InputError naming it.
"""

from __future__ import annotations

import base64
import io
import json
import struct
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from omnibench.errors import InputError
from omnibench.scenes.base import SceneMesh

_BASIS_EXTENSIONS = {"KHR_texture_basisu", "GOOGLE_texture_basis"}
_GLB_MAGIC = b"glTF"
#: Geometry compression extensions omnibench does not decode -> their common name.
COMPRESSION_EXTENSIONS = {"KHR_draco_mesh_compression": "Draco", "EXT_meshopt_compression": "meshopt",
                          "KHR_meshopt_compression": "meshopt"}


def basis_error(path: Path | str, detail: str = "") -> InputError:
    """The error for a glTF whose textures are Basis Universal / KTX2."""
    return InputError(
        f"mesh file {path}: textures are Basis Universal / KTX2{(' (' + detail + ')') if detail else ''}, "
        "which omnibench cannot decode, and it will not render a scene untextured. For HM3D use the raw "
        "textured GLBs of the hm3d-<split>-glb-v0.2 packages (<id>.glb), not the habitat *.basis.glb; "
        "for another file re-export it with PNG/JPEG textures (e.g. gltf-transform or Blender)")


def _glb_json_length(head: bytes, path: Path) -> int:
    """Length of the JSON chunk of a GLB from its first 20 bytes (header + chunk header), checking
    the version and that the JSON chunk comes first."""
    if len(head) < 20:
        raise InputError(f"mesh file {path}: truncated GLB header")
    _, version, _ = struct.unpack_from("<4sII", head, 0)
    if version != 2:
        raise InputError(f"mesh file {path}: GLB version {version} (only glTF 2.0 is supported)")
    clen, ctype = struct.unpack_from("<II", head, 12)
    if ctype != 0x4E4F534A:  # 'JSON'
        raise InputError(f"mesh file {path}: GLB does not start with a JSON chunk")
    return int(clen)


def _json_document(raw: bytes, path: Path, what: str):
    try:
        return json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"mesh file {path}: {what} ({e})") from e


def read_gltf_json(path: Path) -> tuple[dict, bytes | None]:
    """The JSON document of a .gltf / .glb and, for a GLB, its binary chunk."""
    data = path.read_bytes()
    if data[:4] == _GLB_MAGIC:
        clen = _glb_json_length(data[:20], path)
        doc = _json_document(data[20:20 + clen], path, "malformed GLB JSON chunk")
        binary = None
        off = 20 + clen
        if off + 8 <= len(data):
            blen, btype = struct.unpack_from("<II", data, off)
            if btype == 0x004E4942:  # 'BIN\0'
                binary = data[off + 8: off + 8 + blen]
        return doc, binary
    return _json_document(data, path, "neither a GLB nor glTF JSON"), None


def read_gltf_document(path: Path) -> tuple[dict, int | None]:
    """The JSON document of a .gltf / .glb read without the binary data (a GLB's JSON chunk only),
    and for a GLB the file offset where its binary chunk's data starts (None for .gltf)."""
    with open(path, "rb") as fh:
        head = fh.read(20)
        if head[:4] == _GLB_MAGIC:
            clen = _glb_json_length(head, path)
            return _json_document(fh.read(clen), path, "malformed GLB JSON chunk"), 20 + clen + 8
        return _json_document(head + fh.read(), path, "neither a GLB nor glTF JSON"), None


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
    check_compression(path, doc)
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


def check_compression(path: Path, doc: dict) -> None:
    """InputError naming the extension when the file's geometry is Draco / meshopt compressed."""
    used = set(doc.get("extensionsUsed", [])) | set(doc.get("extensionsRequired", []))
    for mesh in doc.get("meshes", []):
        for prim in mesh.get("primitives", []):
            used |= set(prim.get("extensions", {}))
    for bv in doc.get("bufferViews", []):
        used |= set(bv.get("extensions", {}))
    hit = sorted(used & set(COMPRESSION_EXTENSIONS))
    if hit:
        kinds = " and ".join(sorted({COMPRESSION_EXTENSIONS[h] for h in hit}))
        raise InputError(f"mesh file {path}: geometry is {kinds} compressed ({', '.join(hit)}), which "
                         "omnibench does not decode; write it uncompressed first (e.g. gltf-transform "
                         "copy IN OUT, or re-export from Blender without compression)")


_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


class _Buffers:
    """The bytes of each glTF buffer: the GLB binary chunk, a data: URI or an external file."""

    def __init__(self, path: Path, doc: dict, binary: bytes | None):
        self.path, self.doc, self.binary = path, doc, binary
        self._cache: dict[int, bytes] = {}

    def __getitem__(self, i: int) -> bytes:
        if i not in self._cache:
            buf = self.doc.get("buffers", [])[i]
            uri = buf.get("uri")
            if uri is None:
                if self.binary is None:
                    raise InputError(f"mesh file {self.path}: buffer {i} has no uri and there is no GLB binary chunk")
                data = self.binary
            elif uri.startswith("data:"):
                try:
                    data = base64.b64decode(uri.split(",", 1)[1])
                except (IndexError, ValueError) as e:
                    raise InputError(f"mesh file {self.path}: buffer {i} has a malformed data URI ({e})") from None
            else:
                f = self.path.parent / unquote(uri)
                try:
                    data = f.read_bytes()
                except OSError as e:
                    raise InputError(f"buffer file {f} of mesh file {self.path}: cannot read it ({e})") from None
            self._cache[i] = data
        return self._cache[i]


def _strided(buffers: _Buffers, doc: dict, view: int, offset: int, dtype: np.dtype, width: int, count: int,
             path: Path) -> np.ndarray:
    try:
        bv = doc["bufferViews"][view]
        data = buffers[bv["buffer"]]
        start = int(bv.get("byteOffset", 0)) + int(offset)
        stride = int(bv.get("byteStride", 0))
    except (KeyError, IndexError, TypeError, ValueError) as e:
        raise InputError(f"mesh file {path}: malformed buffer view {view!r} ({e!r})") from None
    item = dtype.itemsize * width
    stride = stride or item
    if count < 0 or stride < item:
        raise InputError(f"mesh file {path}: buffer view {view} has a negative count or a stride below its element size")
    need = (count - 1) * stride + item if count else 0
    if start < 0 or start + need > len(data):
        raise InputError(f"mesh file {path}: accessor data runs past buffer view {view}")
    raw = np.frombuffer(data, np.uint8, count=need, offset=start)
    rows = np.lib.stride_tricks.as_strided(raw, (count, item), (stride, 1))
    return np.ascontiguousarray(rows).view(dtype).reshape(count, width)


def read_accessor(path: Path, doc: dict, buffers: _Buffers, index: int) -> np.ndarray:
    """Accessor ``index`` as stored ([count, width], its component type), sparse values applied."""
    try:
        a = doc["accessors"][index]
        dtype = np.dtype(_COMPONENT[a["componentType"]]).newbyteorder("<")
        width = _WIDTH[a["type"]]
        count = int(a["count"])
    except (KeyError, IndexError, TypeError) as e:
        raise InputError(f"mesh file {path}: malformed accessor {index} ({e!r})") from None
    if "bufferView" in a:
        arr = _strided(buffers, doc, a["bufferView"], a.get("byteOffset", 0), dtype, width, count, path).copy()
    else:
        arr = np.zeros((count, width), dtype)
    sp = a.get("sparse")
    if sp:
        try:
            n = int(sp["count"])
            sp["indices"]["bufferView"], sp["values"]["bufferView"], sp["indices"]["componentType"]
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(f"mesh file {path}: malformed sparse accessor {index} ({e!r})") from None
        it = sp["indices"]
        idx = _strided(buffers, doc, it["bufferView"], it.get("byteOffset", 0),
                       np.dtype(_COMPONENT[it["componentType"]]).newbyteorder("<"), 1, n, path)[:, 0]
        vals = sp["values"]
        v = _strided(buffers, doc, vals["bufferView"], vals.get("byteOffset", 0), dtype, width, n, path)
        if n and int(idx.max()) >= count:
            raise InputError(f"mesh file {path}: sparse accessor {index} indexes past its {count} elements")
        arr[idx.astype(np.int64)] = v
    return arr


def _as_float(arr: np.ndarray, normalized: bool) -> np.ndarray:
    if arr.dtype.kind == "f" or not normalized:
        return arr.astype(np.float64)
    info = np.iinfo(arr.dtype)
    return np.maximum(arr.astype(np.float64) / info.max, -1.0)


def _texture_matrix(t: dict) -> np.ndarray:
    """KHR_texture_transform as a 3x3 matrix on glTF uv (v down): translation · rotation · scale."""
    ox, oy = (list(t.get("offset", [0.0, 0.0])) + [0.0, 0.0])[:2]
    sx, sy = (list(t.get("scale", [1.0, 1.0])) + [1.0, 1.0])[:2]
    r = float(t.get("rotation", 0.0))
    c, s = np.cos(r), np.sin(r)
    T = np.array([[1, 0, ox], [0, 1, oy], [0, 0, 1]], np.float64)
    R = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]], np.float64)
    S = np.diag([sx, sy, 1.0])
    return T @ R @ S


def prepare_gltf(path: Path) -> tuple[bytes, str] | None:
    """The file rewritten for trimesh (bytes, ``"glb"`` | ``"gltf"``), or None when it needs no
    change: sparse accessors densified, ``KHR_texture_transform`` baked into ``TEXCOORD_0``,
    spec-gloss diffuse as the base colour, percent-encoded image URIs decoded (see the module
    docstring). New data goes into one
    extra buffer with a data: URI; external buffers and images keep their uris (resolved next to
    ``path``). Raises InputError for Draco / meshopt compression and malformed accessors."""
    doc, binary = read_gltf_json(path)
    check_compression(path, doc)
    buffers = _Buffers(path, doc, binary)
    extra = _ExtraBuffer(doc)
    # every step runs (each edits doc), in this order: the new accessors' indices depend on it
    changed = _decode_image_uris(doc)
    changed |= _spec_gloss_as_base_colour(doc)
    changed |= _densify_sparse(path, doc, buffers, extra)
    changed |= _bake_texture_transforms(path, doc, buffers, extra)
    if not changed:
        return None
    return _encode_gltf(path, doc, binary, bytes(extra.data))


class _ExtraBuffer:
    """The bytes of the one buffer :func:`prepare_gltf` adds, and the accessors that view them."""

    def __init__(self, doc: dict):
        self.doc = doc
        self.data = bytearray()

    def append(self, arr: np.ndarray, component: int, kind: str, normalized: bool = False) -> int:
        """Store ``arr`` (4-byte aligned) in a new buffer view + accessor; returns the accessor index."""
        doc, extra = self.doc, self.data
        while len(extra) % 4:
            extra.append(0)
        doc.setdefault("bufferViews", []).append({"buffer": len(doc.get("buffers", [])), "byteOffset": len(extra),
                                                  "byteLength": arr.nbytes})
        extra.extend(np.ascontiguousarray(arr).tobytes())
        acc = {"bufferView": len(doc["bufferViews"]) - 1, "componentType": component, "count": int(len(arr)),
               "type": kind}
        if normalized:
            acc["normalized"] = True
        if kind != "SCALAR" and component == 5126 and len(arr):
            acc["min"], acc["max"] = arr.min(0).tolist(), arr.max(0).tolist()
        doc["accessors"].append(acc)
        return len(doc["accessors"]) - 1


def _decode_image_uris(doc: dict) -> bool:
    """Percent-decode external image URIs (trimesh would look up "my%20tex.png"); True if any was."""
    changed = False
    for img in doc.get("images", []):
        uri = img.get("uri")
        if uri and not uri.startswith("data:") and unquote(uri) != uri:
            img["uri"] = unquote(uri)
            changed = True
    return changed


def _spec_gloss_as_base_colour(doc: dict) -> bool:
    """A ``KHR_materials_pbrSpecularGlossiness`` material's diffuse texture / factor as its base
    colour; True if any material had one."""
    changed = False
    for mat in doc.get("materials", []):
        sg = mat.get("extensions", {}).pop("KHR_materials_pbrSpecularGlossiness", None)
        if sg is not None:
            pbr = mat.setdefault("pbrMetallicRoughness", {})
            if "diffuseTexture" in sg:
                pbr["baseColorTexture"] = sg["diffuseTexture"]
            if "diffuseFactor" in sg:
                pbr["baseColorFactor"] = sg["diffuseFactor"]
            changed = True
    return changed


def _densify_sparse(path: Path, doc: dict, buffers: _Buffers, extra: _ExtraBuffer) -> bool:
    """Replace every sparse accessor by a dense copy in ``extra`` (same index, min/max and name);
    True if there was one."""
    changed = False
    n_acc = len(doc.get("accessors", []))
    for i in range(n_acc):
        a = doc["accessors"][i]
        if a.get("sparse"):
            arr = read_accessor(path, doc, buffers, i)
            j = extra.append(arr, a["componentType"], a["type"], bool(a.get("normalized")))
            dense = doc["accessors"].pop(j)
            for k in ("min", "max"):
                dense.pop(k, None)
            dense.update({k: a[k] for k in ("min", "max", "name") if k in a})
            doc["accessors"][i] = dense
            changed = True
    return changed


def _bake_texture_transforms(path: Path, doc: dict, buffers: _Buffers, extra: _ExtraBuffer) -> bool:
    """Give each primitive whose base-colour texture has a ``KHR_texture_transform`` or another
    texCoord set a ``TEXCOORD_0`` (glTF uv, v down) with the transform applied, stored in
    ``extra`` once per (source set, material); then drop the transforms and texCoords from the
    materials. True if any primitive was given one."""
    changed = False
    baked: dict[tuple[int, int], int] = {}
    for mesh in doc.get("meshes", []):
        for prim in mesh.get("primitives", []):
            if "material" not in prim:
                continue
            info = doc["materials"][prim["material"]].get("pbrMetallicRoughness", {}).get("baseColorTexture")
            if not info:
                continue
            tt = info.get("extensions", {}).get("KHR_texture_transform")
            tex_coord = int((tt or {}).get("texCoord", info.get("texCoord", 0)))
            if tt is None and tex_coord == 0:
                continue
            src = prim.get("attributes", {}).get(f"TEXCOORD_{tex_coord}")
            if src is None:
                raise InputError(f"mesh file {path}: a base-colour texture uses TEXCOORD_{tex_coord}, "
                                 f"which a primitive of mesh {mesh.get('name', '?')!r} lacks")
            key = (src, prim["material"])
            if key not in baked:
                uv = _as_float(read_accessor(path, doc, buffers, src), bool(doc["accessors"][src].get("normalized")))
                if tt is not None:
                    M = _texture_matrix(tt)
                    uv = uv[:, :2] @ M[:2, :2].T + M[:2, 2]
                baked[key] = extra.append(uv.astype(np.float32), 5126, "VEC2")
            prim["attributes"]["TEXCOORD_0"] = baked[key]
            changed = True
    for mat in doc.get("materials", []):  # every use is baked by the loop above
        info = mat.get("pbrMetallicRoughness", {}).get("baseColorTexture")
        if info:
            info.get("extensions", {}).pop("KHR_texture_transform", None)
            info.pop("texCoord", None)
    return changed


def _encode_gltf(path: Path, doc: dict, binary: bytes | None, extra: bytes) -> tuple[bytes, str]:
    """``doc`` (with ``extra`` as a new data: URI buffer when not empty) written back in the
    file's own container: a .gltf JSON text, or a GLB with the original binary chunk."""
    if extra:
        doc.setdefault("buffers", []).append({"byteLength": len(extra), "uri": "data:application/octet-stream;base64,"
                                              + base64.b64encode(extra).decode("ascii")})
    text = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    if binary is None and not path.read_bytes()[:4] == _GLB_MAGIC:
        return text, "gltf"
    text += b" " * (-len(text) % 4)
    chunks = struct.pack("<II", len(text), 0x4E4F534A) + text
    if binary is not None:
        b = binary + b"\x00" * (-len(binary) % 4)
        chunks += struct.pack("<II", len(b), 0x004E4942) + b
    return struct.pack("<4sII", _GLB_MAGIC, 2, 12 + len(chunks)) + chunks, "glb"


def image_regions(path: Path) -> list[tuple[Path, int, int]]:
    """(file, byte offset, length) of every image of a .glb/.gltf stored in a file: a bufferView of
    the GLB binary chunk or an external ``uri`` file (``data:`` URIs have none)."""
    from urllib.parse import unquote

    doc, data_start = read_gltf_document(path)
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


def _file_normals(geom, T: np.ndarray) -> np.ndarray | None:
    """The primitive's own ``NORMAL`` data (never normals trimesh would compute), in the node's
    frame: n' = (T^-1)^T n, renormalised; None when the file has none."""
    cache = getattr(geom, "_cache", None)
    if cache is None or "vertex_normals" not in cache:
        return None
    n = np.asarray(cache["vertex_normals"], np.float64)
    if n.shape != (len(geom.vertices), 3):
        return None
    try:
        M = np.linalg.inv(T[:3, :3]).T
    except np.linalg.LinAlgError:
        return None
    n = n @ M.T
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)


def load_gltf(path: str | Path) -> list[SceneMesh]:
    """All primitives of a glTF/GLB, node transforms applied, grouped by material (Y-up frame)."""
    path = Path(path)
    scene = _trimesh_scene(path)
    groups, order = _group_primitives(scene, path, image_regions(path))
    meshes = [_group_mesh(groups[key]) for key in order]
    names = [m.name for m in meshes]
    if len(set(names)) != len(names):  # keep names unique for listings and exports
        for i, m in enumerate(meshes):
            m.name = f"{m.name}#{i}"
    return meshes


def _trimesh_scene(path: Path):
    """The file as a ``trimesh.Scene`` (rewritten by :func:`prepare_gltf` first where needed),
    its texture images checked before trimesh reads them."""
    import trimesh

    check_gltf_textures(path)
    prepared = prepare_gltf(path)
    try:
        if prepared is None:
            return trimesh.load(str(path), force="scene", process=False)
        from trimesh.resolvers import FilePathResolver

        return trimesh.load(io.BytesIO(prepared[0]), file_type=prepared[1], force="scene", process=False,
                            resolver=FilePathResolver(str(path)))
    except InputError:
        raise
    except Exception as e:
        raise InputError(f"mesh file {path}: cannot read glTF ({type(e).__name__}: {e})") from e


def _group_primitives(scene, path: Path, regions) -> tuple[dict, list]:
    """Every triangle primitive of every node, in the glTF frame (Y-up, metres, the node's
    transform applied), grouped: textured / plain materials by material, vertex- or face-coloured
    primitives one group each. Returns (groups by key, keys in first-seen order); a group is
    ``dict(name, tex, base, parts, vc)`` with parts ``(V, F, uv or None, colours or None,
    normals or None)``."""
    import trimesh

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
        N = _file_normals(geom, T)
        if np.linalg.det(T[:3, :3]) < 0:  # a mirroring node transform flips the winding
            F = F[:, ::-1]
        visual = geom.visual
        colour = getattr(visual, "vertex_attributes", {}).get("color") if \
            isinstance(visual, trimesh.visual.texture.TextureVisuals) else None
        if isinstance(visual, trimesh.visual.texture.TextureVisuals) and colour is not None and \
                material_texture(visual.material, path)[0] is None and len(colour) == len(V):
            key = ("geom", gname, node)
            groups[key] = _colour0_group(visual.material, colour, gname, path, (V, F, N))
            order.append(key)
        elif isinstance(visual, trimesh.visual.texture.TextureVisuals):
            material, uv = visual.material, visual.uv
            key = ("mat", id(material))
            if key not in groups:
                tex, base = material_texture(material, path, regions)
                groups[key] = dict(name=getattr(material, "name", None) or f"material{len(order)}",
                                   tex=tex, base=base, parts=[], vc=None)
                order.append(key)
            g = groups[key]
            if g["tex"] is not None and uv is None:
                raise InputError(f"mesh file {path}: mesh {gname!r} has a textured material but no TEXCOORD_0")
            g["parts"].append((V, F, None if g["tex"] is None else np.asarray(uv, np.float64), None, N))
        else:
            key = ("geom", gname, node)
            groups[key] = _coloured_group(visual, gname, (V, F, N))
            order.append(key)
    return groups, order


def _colour0_group(material, colour, gname, path: Path, geometry) -> dict:
    """The group of a primitive with ``COLOR_0`` on an untextured material: the vertex colours
    times the base colour factor. ``geometry``: (V, F, N) in the glTF frame."""
    from omnibench.scenes.colors import colors_to_u8

    V, F, N = geometry
    _, base = material_texture(material, path)
    vc = np.clip(np.rint(colors_to_u8(np.asarray(colour)).astype(np.float64) * np.asarray(base) / 255.0),
                 0, 255).astype(np.uint8)
    return dict(name=getattr(material, "name", None) or str(gname), tex=None, base=base,
                parts=[(V, F, None, vc, N)], vc=vc)


def _coloured_group(visual, gname, geometry) -> dict:
    """The group of a primitive without a texture material: its vertex colours, or its face
    colours (each face then gets its own three vertices), or none (grey). ``geometry``: (V, F, N)
    in the glTF frame."""
    from omnibench.scenes.colors import colors_to_u8

    V, F, N = geometry
    kind = getattr(visual, "kind", None)
    vc = None
    if kind == "vertex":
        vc = colors_to_u8(visual.vertex_colors)
    elif kind == "face":
        fc = colors_to_u8(visual.face_colors)
        N = None if N is None else N[F.reshape(-1)]
        V, F = V[F.reshape(-1)], np.arange(F.size).reshape(-1, 3)
        vc = np.repeat(fc, 3, axis=0)
    return dict(name=str(gname), tex=None, base=(180, 180, 180), parts=[(V, F, None, vc, N)], vc=vc)


def _group_mesh(g: dict) -> SceneMesh:
    """One SceneMesh of a group's parts concatenated (glTF frame; shading normals only where every
    part has them)."""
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
    if all(p[4] is not None for p in parts):
        mesh.vertex_normals = np.concatenate([p[4] for p in parts]).astype(np.float32)
    return mesh
