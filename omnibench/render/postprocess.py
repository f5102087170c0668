"""Steps every backend applies to its raw ray-cast result: range cap, optional noise, packaging.

Frames/units: ``depth`` is ERP range in metres along each view's rays (docs/design.md §3), 0 = no hit.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from omnibench.errors import InputError
from omnibench.geometry import poses
from omnibench.render.base import RenderConfig, RenderedView


#: The longest side of a native view (pixels), as ``geometry.erp.MAX_HEIGHT`` bounds an ERP view.
MAX_NATIVE_SIZE = 8192


def validate_config(config: RenderConfig) -> None:
    """Reject render settings no backend can honour (named in the message)."""
    if int(config.height) != config.height or config.height < 2:
        raise InputError(f"RenderConfig.height must be an integer >= 2, got {config.height!r}")
    if not (config.max_range > 0 and np.isfinite(config.max_range)):
        raise InputError(f"RenderConfig.max_range must be a positive number of metres, got {config.max_range!r}")
    if not (0 <= config.depth_noise < 1):
        raise InputError(f"RenderConfig.depth_noise is a relative std in [0, 1), got {config.depth_noise!r}")
    from omnibench.render.supersample import strata

    strata(config.spp)  # raises for a bad sample count
    if config.native:
        if isinstance(config.native_size, bool) or not isinstance(config.native_size, int) \
                or not 2 <= config.native_size <= MAX_NATIVE_SIZE:
            raise InputError(f"--native-size must be an integer in 2..{MAX_NATIVE_SIZE} (pixels), "
                             f"got {config.native_size!r}")
        if not (isinstance(config.native_scale, (int, float)) and 0 < config.native_scale <= 8):
            raise InputError(f"--native-scale must be a number in (0, 8], got {config.native_scale!r}")


def validate_poses(T_world_cam: Sequence[np.ndarray]) -> np.ndarray:
    """Stack the poses to [S, 4, 4] float64 and check each is a rigid transform (world <- camera)."""
    T = np.asarray(np.stack([np.asarray(t, dtype=np.float64) for t in T_world_cam]) if len(T_world_cam)
                   else np.zeros((0, 4, 4)))
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise InputError(f"T_world_cam must be a list of 4x4 matrices, got shape {T.shape}")
    if not _all_rigid(T, atol=1e-5):   # batched fast path; the per-pose check below names the culprit
        for s, t in enumerate(T):
            if not poses.is_rigid(t, atol=1e-5):
                raise InputError(f"T_world_cam[{s}] is not a rigid transform (rotation orthonormal, det +1): {t.tolist()}")
    return T


def _all_rigid(T: np.ndarray, atol: float) -> bool:
    """``poses.is_rigid`` for a whole [S, 4, 4] stack at once (same tests and tolerances)."""
    if not np.all(np.isfinite(T)):
        return False
    R = T[:, :3, :3]
    eye = np.eye(3)
    last = np.array([0.0, 0.0, 0.0, 1.0])
    return bool(np.all(np.abs(R @ R.transpose(0, 2, 1) - eye) <= atol + 1e-5 * eye)
                and np.all(np.abs(np.linalg.det(R) - 1.0) < atol)
                and np.all(np.abs(T[:, 3] - last) <= atol + 1e-5 * last))


def finish_views(depth, rgb, config: RenderConfig, seed: int, capped: bool = False,
                 valid=None) -> list[RenderedView]:
    """Apply the range cap and the optional multiplicative depth noise, split into views.

    depth: [S, H, W] float32 range (0 where the ray hit nothing), or a sequence of S [H, W] arrays;
    rgb: [S, H, W, 3] uint8, or a sequence of S [H, W, 3] arrays. Views are returned without copies
    where the inputs already have the output type and layout.
    Hits beyond ``config.max_range`` become invalid (depth 0; ``capped`` says the backend did that
    already); their colour stays as rendered. ``valid``: the backend's ``depth > 0`` mask ([S, H, W]
    bool, or per-view arrays), if it has one (only with ``capped``; it may be modified in place).
    Noise: depth *= 1 + depth_noise * N(0, 1), one [S, H, W] draw from
    ``np.random.default_rng(seed)``, on valid pixels.
    """
    if valid is not None and not capped:
        raise InputError("finish_views: a precomputed valid mask needs capped=True")
    S = len(depth)
    noise = None
    if config.depth_noise > 0 and S:
        shape = (S,) + np.shape(depth[0])
        noise = np.random.default_rng(seed).standard_normal(shape).astype(np.float32)
    views = []
    for s in range(S):
        d = np.asarray(depth[s], dtype=np.float32)
        ok = d > 0 if valid is None else np.asarray(valid[s], dtype=bool)
        if not capped:
            ok &= d <= config.max_range
            d = np.where(ok, d, np.float32(0))
        if noise is not None:
            d = d * (1.0 + np.float32(config.depth_noise) * noise[s])
            ok &= d > 0
            d = np.where(ok, d, np.float32(0)).astype(np.float32, copy=False)
        views.append(RenderedView(rgb=np.ascontiguousarray(rgb[s], dtype=np.uint8), depth=d, valid=ok))
    return views


def isolated_misses(hit: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices (s, v, u) of pixels of ``hit`` [S, H, W] that missed while all four neighbours hit
    (ERP columns wrap around; the first/last rows have no neighbour above/below and never qualify).

    Embree lets a few rays slip through the shared edge of two triangles (mitsuba3 #1149): on a
    closed mesh these show up as single-pixel holes. A real opening one pixel wide is
    indistinguishable at this resolution, so such pixels are re-cast with a slightly nudged ray.
    Only the misses are examined, so a closed scene costs one pass over the mask.
    """
    flat = hit.reshape(-1)
    return isolated_among(np.flatnonzero(~flat), flat.__getitem__, hit.shape)


def isolated_among(miss: np.ndarray, is_hit, shape: tuple[int, int, int]):
    """:func:`isolated_misses` given the flat indices ``miss`` of all misses of an [S, H, W] stack
    (``shape``) and ``is_hit(flat_indices) -> bool array``, so a backend can find its misses
    in whatever form its result has without building a full-size mask first."""
    S, H, W = shape
    if miss.size == 0:
        return miss, miss, miss
    s, rem = np.divmod(miss, H * W)
    v, u = np.divmod(rem, W)
    inner = (v > 0) & (v < H - 1)
    s, v, u, miss = s[inner], v[inner], u[inner], miss[inner]
    row = miss - u
    ok = is_hit(miss - W) & is_hit(miss + W) & is_hit(row + (u - 1) % W) & is_hit(row + (u + 1) % W)
    return s[ok], v[ok], u[ok]
