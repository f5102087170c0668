"""Calibrated camera models: pinhole (+radtan), equidistant, Kannala-Brandt KB4, Double Sphere,
UCM / EUCM and Kalibr's ``omni`` (Mei: unified model + radtan).

Frames and units (docs/design.md §3):

* Points and rays are in the camera frame, OpenCV axes (+x right, +y down, +z forward), metres for
  points (any scale: projection is scale-invariant), unit length for the rays ``unproject`` returns.
* Pixels follow the **OpenCV / Kalibr convention**: the centre of pixel (column i, row j) is at the
  integer coordinate (i, j); the image covers [-0.5, W - 0.5) x [-0.5, H - 0.5). ERP images use the
  other convention (centre of pixel (u, v) at (u + 0.5, v + 0.5), ``omnibench.geometry.erp``).
  :func:`pixel_centers_opencv_to_erp` / :func:`pixel_centers_erp_to_opencv` are the ONE place that
  converts between them; :func:`CameraModel.resized` uses the same rule to rescale intrinsics.
* Every model is ``pixel = (fx * mx + cx, fy * my + cy)`` with a model-specific map between a 3D
  direction and the "plane" coordinate m. ``project`` / ``unproject`` also return a validity mask:
  ``project`` is valid where the point lies in the model's valid projection set (the set on which
  the model is injective and differentiable); ``unproject`` is valid where the pixel lies in the
  image of that set. Whether a pixel lies *inside the sensor* is a separate test, :meth:`in_image`.
  Outputs where invalid are NaN.
* Computation is float64 throughout, vectorized over any leading shape.

Formulas: Double Sphere, UCM and EUCM follow Usenko, Demmel, Cremers, "The Double Sphere Camera
Model", 3DV 2018 (arXiv:1807.08957), §3; KB4 follows Kannala & Brandt 2006 with θ = atan2(r, z), so
fields of view beyond 180° work (OpenCV's ``cv2.fisheye`` uses atan(r/z) and cannot); Mei's model
follows Mei & Rives, ICRA 2007, as Kalibr implements it (``omni``, ξ then radtan).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np

from omnibench.errors import InputError

#: Offset between the two pixel conventions: ERP/corner coordinate = OpenCV coordinate + 0.5.
PIXEL_CENTER_OFFSET = 0.5


def pixel_centers_opencv_to_erp(pixels):
    """OpenCV/Kalibr pixel coordinates (centres at integers) -> corner convention (centres at +0.5).

    The corner convention is the ERP one (docs/design.md §3): pixel (u, v) covers [u, u+1) x [v, v+1).
    Works on any array (numpy or torch) or scalar.
    """
    return pixels + PIXEL_CENTER_OFFSET


def pixel_centers_erp_to_opencv(pixels):
    """Corner convention (centres at +0.5, ERP) -> OpenCV/Kalibr convention (centres at integers).

    This is the coordinate ``cv2.remap`` expects, so every map that samples an ERP image with
    OpenCV goes through here.
    """
    return pixels - PIXEL_CENTER_OFFSET


def _f64(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64)


def _check_last(a: np.ndarray, n: int, what: str) -> None:
    if a.ndim == 0 or a.shape[-1] != n:
        raise InputError(f"{what} must have shape [..., {n}], got {a.shape}")


class CameraModel(ABC):
    """A calibrated central camera. See the module docstring for frames and pixel convention.

    Subclasses implement the map between directions and plane coordinates m (``_to_plane``,
    ``_from_plane``); this base class applies the affine intrinsics (fx, fy, cx, cy).
    """

    #: Short name of the model (used in reports and ``to_dict``).
    model_name: ClassVar[str] = ""

    def __init__(self, fx: float, fy: float, cx: float, cy: float, width: int, height: int):
        vals = dict(fx=fx, fy=fy, cx=cx, cy=cy)
        for k, v in vals.items():
            if not np.isfinite(v):
                raise InputError(f"{type(self).__name__}: {k} must be finite, got {v!r}")
        if fx <= 0 or fy <= 0:
            raise InputError(f"{type(self).__name__}: focal lengths must be positive, got fx={fx}, fy={fy}")
        if int(width) != width or int(height) != height or width <= 0 or height <= 0:
            raise InputError(f"{type(self).__name__}: width/height must be positive integers, "
                             f"got {width}x{height}")
        self.fx, self.fy, self.cx, self.cy = float(fx), float(fy), float(cx), float(cy)
        self.width, self.height = int(width), int(height)

    # ----------------------------------------------------------------------------- model-specific
    @abstractmethod
    def _to_plane(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points [..., 3] (camera frame) -> plane coordinates m [..., 2] and validity."""

    @abstractmethod
    def _from_plane(self, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Plane coordinates m [..., 2] -> unit rays [..., 3] (camera frame) and validity."""

    @property
    @abstractmethod
    def max_fov_deg(self) -> float:
        """Full angle (degrees) of the widest cone about +z that the model projects validly.

        This is a property of the model, not of the sensor; :meth:`image_fov_deg` measures what the
        image rectangle actually covers.
        """

    @abstractmethod
    def _extra_params(self) -> dict[str, float]:
        """Model parameters beyond fx, fy, cx, cy."""

    # ----------------------------------------------------------------------------- public API
    def project(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Points [..., 3] in the camera frame (OpenCV axes, any positive scale) -> pixels [..., 2]
        (OpenCV convention: centres at integers) and a bool validity mask [...].

        Invalid entries (outside the model's valid projection set) are NaN. Pixels outside the
        image rectangle are *not* marked invalid here: combine with :meth:`in_image`.
        """
        p = _f64(points)
        _check_last(p, 3, "points")
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            m, valid = self._to_plane(p)
            valid = valid & np.all(np.isfinite(m), axis=-1)
            px = np.stack([self.fx * m[..., 0] + self.cx, self.fy * m[..., 1] + self.cy], axis=-1)
        px[~valid] = np.nan
        return px, valid

    def unproject(self, pixels) -> tuple[np.ndarray, np.ndarray]:
        """Pixels [..., 2] (OpenCV convention) -> unit rays [..., 3] in the camera frame and a bool
        validity mask [...]. Invalid entries (no valid ray maps to that pixel) are NaN."""
        px = _f64(pixels)
        _check_last(px, 2, "pixels")
        m = np.stack([(px[..., 0] - self.cx) / self.fx, (px[..., 1] - self.cy) / self.fy], axis=-1)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            rays, valid = self._from_plane(m)
            n = np.linalg.norm(rays, axis=-1, keepdims=True)
            rays = rays / np.where(n > 0, n, 1.0)
            valid = valid & np.all(np.isfinite(rays), axis=-1) & (n[..., 0] > 0)
        rays[~valid] = np.nan
        return rays, valid

    def in_image(self, pixels) -> np.ndarray:
        """Bool mask [...]: the OpenCV-convention pixel coordinate lies on the sensor,
        i.e. in [-0.5, W - 0.5) x [-0.5, H - 0.5). NaN gives False."""
        px = _f64(pixels)
        with np.errstate(invalid="ignore"):
            return ((px[..., 0] >= -0.5) & (px[..., 0] < self.width - 0.5)
                    & (px[..., 1] >= -0.5) & (px[..., 1] < self.height - 0.5))

    def pixel_grid(self) -> np.ndarray:
        """OpenCV-convention coordinates of every pixel centre, [H, W, 2] float64 ((x, y) = (col, row))."""
        xs, ys = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        return np.stack([xs, ys], axis=-1)

    def ray_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """Unit ray through every pixel centre [H, W, 3] (camera frame) and its validity [H, W]."""
        return self.unproject(self.pixel_grid())

    def valid_pixel_mask(self) -> np.ndarray:
        """Bool [H, W]: pixels whose centre unprojects to a valid ray (False outside the model's
        image circle). Cached per parameter set, since resampling many photos of one camera
        needs it every time."""
        key = (self.width, self.height, tuple(self.params.items()))
        cached = getattr(self, "_valid_mask_cache", None)
        if cached is None or cached[0] != key:
            mask = self.ray_grid()[1]
            mask.setflags(write=False)
            self._valid_mask_cache = cached = (key, mask)
        return cached[1]

    def image_fov_deg(self, samples: int = 512) -> float:
        """Full angle (degrees) of the cone about +z spanned by the image: twice the largest angle to
        +z among the rays of valid pixels (sampled on a ``samples`` x ``samples`` grid that includes
        the image border)."""
        xs = np.linspace(-0.5, self.width - 0.5, samples)
        ys = np.linspace(-0.5, self.height - 0.5, samples)
        grid = np.stack(np.meshgrid(xs, ys), axis=-1)
        rays, valid = self.unproject(grid)
        if not valid.any():
            return 0.0
        ang = np.arccos(np.clip(rays[valid][:, 2], -1.0, 1.0))
        return float(math.degrees(2.0 * ang.max()))

    @property
    def params(self) -> dict[str, float]:
        """All parameters (pixels for fx, fy, cx, cy in the OpenCV convention)."""
        d = dict(fx=self.fx, fy=self.fy, cx=self.cx, cy=self.cy)
        d.update(self._extra_params())
        return d

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description: model name, image size and parameters."""
        return dict(model=self.model_name, width=self.width, height=self.height, **self.params)

    def resized(self, width: int, height: int) -> "CameraModel":
        """The same camera for an image resampled to ``width`` x ``height`` (same field of view).

        Scaling happens in the corner convention (the image rectangle scales), so in OpenCV
        coordinates c' = (c + 0.5) * s - 0.5 and f' = f * s.
        """
        sx, sy = width / self.width, height / self.height
        cx = pixel_centers_erp_to_opencv(pixel_centers_opencv_to_erp(self.cx) * sx)
        cy = pixel_centers_erp_to_opencv(pixel_centers_opencv_to_erp(self.cy) * sy)
        return type(self)(self.fx * sx, self.fy * sy, cx, cy, width, height, **self._extra_params())

    def __repr__(self) -> str:
        ps = ", ".join(f"{k}={v:.6g}" for k, v in self.params.items())
        return f"{type(self).__name__}({ps}, width={self.width}, height={self.height})"

    def __eq__(self, other) -> bool:
        return (type(self) is type(other) and self.width == other.width and self.height == other.height
                and self.params == other.params)

    __hash__ = None  # mutable-style value object


# ================================================================================ radial-tangential
class _RadTan:
    """Radial-tangential (Brown-Conrady, OpenCV k1 k2 p1 p2) distortion on the normalized plane.

    Valid where the radial part is monotonic: d/dr [r (1 + k1 r^2 + k2 r^4)] > 0 (beyond that the
    distortion folds the plane and has no unique inverse).
    """

    def __init__(self, k1: float, k2: float, p1: float, p2: float):
        self.k1, self.k2, self.p1, self.p2 = float(k1), float(k2), float(p1), float(p2)
        # smallest r > 0 with 1 + 3 k1 r^2 + 5 k2 r^4 = 0 (radial monotonicity bound), else inf
        roots = np.roots(np.trim_zeros([5.0 * self.k2, 3.0 * self.k1, 1.0], "f"))
        s = [r.real for r in np.atleast_1d(roots) if abs(r.imag) < 1e-12 and r.real > 0]
        self.r_max = math.sqrt(min(s)) if s else math.inf

    @property
    def is_identity(self) -> bool:
        return self.k1 == self.k2 == self.p1 == self.p2 == 0.0

    def distort(self, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, y = m[..., 0], m[..., 1]
        r2 = x * x + y * y
        rad = 1.0 + r2 * (self.k1 + self.k2 * r2)
        xd = x * rad + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x)
        yd = y * rad + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y
        return np.stack([xd, yd], axis=-1), r2 < self.r_max ** 2

    def _jacobian(self, x, y):
        r2 = x * x + y * y
        rad = 1.0 + r2 * (self.k1 + self.k2 * r2)
        g = 2.0 * self.k1 + 4.0 * self.k2 * r2  # 2 d(rad)/d(r2)
        a = rad + g * x * x + 2.0 * self.p1 * y + 6.0 * self.p2 * x
        b = g * x * y + 2.0 * self.p1 * x + 2.0 * self.p2 * y
        d = rad + g * y * y + 6.0 * self.p1 * y + 2.0 * self.p2 * x
        return a, b, b, d

    def undistort(self, md: np.ndarray, max_iters: int = 200, tol: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
        """Invert :meth:`distort` by Newton's method (2x2 Jacobian), started at the distorted point,
        until every residual is below ``tol`` (relative) or ``max_iters``. Valid where it converged
        inside the monotonic region; far out (|m| >> 1, strong k2) Newton needs many steps."""
        if self.is_identity:
            return md.copy(), np.ones(md.shape[:-1], dtype=bool)
        shape = md.shape
        mdf = md.reshape(-1, 2)
        m = mdf.copy()
        scale = tol * np.maximum(1.0, np.linalg.norm(mdf, axis=-1))
        act = np.arange(m.shape[0])
        for _ in range(max_iters):
            ma, ta = m[act], mdf[act]
            f, _ = self.distort(ma)
            res = f - ta
            keep = ~(np.linalg.norm(res, axis=-1) <= scale[act]) & np.all(np.isfinite(ma), axis=-1)
            act, ma, res = act[keep], ma[keep], res[keep]  # iterate only the unconverged entries
            if act.size == 0:
                break
            a, b, c, d = self._jacobian(ma[:, 0], ma[:, 1])
            det = a * d - b * c
            det = np.where(np.abs(det) > 1e-300, det, 1e-300)
            ma[:, 0] -= (d * res[:, 0] - b * res[:, 1]) / det
            ma[:, 1] -= (-c * res[:, 0] + a * res[:, 1]) / det
            m[act] = ma
        m = m.reshape(shape)
        scale = scale.reshape(shape[:-1])
        f, inside = self.distort(m)
        err = np.linalg.norm(f - md, axis=-1)
        ok = inside & (err <= scale) & np.all(np.isfinite(m), axis=-1)
        return m, ok

    def params(self) -> dict[str, float]:
        return dict(k1=self.k1, k2=self.k2, p1=self.p1, p2=self.p2)


# ================================================================================ pinhole
class Pinhole(CameraModel):
    """Pinhole camera with optional radial-tangential distortion (OpenCV / Kalibr ``pinhole-radtan``).

    m = distort(x/z, y/z). Valid projection: z > 0 and inside the radial-monotonic region.
    Unprojection inverts the distortion iteratively and checks the residual.
    """

    model_name = "pinhole"

    def __init__(self, fx, fy, cx, cy, width, height, k1=0.0, k2=0.0, p1=0.0, p2=0.0):
        super().__init__(fx, fy, cx, cy, width, height)
        self.dist = _RadTan(k1, k2, p1, p2)

    def _extra_params(self):
        return self.dist.params()

    @property
    def max_fov_deg(self) -> float:
        return 180.0 if math.isinf(self.dist.r_max) else math.degrees(2.0 * math.atan(self.dist.r_max))

    def _to_plane(self, p):
        z = p[..., 2]
        valid = z > 0
        m = p[..., :2] / np.where(valid, z, 1.0)[..., None]
        md, ok = self.dist.distort(m)
        return md, valid & ok

    def _from_plane(self, md):
        m, ok = self.dist.undistort(md)
        rays = np.concatenate([m, np.ones_like(m[..., :1])], axis=-1)
        return rays, ok

    @classmethod
    def from_fov(cls, fov_deg: float, width: int, height: int | None = None) -> "Pinhole":
        """Undistorted pinhole with horizontal field of view ``fov_deg`` (degrees), square pixels and
        the principal point at the image centre ((W-1)/2, (H-1)/2 in the OpenCV convention)."""
        height = width if height is None else height
        if not 0 < fov_deg < 180:
            raise InputError(f"pinhole field of view must be in (0, 180) degrees, got {fov_deg}")
        f = (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
        return cls(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height)


# ================================================================================ Kannala-Brandt
class KannalaBrandt(CameraModel):
    """Kannala-Brandt KB4 ("equidistant" distortion in Kalibr/OpenCV fisheye).

    θ = atan2(r, z) with r = sqrt(x² + y²) (so θ ∈ [0, π] and FOV > 180° works),
    d(θ) = θ + k1 θ³ + k2 θ⁵ + k3 θ⁷ + k4 θ⁹, m = d(θ) (x, y) / r.
    Valid for θ ≤ θ_max, the smaller of π and the first θ where d'(θ) = 0 (beyond it d is not
    monotonic and the inverse is ambiguous). Unprojection solves d(θ) = |m| by a safeguarded Newton
    iteration on [0, θ_max] and checks the residual.
    """

    model_name = "kb4"

    def __init__(self, fx, fy, cx, cy, width, height, k1=0.0, k2=0.0, k3=0.0, k4=0.0):
        super().__init__(fx, fy, cx, cy, width, height)
        self.k = (float(k1), float(k2), float(k3), float(k4))
        if not all(np.isfinite(self.k)):
            raise InputError(f"KannalaBrandt: distortion coefficients must be finite, got {self.k}")
        k1, k2, k3, k4 = self.k
        # d'(θ) = 1 + 3k1 s + 5k2 s² + 7k3 s³ + 9k4 s⁴ with s = θ²: first positive root bounds θ
        coeffs = np.trim_zeros([9 * k4, 7 * k3, 5 * k2, 3 * k1, 1.0], "f")
        roots = np.atleast_1d(np.roots(coeffs)) if len(coeffs) > 1 else np.array([])
        s = [r.real for r in roots if abs(r.imag) < 1e-9 and r.real > 0]
        self.theta_max = min(math.pi, math.sqrt(min(s))) if s else math.pi
        self.d_max = float(self._d(np.array(self.theta_max)))

    def _extra_params(self):
        return dict(zip(("k1", "k2", "k3", "k4"), self.k))

    @property
    def max_fov_deg(self) -> float:
        return math.degrees(2.0 * self.theta_max)

    def _d(self, t):
        k1, k2, k3, k4 = self.k
        t2 = t * t
        return t * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))

    def _dd(self, t):
        k1, k2, k3, k4 = self.k
        t2 = t * t
        return 1.0 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))

    def _to_plane(self, p):
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        r = np.hypot(x, y)
        n = np.sqrt(r * r + z * z)
        theta = np.arctan2(r, z)
        # d(θ)/r, with its limit 1/z on the optical axis (θ ≈ r/z there)
        small = r <= 1e-12 * np.maximum(n, 1e-300)
        scale = np.where(small, 1.0 / np.where(z > 0, z, 1.0), self._d(theta) / np.where(small, 1.0, r))
        valid = (n > 0) & (theta <= self.theta_max) & ~(small & (z <= 0))
        return np.stack([x * scale, y * scale], axis=-1), valid

    def _from_plane(self, m):
        theta_d = np.hypot(m[..., 0], m[..., 1])
        inside = theta_d <= self.d_max
        # pixels beyond d(θ_max) have no ray: solve only the others (θ = 0 stands in)
        target = np.where(inside, theta_d, 0.0).reshape(-1)
        t = np.clip(target, 0.0, self.theta_max)
        lo = np.zeros_like(t)
        hi = np.full_like(t, self.theta_max)
        tol = 1e-12 * np.maximum(1.0, target)
        act = np.nonzero(np.abs(self._d(t) - target) > tol)[0]
        for _ in range(60):
            if act.size == 0:
                break
            ta, ga = t[act], target[act]
            f = self._d(ta) - ga
            # keep a bracket [lo, hi] (d is increasing on it) and fall back to bisection when
            # Newton would leave it: converges for any distortion that passed the monotonic check
            la = np.where(f < 0, ta, lo[act])
            ha = np.where(f > 0, ta, hi[act])
            dd = self._dd(ta)
            step = ta - f / np.where(np.abs(dd) > 1e-12, dd, 1e-12)
            ta = np.where((step > la) & (step < ha), step, 0.5 * (la + ha))
            t[act], lo[act], hi[act] = ta, la, ha
            act = act[np.abs(self._d(ta) - ga) > tol[act]]  # iterate only the unconverged entries
        t = t.reshape(theta_d.shape)
        resid = np.abs(self._d(t) - target.reshape(theta_d.shape))
        ok = inside & (resid <= 1e-10 * np.maximum(1.0, theta_d))
        s = np.sin(t)
        ratio = np.where(theta_d > 0, s / np.where(theta_d > 0, theta_d, 1.0), 1.0)
        rays = np.stack([m[..., 0] * ratio, m[..., 1] * ratio, np.cos(t)], axis=-1)
        return rays, ok


class Equidistant(KannalaBrandt):
    """Ideal equidistant fisheye: |m| = θ (KB4 with k1 = k2 = k3 = k4 = 0), θ = atan2(r, z) up to π,
    so it represents any field of view up to 360° (the rim |m| = π is the backward direction)."""

    model_name = "equidistant"

    def __init__(self, fx, fy, cx, cy, width, height):
        super().__init__(fx, fy, cx, cy, width, height, 0.0, 0.0, 0.0, 0.0)

    def _extra_params(self):
        return {}


# ================================================================================ Double Sphere
class DoubleSphere(CameraModel):
    """Double Sphere model (Usenko et al. 2018), ξ ∈ [-1, 1], α ∈ [0, 1].

    d1 = |p|, d2 = sqrt(x² + y² + (ξ d1 + z)²), m = (x, y) / (α d2 + (1 - α)(ξ d1 + z)).
    Valid projection set Ω = {z > -w2 d1}, w2 = (w1 + ξ) / sqrt(2 w1 ξ + ξ² + 1),
    w1 = α / (1 - α) if α ≤ 0.5 else (1 - α) / α; max FOV = 2 arccos(-w2).
    Unprojection (closed form) valid on Θ = ℝ² if α ≤ 0.5, else r² ≤ 1 / (2α - 1).
    """

    model_name = "ds"

    def __init__(self, fx, fy, cx, cy, width, height, xi, alpha):
        super().__init__(fx, fy, cx, cy, width, height)
        if not -1.0 <= xi <= 1.0 or not 0.0 <= alpha <= 1.0:
            raise InputError(f"DoubleSphere: need xi in [-1, 1] and alpha in [0, 1], got xi={xi}, alpha={alpha}")
        self.xi, self.alpha = float(xi), float(alpha)
        a = self.alpha
        w1 = a / (1.0 - a) if a <= 0.5 else (1.0 - a) / a
        self.w2 = (w1 + self.xi) / math.sqrt(2.0 * w1 * self.xi + self.xi ** 2 + 1.0)

    def _extra_params(self):
        return dict(xi=self.xi, alpha=self.alpha)

    @property
    def max_fov_deg(self) -> float:
        return math.degrees(2.0 * math.acos(max(-1.0, min(1.0, -self.w2))))

    def _to_plane(self, p):
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        xi, a = self.xi, self.alpha
        d1 = np.sqrt(x * x + y * y + z * z)
        k = xi * d1 + z
        d2 = np.sqrt(x * x + y * y + k * k)
        den = a * d2 + (1.0 - a) * k
        valid = (z > -self.w2 * d1) & (den > 0)
        den = np.where(valid, den, 1.0)
        return np.stack([x / den, y / den], axis=-1), valid

    def _from_plane(self, m):
        xi, a = self.xi, self.alpha
        mx, my = m[..., 0], m[..., 1]
        r2 = mx * mx + my * my
        valid = np.ones(r2.shape, dtype=bool) if a <= 0.5 else r2 <= 1.0 / (2.0 * a - 1.0)
        mz = (1.0 - a * a * r2) / (a * np.sqrt(1.0 - (2.0 * a - 1.0) * r2) + 1.0 - a)
        s = (mz * xi + np.sqrt(mz * mz + (1.0 - xi * xi) * r2)) / (mz * mz + r2)
        rays = np.stack([s * mx, s * my, s * mz - xi], axis=-1)
        # the ray must lie in Ω (strictly inside, up to rounding) to project back to this pixel
        d1 = np.linalg.norm(rays, axis=-1)
        valid = valid & (rays[..., 2] > -self.w2 * d1 - 1e-12)
        return rays, valid


# ================================================================================ UCM / EUCM
class EUCM(CameraModel):
    """Extended Unified Camera Model (Khomutenko et al. 2016, in the form of Usenko et al. 2018 §3),
    α ∈ [0, 1], β > 0.

    d = sqrt(β (x² + y²) + z²), m = (x, y) / (α d + (1 - α) z).
    Valid projection set Ω = {z > -w d}, w = α / (1 - α) if α ≤ 0.5 else (1 - α) / α.
    Unprojection: mz = (1 - β α² r²) / (α sqrt(1 - (2α - 1) β r²) + 1 - α), ray ∝ (mx, my, mz);
    valid on ℝ² if α ≤ 0.5, else r² ≤ 1 / (β (2α - 1)).
    """

    model_name = "eucm"

    def __init__(self, fx, fy, cx, cy, width, height, alpha, beta=1.0):
        super().__init__(fx, fy, cx, cy, width, height)
        if not 0.0 <= alpha <= 1.0 or not beta > 0:
            raise InputError(f"{type(self).__name__}: need alpha in [0, 1] and beta > 0, got alpha={alpha}, beta={beta}")
        self.alpha, self.beta = float(alpha), float(beta)
        a = self.alpha
        self.w = a / (1.0 - a) if a <= 0.5 else (1.0 - a) / a  # in [0, 1]

    def _extra_params(self):
        return dict(alpha=self.alpha, beta=self.beta)

    @property
    def max_fov_deg(self) -> float:
        # boundary of Ω: z = -w d, d = sqrt(β ρ² + z²), ρ = sin θ, z = cos θ
        # -> cos θ = -w sqrt(β sin² θ + cos² θ); solve for the boundary angle
        # -> cos²θ (1 - w²) = w² β (1 - cos²θ) with cos θ ≤ 0 (w ∈ [0, 1])
        w, b = self.w, self.beta
        c2 = (w * w * b) / (1.0 - w * w + w * w * b)
        return math.degrees(2.0 * math.acos(-math.sqrt(min(1.0, c2))))

    def _to_plane(self, p):
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        a = self.alpha
        d = np.sqrt(self.beta * (x * x + y * y) + z * z)
        den = a * d + (1.0 - a) * z
        valid = (z > -self.w * d) & (den > 0)
        den = np.where(valid, den, 1.0)
        return np.stack([x / den, y / den], axis=-1), valid

    def _from_plane(self, m):
        a, b = self.alpha, self.beta
        mx, my = m[..., 0], m[..., 1]
        r2 = mx * mx + my * my
        valid = np.ones(r2.shape, dtype=bool) if a <= 0.5 else r2 <= 1.0 / (b * (2.0 * a - 1.0))
        mz = (1.0 - b * a * a * r2) / (a * np.sqrt(1.0 - (2.0 * a - 1.0) * b * r2) + 1.0 - a)
        rays = np.stack([mx, my, mz], axis=-1)
        d = np.sqrt(b * r2 + mz * mz)
        valid = valid & (mz > -self.w * d - 1e-12)
        return rays, valid


class UCM(EUCM):
    """Unified Camera Model in Usenko's α form (EUCM with β = 1): m = (x, y) / (α |p| + (1 - α) z).
    Equivalent to Mei's ξ form with ξ = α / (1 - α) and f_mei = f / (1 - α)."""

    model_name = "ucm"

    def __init__(self, fx, fy, cx, cy, width, height, alpha):
        super().__init__(fx, fy, cx, cy, width, height, alpha, 1.0)

    def _extra_params(self):
        return dict(alpha=self.alpha)


