"""Scene records shared by every scene source, the rig placement and the renderers.

All geometry is in the omnibench world frame (DESIGN §3): right-handed, metres, +Z up. Loaders of
Y-up sources convert with ``omnibench.geometry.poses.R_ZUP_FROM_YUP`` before building these.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class SceneMesh:
    """One material's triangles.

    vertices: [N, 3] float32 world coordinates (metres, Z up).
    faces: [M, 3] int32 vertex indices, counter-clockwise seen from the front.
    uv: [N, 2] float32 texture coordinates with the glTF/OBJ convention (u right, v *up*, origin at
        the texture's bottom-left), or None.
    texture: [h, w, 3] uint8 sRGB image with row 0 at the *top*, or None.
    vertex_colors: [N, 3] uint8 sRGB per-vertex colours, or None.
    base_color: (3,) uint8 sRGB colour used when there is neither texture nor vertex colours
        (multiplies neither: a textured mesh shows its texture unchanged).
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    vertex_colors: np.ndarray | None = None
    base_color: tuple[int, int, int] = (180, 180, 180)

    @property
    def num_triangles(self) -> int:
        return int(self.faces.shape[0])


@dataclass
class Scene:
    """A renderable scene: meshes grouped by material, in the world frame.

    scene_id: stable id used in group ids (``<scene_id>/<index>``) and seeds.
    dataset: source name (``demo``, ``mesh``, ``hm3d``, ``s2d3ds``).
    split: the split of the scene spec that produced it (``train``, ``test``, ``val``, ``all``).
    indoor: True when the scene is closed (placement then requires floor below and ceiling above).
    source: file or generator description, for error messages and manifests.
    """

    scene_id: str
    dataset: str
    split: str
    meshes: list[SceneMesh]
    indoor: bool = True
    source: str = ""
    meta: dict = field(default_factory=dict)

    @property
    def num_triangles(self) -> int:
        return sum(m.num_triangles for m in self.meshes)

    def bounds(self) -> np.ndarray:
        """[2, 3] axis-aligned bounds (min, max) in world metres."""
        v = np.concatenate([m.vertices for m in self.meshes if len(m.vertices)], axis=0)
        return np.stack([v.min(0), v.max(0)])
