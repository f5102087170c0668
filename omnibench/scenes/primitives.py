"""Vectorized triangle-mesh primitives for the procedural scenes (boxes, walls, cylinders, spheres).

Frame and units: omnibench world (docs/design.md §3), metres, +Z up. Every primitive returns
``(vertices [N, 3] float64, faces [M, 3] int64, uv_m [N, 2] float64)`` where faces are
counter-clockwise seen from the side the surface faces (its front), and ``uv_m`` are texture
coordinates in *metres* laid out so that a texture is upright (v grows with +Z on vertical faces)
and un-mirrored when seen from the front. The scene builder divides ``uv_m`` by a material's tile
size (metres per texture repeat) to get ``SceneMesh.uv``.
"""

from __future__ import annotations

import math

import numpy as np

from omnibench.geometry import poses

Part = tuple[np.ndarray, np.ndarray, np.ndarray]

# Six axis-aligned faces of a box as (corner selector, du axis, dv axis); normal = du x dv points
# outward. A face's corners are p0, p0+du, p0+du+dv, p0+dv with p0 = lo + sel * (hi - lo).
_BOX_SEL = np.array([[1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 0], [0, 0, 1], [0, 1, 0]], float)
_BOX_DU = np.array([[0, 1, 0], [0, -1, 0], [-1, 0, 0], [1, 0, 0], [1, 0, 0], [1, 0, 0]], float)
_BOX_DV = np.array([[0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 1, 0], [0, -1, 0]], float)
_QUAD_ST = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
_QUAD_FACES = np.array([[0, 1, 2], [0, 2, 3]], np.int64)


def empty_part() -> Part:
    return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 2))


def concat_parts(parts: list[Part]) -> Part:
    """Concatenate parts into one, offsetting face indices."""
    parts = [p for p in parts if len(p[0])]
    if not parts:
        return empty_part()
    offsets = np.cumsum([0] + [len(p[0]) for p in parts[:-1]])
    V = np.concatenate([p[0] for p in parts])
    F = np.concatenate([p[1] + o for p, o in zip(parts, offsets)])
    UV = np.concatenate([p[2] for p in parts])
    return V, F, UV


def quads(p0: np.ndarray, du: np.ndarray, dv: np.ndarray) -> Part:
    """K planar quads [K, 3] corners p0, edges du and dv (metres); front side = du x dv.

    uv_m is the world position projected on the unit du / dv directions, so adjacent quads on
    one plane share a continuous texture.
    """
    p0 = np.atleast_2d(np.asarray(p0, float))
    du = np.atleast_2d(np.asarray(du, float))
    dv = np.atleast_2d(np.asarray(dv, float))
    k = p0.shape[0]
    V = (p0[:, None, :] + _QUAD_ST[None, :, 0:1] * du[:, None, :]
         + _QUAD_ST[None, :, 1:2] * dv[:, None, :])  # [K, 4, 3]
    eu = du / np.maximum(np.linalg.norm(du, axis=1, keepdims=True), 1e-12)
    ev = dv / np.maximum(np.linalg.norm(dv, axis=1, keepdims=True), 1e-12)
    UV = np.stack([np.einsum("kij,kj->ki", V, eu), np.einsum("kij,kj->ki", V, ev)], axis=-1)
    F = (_QUAD_FACES[None] + 4 * np.arange(k)[:, None, None]).reshape(-1, 3)
    return V.reshape(-1, 3), F, UV.reshape(-1, 2)


def boxes(lo: np.ndarray, hi: np.ndarray, inward: bool = False,
          skip_bottom: bool = False) -> Part:
    """N axis-aligned boxes [N, 3] min / max corners; 12 triangles each, normals outward
    (``inward=True`` flips them, for a closed room seen from inside). ``skip_bottom`` drops the
    face at z = lo (hidden when the box stands on the floor)."""
    lo = np.atleast_2d(np.asarray(lo, float))
    hi = np.atleast_2d(np.asarray(hi, float))
    d = hi - lo
    faces = np.arange(6) if not skip_bottom else np.array([0, 1, 2, 3, 4])
    p0 = lo[:, None, :] + _BOX_SEL[None, faces] * d[:, None, :]
    du = _BOX_DU[None, faces] * d[:, None, :]
    dv = _BOX_DV[None, faces] * d[:, None, :]
    V, F, UV = quads(p0.reshape(-1, 3), du.reshape(-1, 3), dv.reshape(-1, 3))
    if inward:
        F = F[:, ::-1].copy()
    return V, F, UV


