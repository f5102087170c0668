"""Deterministic paper-scale synthetic scenes: an HM3D-sized GLB and a 2D-3D-S-sized OBJ + MTL.

Both are closed box rooms (floor, ceiling, four walls) cut into rectangular panels. Every panel is
a regular quad grid with its own texture image, and a gentle relief (a few centimetres, zero on
the panel border so the panels still meet edge to edge) keeps the geometry from being planar.
Closed and indoor like a real scan, so rig placement finds a floor below and a ceiling above.

* ``hm3d_like_glb(folder)``: 40 panels x 24,642 triangles = 985,680 triangles, each panel with
  its own embedded 2048 x 2048 PNG (40 x 12 MiB = 480 MiB of decoded RGB texels), Y-up as glTF
  requires, a 10 x 8 x 3 m room. The size of an HM3D v0.2 scene (0.5-2 M triangles, tens of
  2k-4k textures).
* ``s2d3ds_like_obj(folder)``: 104 panels x 48,672 triangles = 5,061,888 triangles with 104
  external 1024 x 1024 PNG textures (``map_Kd``), Z-up, a 40 x 20 x 3 m hall: the size of a
  Stanford 2D-3D-S area (several million triangles, >= 100 textures).

Files are written into the given folder (keep them out of the repository, e.g. ``/tmp``); a
file whose parameters match a ``.params.json`` written next to it is reused, anything else is
rebuilt. Content depends only on the parameters (fixed seeds), so every run and machine gets the
same bytes. Run as a script to build both: ``python benchmarks/synthetic_scenes.py /tmp/paper``.
"""

from __future__ import annotations

import io
import json
import struct
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

# ----------------------------------------------------------------------------------------------
# Geometry: panels of a closed box room
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RoomLayout:
    """A box room [0, size_x] x [0, size_y] x [0, height] (metres, Z up) cut into panels.

    floor/ceiling: ``floor_grid = (nx, ny)`` panels each; walls along x: ``wall_cols[0]`` columns,
    walls along y: ``wall_cols[1]`` columns, ``wall_rows`` rows each. ``quads`` quads per panel
    side (2 * quads**2 triangles a panel).
    """

    size_x: float
    size_y: float
    height: float
    floor_grid: tuple[int, int]
    wall_cols: tuple[int, int]
    wall_rows: int
    quads: int
    texture_size: int
    relief_m: float = 0.03

    @property
    def num_panels(self) -> int:
        nx, ny = self.floor_grid
        return 2 * nx * ny + 2 * self.wall_rows * (self.wall_cols[0] + self.wall_cols[1])

    @property
    def num_triangles(self) -> int:
        return self.num_panels * 2 * self.quads * self.quads


HM3D_LAYOUT = RoomLayout(10.0, 8.0, 3.0, floor_grid=(4, 3), wall_cols=(4, 4), wall_rows=1, quads=111,
                         texture_size=2048)
S2D3DS_LAYOUT = RoomLayout(40.0, 20.0, 3.0, floor_grid=(6, 4), wall_cols=(8, 6), wall_rows=2, quads=156,
                           texture_size=1024)


def _panels(layout: RoomLayout):
    """Yield (origin, edge_a, edge_b, inward_normal) of every panel (world Z-up, metres).

    Corners are origin + s*edge_a + t*edge_b for s, t in [0, 1]; (edge_a x edge_b) points into the
    room, so the triangles are counter-clockwise seen from inside."""
    X, Y, Z = layout.size_x, layout.size_y, layout.height
    nx, ny = layout.floor_grid
    for i in range(nx):
        for j in range(ny):
            o = np.array([i * X / nx, j * Y / ny, 0.0])
            yield o, np.array([X / nx, 0, 0]), np.array([0, Y / ny, 0]), np.array([0, 0, 1.0])
    for i in range(nx):
        for j in range(ny):
            o = np.array([i * X / nx, j * Y / ny, Z])
            yield o, np.array([0, Y / ny, 0]), np.array([X / nx, 0, 0]), np.array([0, 0, -1.0])
    cx, cy, rows = layout.wall_cols[0], layout.wall_cols[1], layout.wall_rows
    for r in range(rows):
        for c in range(cx):
            yield (np.array([c * X / cx, 0, r * Z / rows]), np.array([0, 0, Z / rows]),
                   np.array([X / cx, 0, 0]), np.array([0, 1.0, 0]))
            yield (np.array([c * X / cx, Y, r * Z / rows]), np.array([X / cx, 0, 0]),
                   np.array([0, 0, Z / rows]), np.array([0, -1.0, 0]))
        for c in range(cy):
            yield (np.array([0, c * Y / cy, r * Z / rows]), np.array([0, Y / cy, 0]),
                   np.array([0, 0, Z / rows]), np.array([1.0, 0, 0]))
            yield (np.array([X, c * Y / cy, r * Z / rows]), np.array([0, 0, Z / rows]),
                   np.array([0, Y / cy, 0]), np.array([-1.0, 0, 0]))


