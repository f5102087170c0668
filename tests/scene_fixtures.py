"""Helpers for the scene tests: an independent numpy ray caster and writers of small mesh files
(OBJ+MTL with PNG/JPG textures, GLB written byte by byte from the glTF 2.0 spec, ASCII PLY) in the
layouts of the real sources (HM3D v0.2 raw GLBs, Stanford 2D-3D-S areas)."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
from PIL import Image


# ----------------------------------------------------------------------------------------------
# Ray casting (Moller-Trumbore, vectorized over rays x triangles in chunks)
# ----------------------------------------------------------------------------------------------

def scene_triangles(scene) -> np.ndarray:
    """[M, 3, 3] float64 world-frame triangles of all meshes of a Scene."""
    return np.concatenate([m.vertices[m.faces].astype(np.float64) for m in scene.meshes])


def cast_rays(tris: np.ndarray, origins: np.ndarray, dirs: np.ndarray, chunk: int = 64):
    """First hits of rays (origins [R, 3], unit dirs [R, 3]) on triangles [M, 3, 3].

    Returns (t [R] range to the first hit, inf if none; tri [R] index of the hit triangle, -1)."""
    v0 = tris[:, 0]
    e1 = tris[:, 1] - v0
    e2 = tris[:, 2] - v0
    R = len(origins)
    t_best = np.full(R, np.inf)
    i_best = np.full(R, -1)
    for a in range(0, R, chunk):
        o = origins[a:a + chunk, None, :]
        d = dirs[a:a + chunk, None, :]
        p = np.cross(d, e2[None])
        det = np.einsum("rmk,mk->rm", p, e1)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = o - v0[None]
        u = np.einsum("rmk,rmk->rm", s, p) * inv
        q = np.cross(s, e1[None])
        v = np.einsum("rmk,rmk->rm", np.broadcast_to(d, q.shape), q) * inv
        t = np.einsum("rmk,mk->rm", q, e2) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
        t = np.where(hit, t, np.inf)
        j = np.argmin(t, axis=1)
        t_best[a:a + chunk] = t[np.arange(len(j)), j]
        i_best[a:a + chunk] = np.where(np.isfinite(t_best[a:a + chunk]), j, -1)
    return t_best, i_best


def sphere_directions(n: int, seed: int = 0) -> np.ndarray:
    """n unit directions spread over the sphere (Fibonacci lattice with a seeded rotation)."""
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = np.pi * (1 + 5 ** 0.5) * k + np.random.default_rng(seed).uniform(0, 2 * np.pi)
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], -1)


# ----------------------------------------------------------------------------------------------
# Images
# ----------------------------------------------------------------------------------------------

def quadrant_texture(colors, size: int = 8) -> np.ndarray:
    """[size, size, 3] uint8 image whose quadrants are colors = (top-left, top-right,
    bottom-left, bottom-right) — asymmetric, so flips and mirrors are caught."""
    tl, tr, bl, br = (np.asarray(c, np.uint8) for c in colors)
    img = np.zeros((size, size, 3), np.uint8)
    h = size // 2
    img[:h, :h], img[:h, h:], img[h:, :h], img[h:, h:] = tl, tr, bl, br
    return img


def write_image(path: Path, img: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img).save(path, quality=100) if path.suffix.lower() in (".jpg", ".jpeg") \
        else Image.fromarray(img).save(path)
    return path


# ----------------------------------------------------------------------------------------------
# OBJ + MTL
# ----------------------------------------------------------------------------------------------

def write_two_material_obj(folder: Path, name: str = "two", tex_dir: str = "textures",
                           tex_ext: str = ".png", tex_a: np.ndarray | None = None,
                           tex_b: np.ndarray | None = None, write_textures: bool = True) -> dict:
    """Two unit quads, each with its own textured material, written as OBJ + MTL + images.

    Quad A lies in the plane z = 0 over [0, 1] x [0, 1]; quad B in the plane x = 2 over
    y, z in [0, 1]. Both use uv (0,0)..(1,1) at their (min, min)..(max, max) corners, in OBJ's
    v-up convention. Quad A is written as one quad face (split by the loader), quad B as two
    triangles with v/vt/vn corners. Returns paths and the expected data."""
    folder.mkdir(parents=True, exist_ok=True)
    tex_a = quadrant_texture([(255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0)]) if tex_a is None else tex_a
    tex_b = quadrant_texture([(0, 255, 255), (255, 0, 255), (255, 255, 255), (0, 0, 0)]) if tex_b is None else tex_b
    ta = folder / tex_dir / f"a{tex_ext}"
    tb = folder / tex_dir / f"b{tex_ext}"
    if write_textures:
        write_image(ta, tex_a)
        write_image(tb, tex_b)
    (folder / f"{name}.mtl").write_text(
        "# two materials\n"
        "newmtl mat_a\nKd 0.8 0.8 0.8\nmap_Kd " + f"{tex_dir}/a{tex_ext}\n\n"
        "newmtl mat_b\nKd 1 1 1\nmap_Kd -s 1 1 1 " + f"{tex_dir}/b{tex_ext}\n")
    (folder / f"{name}.obj").write_text(
        f"mtllib {name}.mtl\n"
        "o quads\n"
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
        "v 2 0 0\nv 2 1 0\nv 2 1 1\nv 2 0 1\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
        "vn 0 0 1\nvn 1 0 0\n"
        "usemtl mat_a\n"
        "f 1/1 2/2 3/3 4/4\n"
        "usemtl mat_b\n"
        "f 5/1/2 6/2/2 7/3/2\n"
        "f 5/1/2 7/3/2 8/4/2\n")
    return {"obj": folder / f"{name}.obj", "mtl": folder / f"{name}.mtl", "tex_a": ta, "tex_b": tb,
            "img_a": tex_a, "img_b": tex_b}


# ----------------------------------------------------------------------------------------------
# GLB (glTF 2.0 binary), written from the specification without trimesh
# ----------------------------------------------------------------------------------------------

def write_textured_glb(path: Path, image: np.ndarray, positions: np.ndarray, uv_gltf: np.ndarray,
                       indices: np.ndarray, base_color_factor=(1.0, 1.0, 1.0, 1.0),
                       node_matrix: np.ndarray | None = None, mime: str = "image/png",
                       image_bytes: bytes | None = None, extensions_used=()) -> Path:
    """A one-primitive GLB with a base-colour texture.

    positions [N, 3] (glTF frame, Y-up), uv_gltf [N, 2] in glTF's convention (origin at the
    image's top-left, v *down*), indices [M, 3]. ``image_bytes`` overrides the encoded image."""
    import io

    path.parent.mkdir(parents=True, exist_ok=True)
    if image_bytes is None:
        buf = io.BytesIO()
        Image.fromarray(image).save(buf, format="PNG")
        image_bytes = buf.getvalue()
    pos = np.ascontiguousarray(positions, np.float32).tobytes()
    uvb = np.ascontiguousarray(uv_gltf, np.float32).tobytes()
    idx = np.ascontiguousarray(indices, np.uint32).tobytes()

    def pad4(b: bytes, fill: bytes = b"\x00") -> bytes:
        return b + fill * ((4 - len(b) % 4) % 4)

    chunks = [pad4(pos), pad4(uvb), pad4(idx), pad4(image_bytes)]
    offsets = np.cumsum([0] + [len(c) for c in chunks[:-1]]).tolist()
    binary = b"".join(chunks)
    p = np.asarray(positions, np.float32)
    node = {"mesh": 0}
    if node_matrix is not None:
        node["matrix"] = np.asarray(node_matrix, float).T.reshape(-1).tolist()  # column-major
    doc = {
        "asset": {"version": "2.0", "generator": "omnibench tests"},
        "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [node],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2,
                                    "material": 0}]}],
        "materials": [{"name": "tex_mat", "pbrMetallicRoughness": {
            "baseColorTexture": {"index": 0}, "baseColorFactor": list(base_color_factor),
            "metallicFactor": 0.0}}],
        "textures": [{"source": 0, "sampler": 0}],
        "samplers": [{"magFilter": 9728, "minFilter": 9728}],
        "images": [{"bufferView": 3, "mimeType": mime}],
        "buffers": [{"byteLength": len(binary)}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": offsets[0], "byteLength": len(pos), "target": 34962},
            {"buffer": 0, "byteOffset": offsets[1], "byteLength": len(uvb), "target": 34962},
            {"buffer": 0, "byteOffset": offsets[2], "byteLength": len(idx), "target": 34963},
            {"buffer": 0, "byteOffset": offsets[3], "byteLength": len(image_bytes)},
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": len(p), "type": "VEC3",
             "min": p.min(0).tolist(), "max": p.max(0).tolist()},
            {"bufferView": 1, "componentType": 5126, "count": len(p), "type": "VEC2"},
            {"bufferView": 2, "componentType": 5125, "count": int(np.asarray(indices).size), "type": "SCALAR"},
        ],
    }
    if extensions_used:
        doc["extensionsUsed"] = list(extensions_used)
    js = pad4(json.dumps(doc).encode("utf-8"), b" ")
    total = 12 + 8 + len(js) + 8 + len(binary)
    with open(path, "wb") as f:
        f.write(struct.pack("<4sII", b"glTF", 2, total))
        f.write(struct.pack("<II", len(js), 0x4E4F534A) + js)
        f.write(struct.pack("<II", len(binary), 0x004E4942) + binary)
    return path


