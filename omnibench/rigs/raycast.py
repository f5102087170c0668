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
    """Subclasses set ``_mi``, ``_dr``, ``_scene`` (a Mitsuba scene), ``normals`` [F, 3] float64 unit
    face normals (front = counter-clockwise side) in the order :meth:`_face_index` numbers faces."""

    normals: np.ndarray

    def _face_index(self, pi):
        """Global face index (Dr.Jit UInt32) of a preliminary intersection."""
        return pi.prim_index

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """origins, dirs [N, 3] (world, unit dirs) -> (t [N] float64, inf = miss; backface [N] bool,
        True where the ray hit a triangle's back side)."""
        t, face = self._first_hits(np.asarray(origins, np.float64), np.asarray(dirs, np.float64))
        hit = np.isfinite(t)
        back = np.zeros(len(t), dtype=bool)
        n = self.normals[face[hit]]
        d = np.asarray(dirs, np.float64)[hit]
        back[hit] = d[:, 0] * n[:, 0] + d[:, 1] * n[:, 1] + d[:, 2] * n[:, 2] > 0
        return t, back

    def _first_hits(self, origins, dirs):
        mi, dr = self._mi, self._dr
        ray = mi.Ray3f(mi.Point3f(np.ascontiguousarray(origins.T, dtype=np.float32)),
                       mi.Vector3f(np.ascontiguousarray(dirs.T, dtype=np.float32)))
        pi = self._scene.ray_intersect_preliminary(ray, coherent=False)
        hit = pi.is_valid()
        face = self._face_index(pi)
        t = dr.select(hit, pi.t, dr.inf)
        dr.eval(t, face)
        return t.numpy().astype(np.float64), face.numpy().astype(np.int64)

    def _device_normals(self):
        """``normals`` as one Dr.Jit Float64 array of 3·F entries (face f at 3f..3f+2)."""
        if getattr(self, "_normals_dr", None) is None:
            self._normals_dr = self._float64()(np.ascontiguousarray(self.normals).ravel())
            self._dr.eval(self._normals_dr)
        return self._normals_dr

    def _alloc_normals(self, count: int) -> None:
        """Allocate ``normals`` [count, 3] float64 (uninitialised: the caller writes every row); on
        LLVM it is a view of the Dr.Jit array the batched casts gather from, so one copy exists."""
        from omnibench.render.mitsuba_import import host_writable

        arr, view = host_writable(self._mi, self._dr, self._float64(), 3 * count)
        self.normals = np.empty((count, 3), np.float64) if view is None else view.reshape(count, 3)
        self._normals_dr = None if view is None else arr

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
        float64 dot product with the face normal), reduced per point in Dr.Jit."""
        mi, dr = self._mi, self._dr
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        dirs = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
        M, D = len(points), len(dirs)
        if M == 0:
            z = np.zeros(0, dtype=np.int64)
            return ClearanceStats(np.zeros(0), z, z.copy())
        (dx, dy, dz), (ex, ey, ez) = self._device_dirs(dirs)
        nrm = self._device_normals()
        ox, oy, oz = (mi.Float(np.ascontiguousarray(points[:, i], dtype=np.float32)) for i in range(3))
        idx = dr.arange(mi.UInt32, M * D)
        pt = idx // D
        k = idx - pt * D
        ray = mi.Ray3f(mi.Point3f(dr.gather(mi.Float, ox, pt), dr.gather(mi.Float, oy, pt), dr.gather(mi.Float, oz, pt)),
                       mi.Vector3f(dr.gather(mi.Float, dx, k), dr.gather(mi.Float, dy, k), dr.gather(mi.Float, dz, k)))
        pi = self._scene.ray_intersect_preliminary(ray, coherent=False)
        hit = pi.is_valid()
        face = self._face_index(pi)
        F64 = self._float64()
        f3 = face * 3
        dot = (dr.gather(F64, ex, k) * dr.gather(F64, nrm, f3, hit)
               + dr.gather(F64, ey, k) * dr.gather(F64, nrm, f3 + 1, hit)
               + dr.gather(F64, ez, k) * dr.gather(F64, nrm, f3 + 2, hit))
        t = dr.select(hit, pi.t, dr.inf)
        nhit = dr.select(hit, mi.UInt32(1), mi.UInt32(0))
        nback = dr.select(hit & (dot > 0), mi.UInt32(1), mi.UInt32(0))
        dr.eval(t, nhit, nback)
        nearest = dr.block_reduce(dr.ReduceOp.Min, t, D, mode="evaluated")
        hits = dr.block_reduce(dr.ReduceOp.Add, nhit, D, mode="evaluated")
        backs = dr.block_reduce(dr.ReduceOp.Add, nback, D, mode="evaluated")
        dr.eval(nearest, hits, backs)
        return ClearanceStats(nearest.numpy().astype(np.float64), hits.numpy().astype(np.int64),
                              backs.numpy().astype(np.int64))


_NORMAL_CHUNK = 1 << 18   # faces per step: bounds the float64 temporaries of a multi-million-face mesh


def _face_normals(V: np.ndarray, F: np.ndarray, out: np.ndarray) -> None:
    """Unit face normals (front = counter-clockwise side; world frame) of the faces ``F`` [M, 3]
    (indices into ``V`` [N, 3] float32, metres) into ``out`` [M, 3] float64, in steps of
    ``_NORMAL_CHUNK`` faces (row by row the same arithmetic as one whole-array pass)."""
    for lo in range(0, len(F), _NORMAL_CHUNK):
        f = np.asarray(F[lo:lo + _NORMAL_CHUNK]).astype(np.int64)
        a, b, c = V[f[:, 0]], V[f[:, 1]], V[f[:, 2]]
        n = np.cross(b - a, c - a).astype(np.float64)
        ln = np.linalg.norm(n, axis=1, keepdims=True)
        out[lo:lo + len(f)] = n / np.where(ln > 0, ln, 1.0)


class MitsubaCaster(_Caster):
    """A geometry-only Mitsuba scene of ``scene``'s meshes (one shape per mesh; faces numbered
    mesh by mesh), for placement where no renderer lends its scene (see the module docstring)."""

    def __init__(self, scene: Scene):
        from omnibench.render.mitsuba_import import import_mitsuba

        mi, dr = import_mitsuba()
        self._mi, self._dr = mi, dr
        shapes, offsets, n = {}, [], 0
        meshes = _scene_arrays(scene)
        self._alloc_normals(sum(m.num_triangles for m in meshes))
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
            _face_normals(V, F, self.normals[n:n + len(F)])
            n += len(F)
        self._scene = mi.load_dict({"type": "scene", **shapes})
        reg = [int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(shapes[f"m{k}"])).numpy()[0]) for k in range(len(shapes))]
        lut = np.zeros(max(reg) + 1, dtype=np.uint32)
        lut[reg] = np.asarray(offsets, dtype=np.uint32)
        self._offset_of_shape = mi.UInt32(lut)

    def _face_index(self, pi):
        mi, dr = self._mi, self._dr
        sid = dr.reinterpret_array(mi.UInt32, pi.shape)
        return dr.gather(mi.UInt32, self._offset_of_shape, sid, pi.is_valid()) + pi.prim_index


class SceneCaster(_Caster):
    """A caster over an already loaded one-mesh Mitsuba scene (the renderer's): ``prim_index`` is
    the face index; ``V`` [N, 3] float32 and ``F`` [M, 3] are that mesh's vertices and faces."""

    def __init__(self, mi, dr, mi_scene, V: np.ndarray, F: np.ndarray):
        self._mi, self._dr, self._scene = mi, dr, mi_scene
        self._alloc_normals(len(F))
        _face_normals(np.asarray(V, np.float32), F, self.normals)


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
    mi, dr, mi_scene, V, F = renderer.intersection_scene()
    caster = SceneCaster(mi, dr, mi_scene, V, F)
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
