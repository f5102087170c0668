"""Geometry-only ray casting for placement: distance to the first hit and which side was hit.

Frames/units: world frame (Z-up, metres); directions must be unit length so ``t`` is a distance.
Uses Mitsuba's ``ray_intersect_preliminary`` (Embree on CPU), so placement needs what the default
renderer needs (LLVM >= 17 or CUDA; ``check_llvm`` explains a missing one).

Where the casts run: a renderer that ray-casts a Mitsuba scene lends it through the renderer
interface (``omnibench.render.base.IntersectionSceneLender``), and :func:`caster_for_renderer`
casts in that scene, so placement builds no second BVH (``omnibench render`` always goes this way
for the Mitsuba renderer). :class:`MitsubaCaster` builds a geometry-only Mitsuba scene of its own;
it exists for what has no such renderer: renderers that lend no scene (pyrender, which rasterises,
and plugins) and library calls of ``place_rig`` / ``sample_group_poses`` without ``caster=``
(:func:`get_caster` builds it and caches it while the scene is alive).

:meth:`_Caster.clearance_stats` casts many points x directions in one batch and reduces each point's
rays inside Dr.Jit (nearest hit, hit count, back-face hit count): only three numbers per point come
back to numpy. The kernel depends on nothing scene-specific but the Embree handle, so a new scene of
the same process reuses the compiled kernels.
"""

from __future__ import annotations

import functools
import math
import weakref
from dataclasses import dataclass

import numpy as np

from omnibench.errors import InputError
from omnibench.scenes.base import Scene


def _scene_arrays(scene: Scene):
    meshes = [m for m in scene.meshes if m.num_triangles > 0]
    if not meshes:
        raise InputError(f"scene {scene.scene_id!r} ({scene.source or scene.dataset}) has no triangles")
    return meshes


@dataclass
class ClearanceStats:
    """Per point, over its rays: ``nearest`` [M] float64 distance to the first hit (m, inf = no ray
    hit), ``hits`` [M] int64 rays that hit, ``back_hits`` [M] int64 hits on a triangle's back side."""

    nearest: np.ndarray
    hits: np.ndarray
    back_hits: np.ndarray


