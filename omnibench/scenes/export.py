"""Export a scene's exact world-frame geometry with per-vertex colours (binary PLY) for inspection
in MeshLab / Open3D and for independent checks of what the renderers trace.

Frame: omnibench world (metres, +Z up), the vertices exactly as ``Scene.meshes`` hold them (no
welding, no reordering: mesh after mesh, in order). Colour per vertex: its vertex colour, else
its material's texture sampled bilinearly at the vertex uv (``textures.sample_texture``, repeat
wrap), else the material's base colour. Large textured triangles therefore show the colour at
their corners only; the geometry is never altered to improve that.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from omnibench.errors import InputError
from omnibench.scenes.base import Scene, SceneMesh
from omnibench.scenes.textures import sample_texture


def mesh_vertex_colors(mesh: SceneMesh) -> np.ndarray:
    """uint8 [N, 3] sRGB colour of each vertex of one material (see the module docstring)."""
    n = len(mesh.vertices)
    if mesh.vertex_colors is not None:
        return np.asarray(mesh.vertex_colors, np.uint8)
    if mesh.texture is not None and mesh.uv is not None:
        c = sample_texture(mesh.texture, mesh.uv, mode="bilinear")[:, :3]
        return np.clip(np.rint(c), 0, 255).astype(np.uint8)
    return np.broadcast_to(np.asarray(mesh.base_color, np.uint8), (n, 3)).copy()


def scene_arrays(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices float32 [N, 3] world metres, faces int64 [M, 3], colours uint8 [N, 3]) of all meshes."""
    verts, faces, cols = [], [], []
    offset = 0
    for m in scene.meshes:
        verts.append(np.asarray(m.vertices, np.float32))
        faces.append(np.asarray(m.faces, np.int64) + offset)
        cols.append(mesh_vertex_colors(m))
        offset += len(m.vertices)
    if not verts:
        raise InputError(f"scene {scene.scene_id}: nothing to export (no meshes)")
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(cols)


def export_ply(scene: Scene, path: str | Path) -> dict:
    """Write ``scene`` as a binary little-endian PLY with uchar RGBA vertex colours (atomic:
    temp file + rename). Returns counts: {"vertices", "triangles", "materials", "path"}."""
    import trimesh

    path = Path(path)
    V, F, C = scene_arrays(scene)
    rgba = np.concatenate([C, np.full((len(C), 1), 255, np.uint8)], axis=1)
    mesh = trimesh.Trimesh(vertices=V, faces=F, vertex_colors=rgba, process=False, validate=False)
    data = trimesh.exchange.ply.export_ply(mesh, encoding="binary", vertex_normal=False)
    from omnibench.fs.atomic import atomic_write_bytes
    from omnibench.fs.guard import output_file

    output_file(path, "--out", create=True)
    atomic_write_bytes(path, data)
    return {"vertices": int(len(V)), "triangles": int(len(F)), "materials": len(scene.meshes), "path": str(path)}
