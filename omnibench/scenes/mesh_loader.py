"""Load mesh files into ``SceneMesh`` lists in the omnibench world frame, and validate them.

Formats (by file suffix): ``.obj`` (+ ``.mtl`` + image textures; our own vectorized parser in
``omnibench.scenes.obj``), ``.glb`` / ``.gltf`` (base-colour textures, via trimesh, in
``omnibench.scenes.gltf``), ``.ply`` (vertex or face colours, via trimesh).

Axes: OBJ and PLY are taken as Z-up unless ``up="y"``; glTF/GLB are Y-up by the glTF
specification and always converted. A Y-up source becomes Z-up by the +90 deg rotation about X,
(x, y, z) -> (x, -z, y) (``omnibench.geometry.poses.R_ZUP_FROM_YUP``), a proper rotation, so
triangle winding is kept. Units are taken as metres (glTF's unit; OBJ/PLY have none).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from omnibench.errors import InputError
from omnibench.geometry.poses import R_ZUP_FROM_YUP
from omnibench.scenes.base import MeshWarning, SceneMesh  # noqa: F401 (MeshWarning also imported from here)
from omnibench.scenes.colors import colors_to_u8  # noqa: F401 (also imported from here)
from omnibench.scenes.texture_image import TextureImage

SUFFIXES = (".obj", ".ply", ".glb", ".gltf")




def load_mesh_file(path: str | Path, up: str = "z", missing_textures: str = "error") -> list[SceneMesh]:
    """All materials of one mesh file as SceneMeshes in the world frame (metres, +Z up).

    up: the file's up axis for OBJ/PLY (``"z"`` or ``"y"``); ignored for glTF/GLB (always Y-up).
    missing_textures: OBJ only: ``"error"`` (default) or ``"grey"`` (a missing MTL / texture file
    renders the material's Kd; see ``omnibench.scenes.obj``).
    Raises InputError naming the file for: a missing file, an unknown format, an empty mesh,
    NaN/inf vertices, out-of-range face indices, a missing or undecodable texture, Basis/KTX2
    textures.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"mesh file {path}: not found")
    suffix = path.suffix.lower()
    if suffix == ".obj":
        from omnibench.scenes.obj import load_obj
        meshes, src_up = load_obj(path, missing_textures=missing_textures), up
    elif suffix in (".glb", ".gltf"):
        from omnibench.scenes.gltf import load_gltf
        meshes, src_up = load_gltf(path), "y"
    elif suffix == ".ply":
        meshes, src_up = load_ply(path), up
    else:
        raise InputError(f"mesh file {path}: unknown format {suffix or '(no suffix)'!r}; "
                         f"supported: {', '.join(SUFFIXES)}")
    if src_up == "y":
        meshes = [to_z_up(m) for m in meshes]
    elif src_up != "z":
        raise InputError(f"mesh file {path}: up axis must be 'z' or 'y', got {src_up!r}")
    return validate_meshes(meshes, str(path))


def to_z_up(mesh: SceneMesh) -> SceneMesh:
    """Rotate a Y-up mesh into the Z-up world: (x, y, z) -> (x, -z, y). Winding is preserved."""
    R = R_ZUP_FROM_YUP.astype(np.float32)
    mesh.vertices = np.ascontiguousarray(mesh.vertices.astype(np.float32, copy=False) @ R.T)
    if mesh.vertex_normals is not None:
        mesh.vertex_normals = np.ascontiguousarray(np.asarray(mesh.vertex_normals, np.float32) @ R.T)
    return mesh


