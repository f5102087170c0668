"""Stereo rectification of a camera pair seen through ERP images, and disparity -> ERP range.

Frames and units (docs/design.md §3): camera frames are OpenCV (+x right, +y down, +z forward), poses are
``T_ref_cam`` 4x4 float64 in metres (view 0 = reference), depth is *range* in metres, 0 = none.

A rectified pair has one **rectified frame** ("rect"), a rotation of both cameras chosen so that

* +x_rect is the baseline direction, from the left camera's centre to the right camera's centre;
* +z_rect is the bisector of the two cameras' optical axes made orthogonal to the baseline (then
  turned about the baseline so that the rows cover the part of the sphere both cameras see);
* +y_rect = z_rect x x_rect (right-handed, "down" when the rig is level).

Two projections of that frame are offered; in both, **epipolar lines are image rows** and the right
image is the left one shifted to the left by the disparity (the convention of every stereo matcher):

* ``spherical`` (Cassini / transverse equirectangular): a ray d = (x, y, z) in the rect frame has
  column angle alpha = asin(x) in [-pi/2, pi/2] (angle from the plane normal to the baseline) and row
  angle psi = atan2(y, z) (rotation about the baseline: the epipolar plane). One angular step per
  pixel on both axes. The angular disparity is delta = alpha_left - alpha_right > 0 and the triangle
  (left centre, right centre, point) gives, by the law of sines,
  ``range_left = B * cos(alpha_left - delta) / sin(delta)``. This covers every direction but the two
  epipoles (alpha = +-90 deg, where depth is ill-conditioned; ``alpha_max_deg`` crops them).
* ``pinhole``: an ideal pinhole looking along +z_rect, limited to < 180 deg (in practice ~ 90-120 deg),
  z = f * B / d and range = z * |(x/z, y/z, 1)|.

Rectified images are sampled from the views' ERP images, or from the cameras' own images in their own
models (:func:`rectify_camera_images`), through :mod:`omnibench.geometry.resample` (the rectified
projection is a :class:`~omnibench.geometry.cameras.CameraModel`), ranges go back to the
left view's ERP grid by the same module and to the right view's grid (a different centre) through
:func:`omnibench.geometry.splat.splat_to_erp`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from omnibench.errors import InputError
from omnibench.geometry import erp
from omnibench.geometry.cameras import CameraModel, Pinhole

PROJECTIONS = ("spherical", "pinhole")


class CassiniCamera(CameraModel):
    """The spherical (Cassini) rectified projection as a camera model (see the module docstring).

    Plane coordinates m = (alpha, psi) in radians, alpha = atan2(x, hypot(y, z)), psi = atan2(y, z);
    pixel = (fx * alpha + cx, fy * psi + cy) in the OpenCV convention (centres at integers), with
    fx = fy = 1 / angular step. Every direction projects validly (360 deg); pixels whose row angle
    leaves (-pi, pi] or column angle leaves [-pi/2, pi/2] do not unproject.
    """

    model_name = "cassini"

    @classmethod
    def from_angles(cls, step: float, alpha_min: float, psi_min: float, width: int, height: int) -> "CassiniCamera":
        """Camera whose pixel (0, 0) covers [alpha_min, alpha_min + step) x [psi_min, psi_min + step)."""
        f = 1.0 / step
        return cls(f, f, -alpha_min * f - 0.5, -psi_min * f - 0.5, width, height)

    def _extra_params(self):
        return {}

    @property
    def max_fov_deg(self) -> float:
        return 360.0

    @property
    def step(self) -> float:
        """Angular size of a pixel (radians) along both axes."""
        return 1.0 / self.fx

    def _to_plane(self, p):
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        alpha = np.arctan2(x, np.hypot(y, z))
        psi = np.arctan2(y, z)
        n = np.sqrt(x * x + y * y + z * z)
        return np.stack([alpha, psi], axis=-1), n > 0

    def _from_plane(self, m):
        alpha, psi = m[..., 0], m[..., 1]
        valid = (np.abs(alpha) <= math.pi / 2) & (psi > -math.pi - 1e-12) & (psi <= math.pi + 1e-12)
        ca = np.cos(alpha)
        return np.stack([np.sin(alpha), ca * np.sin(psi), ca * np.cos(psi)], axis=-1), valid


@dataclass
class RectifiedPair:
    """A rectified stereo pair of views ``left`` and ``right`` of a group.

    camera: the rectified projection (a :class:`CassiniCamera` or a :class:`Pinhole`), shared by the
        two rectified images (pixel grid and OpenCV convention of that model).
    R_left_rect / R_right_rect: rotate rect-frame vectors into the left / right camera frame.
    baseline: distance between the two camera centres (metres); the right centre is at
        ``baseline * x_rect`` in the left-centred rect frame.
    """

    projection: str
    left: int
    right: int
    camera: CameraModel
    R_left_rect: np.ndarray
    R_right_rect: np.ndarray
    baseline: float

    @property
    def height(self) -> int:
        return self.camera.height

    @property
    def width(self) -> int:
        return self.camera.width

    def rays(self) -> np.ndarray:
        """Unit rays [h, w, 3] of the rectified pixel centres in the rect frame (NaN where none)."""
        return self.camera.ray_grid()[0]

    def disparity_scale(self) -> float:
        """Radians of angular disparity per pixel (spherical) or the focal length in pixels (pinhole)."""
        return self.camera.step if self.projection == "spherical" else self.camera.fx

    def max_disparity_px(self, min_range: float) -> float:
        """Largest disparity (pixels) of a point at range >= ``min_range`` metres from the left camera
        anywhere in the rectified image (spherical: atan(B / r) at alpha = 0; pinhole: f B / z at the
        smallest z, z = r at the image centre)."""
        if min_range <= 0:
            raise InputError(f"min_range must be positive, got {min_range}")
        if self.projection == "spherical":
            return math.atan2(self.baseline, min_range) / self.camera.step
        return self.camera.fx * self.baseline / min_range

    def disparity_to_range(self, disparity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Disparity [h, w] in pixels on the left rectified image -> range [h, w] (metres) from the
        left camera along each left rectified ray, and validity (disparity > 0, finite, in front).

        Spherical: delta = disparity * step, range = B cos(alpha - delta) / sin(delta) (law of sines).
        Pinhole: z = f B / disparity, range = z * |(mx, my, 1)|.
        """
        disp = np.asarray(disparity, dtype=np.float64)
        if disp.shape != (self.height, self.width):
            raise InputError(f"disparity has shape {disp.shape}, the rectified pair is {self.height}x{self.width}")
        rays = self.rays()
        with np.errstate(invalid="ignore", divide="ignore"):
            if self.projection == "spherical":
                alpha = np.arcsin(np.clip(rays[..., 0], -1.0, 1.0))
                delta = disp * self.camera.step
                rng = self.baseline * np.cos(alpha - delta) / np.sin(delta)
                ok = (delta > 0) & (delta < math.pi / 2 + alpha)
            else:
                z = self.camera.fx * self.baseline / disp
                rng = z / rays[..., 2]
                ok = disp > 0
        ok &= np.isfinite(rng) & (rng > 0)
        return np.where(ok, rng, 0.0).astype(np.float32), ok

    def range_to_disparity(self, range_left: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`disparity_to_range`: range [h, w] from the left camera (metres, 0 = none) ->
        disparity in pixels (0 where no range). Used to build ground-truth disparity for oracle checks
        and to size disparity searches."""
        r = np.asarray(range_left, dtype=np.float64)
        rays = self.rays()
        P = rays * r[..., None]
        Pr = P - np.array([self.baseline, 0.0, 0.0])
        with np.errstate(invalid="ignore", divide="ignore"):
            if self.projection == "spherical":
                a_l = np.arcsin(np.clip(rays[..., 0], -1.0, 1.0))
                a_r = np.arctan2(Pr[..., 0], np.hypot(Pr[..., 1], Pr[..., 2]))
                d = (a_l - a_r) / self.camera.step
            else:
                d = self.camera.fx * self.baseline / P[..., 2]
        ok = (r > 0) & np.isfinite(d)
        return np.where(ok, d, 0.0).astype(np.float32)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _rect_basis(x_axis: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """R_ref_rect with columns (x, y, z): x = baseline, z = ``forward`` orthogonalised to x."""
    z = forward - np.dot(forward, x_axis) * x_axis
    if np.linalg.norm(z) < 1e-6:  # optical axes along the baseline: any normal will do
        helper = np.array([0.0, 0.0, 1.0]) if abs(x_axis[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
        z = helper - np.dot(helper, x_axis) * x_axis
    z = _unit(z)
    y = np.cross(z, x_axis)
    return np.stack([x_axis, y, z], axis=1)


def _sees(R_cam_rect: np.ndarray, rays_rect: np.ndarray, fov_deg: float) -> np.ndarray:
    """Rays [..., 3] (rect frame) inside a camera's FOV cone (docs/design.md §3), directions only."""
    if fov_deg >= 360.0:
        return np.ones(rays_rect.shape[:-1], dtype=bool)
    d = rays_rect @ R_cam_rect.T
    return erp.angle_to_axis(d) <= math.radians(fov_deg) / 2.0


def _covered_arc(rows_seen: np.ndarray) -> tuple[int, int] | None:
    """Smallest circular run of rows holding every True entry: (start, length), None if none."""
    n = len(rows_seen)
    if not rows_seen.any():
        return None
    if rows_seen.all():
        return 0, n
    # the longest circular run of False rows is the gap left out
    doubled = np.concatenate([~rows_seen, ~rows_seen])
    best_len, best_end, run = 0, 0, 0
    for i, f in enumerate(doubled):  # 2 * (coarse row count) iterations, not pixels
        run = run + 1 if f else 0
        if run > best_len and run <= n:
            best_len, best_end = run, i
    start = (best_end + 1) % n
    return start, n - best_len


def rectify_pair(T_ref_left: np.ndarray, T_ref_right: np.ndarray, step: float,
                 fov_left: float = 360.0, fov_right: float = 360.0, projection: str = "spherical",
                 alpha_max_deg: float = 80.0, pinhole_fov_deg: float = 110.0,
                 left: int = 0, right: int = 1, min_baseline: float = 1e-4) -> RectifiedPair:
    """Rectify the pair (left, right) given their poses ``T_ref_cam`` (metres, OpenCV frames).

    step: angular size of a rectified pixel in radians (the ERP's pi / H, or finer to oversample).
    fov_left / fov_right: the cameras' fields of view (degrees); the spherical image keeps only the
        rows (epipolar planes) where both cameras see something, and columns with |alpha| <=
        ``alpha_max_deg`` (away from the epipoles).
    projection: ``spherical`` (near-full coverage) or ``pinhole`` (a ``pinhole_fov_deg`` square view
        along the bisector, pixel size ``step`` at its centre).
    Raises :class:`InputError` when the baseline is shorter than ``min_baseline`` metres or the two
    cameras share no field of view.
    """
    if projection not in PROJECTIONS:
        raise InputError(f"unknown rectification {projection!r}; choose one of {', '.join(PROJECTIONS)}")
    T_ref_left = np.asarray(T_ref_left, dtype=np.float64)
    T_ref_right = np.asarray(T_ref_right, dtype=np.float64)
    b = T_ref_right[:3, 3] - T_ref_left[:3, 3]
    B = float(np.linalg.norm(b))
    if B < min_baseline:
        raise InputError(f"views {left} and {right} are {B * 1000:.3g} mm apart: stereo needs a baseline "
                         f"(at least {min_baseline * 1000:.3g} mm)")
    x_axis = b / B
    forward = T_ref_left[:3, 2] + T_ref_right[:3, 2]
    if np.linalg.norm(forward) < 1e-6:
        forward = T_ref_left[:3, 2]
    R_ref_rect = _rect_basis(x_axis, _unit(forward))
    R_left_ref = T_ref_left[:3, :3].T
    R_right_ref = T_ref_right[:3, :3].T

    if projection == "pinhole":
        if not 0 < pinhole_fov_deg < 170:
            raise InputError(f"pinhole rectification needs a field of view in (0, 170) degrees, got {pinhole_fov_deg}")
        size = max(8, int(round(2.0 * math.tan(math.radians(pinhole_fov_deg) / 2.0) / step)))
        cam = Pinhole.from_fov(pinhole_fov_deg, size, size)
        return RectifiedPair("pinhole", left, right, cam, R_left_ref @ R_ref_rect, R_right_ref @ R_ref_rect, B)

    # which epipolar planes (rows) do both cameras see? (coarse 1-degree scan of the sphere)
    n_psi, n_alpha = 360, 180
    psi = -math.pi + (np.arange(n_psi) + 0.5) * (2 * math.pi / n_psi)
    alpha = -math.pi / 2 + (np.arange(n_alpha) + 0.5) * (math.pi / n_alpha)
    A, P = np.meshgrid(alpha, psi)
    coarse = np.stack([np.sin(A), np.cos(A) * np.sin(P), np.cos(A) * np.cos(P)], axis=-1)
    in_alpha = np.abs(A) <= math.radians(alpha_max_deg)
    both = (_sees(R_left_ref @ R_ref_rect, coarse, fov_left) & _sees(R_right_ref @ R_ref_rect, coarse, fov_right)
            & in_alpha)
    arc = _covered_arc(both.any(axis=1))
    if arc is None:
        raise InputError(f"views {left} and {right} share no field of view (FOV {fov_left} and {fov_right} deg): "
                         f"they cannot form a stereo pair")
    start, length = arc
    if length >= n_psi:
        psi_min, span = -math.pi, 2 * math.pi
    else:
        # turn the frame about the baseline so the covered arc is centred on psi = 0
        centre = psi[start] - 0.5 * (2 * math.pi / n_psi) + 0.5 * length * (2 * math.pi / n_psi)
        c, s = math.cos(centre), math.sin(centre)
        # rotation about x by +centre moves psi = centre to psi = 0 in the new frame
        R_rect_new = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
        R_ref_rect = R_ref_rect @ R_rect_new
        margin = 2 * (2 * math.pi / n_psi)
        span = min(2 * math.pi, length * (2 * math.pi / n_psi) + 2 * margin)
        psi_min = -span / 2
    if span >= 2 * math.pi:
        height = max(1, int(round(2 * math.pi / step)))
        step = 2 * math.pi / height  # square pixels that close the circle exactly
    else:
        height = max(1, int(math.ceil(span / step - 1e-9)))
        psi_min = -height * step / 2
    width = max(2, 2 * int(math.ceil(math.radians(alpha_max_deg) / step - 1e-9)))
    cam = CassiniCamera.from_angles(step, -width / 2 * step, psi_min, width, height)
    return RectifiedPair("spherical", left, right, cam, R_left_ref @ R_ref_rect, R_right_ref @ R_ref_rect, B)


def rectify_images(pair: RectifiedPair, left_erp: np.ndarray, right_erp: np.ndarray,
                   left_mask: np.ndarray | None = None, right_mask: np.ndarray | None = None,
                   mode: str = "bilinear"):
    """Resample the two views' ERP images (each in its own camera frame) onto the rectified grid.

    Returns (left [h, w, ...], right [h, w, ...], left_valid [h, w], right_valid [h, w]); validity is
    the rectified pixel having a ray and, when given, the view's ERP mask (e.g. its FOV mask,
    resampled with nearest neighbour) being True there.
    """
    from omnibench.geometry.resample import erp_to_camera

    out = []
    for img, mask, R in ((left_erp, left_mask, pair.R_left_rect), (right_erp, right_mask, pair.R_right_rect)):
        im, valid = erp_to_camera(img, pair.camera, R_erp_cam=R, mode=mode)
        valid = np.asarray(valid, dtype=bool)
        if mask is not None:
            m, mv = erp_to_camera(np.asarray(mask, dtype=np.float32), pair.camera, R_erp_cam=R, mode="nearest")
            valid &= np.asarray(mv, dtype=bool) & (np.asarray(m) > 0.5)
        out.append((im, valid))
    return out[0][0], out[1][0], out[0][1], out[1][1]


def rectify_camera_images(pair: RectifiedPair, left_image: np.ndarray, left_camera: CameraModel,
                          right_image: np.ndarray, right_camera: CameraModel,
                          left_valid: np.ndarray | None = None, right_valid: np.ndarray | None = None,
                          mode: str = "bilinear"):
    """Resample the two cameras' own images (each in its own model and camera frame, e.g. native
    fisheyes) onto the rectified grid, as :func:`rectify_images` does for ERP views.

    ``left_camera`` / ``right_camera``: the models the images were taken with (OpenCV pixel
    convention, rays in the left / right camera frame, the frames of ``pair.R_left_rect`` /
    ``pair.R_right_rect``); ``left_valid`` / ``right_valid`` [h, w] bool: the source pixels that
    hold data (e.g. inside the FOV cone), None: every pixel with a ray. Returns (left [h', w', ...],
    right [h', w', ...], left_valid [h', w'], right_valid [h', w']) on the rectified grid; a
    rectified pixel is valid when its ray projects into the camera's image onto a valid pixel."""
    from omnibench.geometry.resample import camera_to_camera

    out = []
    for img, cam, valid, R in ((left_image, left_camera, left_valid, pair.R_left_rect),
                               (right_image, right_camera, right_valid, pair.R_right_rect)):
        out.append(camera_to_camera(img, cam, pair.camera, R_src_dst=R, mode=mode, src_valid=valid))
    return out[0][0], out[1][0], out[0][1], out[1][1]


def right_match_valid(pair: RectifiedPair, disparity: np.ndarray, right_valid: np.ndarray) -> np.ndarray:
    """Bool [h, w]: the right image pixel that a left pixel's disparity points at (same row,
    column - disparity, rounded) exists and is valid in ``right_valid``."""
    h, w = right_valid.shape
    cols = np.arange(w)[None, :] - np.asarray(disparity, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        ci = np.round(cols)
        inside = np.isfinite(ci) & (ci >= 0) & (ci <= w - 1)
    ci = np.where(inside, ci, 0).astype(np.int64)
    rows = np.broadcast_to(np.arange(h)[:, None], (h, w))
    return inside & right_valid[rows, ci]


def range_to_left_erp(pair: RectifiedPair, range_left: np.ndarray, valid: np.ndarray, erp_height: int) -> np.ndarray:
    """Range on the left rectified grid (metres, from the left camera) -> range [H, W] on the left
    view's ERP grid (its own camera frame); nearest-neighbour lookup, 0 where not covered. Range is a
    distance along the ray, so only the rotation between rect and camera frame matters."""
    from omnibench.geometry.resample import camera_to_erp

    r = np.where(valid, range_left, 0.0).astype(np.float32)
    out, ok = camera_to_erp(r, pair.camera, erp_height, R_erp_cam=pair.R_left_rect, mode="nearest")
    out = np.where(np.asarray(ok, dtype=bool), np.asarray(out, dtype=np.float32), 0.0)
    return np.where(np.isfinite(out) & (out > 0), out, 0.0).astype(np.float32)


def points_in_right(pair: RectifiedPair, range_left: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """3D points [N, 3] of the valid left rectified pixels in the **right camera frame** (metres)."""
    rays = pair.rays()
    P = rays[valid] * np.asarray(range_left, dtype=np.float64)[valid][:, None]
    P[:, 0] -= pair.baseline  # rect frame centred on the right camera
    return P @ pair.R_right_rect.T


def range_to_right_erp(pair: RectifiedPair, range_left: np.ndarray, valid: np.ndarray, erp_height: int,
                       oversample: float = 1.0) -> np.ndarray:
    """Range on the left rectified grid -> range [H, W] on the right view's ERP grid (its own frame),
    through the shared splatting (z-buffer, distance-aware footprint). ``oversample`` is the ratio of
    ERP pixel size to rectified pixel size; it scales the footprint's reference range so a point seen
    at its own distance covers about one ERP pixel."""
    from omnibench.geometry.splat import splat_to_erp

    pts = points_in_right(pair, range_left, valid)
    if len(pts) == 0:
        return np.zeros((erp_height, erp.erp_width(erp_height)), dtype=np.float32)
    ref = np.asarray(range_left, dtype=np.float64)[valid] / max(oversample, 1e-6)
    res = splat_to_erp(pts, erp_height, footprint="auto", reference_range=ref)
    return np.asarray(res.range, dtype=np.float32)


def erp_alpha(pair: RectifiedPair, side: str, erp_height: int) -> np.ndarray:
    """Column angle alpha [H, W] (radians) of every ERP pixel ray of the ``side`` view (``left`` or
    ``right``) in the rect frame: |alpha| near 90 deg means the ray runs along the baseline, where
    triangulation is ill-conditioned; cos(alpha) is used as the geometric quality of a pair there."""
    R = pair.R_left_rect if side == "left" else pair.R_right_rect
    d_rect = erp.ray_grid(erp_height).astype(np.float64) @ R  # rows: R^T d
    return np.arcsin(np.clip(d_rect[..., 0], -1.0, 1.0))


__all__ = ["CassiniCamera", "RectifiedPair", "rectify_pair", "rectify_images", "rectify_camera_images",
           "right_match_valid",
           "range_to_left_erp", "range_to_right_erp", "points_in_right", "erp_alpha",
           "PROJECTIONS"]