class _Caster:
    """Subclasses set ``_mi``, ``_dr``, ``_scene`` (a Mitsuba scene), ``_positions`` (Dr.Jit Float,
    3·N: vertex v's x, y, z at 3v..3v+2, world frame, metres) and ``_corners`` (Dr.Jit UInt32, 3·F:
    face f's vertex indices at 3f..3f+2, counter-clockwise seen from the front), faces numbered as
    :meth:`_face_index` numbers them. No per-face table: a hit face's normal is computed from its
    three vertices where it is needed (:meth:`hit_normals`)."""

    def _face_index(self, pi):
        """Global face index (Dr.Jit UInt32) of a preliminary intersection."""
        return pi.prim_index

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """origins, dirs [N, 3] (world, unit dirs) -> (t [N] float64, inf = miss; backface [N] bool,
        True where the ray hit a triangle's back side)."""
        d = np.asarray(dirs, np.float64)
        t, n = self._first_hits(np.asarray(origins, np.float64), d)
        hit = np.isfinite(t)
        back = np.zeros(len(t), dtype=bool)
        n, d = n[hit], d[hit]
        back[hit] = d[:, 0] * n[:, 0] + d[:, 1] * n[:, 1] + d[:, 2] * n[:, 2] > 0
        return t, back

    def _first_hits(self, origins, dirs):
        """(t [N] float64, inf = miss (:meth:`hit_distances`); n [N, 3] float64 unit normal of the hit
        face, world frame, 0 on a miss) of the rays ``origins`` + t·``dirs`` (world, metres; cast as
        float32)."""
        mi, dr = self._mi, self._dr
        F64 = self._float64()
        ray = mi.Ray3f(mi.Point3f(np.ascontiguousarray(origins.T, dtype=np.float32)),
                       mi.Vector3f(np.ascontiguousarray(dirs.T, dtype=np.float32)))
        pi = self._scene.ray_intersect_preliminary(ray, coherent=False)
        hit = pi.is_valid()
        a, n = self._hit_faces(self._face_index(pi), hit)
        o = tuple(F64(np.ascontiguousarray(origins[:, i])) for i in range(3))
        d = tuple(F64(np.ascontiguousarray(dirs[:, i])) for i in range(3))
        t = self.hit_distances(a, n, o, d, pi.t, hit)
        dr.eval(t, *n)
        return t.numpy(), np.stack([c.numpy() for c in n], axis=1)

    def hit_normals(self, face, active):
        """Unit normals (three Dr.Jit Float64 arrays x, y, z; world frame; front = counter-clockwise
        side) of the faces ``face`` (UInt32, numbered as :meth:`_face_index`) where ``active``,
        0 elsewhere and for degenerate faces, from the faces' three vertices gathered out of
        ``_corners`` / ``_positions`` (metres).

        The arithmetic of a numpy per-face table, operation for operation: float32 edges ``b - a``,
        ``c - a`` and their cross product (``numpy.cross``'s order), then the float64 norm and
        division (0 / 1 for a degenerate face), so every back-face decision is the one such a table
        gave; ``tests/test_placement_batched.py`` checks them bit for bit. Costs nothing per face
        of the scene: only the hit faces are gathered."""
        return self._hit_faces(face, active)[1]

    def _hit_faces(self, face, active):
        """(first corner of each face ``face`` as three Float64 arrays, metres; its unit normal as
        :meth:`hit_normals` returns it), both 0 where not ``active``."""
        mi, dr = self._mi, self._dr
        F64 = self._float64()
        corner = dr.gather(mi.Vector3u, self._corners, face, active)
        a, b, c = (dr.gather(mi.Vector3f, self._positions, corner[k], active) for k in range(3))
        e1, e2 = b - a, c - a
        n = (F64(e1.y * e2.z - e1.z * e2.y),    # numpy.cross's order of operations
             F64(e1.z * e2.x - e1.x * e2.z),
             F64(e1.x * e2.y - e1.y * e2.x))
        ln = dr.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
        ln = dr.select(ln > 0, ln, F64(1.0))
        return (F64(a.x), F64(a.y), F64(a.z)), tuple(x / ln for x in n)

    def hit_distances(self, a, n, o, d, t_embree, active):
        """Distances (Dr.Jit Float64, metres; inf where not ``active``) along the rays ``o`` + s·``d``
        (three Float64 arrays each; world frame, unit directions) to the planes of their hit faces
        (a corner ``a`` and unit normal ``n`` from :meth:`_hit_faces`), or Embree's float32
        ``t_embree`` where the face is degenerate or the ray runs along its plane.

        Embree's own distance comes from code chosen for the CPU's vector ISA, and its last bit
        differs between CPUs (AVX2 and AVX-512 machines disagree on some rays); this is float64
        arithmetic on the face's float32 vertices, IEEE operations in a fixed order (the LLVM
        backend fuses none), so with the same hit face every CPU gets the same distance: placement's
        poses and clearance decisions are made from it (docs/design.md §4)."""
        dr = self._dr
        F64 = self._float64()
        along = d[0] * n[0] + d[1] * n[1] + d[2] * n[2]
        s = ((a[0] - o[0]) * n[0] + (a[1] - o[1]) * n[1] + (a[2] - o[2]) * n[2]) / along
        s = dr.select(along != 0, s, F64(t_embree))
        return dr.select(active, s, F64(dr.inf))

    def _float64(self):
        return getattr(self._dr, self._mi.variant().split("_")[0]).ad.Float64

    def _device_dirs(self, dirs: np.ndarray):
        """``dirs`` as Dr.Jit arrays: float32 for the rays, float64 for the back-face test (the
        same values :meth:`cast` uses); the last set is cached (placement reuses one set)."""
        cached = getattr(self, "_dirs_cache", None)
        if cached is not None and cached[0].shape == dirs.shape and np.array_equal(cached[0], dirs):
            return cached[1]
        mi, dr = self._mi, self._dr
        F64 = self._float64()
        arrs = (tuple(mi.Float(np.ascontiguousarray(dirs[:, i], dtype=np.float32)) for i in range(3)),
                tuple(F64(np.ascontiguousarray(dirs[:, i], dtype=np.float64)) for i in range(3)))
        dr.eval(*arrs[0], *arrs[1])
        self._dirs_cache = (np.array(dirs, dtype=np.float64), arrs)
        return arrs

    def clearance_stats(self, points: np.ndarray, dirs: np.ndarray) -> ClearanceStats:
        """Cast every direction of ``dirs`` [D, 3] (unit, world) from every point of ``points``
        [M, 3] (world, metres) in one batch; see :class:`ClearanceStats`.

        Same rays and the same back-face test as :meth:`cast` of the M·D pairs (float32 rays,
        float64 dot product with the hit face's normal, :meth:`hit_normals`), reduced per point in Dr.Jit."""
        mi, dr = self._mi, self._dr
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        dirs = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
        M, D = len(points), len(dirs)
        if M == 0:
            z = np.zeros(0, dtype=np.int64)
            return ClearanceStats(np.zeros(0), z, z.copy())
        (dx, dy, dz), (ex, ey, ez) = self._device_dirs(dirs)
        F64 = self._float64()
        o64 = tuple(F64(np.ascontiguousarray(points[:, i])) for i in range(3))
        ox, oy, oz = (mi.Float(np.ascontiguousarray(points[:, i], dtype=np.float32)) for i in range(3))
        idx = dr.arange(mi.UInt32, M * D)
        pt = idx // D
        k = idx - pt * D
        ray = mi.Ray3f(mi.Point3f(dr.gather(mi.Float, ox, pt), dr.gather(mi.Float, oy, pt), dr.gather(mi.Float, oz, pt)),
                       mi.Vector3f(dr.gather(mi.Float, dx, k), dr.gather(mi.Float, dy, k), dr.gather(mi.Float, dz, k)))
        pi = self._scene.ray_intersect_preliminary(ray, coherent=False)
        hit = pi.is_valid()
        a, (n0, n1, n2) = self._hit_faces(self._face_index(pi), hit)
        e = (dr.gather(F64, ex, k), dr.gather(F64, ey, k), dr.gather(F64, ez, k))
        dot = e[0] * n0 + e[1] * n1 + e[2] * n2
        t = self.hit_distances(a, (n0, n1, n2), tuple(dr.gather(F64, c, pt) for c in o64), e, pi.t, hit)
        nhit = dr.select(hit, mi.UInt32(1), mi.UInt32(0))
        nback = dr.select(hit & (dot > 0), mi.UInt32(1), mi.UInt32(0))
        dr.eval(t, nhit, nback)
        nearest = dr.block_reduce(dr.ReduceOp.Min, t, D, mode="evaluated")
        hits = dr.block_reduce(dr.ReduceOp.Add, nhit, D, mode="evaluated")
        backs = dr.block_reduce(dr.ReduceOp.Add, nback, D, mode="evaluated")
        dr.eval(nearest, hits, backs)
        return ClearanceStats(nearest.numpy().astype(np.float64), hits.numpy().astype(np.int64),
                              backs.numpy().astype(np.int64))