def validate_meshes(meshes: list[SceneMesh], source: str) -> list[SceneMesh]:
    """Check and normalise dtypes of a scene's meshes (in place); drop meshes without triangles.

    vertices -> float32 [N, 3] (all finite), faces -> int32 [M, 3] in [0, N), uv -> float32
    [N, 2] (finite), texture -> uint8 [h, w, 3], vertex_colors -> uint8 [N, 3].
    Raises InputError naming ``source`` and the material.
    """
    out = []
    for m in meshes:
        where = f"mesh file {source}, material {m.name!r}"
        V = np.asarray(m.vertices)
        F = np.asarray(m.faces)
        if V.ndim != 2 or V.shape[1] != 3:
            raise InputError(f"{where}: vertices must be [N, 3], got shape {V.shape}")
        if F.size == 0:
            continue
        if F.ndim != 2 or F.shape[1] != 3:
            raise InputError(f"{where}: faces must be triangles [M, 3], got shape {F.shape}")
        if not np.issubdtype(F.dtype, np.integer):
            raise InputError(f"{where}: face indices must be integers, got {F.dtype}")
        if not np.isfinite(V).all():
            bad = int((~np.isfinite(V)).any(axis=1).sum())
            raise InputError(f"{where}: {bad} vertices are NaN or infinite")
        fmin, fmax = int(F.min()), int(F.max())
        if fmin < 0 or fmax >= len(V):
            raise InputError(f"{where}: face index out of range ({fmin}..{fmax} for {len(V)} vertices)")
        if len(V) >= 2**31:
            raise InputError(f"{where}: too many vertices ({len(V)}) for int32 indices")
        m.vertices = np.ascontiguousarray(V, dtype=np.float32)
        m.faces = np.ascontiguousarray(F, dtype=np.int32)
        if m.uv is not None:
            uv = np.asarray(m.uv)
            if uv.shape != (len(V), 2):
                raise InputError(f"{where}: uv must be [{len(V)}, 2], got {uv.shape}")
            if not np.isfinite(uv).all():
                raise InputError(f"{where}: texture coordinates contain NaN or infinite values")
            m.uv = np.ascontiguousarray(uv, dtype=np.float32)
        if m.texture is not None:
            t = m.texture if isinstance(m.texture, TextureImage) else np.asarray(m.texture)  # no decode
            if t.ndim != 3 or t.shape[2] != 3 or t.dtype != np.uint8 or t.shape[0] < 1 or t.shape[1] < 1:
                raise InputError(f"{where}: texture must be uint8 [h, w, 3], got {t.dtype} {t.shape}")
            if m.uv is None:
                raise InputError(f"{where}: has a texture but no texture coordinates")
        if m.vertex_colors is not None:
            c = np.asarray(m.vertex_colors)
            if c.shape != (len(V), 3):
                raise InputError(f"{where}: vertex colours must be [{len(V)}, 3], got {c.shape}")
            m.vertex_colors = np.ascontiguousarray(c, dtype=np.uint8)
        if m.vertex_normals is not None:
            n = np.asarray(m.vertex_normals, np.float64)
            if n.shape != (len(V), 3):
                raise InputError(f"{where}: vertex normals must be [{len(V)}, 3], got {n.shape}")
            length = np.linalg.norm(n, axis=1, keepdims=True)
            if not np.isfinite(n).all() or not (length > 0).all():
                m.vertex_normals = None   # unusable shading normals: fall back to geometric ones
            else:
                m.vertex_normals = np.ascontiguousarray(n / length, dtype=np.float32)
        m.base_color = tuple(int(np.clip(c, 0, 255)) for c in m.base_color)[:3]
        out.append(m)
    if not out:
        raise InputError(f"mesh file {source}: empty mesh (no triangles)")
    return out


def load_ply(path: Path) -> list[SceneMesh]:
    """A PLY mesh (source frame) with vertex colours, face colours (split to per-corner vertices)
    or a texture (``TextureFile`` comment + ``texture_u``/``texture_v``, via trimesh)."""
    import trimesh

    try:
        geom = trimesh.load(str(path), process=False, force="mesh")
    except Exception as e:  # trimesh raises many types for malformed files
        raise InputError(f"mesh file {path}: cannot read PLY ({type(e).__name__}: {e})") from e
    if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
        raise InputError(f"mesh file {path}: empty mesh (no triangles; a point cloud is not a mesh)")
    V = np.asarray(geom.vertices, dtype=np.float64)
    F = np.asarray(geom.faces, dtype=np.int64)
    name = path.stem
    meshes = _ply_meshes(path, geom, V, F, name)
    n = _ply_normals(geom)
    if n is not None and n.shape == V.shape and len(meshes) == 1:
        m = meshes[0]
        m.vertex_normals = n if len(m.vertices) == len(V) else n[F.reshape(-1)]
    return meshes


def _ply_normals(geom) -> np.ndarray | None:
    """The file's own ``nx ny nz`` vertex properties (trimesh keeps the raw PLY elements in
    ``metadata['_ply_raw']``), never normals trimesh would compute; None without them."""
    raw = (getattr(geom, "metadata", None) or {}).get("_ply_raw") or {}
    data = (raw.get("vertex") or {}).get("data")
    try:
        cols = [np.asarray(data[k], np.float64).reshape(-1) for k in ("nx", "ny", "nz")]
    except (KeyError, TypeError, ValueError, IndexError):
        return None
    return np.stack(cols, axis=1)


def _ply_meshes(path: Path, geom, V: np.ndarray, F: np.ndarray, name: str) -> list[SceneMesh]:
    visual = geom.visual
    kind = getattr(visual, "kind", None)
    if kind == "texture":
        from omnibench.scenes.gltf import material_texture
        tex, base = material_texture(visual.material, path)
        uv = getattr(visual, "uv", None)
        if tex is not None and uv is not None:
            return [SceneMesh(name, V, F, uv=np.asarray(uv, np.float32), texture=tex, base_color=base)]
        return [SceneMesh(name, V, F, base_color=base)]
    if kind == "vertex":
        return [SceneMesh(name, V, F, vertex_colors=colors_to_u8(visual.vertex_colors))]
    if kind == "face":
        fc = colors_to_u8(visual.face_colors)
        # every corner its own vertex so each face keeps its colour exactly
        return [SceneMesh(name, V[F.reshape(-1)], np.arange(F.size).reshape(-1, 3),
                          vertex_colors=np.repeat(fc, 3, axis=0))]
    return [SceneMesh(name, V, F)]
