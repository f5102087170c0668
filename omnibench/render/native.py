"""Native views (``render --native``): what each rig camera itself sees, ray-cast per pixel.

Frames and units: a camera model (``omnibench.geometry.cameras``) maps pixel (u, v) — column, row,
0-based, centres at integers (OpenCV / Kalibr convention) — to a unit ray in the camera frame
(OpenCV: +x right, +y down, +z forward); the view's pose ``T_world_cam`` takes it into the Z-up world
(metres). Native depth is the range in metres along that ray, 0 where the pixel is invalid: outside
the model's valid region (no ray maps there), outside the camera's FOV cone (full angle ``fov_deg``
about +z, docs/design.md §3), or no hit within the range cap.

Exact, not resampled: every pixel's ray comes from the model's own ``unproject``, cast by the same
renderer as the ERP views (``CameraRayCaster``), so no ERP image is interpolated. Colour with
``spp`` > 1 is the linear-light mean of stratified sub-pixel samples, as ERP views have
(``omnibench.render.supersample``): pixel (u, v) covers [u - 0.5, u + 0.5) x [v - 0.5, v + 0.5); a
sample whose ray is invalid, or an edge miss inside a surface, takes the centre colour. Embree edge
misses of centre rays (a miss whose four image neighbours hit) are re-cast 1e-4 px off centre, as
for ERP views.

Which camera a view renders (:func:`native_camera`): a calibrated camera (Kalibr camchain, or a rig
YAML's ``camera:``) in its own model, scaled by ``native_scale`` (``CameraModel.resized``); a
FOV-only camera (random, ring or plain fixed rigs) as :func:`equidistant_for_fov`.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from omnibench.errors import InputError
from omnibench.geometry.cameras import CameraModel, Equidistant
from omnibench.records import NativeView
from omnibench.render.base import CameraRayCaster, RenderConfig
from omnibench.render.postprocess import MAX_NATIVE_SIZE, finish_views

#: Second word of the native sub-pixel jitter seed (the first is the group seed), and of the
#: native depth noise; distinct from the ERP streams so that adding --native changes no ERP pixel.
NATIVE_SAMPLE_STREAM = 0x4E41
NATIVE_NOISE_STREAM = 0x4E4E
#: Ray grids kept per process (a fixed rig needs one per camera; random FOVs miss anyway), and the
#: bytes they may hold together (20 B a valid pixel: a 2048² fisheye is ~66 MB).
_CACHE_SIZE = 16
_CACHE_BYTES = 256 * 2**20
#: Pixels of a centre ray re-cast for an edge miss move this far off the centre (pixels).
_NUDGE_PX = 1e-4


def equidistant_for_fov(fov_deg: float, size: int) -> Equidistant:
    """The ``size`` x ``size`` equidistant fisheye whose image circle (diameter ``size`` pixels,
    centred) spans the cone of full angle ``fov_deg`` degrees: r = f·θ with f = (size / 2) / θ_max,
    θ_max = fov / 2, principal point at the image centre ((size - 1) / 2, OpenCV convention)."""
    theta_max = math.radians(float(fov_deg)) / 2.0
    f = (size / 2.0) / theta_max
    c = (size - 1) / 2.0
    return Equidistant(f, f, c, c, size, size)


def native_camera(model: CameraModel | None, fov_deg: float, config: RenderConfig) -> CameraModel:
    """The camera a view's native image is rendered in: ``model`` at ``config.native_scale`` times
    its resolution (intrinsics scaled in the corner convention, ``CameraModel.resized``), or, for a
    FOV-only camera (``model`` None), ``equidistant_for_fov(fov_deg, config.native_size)``."""
    if model is None:
        return equidistant_for_fov(fov_deg, config.native_size)
    scale = float(config.native_scale)
    if scale == 1.0:
        return model
    w, h = max(1, round(model.width * scale)), max(1, round(model.height * scale))
    if max(w, h) > MAX_NATIVE_SIZE:
        raise InputError(f"--native-scale {scale:g}: {model.width}x{model.height} -> {w}x{h} exceeds "
                         f"{MAX_NATIVE_SIZE} pixels a side")
    try:
        return model.resized(w, h)
    except InputError as e:
        raise InputError(f"--native-scale {scale:g}: {model.width}x{model.height} -> {w}x{h}: {e}") from None


def native_cameras(models: Sequence[CameraModel | None], fov_deg: Sequence[float],
                   config: RenderConfig) -> list[CameraModel]:
    """:func:`native_camera` of every view: ``models`` per view (empty: every camera FOV-only)."""
    models = list(models) or [None] * len(fov_deg)
    return [native_camera(m, float(f), config) for m, f in zip(models, fov_deg)]


@dataclass(frozen=True)
class NativeRays:
    """The rays of one native camera: ``index`` [N] int64 flat pixel indices (row-major) of the
    valid pixels, ``directions`` [N, 3] float32 unit rays in the camera frame (OpenCV), and the
    grid the indices point into (``height`` x ``width``)."""

    index: np.ndarray
    directions: np.ndarray
    height: int
    width: int


_ray_cache: "OrderedDict[tuple, NativeRays]" = OrderedDict()


def _key(camera: CameraModel, fov_deg: float) -> tuple:
    return (type(camera).__name__, camera.width, camera.height, repr(sorted(camera.to_dict().items())),
            float(fov_deg))


def in_fov(rays: np.ndarray, fov_deg: float) -> np.ndarray:
    """Bool [...]: unit camera-frame rays [..., 3] within the cone of full angle ``fov_deg`` about +z
    (the angle test as a cosine comparison; every ray is inside at 360 degrees)."""
    if fov_deg >= 360.0:
        return np.ones(rays.shape[:-1], dtype=bool)
    return rays[..., 2] >= math.cos(math.radians(fov_deg) / 2.0)


def valid_rays(camera: CameraModel, pixels: np.ndarray, fov_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """(rays [..., 3] float64 unit, camera frame; valid [...] bool) of OpenCV-convention ``pixels``
    [..., 2]: the model's unprojection, valid where it is and the ray lies in the FOV cone."""
    rays, ok = camera.unproject(pixels)
    with np.errstate(invalid="ignore"):
        ok = ok & in_fov(np.nan_to_num(rays), fov_deg)
    return rays, ok


