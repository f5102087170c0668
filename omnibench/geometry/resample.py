"""Resampling images between projections: calibrated camera <-> ERP, camera -> camera, ERP -> ERP,
ERP -> pinhole.

Frames and units (docs/design.md §3):

* Camera images use the OpenCV/Kalibr pixel convention of :mod:`omnibench.geometry.cameras`
  (centres at integers); ERP images use the ERP convention of :mod:`omnibench.geometry.erp`
  (W = 2H, centres at +0.5). Coordinates of ERP pixels are turned into ``cv2.remap`` coordinates
  by :func:`omnibench.geometry.cameras.pixel_centers_erp_to_opencv`, the one conversion point.
* ``R_erp_cam`` (3x3) rotates camera-frame vectors into the ERP's frame: d_erp = R_erp_cam @ d_cam
  (None = identity: the ERP is in the camera's own frame). Both frames share the camera centre.
* Depth images hold **range** in metres (0 = invalid). A rotation about the common centre leaves
  range unchanged, so depth resamples like any other image (use ``mode="nearest"``).

Every map is computed vectorized from the exact per-pixel rays (float64): the target pixel's ray
goes through the source model's ``project`` and the source image is sampled there. ``bilinear``
uses ``cv2.remap`` (INTER_LINEAR); ``nearest`` picks the source pixel that contains the sample
point with a numpy gather (exact tie rule, any dtype and channel count, bool masks included).
Pixels without a valid source sample are 0 in the output and False in the returned ``valid``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from omnibench.errors import InputError
from omnibench.geometry import erp
from omnibench.geometry.cameras import (CameraModel, Pinhole, pixel_centers_erp_to_opencv,
                                        pixel_centers_opencv_to_erp)
from omnibench.geometry.poses import rot_x, rot_y

_MODES = ("bilinear", "nearest")


# ----------------------------------------------------------------------------- low-level sampling
def _check_mode(mode: str) -> None:
    if mode not in _MODES:
        raise InputError(f"resampling mode must be one of {_MODES}, got {mode!r}")


def _rotation(R, what: str = "R_erp_cam") -> np.ndarray:
    if R is None:
        return np.eye(3)
    R = np.asarray(R, dtype=np.float64)
    if R.shape == (4, 4):
        R = R[:3, :3]
    if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise InputError(f"{what} must be a 3x3 rotation matrix, got {np.array2string(R, precision=4)}")
    return R


def _sample_opencv(image: np.ndarray, x: np.ndarray, y: np.ndarray, ok: np.ndarray, mode: str,
                   src_valid: np.ndarray | None = None) -> np.ndarray:
    """Sample ``image`` at OpenCV-convention coordinates (x, y) [h, w]; entries with ``ok`` False
    are 0. Coordinates outside the image clamp to the border (only reached by ``ok`` points that
    lie within half a pixel of the edge). ``src_valid`` ([h, w] bool, optional): source pixels that
    hold data; bilinear then averages over the valid neighbours only (normalized interpolation), so
    the black outside a fisheye's image circle does not bleed into the rim."""
    import cv2

    h, w = image.shape[:2]
    if mode == "bilinear" and src_valid is not None and not src_valid.all():
        if image.dtype == np.bool_:
            raise InputError("bilinear resampling of a boolean mask: use mode='nearest'")
        m = src_valid.astype(np.float32)
        weighted = image.astype(np.float32) * (m if image.ndim == 2 else m[..., None])
        num = _sample_opencv(weighted, x, y, ok, mode)
        den = _sample_opencv(m, x, y, ok, mode)
        den = den if image.ndim == 2 else den[..., None]
        out = np.where(den > 1e-6, num / np.maximum(den, 1e-6), 0.0)
        if np.issubdtype(image.dtype, np.integer):
            info = np.iinfo(image.dtype)
            out = np.clip(np.rint(out), info.min, info.max)
        out = out.astype(image.dtype)
        out[~ok] = 0
        return out
    xs = np.where(ok, x, 0.0)
    ys = np.where(ok, y, 0.0)
    if mode == "nearest":
        # the pixel containing the point: floor in the corner convention (= round to nearest centre)
        ix = np.clip(np.floor(pixel_centers_opencv_to_erp(xs)).astype(np.int64), 0, w - 1)
        iy = np.clip(np.floor(pixel_centers_opencv_to_erp(ys)).astype(np.int64), 0, h - 1)
        out = image[iy, ix]
    else:
        src = image
        dtype = src.dtype
        if dtype == np.bool_:
            raise InputError("bilinear resampling of a boolean mask: use mode='nearest'")
        if dtype not in (np.uint8, np.uint16, np.int16, np.float32, np.float64):
            src = src.astype(np.float32)
        # cv2.remap wants 2D float32 maps with sides < 32767: lay the sample points out in rows
        shape = xs.shape
        n = xs.size
        cols = min(max(n, 1), 4096)
        rows = -(-n // cols)
        mx = np.zeros(rows * cols, np.float32)
        my = np.zeros(rows * cols, np.float32)
        mx[:n], my[:n] = xs.reshape(-1), ys.reshape(-1)
        mx, my = mx.reshape(rows, cols), my.reshape(rows, cols)
        chans = 1 if src.ndim == 2 else src.shape[2]
        # cv2.remap handles at most 4 channels at a time
        parts = [src] if src.ndim == 2 or chans <= 4 else [np.ascontiguousarray(src[..., i:i + 4])
                                                           for i in range(0, chans, 4)]
        outs = []
        for part in parts:
            o = cv2.remap(part, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            outs.append(o.reshape(rows * cols, -1)[:n])
        out = np.concatenate(outs, axis=-1)
        out = out.reshape(shape + image.shape[2:]).astype(dtype, copy=False)
    out = np.array(out)
    out[~ok] = 0
    return out


def _pad_erp(image: np.ndarray) -> np.ndarray:
    """ERP padded by one pixel on every side with its true spherical neighbours: columns wrap in
    longitude; the row above the top row is the top row shifted by half a turn (the neighbour across
    the pole), likewise at the bottom. Bilinear sampling of the padded image is seamless."""
    h, w = image.shape[:2]
    top = np.roll(image[:1], w // 2, axis=1)
    bottom = np.roll(image[-1:], w // 2, axis=1)
    rows = np.concatenate([top, image, bottom], axis=0)
    return np.concatenate([rows[:, -1:], rows, rows[:, :1]], axis=1)


def _check_erp(image: np.ndarray, what: str = "ERP image") -> tuple[int, int]:
    image = np.asarray(image)
    if image.ndim not in (2, 3) or image.shape[1] != 2 * image.shape[0]:
        raise InputError(f"{what} must be [H, 2H] or [H, 2H, C] (ERP, W = 2H), got shape {image.shape}")
    return image.shape[0], image.shape[1]


def sample_erp(erp_image: np.ndarray, rays: np.ndarray, mode: str = "bilinear", ok: np.ndarray | None = None) -> np.ndarray:
    """Sample an ERP image [H, 2H(, C)] along rays [..., 3] given in the ERP's frame (OpenCV axes,
    any positive length). Returns [..., (C)]; entries with ``ok`` False (or non-finite rays) are 0.
    Bilinear sampling wraps in longitude and across the poles."""
    _check_mode(mode)
    erp_image = np.asarray(erp_image)
    h, w = _check_erp(erp_image)
    rays = np.asarray(rays, dtype=np.float64)
    lead = rays.shape[:-1]
    r2 = rays.reshape(-1, 3)
    good = np.all(np.isfinite(r2), axis=-1) & (np.linalg.norm(r2, axis=-1) > 0)
    if ok is not None:
        good &= np.asarray(ok, dtype=bool).reshape(-1)
    r2 = np.where(good[:, None], r2, np.array([0.0, 0.0, 1.0]))
    if mode == "nearest":  # the pixel containing the ray, exactly as erp.ray_to_pixel_index
        u, v = erp.ray_to_pixel_index(r2, h, w)
        out = np.array(erp_image[v, u])
        out[~good] = 0
        return out.reshape(lead + erp_image.shape[2:])
    x, y = erp.ray_to_pixel(r2, h, w)
    # one pixel of padding on each side: padded OpenCV coordinate = ERP coordinate - 0.5 + 1
    xo = pixel_centers_erp_to_opencv(x) + 1.0
    yo = pixel_centers_erp_to_opencv(y) + 1.0
    out = _sample_opencv(_pad_erp(erp_image), xo[None, :], yo[None, :], good[None, :], mode)
    return out.reshape(lead + erp_image.shape[2:])


# ----------------------------------------------------------------------------- camera <-> ERP
def camera_to_erp(image: np.ndarray, camera: CameraModel, erp_height: int, R_erp_cam=None,
                  mode: str = "bilinear") -> tuple[np.ndarray, np.ndarray]:
    """Resample a calibrated camera image [h, w(, C)] to an ERP image [H, 2H(, C)].

    Frames: the ERP is centred on the camera; ``R_erp_cam`` rotates camera-frame vectors into the
    ERP frame (None: the ERP is in the camera frame, so its centre column is the optical axis).
    Each ERP pixel's exact ray is projected with ``camera.project``; the pixel is valid when that
    projection is valid *and* lands inside the image ([-0.5, w-0.5) x [-0.5, h-0.5), OpenCV
    convention). Invalid pixels are 0. Colour: ``mode="bilinear"`` (interpolating only between image
    pixels whose centre has a valid ray, so nothing from outside the image circle bleeds in); depth
    (range, metres) or labels: ``mode="nearest"``. Returns (erp_image with the input dtype, valid [H, 2H] bool).
    """
    _check_mode(mode)
    image = np.asarray(image)
    if image.ndim not in (2, 3) or image.shape[:2] != (camera.height, camera.width):
        raise InputError(f"camera_to_erp: image shape {image.shape} does not match the camera's "
                         f"{camera.width}x{camera.height} (width x height)")
    R = _rotation(R_erp_cam)
    rays_erp = erp.ray_grid(erp_height, dtype=np.float64)
    rays_cam = rays_erp @ R  # d_cam = R^T d_erp, for row vectors
    px, valid = camera.project(rays_cam)
    valid &= camera.in_image(px)
    src_valid = camera.valid_pixel_mask() if mode == "bilinear" else None
    out = _sample_opencv(image, px[..., 0], px[..., 1], valid, mode, src_valid)
    return out, valid


def erp_to_camera(erp_image: np.ndarray, camera: CameraModel, R_erp_cam=None,
                  mode: str = "bilinear") -> tuple[np.ndarray, np.ndarray]:
    """Resample an ERP image [H, 2H(, C)] into a calibrated camera's image [h, w(, C)].

    Frames as in :func:`camera_to_erp`. Each camera pixel centre (OpenCV convention) is unprojected
    with ``camera.unproject``, rotated into the ERP frame and the ERP sampled there (bilinear wraps
    in longitude and across the poles). Pixels whose unprojection is invalid (outside the model's
    image circle) are 0 / False. Returns (image with the input dtype, valid [h, w] bool).
    """
    _check_mode(mode)
    R = _rotation(R_erp_cam)
    rays_cam, valid = camera.ray_grid()
    out = sample_erp(erp_image, rays_cam @ R.T, mode, ok=valid)
    return out, valid


def camera_to_camera(image: np.ndarray, src: CameraModel, dst: CameraModel, R_src_dst=None,
                     mode: str = "bilinear", src_valid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Resample an image [h, w(, C)] of camera ``src`` into camera ``dst``'s image [h', w'(, C)]
    (e.g. a fisheye into another fisheye or a rectified projection).

    Frames: both cameras share their centre; ``R_src_dst`` rotates ``dst``-frame vectors into the
    ``src`` frame, d_src = R_src_dst @ d_dst (None: the same frame). Each ``dst`` pixel centre
    (OpenCV convention) is unprojected, rotated and projected with ``src.project``; it is valid when
    both are valid, the projection lands inside ``src``'s image and, when ``src_valid`` [h, w] bool
    is given, the source pixel containing it is True there (e.g. the FOV cone of a native image).
    Bilinear interpolates only between source pixels that hold data (``src_valid``, else the
    pixels whose centre has a ray), so nothing from outside an image circle bleeds in; depth
    (range, metres: unchanged by a rotation about the centre) or labels: ``mode="nearest"``.
    Returns (image with the input dtype, valid [h', w'] bool); invalid pixels are 0."""
    _check_mode(mode)
    image = np.asarray(image)
    if image.ndim not in (2, 3) or image.shape[:2] != (src.height, src.width):
        raise InputError(f"camera_to_camera: image shape {image.shape} does not match the source camera's "
                         f"{src.width}x{src.height} (width x height)")
    if src_valid is not None and np.shape(src_valid) != (src.height, src.width):
        raise InputError(f"camera_to_camera: src_valid shape {np.shape(src_valid)} does not match the source "
                         f"camera's {src.width}x{src.height}")
    R = _rotation(R_src_dst, "R_src_dst")
    rays_dst, valid = dst.ray_grid()
    px, ok = src.project(np.nan_to_num(rays_dst) @ R.T)
    valid = valid & ok & src.in_image(px)
    have = src.valid_pixel_mask() if src_valid is None else np.asarray(src_valid, dtype=bool)
    if src_valid is not None:
        valid &= _sample_opencv(have, px[..., 0], px[..., 1], valid, "nearest")
    out = _sample_opencv(image, px[..., 0], px[..., 1], valid, mode, have if mode == "bilinear" else None)
    return out, valid


def erp_to_pinhole(erp_image: np.ndarray, fov_deg: float, size, yaw: float = 0.0, pitch: float = 0.0,
                   mode: str = "bilinear") -> tuple[np.ndarray, np.ndarray, Pinhole, np.ndarray]:
    """Cut an undistorted pinhole view out of an ERP image (for pinhole baselines: VGGT, stereo).

    ``fov_deg``: horizontal field of view in degrees (< 180); ``size``: ``w`` (square) or ``(w, h)``
    in pixels; square pixels, principal point at the image centre. ``yaw``, ``pitch`` in **radians**:
    the view's optical axis points at ERP longitude ``yaw`` (positive = towards the ERP's +x) and
    latitude ``pitch`` (positive = up); roll is zero. So ``R_erp_cam = rot_y(yaw) @ rot_x(pitch)``.
    Returns (image, valid, the Pinhole model, R_erp_cam); pixel (i, j) of the image has ray
    ``R_erp_cam @ pinhole.unproject((i, j))`` in the ERP frame. Depth sampled from a range ERP stays
    range (convert with :func:`range_to_zdepth` for z-depth).
    """
    if abs(yaw) > 2 * math.pi + 1e-9 or abs(pitch) > math.pi / 2 + 1e-9:
        raise InputError(f"erp_to_pinhole: yaw/pitch are radians (|yaw| <= 2 pi, |pitch| <= pi/2); got "
                         f"yaw={yaw}, pitch={pitch} (degrees passed by mistake?)")
    w, h = (int(size), int(size)) if np.ndim(size) == 0 else (int(size[0]), int(size[1]))
    cam = Pinhole.from_fov(fov_deg, w, h)
    R = rot_y(yaw) @ rot_x(pitch)
    image, valid = erp_to_camera(erp_image, cam, R, mode)
    return image, valid, cam, R


# ----------------------------------------------------------------------------- ERP -> ERP
class ErpWarp(NamedTuple):
    """Result of :func:`erp_to_erp` on the destination ERP grid [H, 2H].

    image: warped image (input dtype) or None when no image was given; depth: range in metres from
    the destination centre (float32, 0 = invalid) or None; valid: bool [H, 2H].
    """

    image: np.ndarray | None
    depth: np.ndarray | None
    valid: np.ndarray


def erp_to_erp(erp_image: np.ndarray | None, T_dst_src, mode: str = "bilinear", depth: np.ndarray | None = None,
               valid: np.ndarray | None = None, footprint="auto") -> ErpWarp:
    """Move an ERP view to another centre/orientation: ``T_dst_src`` (4x4, metres) maps points in the
    source camera frame to the destination frame (p_dst = R p_src + t).

    * Pure rotation (t = 0): exact inverse resampling — every destination pixel's ray is rotated into
      the source (d_src = R^T d_dst) and the source sampled there (``mode`` for the image, nearest
      for ``depth`` and ``valid``). Range is rotation-invariant, so depth values are unchanged.
    * Translation (t != 0): needs ``depth`` (source range, metres). Every valid source pixel becomes
      the 3D point p_src = depth * d_src, is moved to the destination frame and forward-splatted with
      :func:`omnibench.geometry.splat.splat_to_erp` (z-buffer: the nearest surface wins; footprint
      ``"auto"`` grows where the destination sees a surface magnified; colour = mean over the winning
      surface's samples, so ``mode`` does not apply). Disocclusions — destination pixels that see
      surfaces hidden from the source, or outside the source's valid pixels — get no point: they
      are 0 in image and depth and False in ``valid``; nothing is invented (no hole filling).

    ``valid`` (optional, [H, 2H] bool): the source pixels to use (e.g. a FOV mask; also depth > 0).
    Returns :class:`ErpWarp` (image, depth, valid) on the destination grid, same height as the source.
    """
    _check_mode(mode)
    T = np.asarray(T_dst_src, dtype=np.float64)
    if T.shape != (4, 4):
        raise InputError(f"erp_to_erp: T_dst_src must be 4x4, got shape {T.shape}")
    R = _rotation(T[:3, :3], "T_dst_src rotation")
    t = T[:3, 3]
    ref = erp_image if erp_image is not None else depth
    if ref is None:
        raise InputError("erp_to_erp: give an image, a depth map or both")
    h, w = _check_erp(np.asarray(ref), "erp_to_erp input")
    for name, arr in (("depth", depth), ("valid", valid), ("image", erp_image)):
        if arr is not None and np.asarray(arr).shape[:2] != (h, w):
            raise InputError(f"erp_to_erp: {name} has shape {np.asarray(arr).shape}, expected [{h}, {w}, ...]")
    src_ok = np.ones((h, w), dtype=bool) if valid is None else np.asarray(valid, dtype=bool).copy()
    if depth is not None:
        depth = np.asarray(depth, dtype=np.float32)
        src_ok &= np.isfinite(depth) & (depth > 0)

    if np.linalg.norm(t) == 0.0:
        rays_src = erp.ray_grid(h, dtype=np.float64) @ R  # d_src = R^T d_dst (row vectors)
        ok = sample_erp(src_ok, rays_src, "nearest")
        img = None if erp_image is None else sample_erp(erp_image, rays_src, mode, ok=ok)
        dep = None if depth is None else sample_erp(depth, rays_src, "nearest", ok=ok)
        return ErpWarp(img, dep, ok)

    if depth is None:
        raise InputError("erp_to_erp: a translation needs the source depth (range) to move points; "
                         "for points at infinity pass T_dst_src with zero translation")
    from omnibench.geometry.splat import splat_to_erp

    rays = erp.ray_grid(h, dtype=np.float64)[src_ok]
    rng_src = depth[src_ok].astype(np.float64)
    pts = (rays * rng_src[:, None]) @ R.T + t
    vals = None
    if erp_image is not None:
        img = np.asarray(erp_image)
        vals = img[src_ok].reshape(pts.shape[0], -1).astype(np.float32)
    ref = None
    if footprint == "auto":
        # footprint k ~ how many destination pixels one source pixel covers: the range ratio times
        # the ERP stretch of longitude (source pixels near the equator are wider than destination
        # pixels near a pole), plus one so that a mere re-gridding (ratio ~ 1, e.g. a rotation) gets
        # k = 3 and leaves no cracks; splat_to_erp turns reference / range into k.
        rng_dst = np.linalg.norm(pts, axis=-1)
        cos_src = np.cos(erp.ray_to_angles(rays)[1])
        cos_dst = np.maximum(np.cos(erp.ray_to_angles(pts)[1]), math.sin(math.pi / (2 * h)))
        ref = rng_src * np.maximum(1.0, cos_src / cos_dst) + rng_dst
    res = splat_to_erp(pts, h, values=vals, footprint=footprint, reference_range=ref)
    out_img = None
    if erp_image is not None:
        v = res.values.reshape((h, w) + np.asarray(erp_image).shape[2:])
        if np.issubdtype(np.asarray(erp_image).dtype, np.integer):
            info = np.iinfo(np.asarray(erp_image).dtype)
            v = np.clip(np.rint(v), info.min, info.max)
        out_img = v.astype(np.asarray(erp_image).dtype)
        out_img[~res.hit] = 0
    return ErpWarp(out_img, res.range.astype(np.float32), res.hit)


# ----------------------------------------------------------------------------- depth conventions
def range_to_zdepth(range_image: np.ndarray, camera: CameraModel) -> np.ndarray:
    """Range (metres along each pixel's ray) -> z-depth (metres along the optical axis) for the
    image of ``camera`` [h, w]; 0 stays 0, pixels without a valid ray become 0."""
    rays, ok = camera.ray_grid()
    z = np.where(ok, np.asarray(range_image, dtype=np.float64) * np.where(ok, rays[..., 2], 0.0), 0.0)
    return z.astype(np.float32)


def zdepth_to_range(z_image: np.ndarray, camera: CameraModel) -> np.ndarray:
    """z-depth (metres along +z, the output of pinhole methods) -> range (metres along each ray) for
    the image of ``camera`` [h, w]; 0 stays 0, pixels whose ray has z <= 0 become 0."""
    rays, ok = camera.ray_grid()
    rz = np.where(ok, rays[..., 2], 0.0)
    ok &= rz > 1e-12
    r = np.where(ok, np.asarray(z_image, dtype=np.float64) / np.where(ok, rz, 1.0), 0.0)
    return r.astype(np.float32)