def wall_with_openings(origin: np.ndarray, du_unit: np.ndarray, length: float, height: float,
                       openings: list[tuple[float, float, float]]) -> Part:
    """A vertical wall of ``length`` x ``height`` metres starting at floor point ``origin`` and
    running along the horizontal unit vector ``du_unit``; its front faces ``up x du_unit``.

    openings: (s0, s1, top) intervals along the wall (metres from ``origin``) cut from the floor
    up to ``top``; the wall keeps a lintel above each opening. Openings must not overlap.
    """
    origin = np.asarray(origin, float)
    du_unit = np.asarray(du_unit, float)
    up = np.array([0.0, 0.0, 1.0])
    p0s, dus, dvs = [], [], []

    def panel(s0: float, s1: float, z0: float, z1: float) -> None:
        if s1 - s0 > 1e-6 and z1 - z0 > 1e-6:
            p0s.append(origin + s0 * du_unit + z0 * up)
            dus.append((s1 - s0) * du_unit)
            dvs.append((z1 - z0) * up)

    cursor = 0.0
    for s0, s1, top in sorted(openings):
        s0, s1 = max(s0, 0.0), min(s1, length)
        panel(cursor, s0, 0.0, height)
        panel(s0, s1, min(top, height), height)
        cursor = max(cursor, s1)
    panel(cursor, length, 0.0, height)
    if not p0s:
        return empty_part()
    return quads(np.array(p0s), np.array(dus), np.array(dvs))


def frustum(center_xy: tuple[float, float], z0: float, z1: float, r0: float, r1: float,
            segments: int = 24, caps: bool = True) -> Part:
    """A vertical cylinder / cone frustum around ``center_xy`` from z0 (radius r0) to z1 (r1),
    normals outward, closed by caps where the radius is > 0."""
    cx, cy = center_xy
    th = np.linspace(0.0, 2 * np.pi, segments + 1)
    c, s = _cos_sin(th)
    ring0 = np.stack([cx + r0 * c, cy + r0 * s, np.full_like(th, z0)], -1)
    ring1 = np.stack([cx + r1 * c, cy + r1 * s, np.full_like(th, z1)], -1)
    V = np.concatenate([ring0, ring1])
    n = segments + 1
    k = np.arange(segments)
    # quad (b_k, b_k+1, t_k+1, t_k): du along +theta (CCW from above), dv up -> outward normal
    F = np.concatenate([np.stack([k, k + 1, n + k + 1], -1), np.stack([k, n + k + 1, n + k], -1)])
    rm = 0.5 * (r0 + r1)
    slant = math.hypot(z1 - z0, r1 - r0)
    UV = np.concatenate([np.stack([th * rm, np.zeros_like(th)], -1),
                         np.stack([th * rm, np.full_like(th, slant)], -1)])
    parts: list[Part] = [(V, F, UV)]
    if caps:
        ring = np.stack([c[:-1], s[:-1]], -1)
        for z, r, up in ((z1, r1, True), (z0, r0, False)):
            if r <= 1e-9:
                continue
            cv = np.concatenate([[[cx, cy, z]], np.column_stack([cx + r * ring[:, 0],
                                                                 cy + r * ring[:, 1],
                                                                 np.full(segments, z)])])
            j = np.arange(segments)
            a, b = 1 + j, 1 + (j + 1) % segments
            cf = np.stack([np.zeros_like(j), a, b], -1) if up else np.stack([np.zeros_like(j), b, a], -1)
            parts.append((cv, cf, cv[:, :2].copy()))
    return concat_parts(parts)


def sphere(center: tuple[float, float, float], radius: float, n_lon: int = 16,
           n_lat: int = 10) -> Part:
    """A UV sphere, normals outward; uv_m = (longitude, latitude) arc lengths in metres."""
    lon = np.linspace(0.0, 2 * np.pi, n_lon + 1)
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat + 1)
    LON, LAT = np.meshgrid(lon, lat, indexing="xy")  # [n_lat+1, n_lon+1]
    cos_lon, sin_lon = _cos_sin(LON)
    cos_lat, sin_lat = _cos_sin(LAT)
    V = np.stack([cos_lat * cos_lon, cos_lat * sin_lon, sin_lat], -1)
    V = np.asarray(center, float) + radius * V.reshape(-1, 3)
    UV = np.stack([LON * radius, LAT * radius], -1).reshape(-1, 2)
    i, j = np.meshgrid(np.arange(n_lat), np.arange(n_lon), indexing="ij")
    a = i * (n_lon + 1) + j
    b = a + 1
    c = a + (n_lon + 1)
    d = c + 1
    # (a, b, d, c): du along +lon (CCW from above), dv along +lat -> outward normal
    F = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    # drop the degenerate triangles at the poles
    tri = V[F]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return V, F[area > 1e-12 * radius * radius], UV


def transform(part: Part, yaw: float = 0.0, translate=(0.0, 0.0, 0.0)) -> Part:
    """Rotate a part by ``yaw`` radians about +Z (through the origin), then translate (metres)."""
    V, F, UV = part
    R = poses.rot_z(float(yaw))
    return poses.matmul(V, R.T) + np.asarray(translate, float), F, UV


def _cos_sin(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Element-wise cos and sin (radians) from ``math``: scenes decide placements, and glibc gives
    the same bits on every x86-64 CPU where numpy's array routines dispatch per CPU."""
    a = np.asarray(angles, dtype=np.float64)
    flat = a.ravel().tolist()
    return (np.array([math.cos(x) for x in flat]).reshape(a.shape),
            np.array([math.sin(x) for x in flat]).reshape(a.shape))