def unit_quad_glb(path: Path, image: np.ndarray, **kw) -> Path:
    """A GLB with one quad in the glTF x-y plane (facing +z) over [0, 1]^2, textured so that the
    image appears upright and un-mirrored seen from +z: glTF uv (0, 0) = image top-left at the
    quad's (x=0, y=1) corner."""
    positions = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    uv_gltf = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], np.float32)  # v down
    indices = np.array([[0, 1, 2], [0, 2, 3]])
    return write_textured_glb(path, image, positions, uv_gltf, indices, **kw)


# ----------------------------------------------------------------------------------------------
# PLY
# ----------------------------------------------------------------------------------------------

def write_vertex_color_ply(path: Path, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray) -> Path:
    """ASCII PLY with uchar red/green/blue per vertex and triangle faces."""
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = ["ply", "format ascii 1.0", f"element vertex {len(vertices)}",
             "property float x", "property float y", "property float z",
             "property uchar red", "property uchar green", "property uchar blue",
             f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    lines += [f"{v[0]} {v[1]} {v[2]} {c[0]} {c[1]} {c[2]}" for v, c in zip(vertices, colors)]
    lines += [f"3 {f[0]} {f[1]} {f[2]}" for f in faces]
    path.write_text("\n".join(lines) + "\n")
    return path
