"""Antialiased colour (``--spp N``) and surface normals (``--normals``): the backend-independent parts.

Sub-pixel samples (docs/rendering.md "Antialiased colour"): pixel (u, v) covers the continuous ERP
pixel square [u, u+1) x [v, v+1) (centre at +0.5, docs/design.md §3). ``N`` samples are stratified
on an ``a x b`` grid of that square (a·b = N, as square as N allows) and jittered uniformly inside
each stratum, independently per pixel (the same pattern in every view of a group), from a PCG32
stream per pixel seeded by (group seed, ``SAMPLE_STREAM``) (so a group's colour is reproducible
and the depth-noise stream is untouched). Colours are averaged in
linear light (the sRGB transfer function, IEC 61966-2-1) and encoded back to sRGB uint8. Depth,
validity and every mask stay those of the pixel-centre ray, so ground truth never mixes two
surfaces at an edge; a ray that misses contributes black, as a missed centre ray shows.

Normals: unit vectors in each view's camera frame (OpenCV: +x right, +y down, +z forward), turned
to face the camera (n · ray < 0), zero where the view is invalid.
"""

from __future__ import annotations

import math

import numpy as np

from omnibench.errors import InputError

#: Second word of the sub-pixel jitter seed (the first is the group seed).
SAMPLE_STREAM = 0x5BB1
MAX_SPP = 256


def strata(spp: int) -> tuple[int, int]:
    """(columns a, rows b) of the stratification grid: a·b = spp, a >= b, as square as possible."""
    if not isinstance(spp, (int, np.integer)) or isinstance(spp, bool) or not 1 <= spp <= MAX_SPP:
        raise InputError(f"spp must be an integer in 1..{MAX_SPP}, got {spp!r}")
    b = int(math.isqrt(int(spp)))
    while spp % b:
        b -= 1
    return int(spp) // b, b


def srgb_to_linear_table() -> np.ndarray:
    """[256] float32: the linear-light value of each 8-bit sRGB code (IEC 61966-2-1)."""
    c = np.arange(256, dtype=np.float64) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def edge_interior(valid: np.ndarray) -> np.ndarray:
    """[S, H, W] bool: pixels whose centre ray and its four neighbours' (columns wrap) hit. A
    sub-pixel sample that misses there is an Embree edge miss (the single-ray holes
    ``postprocess.isolated_misses`` describes), not sky, and takes the centre colour."""
    v = np.asarray(valid, dtype=bool)
    inner = v.copy()
    inner[:, 1:] &= v[:, :-1]
    inner[:, :-1] &= v[:, 1:]
    inner &= np.roll(v, 1, axis=2) & np.roll(v, -1, axis=2)
    return inner


def world_to_camera_normals(n_world: np.ndarray, T_world_cam: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Unit normals [S, H, W, 3] (world frame) -> camera frame float32, zero where not ``valid``.

    T_world_cam [S, 4, 4]: camera OpenCV -> world; n_cam = R_world_cam^T n_world."""
    R = np.asarray(T_world_cam, dtype=np.float64)[:, :3, :3]
    n = np.einsum("sji,shwj->shwi", R, n_world.astype(np.float64))
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.where(norm > 0, n / np.where(norm > 0, norm, 1.0), 0.0)
    n[~np.asarray(valid, bool)] = 0.0
    return n.astype(np.float32)