class MitsubaCaster(_Caster):
    """A geometry-only Mitsuba scene of ``scene``'s meshes (world frame, metres; one shape per mesh; faces numbered
    mesh by mesh), for placement where no renderer lends its scene (see the module docstring).
    Besides the shapes it keeps the meshes' vertices and faces concatenated (``_positions``,
    ``_corners`` with vertex indices into the concatenation: 12 B a vertex + 12 B a face), from
    which :meth:`hit_normals` computes the hit faces' normals."""

    def __init__(self, scene: Scene):
        from omnibench.render.mitsuba_import import import_mitsuba

        mi, dr = import_mitsuba()
        self._mi, self._dr = mi, dr
        shapes, offsets, n = {}, [], 0
        meshes = _scene_arrays(scene)
        positions, corners, nv = [], [], 0
        for k, m in enumerate(meshes):
            V = np.asarray(m.vertices, dtype=np.float32)
            F = np.asarray(m.faces).astype(np.uint32)
            mesh = mi.Mesh(f"m{k}", len(V), len(F), has_vertex_normals=False, has_vertex_texcoords=False)
            p = mi.traverse(mesh)
            p["vertex_positions"] = mi.Float(V.ravel())
            p["faces"] = mi.UInt32(F.ravel())
            p.update()
            shapes[f"m{k}"] = mesh
            offsets.append(n)
            positions.append(V.ravel())
            corners.append((F + np.uint32(nv)).ravel())
            n += len(F)
            nv += len(V)
        self._positions = mi.Float(np.concatenate(positions))
        self._corners = mi.UInt32(np.concatenate(corners))
        del positions, corners
        self._scene = mi.load_dict({"type": "scene", **shapes})
        reg = [int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(shapes[f"m{k}"])).numpy()[0]) for k in range(len(shapes))]
        lut = np.zeros(max(reg) + 1, dtype=np.uint32)
        lut[reg] = np.asarray(offsets, dtype=np.uint32)
        self._offset_of_shape = mi.UInt32(lut)
        dr.eval(self._positions, self._corners, self._offset_of_shape)

    def _face_index(self, pi):
        mi, dr = self._mi, self._dr
        sid = dr.reinterpret_array(mi.UInt32, pi.shape)
        return dr.gather(mi.UInt32, self._offset_of_shape, sid, pi.is_valid()) + pi.prim_index


