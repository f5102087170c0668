"""Geometry-only ray casting for placement: distance to the first hit and which side was hit.

Frames/units: world frame (Z-up, metres); directions must be unit length so ``t`` is a distance.
Uses Mitsuba's ``ray_intersect_preliminary`` (Embree on CPU), so placement needs what the default
renderer needs (LLVM >= 17 or CUDA; ``check_llvm`` explains a missing one). One caster per scene
object is cached while the scene is alive.
"""

from __future__ import annotations

import weakref

import numpy as np

from omnibench.errors import InputError
from omnibench.scenes.base import Scene


def _scene_arrays(scene: Scene):
    meshes = [m for m in scene.meshes if m.num_triangles > 0]
    if not meshes:
        raise InputError(f"scene {scene.scene_id!r} ({scene.source or scene.dataset}) has no triangles")
    return meshes


class _Caster:
    normals: np.ndarray  # [F, 3] unit face normals (front = counter-clockwise side), global face order

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """origins, dirs [N, 3] (world, unit dirs) -> (t [N] float64, inf = miss; backface [N] bool,
        True where the ray hit a triangle's back side)."""
        t, face = self._first_hits(np.asarray(origins, np.float64), np.asarray(dirs, np.float64))
        hit = np.isfinite(t)
        back = np.zeros(len(t), dtype=bool)
        back[hit] = np.einsum("ij,ij->i", dirs[hit], self.normals[face[hit]]) > 0
        return t, back


def _face_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    n = np.cross(b - a, c - a).astype(np.float64)
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(ln > 0, ln, 1.0)


class MitsubaCaster(_Caster):
    def __init__(self, scene: Scene):
        from omnibench.render.mitsuba_backend import import_mitsuba

        mi, dr = import_mitsuba()
        self._mi, self._dr = mi, dr
        shapes, offsets, normals, n = {}, [], [], 0
        for k, m in enumerate(_scene_arrays(scene)):
            V = np.asarray(m.vertices, dtype=np.float32)
            F = np.asarray(m.faces).astype(np.uint32)
            mesh = mi.Mesh(f"m{k}", len(V), len(F), has_vertex_normals=False, has_vertex_texcoords=False)
            p = mi.traverse(mesh)
            p["vertex_positions"] = mi.Float(V.ravel())
            p["faces"] = mi.UInt32(F.ravel())
            p.update()
            shapes[f"m{k}"] = mesh
            offsets.append(n)
            normals.append(_face_normals(V, F))
            n += len(F)
        self._scene = mi.load_dict({"type": "scene", **shapes})
        reg = [int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(shapes[f"m{k}"])).numpy()[0]) for k in range(len(shapes))]
        lut = np.zeros(max(reg) + 1, dtype=np.uint32)
        lut[reg] = np.asarray(offsets, dtype=np.uint32)
        self._offset_of_shape = mi.UInt32(lut)
        self.normals = np.concatenate(normals)

    def _first_hits(self, origins, dirs):
        mi, dr = self._mi, self._dr
        ray = mi.Ray3f(mi.Point3f(np.ascontiguousarray(origins.T, dtype=np.float32)),
                       mi.Vector3f(np.ascontiguousarray(dirs.T, dtype=np.float32)))
        pi = self._scene.ray_intersect_preliminary(ray, coherent=False)
        hit = pi.is_valid()
        sid = dr.reinterpret_array(mi.UInt32, pi.shape)
        face = dr.gather(mi.UInt32, self._offset_of_shape, sid, hit) + pi.prim_index
        t = dr.select(hit, pi.t, dr.inf)
        dr.eval(t, face)
        return t.numpy().astype(np.float64), face.numpy().astype(np.int64)


_CACHE: dict[int, tuple[weakref.ref, _Caster]] = {}


def get_caster(scene: Scene) -> _Caster:
    """The cached caster of ``scene`` (built on first use; dropped when the scene is garbage-collected)."""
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
    """[n, 3] unit vectors spread evenly over the sphere (Fibonacci lattice)."""
    i = np.arange(n, dtype=np.float64) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
