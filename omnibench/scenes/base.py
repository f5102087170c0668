"""Scene records shared by every scene source, the rig placement and the renderers.

All geometry is in the omnibench world frame (docs/design.md §3): right-handed, metres, +Z up. Loaders of
Y-up sources convert with ``omnibench.geometry.poses.R_ZUP_FROM_YUP`` before building these.

Texture convention (exact; ``omnibench.scenes.textures.sample_texture`` implements it):
a vertex's ``uv = (u, v)`` has u to the right and v *up*; (0, 0) is the bottom-left corner of the
image and (1, 1) the top-right. ``texture[r, c]`` (row 0 at the top) covers
u in [c/w, (c+1)/w) and v in [1-(r+1)/h, 1-r/h); its centre is u = (c+0.5)/w, v = 1-(r+0.5)/h.
So the continuous texel coordinates of (u, v) are column x = u*w - 0.5, row y = (1-v)*h - 0.5.
uv outside [0, 1] **repeat** (wrap): the procedural scenes tile their textures this way, and it is
glTF's default sampler and OBJ's default. Colours are sRGB-encoded uint8, shown as stored (no
lighting is baked in or expected; HM3D/2D-3D-S textures are photographs with baked lighting).

``Scene.meta`` keys that rig placement may use (all boxes axis-aligned, world metres, as
``{"min": [x, y, z], "max": [x, y, z], ...}``). The ``demo`` scenes provide all of them; mesh
files, HM3D and 2D-3D-S provide none (placement must probe the geometry, e.g. by ray casts):

* ``rooms``: interior box of each room (floor at ``min[2]`` = 0, ceiling at ``max[2]``), ``name``.
* ``passages``: doors, corridors and wide openings between rooms, with ``kind`` and ``rooms``
  (the two room indices).
* ``obstacles``: AABB of each furniture item / pillar / beam / ceiling light, with its ``room``.
* ``free_boxes``: disjoint boxes whose interiors contain no geometry at all (room interiors minus
  obstacle AABBs, kept 0.05 m off the walls where skirting boards and pictures are; corridors);
  ``room`` is the room index, or ``-1 - k`` for corridor k. Sample a box by volume, shrink it by
  the placement clearance, sample a point: that point is at least the clearance from every
  obstacle AABB and 0.05 m + clearance from the walls. Free boxes lower than 0.3 m are omitted.
* ``interior_bounds``: ``[min, max]`` of all rooms; ``floor_z``: 0.0; ``index``, ``version``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class MeshWarning(UserWarning):
    """A mesh file loaded with something skipped or substituted (one warning per file, with counts)."""


@dataclass
class SceneMesh:
    """One material's triangles.

    vertices: [N, 3] float32 world coordinates (metres, Z up).
    faces: [M, 3] int32 vertex indices, counter-clockwise seen from the front.
    uv: [N, 2] float32 texture coordinates with the glTF/OBJ convention (u right, v *up*, origin at
        the texture's bottom-left; values outside [0, 1] repeat — see the module docstring), or None.
    texture: [h, w, 3] uint8 sRGB image with row 0 at the *top*, or None. Several meshes may share
        one texture array (do not modify it in place).
    vertex_colors: [N, 3] uint8 sRGB per-vertex colours, or None.
    base_color: (3,) uint8 sRGB colour used when there is neither texture nor vertex colours
        (multiplies neither: a textured mesh shows its texture unchanged).
    vertex_normals: [N, 3] float32 unit shading normals (world frame) as the file gives them, or
        None (then normal maps use the geometric normal of the counter-clockwise winding).
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    vertex_colors: np.ndarray | None = None
    base_color: tuple[int, int, int] = (180, 180, 180)
    vertex_normals: np.ndarray | None = None

    @property
    def num_triangles(self) -> int:
        return int(self.faces.shape[0])


@dataclass
class Scene:
    """A renderable scene: meshes grouped by material, in the world frame.

    scene_id: stable id used in group ids (``<scene_id>/<index>``) and seeds.
    dataset: source name (``demo``, ``mesh``, ``hm3d``, ``s2d3ds``).
    split: the split of the scene spec that produced it (``train``, ``test``, ``val``, ``unsplit``).
    indoor: True when the scene is closed (placement then requires floor below and ceiling above),
        False for an open scene, ``"auto"`` to let placement probe for a ceiling (``mesh:`` files).
    source: file or generator description, for error messages and manifests.
    """

    scene_id: str
    dataset: str
    split: str
    meshes: list[SceneMesh]
    indoor: bool | str = True
    source: str = ""
    meta: dict = field(default_factory=dict)
    #: (bounds [2, 3], triangle count) of the meshes dropped by :meth:`release_mesh_arrays`, else None
    released: tuple[np.ndarray, int] | None = field(default=None, repr=False, compare=False)
    #: set by the scene's owner when nothing but the renderer being built reads the mesh arrays
    #: again: a renderer that copies the geometry and lends its own scene to placement may then call
    #: :meth:`release_mesh_arrays` as soon as it has its copy (the Mitsuba renderer does, before its
    #: BVH and texel atlas are built, so the arrays never coexist with them)
    geometry_disposable: bool = field(default=False, repr=False, compare=False)

    @property
    def num_triangles(self) -> int:
        if self.released is not None:
            return self.released[1]
        return sum(m.num_triangles for m in self.meshes)

    def bounds(self) -> np.ndarray:
        """[2, 3] axis-aligned bounds (min, max) of the vertices, world frame, metres (the vertices'
        dtype, float32 for loaded scenes); kept by :meth:`release_mesh_arrays`. Taken mesh by mesh
        (the min of the meshes' mins is the min of their concatenation: no copy of the vertices)."""
        if self.released is not None:
            return self.released[0].copy()
        vs = [m.vertices for m in self.meshes if len(m.vertices)]
        if not vs:
            raise ValueError(f"scene {self.scene_id!r} has no vertices")
        dtype = np.result_type(*vs)
        lo = np.min(np.stack([v.min(0) for v in vs]), axis=0).astype(dtype, copy=False)
        hi = np.max(np.stack([v.max(0) for v in vs]), axis=0).astype(dtype, copy=False)
        return np.stack([lo, hi])

    def release_mesh_arrays(self) -> None:
        """Drop the meshes (vertices, faces, uv, textures, colours, normals), keeping only what rig
        placement reads besides a ray caster: :meth:`bounds` ([2, 3], world frame, metres) and
        :attr:`num_triangles` (plus the id, flags, source and ``meta``, which stay). For a scene
        whose renderer holds its own copy
        of the geometry and lends its scene to placement (``omnibench.generate.shard_builder``):
        a caster built from the scene itself (``omnibench.rigs.raycast.MitsubaCaster``) finds no
        triangles afterwards."""
        if self.released is None:
            self.released = (self.bounds(), self.num_triangles)
        self.meshes = []


@dataclass
class HeaderFacts:
    """What a scene costs to render, read from its files' headers without building it (the dry run's
    input; ``SceneSource.header_facts``).

    triangles: faces of the scene (an OBJ n-gon counts once; glTF strips and fans as triangles).
    texture_sizes: (width, height) in texels of each distinct texture, before ``--texture-max-size``.
    file_bytes: size of the mesh file, 0 for a scene with no file (then its load time is the
        procedural rooms' measured one).
    estimated: not read from a file: a procedural scene's typical costs (the largest demo room's).
    """

    triangles: int
    texture_sizes: list[tuple[int, int]]
    file_bytes: int
    estimated: bool = False