def native_rays(camera: CameraModel, fov_deg: float) -> NativeRays:
    """The pixel-centre rays of ``camera``'s valid pixels within ``fov_deg`` (cached per camera)."""
    key = _key(camera, fov_deg)
    hit = _ray_cache.get(key)
    if hit is not None:
        _ray_cache.move_to_end(key)
        return hit
    rays, ok = valid_rays(camera, camera.pixel_grid(), fov_deg)
    index = np.flatnonzero(ok.reshape(-1))
    dirs = np.ascontiguousarray(rays.reshape(-1, 3)[index], dtype=np.float32)
    for a in (index, dirs):
        a.setflags(write=False)
    out = NativeRays(index=index, directions=dirs, height=camera.height, width=camera.width)
    _ray_cache[key] = out
    while len(_ray_cache) > 1 and (len(_ray_cache) > _CACHE_SIZE or sum(
            r.index.nbytes + r.directions.nbytes for r in _ray_cache.values()) > _CACHE_BYTES):
        _ray_cache.popitem(last=False)
    return out


def render_native(caster: CameraRayCaster, T_world_cam: np.ndarray, cameras: Sequence[CameraModel],
                  fov_deg: Sequence[float], config: RenderConfig, seed: int = 0) -> list[NativeView]:
    """One :class:`NativeView` per pose of ``T_world_cam`` [S, 4, 4] (camera OpenCV -> world Z-up,
    metres): ``cameras[s]`` ray-cast by ``caster`` within ``fov_deg[s]`` degrees (see the module
    docstring); ``seed`` drives the sub-pixel jitter and the optional depth noise."""
    if not isinstance(caster, CameraRayCaster):
        raise InputError(f"--native: renderer {getattr(caster, 'name', type(caster).__name__)!r} cannot cast "
                         "the rays of a camera model; use --renderer mitsuba")
    views = []
    for s, (camera, fov) in enumerate(zip(cameras, fov_deg)):
        views.append(_render_one(caster, np.asarray(T_world_cam[s], dtype=np.float64), camera, float(fov),
                                 config, seed, s))
    return views


def _render_one(caster: CameraRayCaster, T: np.ndarray, camera: CameraModel, fov: float,
                config: RenderConfig, seed: int, view: int) -> NativeView:
    """View ``view`` of a group: centre rays, edge-miss re-cast, optional antialiasing and noise."""
    rays = native_rays(camera, fov)
    h, w = rays.height, rays.width
    rng_, rgb_, nrm_ = caster.cast_camera_rays(T, rays.directions, config.max_range, config.normals)
    depth = np.zeros(h * w, dtype=np.float32)
    rgb = np.zeros((h * w, 3), dtype=np.uint8)
    depth[rays.index] = rng_
    _scatter_rows(rgb, rays.index, rgb_)
    normals = None
    if nrm_ is not None:
        normals = np.zeros((h * w, 3), dtype=np.float32)
        _scatter_rows(normals, rays.index, nrm_)
    _recast_edge_misses(caster, T, camera, config, rays, depth, rgb, normals)
    depth, rgb = depth.reshape(h, w), rgb.reshape(h, w, 3)
    if config.spp > 1:
        rgb = _antialias(caster, T, camera, fov, config, seed, view, rays, rgb, depth > 0)
    if config.depth_noise > 0:   # the ERP views' noise rule, on this view's own stream
        depth = finish_views([depth], [rgb], config, (int(seed), NATIVE_NOISE_STREAM, view), capped=True)[0].depth
    if normals is not None:
        normals = normals.reshape(h, w, 3)
        normals[~(depth > 0)] = 0.0
    return NativeView(rgb=rgb, depth=depth, camera=camera, normals=normals)