def panel_grid(layout: RoomLayout, origin, edge_a, edge_b, normal, seed: int):
    """One panel: (V [(q+1)^2, 3] float32 Z-up metres, F [2q^2, 3] uint32, uv [(q+1)^2, 2] float32
    with v up). The relief moves vertices along ``normal`` by at most ``relief_m`` (inwards),
    zero on the border."""
    q = layout.quads
    s = np.linspace(0.0, 1.0, q + 1)
    S, T = np.meshgrid(s, s, indexing="xy")                      # S along edge_a, T along edge_b
    rng = np.random.default_rng(seed)
    fa, fb = rng.integers(1, 4, size=2)
    bump = np.sin(np.pi * S) * np.sin(np.pi * T) * (0.5 + 0.5 * np.sin(2 * np.pi * (fa * S + fb * T)))
    P = (origin[None, None] + S[..., None] * edge_a + T[..., None] * edge_b
         + (layout.relief_m * bump)[..., None] * normal)
    V = P.reshape(-1, 3).astype(np.float32)
    uv = np.stack([S.ravel(), T.ravel()], axis=1).astype(np.float32)
    idx = np.arange((q + 1) * (q + 1), dtype=np.uint32).reshape(q + 1, q + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]   # b = +S, d = +T
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return V, F, uv


# ----------------------------------------------------------------------------------------------
# Textures: photo-like PNGs (smooth shading + fine grain; compress like scans, not like flat fills)
# ----------------------------------------------------------------------------------------------


