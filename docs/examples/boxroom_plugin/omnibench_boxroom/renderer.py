"""Renderer ``raycast``: ERP range + flat material colour by ray casting with trimesh (CPU, any scene).

Each pixel's ray is ``omnibench.geometry.erp.ray_grid`` (camera frame, OpenCV) rotated into the world
by the pose; the nearest triangle hit gives the range and the material's base colour. It is far
slower than Mitsuba and ignores textures: an independent second opinion on geometry.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from omnibench.geometry.erp import ray_grid
from omnibench.render import RenderConfig, RenderedView, register_renderer
from omnibench.render.postprocess import finish_views, validate_config, validate_poses


class RaycastRenderer:
    name = "raycast"

    def __init__(self, scene):
        import trimesh

        meshes = [m for m in scene.meshes if m.num_triangles > 0]
        offsets = np.cumsum([0] + [len(m.vertices) for m in meshes])[:-1]
        V = np.concatenate([np.asarray(m.vertices, np.float64) for m in meshes])
        F = np.concatenate([np.asarray(m.faces) + o for m, o in zip(meshes, offsets)])
        self._face_color = np.concatenate([np.tile(np.asarray(m.base_color, np.uint8), (len(m.faces), 1))
                                           for m in meshes])
        self._mesh = trimesh.Trimesh(V, F, process=False)

    def render(self, T_world_cam: Sequence[np.ndarray], config: RenderConfig = RenderConfig(),
               seed: int = 0) -> list[RenderedView]:
        validate_config(config)
        T = validate_poses(T_world_cam)
        H = int(config.height)
        rays = ray_grid(H, 2 * H, dtype=np.float64).reshape(-1, 3)
        depth = np.zeros((len(T), H * 2 * H), np.float32)
        rgb = np.zeros((len(T), H * 2 * H, 3), np.uint8)
        for s, t in enumerate(T):
            dirs = rays @ t[:3, :3].T
            origins = np.broadcast_to(t[:3, 3], dirs.shape)
            loc, ray, tri = self._mesh.ray.intersects_location(origins, dirs, multiple_hits=True)
            dist = np.linalg.norm(loc - t[:3, 3], axis=1)
            nearest = np.full(len(dirs), np.inf)
            np.minimum.at(nearest, ray, dist)
            first = dist <= nearest[ray]  # the nearest hit of each ray (ties keep either face)
            depth[s, ray[first]] = dist[first]
            rgb[s, ray[first]] = self._face_color[tri[first]]
        return finish_views(depth.reshape(-1, H, 2 * H), rgb.reshape(-1, H, 2 * H, 3), config, seed)

    def close(self) -> None:
        """Nothing to release: the trimesh ray caster holds no resources beyond the mesh."""


@register_renderer("raycast", help="trimesh ray casting: range + flat material colour (CPU, slow, no textures)")
def build_raycast(scene, **options) -> RaycastRenderer:
    return RaycastRenderer(scene)