def _scatter_rows(dst: np.ndarray, index: np.ndarray, rows: np.ndarray) -> None:
    """``dst[index] = rows`` for C-contiguous [N, C] arrays of one dtype, each row moved as one
    opaque item (numpy's 2-D fancy assignment is several times slower per row)."""
    item = np.dtype((np.void, dst.dtype.itemsize * dst.shape[1]))
    dst.view(item).reshape(-1)[index] = np.ascontiguousarray(rows, dtype=dst.dtype).view(item).reshape(-1)


def _neighbours_set(mask: np.ndarray) -> np.ndarray:
    """[h, w] bool: pixels whose four image neighbours (up, down, left, right; none across the image
    border, unlike an ERP's wrapping columns) are all set in ``mask`` [h, w]; border pixels False."""
    out = np.zeros_like(mask, dtype=bool)
    out[1:-1, 1:-1] = mask[:-2, 1:-1] & mask[2:, 1:-1] & mask[1:-1, :-2] & mask[1:-1, 2:]
    return out


def _recast_edge_misses(caster, T, camera, config, rays: NativeRays, depth, rgb, normals) -> None:
    """Re-cast, 1e-4 px off centre, the valid pixels that missed while their four image neighbours
    hit (Embree edge misses, see ``postprocess.isolated_misses``); writes ``depth``/``rgb``/``normals``
    (flat, row-major) in place. A pixel that misses again stays invalid."""
    h, w = rays.height, rays.width
    hit = depth.reshape(h, w) > 0
    inner = _neighbours_set(hit)
    candidates = np.zeros(h * w, dtype=bool)
    candidates[rays.index] = True
    flat = np.flatnonzero(candidates & inner.reshape(-1) & ~hit.reshape(-1))
    if flat.size == 0:
        return
    v, u = np.divmod(flat, w)
    px = np.stack([u + _NUDGE_PX, v + _NUDGE_PX], axis=-1).astype(np.float64)
    dirs, ok = camera.unproject(px)
    flat, dirs = flat[ok], np.ascontiguousarray(dirs[ok], dtype=np.float32)
    if flat.size == 0:
        return
    r, c, n = caster.cast_camera_rays(T, dirs, config.max_range, normals is not None)
    depth[flat] = r
    _scatter_rows(rgb, flat, c)
    if normals is not None:
        _scatter_rows(normals, flat, n)


def _antialias(caster, T, camera, fov, config, seed, view, rays: NativeRays, centre: np.ndarray,
               valid: np.ndarray) -> np.ndarray:
    """[h, w, 3] uint8: the linear-light mean of ``config.spp`` stratified sub-pixel samples per
    valid pixel (invalid pixels stay black). A sample whose ray is invalid or that misses where
    the centre and its four neighbours hit (an edge miss, ``supersample.edge_interior``) takes the
    centre colour; another miss contributes black, as a missed centre ray shows."""
    from omnibench.render.supersample import strata, srgb_to_linear_table

    a, b = strata(config.spp)
    h, w = rays.height, rays.width
    v0, u0 = np.divmod(rays.index, w)
    to_linear = srgb_to_linear_table()
    flat_centre = centre.reshape(-1, 3)[rays.index]
    inner = (valid & _neighbours_set(valid)).reshape(-1)[rays.index]
    jitter = np.random.default_rng((int(seed), NATIVE_SAMPLE_STREAM, view))
    acc = np.zeros((rays.index.size, 3), dtype=np.float32)
    for k in range(config.spp):
        i, j = k % a, k // a
        r = jitter.random((rays.index.size, 2))
        px = np.stack([u0 - 0.5 + (i + r[:, 0]) / a, v0 - 0.5 + (j + r[:, 1]) / b], axis=-1)
        dirs, ok = valid_rays(camera, px, fov)
        colour = flat_centre.copy()
        if ok.any():
            rng_, c, _ = caster.cast_camera_rays(T, np.ascontiguousarray(dirs[ok], dtype=np.float32),
                                                 config.max_range)
            miss = (rng_ <= 0) & ~np.any(c, axis=-1)
            c = np.where((miss & inner[ok])[:, None], flat_centre[ok], c)
            colour[ok] = c
        acc += to_linear[colour]
    x = np.clip(acc / config.spp, 0.0, 1.0)
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)
    out = np.zeros((h * w, 3), dtype=np.uint8)
    _scatter_rows(out, rays.index, np.clip(np.round(srgb * 255.0), 0, 255).astype(np.uint8))
    return out.reshape(h, w, 3)
