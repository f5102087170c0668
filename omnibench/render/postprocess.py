"""Steps every backend applies to its raw ray-cast result: range cap, optional noise, packaging.

Frames/units: ``depth`` is ERP range in metres along each view's rays (DESIGN §3), 0 = no hit.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from omnibench.errors import InputError
from omnibench.geometry import poses
from omnibench.render.base import RenderConfig, RenderedView


def validate_config(config: RenderConfig) -> None:
    """Reject render settings no backend can honour (named in the message)."""
    if int(config.height) != config.height or config.height < 2:
        raise InputError(f"RenderConfig.height must be an integer >= 2, got {config.height!r}")
    if not (config.max_range > 0 and np.isfinite(config.max_range)):
        raise InputError(f"RenderConfig.max_range must be a positive number of metres, got {config.max_range!r}")
    if not (0 <= config.depth_noise < 1):
        raise InputError(f"RenderConfig.depth_noise is a relative std in [0, 1), got {config.depth_noise!r}")


def validate_poses(T_world_cam: Sequence[np.ndarray]) -> np.ndarray:
    """Stack the poses to [S, 4, 4] float64 and check each is a rigid transform (world <- camera)."""
    T = np.asarray(np.stack([np.asarray(t, dtype=np.float64) for t in T_world_cam]) if len(T_world_cam)
                   else np.zeros((0, 4, 4)))
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise InputError(f"T_world_cam must be a list of 4x4 matrices, got shape {T.shape}")
    for s, t in enumerate(T):
        if not poses.is_rigid(t, atol=1e-5):
            raise InputError(f"T_world_cam[{s}] is not a rigid transform (rotation orthonormal, det +1): {t.tolist()}")
    return T


def finish_views(depth: np.ndarray, rgb: np.ndarray, config: RenderConfig, seed: int,
                 capped: bool = False) -> list[RenderedView]:
    """Apply the range cap and the optional multiplicative depth noise, split into views.

    depth: [S, H, W] float32 range (0 where the ray hit nothing); rgb: [S, H, W, 3] uint8 (contiguous).
    Hits beyond ``config.max_range`` become invalid (depth 0; ``capped`` says the backend did that
    already); their colour stays as rendered. Noise: depth *= 1 + depth_noise * N(0, 1), drawn from
    ``np.random.default_rng(seed)``, on valid pixels.
    """
    depth = np.asarray(depth, dtype=np.float32)
    valid = depth > 0
    if not capped:
        valid &= depth <= config.max_range
        depth = np.where(valid, depth, np.float32(0))
    if config.depth_noise > 0:
        rng = np.random.default_rng(seed)
        noise = rng.standard_normal(depth.shape).astype(np.float32)
        depth = depth * (1.0 + np.float32(config.depth_noise) * noise)
        valid &= depth > 0
        depth = np.where(valid, depth, np.float32(0)).astype(np.float32, copy=False)
    rgb = np.ascontiguousarray(rgb)
    return [RenderedView(rgb=rgb[s], depth=depth[s], valid=valid[s]) for s in range(depth.shape[0])]


def isolated_misses(hit: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices (s, v, u) of pixels of ``hit`` [S, H, W] that missed while all four neighbours hit
    (ERP columns wrap around; the first/last rows have no neighbour above/below and never qualify).

    Embree lets a few rays slip through the shared edge of two triangles (mitsuba3 #1149): on a
    closed mesh these show up as single-pixel holes. A real opening one pixel wide is
    indistinguishable at this resolution, so such pixels are re-cast with a slightly nudged ray.
    Only the misses are examined, so a closed scene costs one pass over the mask.
    """
    S, H, W = hit.shape
    flat = hit.reshape(-1)
    miss = np.flatnonzero(~flat)
    if miss.size == 0:
        return miss, miss, miss
    s, rem = np.divmod(miss, H * W)
    v, u = np.divmod(rem, W)
    inner = (v > 0) & (v < H - 1)
    s, v, u, miss = s[inner], v[inner], u[inner], miss[inner]
    row = miss - u
    ok = flat[miss - W] & flat[miss + W] & flat[row + (u - 1) % W] & flat[row + (u + 1) % W]
    return s[ok], v[ok], u[ok]