# ================================================================================ Mei / Kalibr omni
class Omni(CameraModel):
    """Kalibr's ``omni`` model (Mei & Rives 2007): unified sphere model with mirror parameter ξ ≥ 0,
    followed by radial-tangential distortion on the plane.

    s = p / |p|, m = distort(s_x / (s_z + ξ), s_y / (s_z + ξ)).
    Valid projection: s_z > -w with w = ξ if ξ ≤ 1 else 1/ξ (Kalibr's rule), and inside the
    radial-monotonic region of the distortion. Unprojection undistorts iteratively (residual check),
    then lifts to the sphere: ray = (ξ + sqrt(1 + (1 - ξ²) r²)) / (1 + r²) · (mx, my, 1) - (0, 0, ξ).
    """

    model_name = "omni"

    def __init__(self, fx, fy, cx, cy, width, height, xi, k1=0.0, k2=0.0, p1=0.0, p2=0.0):
        super().__init__(fx, fy, cx, cy, width, height)
        if not xi >= 0 or not math.isfinite(xi):
            raise InputError(f"Omni: xi must be a finite number >= 0, got {xi}")
        self.xi = float(xi)
        self.w = self.xi if self.xi <= 1.0 else 1.0 / self.xi
        self.dist = _RadTan(k1, k2, p1, p2)

    def _extra_params(self):
        return dict(xi=self.xi, **self.dist.params())

    @property
    def max_fov_deg(self) -> float:
        # the distortion's monotonic bound r_max on the plane corresponds to the angle θ with
        # sin θ / (cos θ + ξ) = r_max; without a bound the cone is s_z > -w
        fov = 2.0 * math.acos(-self.w)
        if math.isfinite(self.dist.r_max):
            th = np.linspace(0.0, math.acos(-self.w), 20001)[:-1]
            r = np.sin(th) / (np.cos(th) + self.xi)
            over = np.nonzero(r >= self.dist.r_max)[0]
            if over.size:
                fov = 2.0 * th[over[0]]
        return math.degrees(fov)

    def _to_plane(self, p):
        n = np.linalg.norm(p, axis=-1)
        sz = p[..., 2] / np.where(n > 0, n, 1.0)
        den = sz + self.xi
        valid = (n > 0) & (sz > -self.w) & (den > 0)
        den = np.where(valid, den * n, 1.0)
        m = p[..., :2] / den[..., None]
        md, ok = self.dist.distort(m)
        return md, valid & ok

    def _from_plane(self, md):
        m, ok = self.dist.undistort(md)
        xi = self.xi
        r2 = (m * m).sum(-1)
        disc = 1.0 + (1.0 - xi * xi) * r2
        ok = ok & (disc >= 0)
        s = (xi + np.sqrt(np.maximum(disc, 0.0))) / (1.0 + r2)
        rays = np.stack([s * m[..., 0], s * m[..., 1], s - xi], axis=-1)
        # only the sphere point on the valid side maps back here (for ξ > 1 the other root is in Ω too)
        ok = ok & (rays[..., 2] > -self.w * np.linalg.norm(rays, axis=-1) - 1e-12)
        return rays, ok


#: Model classes by :attr:`CameraModel.model_name`.
MODELS: dict[str, type[CameraModel]] = {
    cls.model_name: cls for cls in (Pinhole, KannalaBrandt, Equidistant, DoubleSphere, EUCM, UCM, Omni)
}


def camera_from_dict(d: dict[str, Any]) -> CameraModel:
    """Inverse of :meth:`CameraModel.to_dict`."""
    d = dict(d)
    try:
        cls = MODELS[d.pop("model")]
    except KeyError as e:
        raise InputError(f"unknown camera model {e.args[0]!r}; known: {sorted(MODELS)}") from None
    return cls(**d)