def panel_texture(size: int, seed: int) -> np.ndarray:
    """[size, size, 3] uint8 sRGB: a per-panel base colour, low-frequency shading, a few stripes
    and per-texel grain (about +-6 levels), deterministic in ``seed``."""
    rng = np.random.default_rng(seed)
    coarse = rng.random((9, 9, 3), dtype=np.float32)
    t = np.linspace(0, 8, size, dtype=np.float32)
    i0 = np.minimum(t.astype(np.int64), 7)
    f = (t - i0)[:, None]
    rows = coarse[i0] * (1 - f[..., None]) + coarse[i0 + 1] * f[..., None]        # [size, 9, 3]
    shade = rows[:, i0] * (1 - f[None, :, :]) + rows[:, i0 + 1] * f[None, :, :]  # [size, size, 3]
    base = rng.uniform(60, 200, size=3).astype(np.float32)
    stripes = (np.sin(np.arange(size, dtype=np.float32) * (2 * np.pi / rng.integers(16, 96))) > 0.6)
    img = base + 50.0 * (shade - 0.5) + 18.0 * stripes[None, :, None]
    img += rng.normal(0.0, 3.0, size=img.shape).astype(np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _png_bytes(img: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


# ----------------------------------------------------------------------------------------------
# Cache check
# ----------------------------------------------------------------------------------------------


def _fresh(path: Path, params: dict) -> bool:
    side = path.with_name(path.name + ".params.json")
    try:
        return path.is_file() and json.loads(side.read_text()) == json.loads(json.dumps(params, sort_keys=True))
    except (OSError, ValueError):
        return False


def _mark(path: Path, params: dict) -> None:
    path.with_name(path.name + ".params.json").write_text(json.dumps(params, sort_keys=True))


_VERSION = 1


# ----------------------------------------------------------------------------------------------
# HM3D-sized GLB
# ----------------------------------------------------------------------------------------------


def hm3d_like_glb(folder: str | Path, layout: RoomLayout = HM3D_LAYOUT, name: str = "hm3d_like.glb",
                  seed: int = 0) -> Path:
    """Write (or reuse) the HM3D-sized GLB in ``folder`` and return its path.

    glTF frame: Y up (the room's world Z becomes glTF +Y: (x, y, z)_world = (x, -z, y)_glTF, the
    inverse of omnibench's R_ZUP_FROM_YUP), metres. One mesh + node per panel, each with its own
    material whose baseColorTexture is an embedded PNG (image/png bufferView). TEXCOORD_0 is
    written with v down, as glTF stores it."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    params = {"kind": "hm3d_like_glb", "version": _VERSION, "seed": seed, "layout": asdict(layout)}
    if _fresh(path, params):
        return path
    chunks: list[bytes] = []
    offset = 0
    doc: dict = {"asset": {"version": "2.0", "generator": "omnibench benchmarks/synthetic_scenes.py"},
                 "scene": 0, "scenes": [{"nodes": []}], "nodes": [], "meshes": [], "materials": [],
                 "textures": [], "images": [], "samplers": [{"wrapS": 10497, "wrapT": 10497}],
                 "accessors": [], "bufferViews": []}

    def view(data: bytes, target: int | None = None) -> int:
        nonlocal offset
        pad = (-len(data)) % 4
        bv = {"buffer": 0, "byteOffset": offset, "byteLength": len(data)}
        if target is not None:
            bv["target"] = target
        doc["bufferViews"].append(bv)
        chunks.append(data + b"\0" * pad)
        offset += len(data) + pad
        return len(doc["bufferViews"]) - 1

    def accessor(arr: np.ndarray, ctype: int, kind: str, target: int, minmax: bool = False) -> int:
        acc = {"bufferView": view(arr.tobytes(), target), "componentType": ctype, "count": int(arr.shape[0]),
               "type": kind}
        if minmax:
            acc["min"] = arr.min(0).tolist()
            acc["max"] = arr.max(0).tolist()
        doc["accessors"].append(acc)
        return len(doc["accessors"]) - 1

    to_gltf = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], np.float32)   # world Z-up -> glTF Y-up
    for k, (o, ea, eb, n) in enumerate(_panels(layout)):
        V, F, uv = panel_grid(layout, o, ea, eb, n, seed * 100003 + k)
        V = np.ascontiguousarray(V @ to_gltf.T)
        st = np.ascontiguousarray(np.stack([uv[:, 0], 1.0 - uv[:, 1]], axis=1))  # glTF: v down
        pos = accessor(V, 5126, "VEC3", 34962, minmax=True)
        tc = accessor(st, 5126, "VEC2", 34962)
        ind = accessor(F.reshape(-1), 5125, "SCALAR", 34963)
        png = _png_bytes(panel_texture(layout.texture_size, seed * 100003 + k))
        doc["images"].append({"bufferView": view(png), "mimeType": "image/png", "name": f"panel{k}"})
        doc["textures"].append({"source": k, "sampler": 0})
        doc["materials"].append({"name": f"panel{k}", "pbrMetallicRoughness": {
            "baseColorTexture": {"index": k}, "metallicFactor": 0.0}})
        doc["meshes"].append({"name": f"panel{k}", "primitives": [
            {"attributes": {"POSITION": pos, "TEXCOORD_0": tc}, "indices": ind, "material": k}]})
        doc["nodes"].append({"mesh": k, "name": f"panel{k}"})
        doc["scenes"][0]["nodes"].append(k)
    doc["buffers"] = [{"byteLength": offset}]
    js = json.dumps(doc, separators=(",", ":")).encode()
    js += b" " * ((-len(js)) % 4)
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "wb") as fh:
        fh.write(struct.pack("<4sII", b"glTF", 2, 12 + 8 + len(js) + 8 + offset))
        fh.write(struct.pack("<II", len(js), 0x4E4F534A) + js)
        fh.write(struct.pack("<II", offset, 0x004E4942))
        for c in chunks:
            fh.write(c)
    tmp.replace(path)
    _mark(path, params)
    return path


# ----------------------------------------------------------------------------------------------
# 2D-3D-S-sized OBJ + MTL
# ----------------------------------------------------------------------------------------------


def s2d3ds_like_obj(folder: str | Path, layout: RoomLayout = S2D3DS_LAYOUT, name: str = "s2d3ds_like.obj",
                    seed: int = 1) -> Path:
    """Write (or reuse) the 2D-3D-S-sized OBJ (Z up, metres) + MTL + ``<stem>_textures/*.png`` in
    ``folder`` and return the OBJ's path. One ``usemtl`` block per panel; faces ``f v/vt ...``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    params = {"kind": "s2d3ds_like_obj", "version": _VERSION, "seed": seed, "layout": asdict(layout)}
    if _fresh(path, params):
        return path
    stem = path.stem
    tex_dir = folder / f"{stem}_textures"
    tex_dir.mkdir(exist_ok=True)
    mtl = folder / f"{stem}.mtl"
    tmp = path.with_name(path.name + ".part")
    n_v = 0
    with open(tmp, "w") as obj, open(mtl, "w") as mt:
        obj.write(f"# omnibench synthetic 2D-3D-S-sized area: {layout.num_triangles} triangles\n"
                  f"mtllib {mtl.name}\n")
        for k, (o, ea, eb, n) in enumerate(_panels(layout)):
            V, F, uv = panel_grid(layout, o, ea, eb, n, seed * 100003 + k)
            tex_name = f"panel{k:03d}.png"
            (tex_dir / tex_name).write_bytes(_png_bytes(panel_texture(layout.texture_size, seed * 100003 + k)))
            mt.write(f"newmtl panel{k:03d}\nKd 1 1 1\nmap_Kd {tex_dir.name}/{tex_name}\n\n")
            obj.write(f"o panel{k:03d}\nusemtl panel{k:03d}\n")
            np.savetxt(obj, V, fmt="v %.5f %.5f %.5f")
            np.savetxt(obj, uv, fmt="vt %.6f %.6f")
            I = F.astype(np.int64) + (n_v + 1)
            np.savetxt(obj, np.repeat(I, 2, axis=1), fmt="f %d/%d %d/%d %d/%d")
            n_v += len(V)
    tmp.replace(path)
    _mark(path, params)
    return path


def texel_bytes(layout: RoomLayout) -> int:
    """Decoded RGB bytes of all of a layout's textures (3 bytes a texel)."""
    return layout.num_panels * layout.texture_size ** 2 * 3


if __name__ == "__main__":
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/omnibench_paper_scale")
    print(hm3d_like_glb(out), HM3D_LAYOUT.num_triangles, "triangles", HM3D_LAYOUT.num_panels, "textures")
    print(s2d3ds_like_obj(out), S2D3DS_LAYOUT.num_triangles, "triangles", S2D3DS_LAYOUT.num_panels, "textures")


def subdivide(mesh):
    """One 4-way midpoint subdivision of an ``omnibench.scenes.base.SceneMesh`` (same surface, 4x the
    triangles; uv/colours interpolated; world frame and units unchanged)."""
    from omnibench.scenes.base import SceneMesh

    V, F = mesh.vertices.astype(np.float64), mesh.faces.astype(np.int64)
    edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    uniq, inv = np.unique(edges, axis=0, return_inverse=True)
    m = inv.reshape(3, -1).T + len(V)
    a, b, c = F.T
    ab, bc, ca = m.T
    F2 = np.concatenate([np.stack(x, 1) for x in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
    mid = lambda X: np.concatenate([X, X[uniq].mean(axis=1)])  # noqa: E731
    return SceneMesh(mesh.name, mid(V).astype(np.float32), F2.astype(np.int32),
                     uv=None if mesh.uv is None else mid(mesh.uv.astype(np.float64)).astype(np.float32),
                     texture=mesh.texture,
                     vertex_colors=None if mesh.vertex_colors is None else
                     mid(mesh.vertex_colors.astype(np.float64)).round().astype(np.uint8),
                     base_color=mesh.base_color)