class SceneCaster(_Caster):
    """A caster over an already loaded one-mesh Mitsuba scene (the renderer's; world frame, metres): ``prim_index`` is
    the face index, and the hit faces' normals are gathered from that mesh's own vertex and face
    buffers (Dr.Jit arrays shared with the renderer: no copy, no per-face table)."""

    def __init__(self, mi, dr, mi_scene):
        self._mi, self._dr, self._scene = mi, dr, mi_scene
        shapes = mi_scene.shapes()
        if len(shapes) != 1:
            raise ValueError(f"SceneCaster needs a one-mesh scene, got {len(shapes)} shapes")
        params = mi.traverse(shapes[0])
        self._positions = params["vertex_positions"]
        self._corners = params["faces"]


_LENT: "weakref.WeakKeyDictionary[object, _Caster]" = weakref.WeakKeyDictionary()


def caster_for_renderer(renderer) -> _Caster | None:
    """The caster that ray-casts in ``renderer``'s own loaded scene, or None when the renderer
    lends none (it does not implement ``IntersectionSceneLender``, e.g. pyrender): built once per
    renderer and dropped with it."""
    from omnibench.render.base import IntersectionSceneLender

    if not isinstance(renderer, IntersectionSceneLender):
        return None
    try:
        cached = _LENT.get(renderer)
    except TypeError:  # not weak-referenceable: build one per call
        cached = None
    if cached is not None:
        return cached
    mi, dr, mi_scene, _V, _F = renderer.intersection_scene()
    caster = SceneCaster(mi, dr, mi_scene)
    try:
        _LENT[renderer] = caster
    except TypeError:
        pass
    return caster


_CACHE: dict[int, tuple[weakref.ref, _Caster]] = {}


def get_caster(scene: Scene) -> _Caster:
    """The cached :class:`MitsubaCaster` of ``scene``, for placement without a renderer's caster
    (built on first use; dropped when the scene is garbage-collected)."""
    key = id(scene)
    entry = _CACHE.get(key)
    if entry is not None and entry[0]() is scene:
        return entry[1]
    caster: _Caster = MitsubaCaster(scene)
    try:
        ref = weakref.ref(scene, lambda _r, k=key: _CACHE.pop(k, None))
    except TypeError:  # not weak-referenceable: do not cache
        return caster
    _CACHE[key] = (ref, caster)
    return caster


def fibonacci_directions(n: int) -> np.ndarray:
    """[n, 3] unit vectors spread evenly over the sphere (Fibonacci lattice); a fresh array each call."""
    return _fibonacci_directions(int(n)).copy()


@functools.lru_cache(maxsize=8)
def _fibonacci_directions(n: int) -> np.ndarray:
    # the directions decide placements, so their trigonometry is ``math``'s (glibc, the same on
    # every x86-64 CPU) rather than numpy's array routines, which dispatch per CPU
    i = np.arange(n, dtype=np.float64) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    c = np.array([math.cos(a) for a in phi])
    s = np.array([math.sin(a) for a in phi])
    return np.stack([r * c, r * s, z], axis=1)
