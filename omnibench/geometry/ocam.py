"""OCamCalib (Scaramuzza 2006) polynomial omnidirectional camera model, its text file, and a fit to
any other camera model.

Frames and units: camera frame OpenCV (+x right, +y down, +z forward), as the ``ocamcamera`` package
(matsuren/ocamcalib_undistort, which OmniStereo reads its cameras with) re-orients OCamCalib's;
pixels in the OpenCV / C convention of :mod:`omnibench.geometry.cameras` (centres at integers).

The model (OCamCalib's parameters, named as in its ``calib_results.txt``):

* centre ``xc`` (row) and ``yc`` (column), affine ``c, d, e``;
* sensor point (u, v) -> pixel: ``column = u + e * v + yc``, ``row = d * u + c * v + xc``;
* unprojection ("cam2world", the *direct* polynomial ``pol``): r = |(u, v)|, ray ∝ (u, v, -pol(r));
  ``pol`` has a_1 = 0 in OCamCalib (the fit here keeps that), a_0 < 0 (so +z is forward);
* projection ("world2cam", the *inverse* polynomial ``invpol``): theta = -atan2(z, |(x, y)|), i.e. the
  ray's angle to the optical axis minus 90 deg, rho = invpol(theta), (u, v) = rho (x, y) / |(x, y)|;
* field of view: rays with angle to +z <= fov / 2 are valid (OCamCalib itself has no FOV; ocamcamera
  takes it as an argument).

The file layout (read by ``ocamcamera.OcamCamera``): comment lines start with '#'; the data lines are
``N a_0 ... a_{N-1}`` (pol), ``M i_0 ... i_{M-1}`` (invpol), ``xc yc``, ``c d e``, ``height width``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from omnibench.errors import InputError
from omnibench.geometry.cameras import CameraModel, pixel_centers_erp_to_opencv, pixel_centers_opencv_to_erp


def _polyval(coeffs: np.ndarray, x: np.ndarray) -> np.ndarray:
    """sum_i coeffs[i] x^i (Horner)."""
    out = np.zeros_like(x, dtype=np.float64)
    for c in coeffs[::-1]:
        out = out * x + c
    return out


class OCamCalib(CameraModel):
    """OCamCalib camera (see the module docstring) behind the :class:`CameraModel` interface.

    The base class's affine is the identity with (cx, cy) = (yc, xc); the plane coordinate m is the
    pixel offset from the centre after OCamCalib's affine (c, d, e).
    """

    model_name = "ocamcalib"

    def __init__(self, pol, invpol, xc: float, yc: float, width: int, height: int, c: float = 1.0,
                 d: float = 0.0, e: float = 0.0, fov_deg: float = 360.0):
        super().__init__(1.0, 1.0, float(yc), float(xc), width, height)
        self.pol = np.asarray(pol, dtype=np.float64).reshape(-1)
        self.invpol = np.asarray(invpol, dtype=np.float64).reshape(-1)
        if self.pol.size < 1 or self.invpol.size < 1 or not (np.all(np.isfinite(self.pol))
                                                           and np.all(np.isfinite(self.invpol))):
            raise InputError("OCamCalib: pol and invpol need at least one finite coefficient each")
        if not 0 < fov_deg <= 360:
            raise InputError(f"OCamCalib: fov_deg must be in (0, 360], got {fov_deg}")
        self.xc, self.yc = float(xc), float(yc)
        self.c, self.d, self.e = float(c), float(d), float(e)
        if abs(self.c - self.d * self.e) < 1e-12:
            raise InputError(f"OCamCalib: singular affine c={c}, d={d}, e={e}")
        self.fov_deg = float(fov_deg)
        # largest sensor radius of a valid ray (the image circle), from invpol at the FOV edge
        self.rho_max = float(_polyval(self.invpol, np.array(min(fov_deg, 359.999) / 2 * math.pi / 180 - math.pi / 2)))

    def _extra_params(self):
        return dict(c=self.c, d=self.d, e=self.e, fov_deg=self.fov_deg)

    @property
    def max_fov_deg(self) -> float:
        return self.fov_deg

    def to_dict(self):
        d = super().to_dict()
        d.update(pol=self.pol.tolist(), invpol=self.invpol.tolist(), xc=self.xc, yc=self.yc)
        return d

    def __eq__(self, other) -> bool:
        return (type(other) is OCamCalib and self.to_dict() == other.to_dict())

    def resized(self, width: int, height: int) -> "OCamCalib":
        """The same camera for an image scaled by sx = width / self.width across and sy = height /
        self.height down (pixels in the corner convention, as every ``CameraModel.resized``): plane
        radii scale by sx, so pol'(r) = sx pol(r / sx) and invpol' = sx invpol; the row terms of the
        affine (c, d) by sy / sx; the centre (xc row, yc column) by sy and sx."""
        sx, sy = width / self.width, height / self.height
        powers = np.arange(self.pol.size)
        xc = pixel_centers_erp_to_opencv(pixel_centers_opencv_to_erp(self.xc) * sy)
        yc = pixel_centers_erp_to_opencv(pixel_centers_opencv_to_erp(self.yc) * sx)
        return OCamCalib(self.pol * sx ** (1.0 - powers), self.invpol * sx, xc, yc, width, height,
                         self.c * sy / sx, self.d * sy / sx, self.e, self.fov_deg)

    # --------------------------------------------------------------------- model maps
    def _to_plane(self, p):
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        norm = np.hypot(x, y)
        n = np.sqrt(norm * norm + z * z)
        theta = -np.arctan2(z, norm)  # angle to the axis minus 90 deg
        rho = _polyval(self.invpol, theta)
        safe = np.where(norm > 0, norm, 1.0)
        u = np.where(norm > 0, x / safe * rho, 0.0)
        v = np.where(norm > 0, y / safe * rho, 0.0)
        axis_angle = theta + math.pi / 2
        valid = (n > 0) & (axis_angle <= math.radians(self.fov_deg) / 2 + 1e-12) & ~((norm == 0) & (z < 0))
        return np.stack([u + self.e * v, self.d * u + self.c * v], axis=-1), valid

    def _from_plane(self, m):
        dcol, drow = m[..., 0], m[..., 1]
        inv = 1.0 / (self.c - self.d * self.e)
        v = inv * (drow - self.d * dcol)
        u = inv * (-self.e * drow + self.c * dcol)
        r = np.hypot(u, v)
        z = -_polyval(self.pol, r)
        valid = r <= self.rho_max + 1e-9
        return np.stack([u, v, z], axis=-1), valid

    # --------------------------------------------------------------------- file I/O
    def to_text(self) -> str:
        """The model as an OCamCalib ``calib_results.txt`` (the layout ``ocamcamera`` reads)."""
        def row(vals):
            return " ".join(f"{v:.15e}" for v in vals)

        return "\n".join([
            "#polynomial coefficients for the DIRECT mapping function (ocam_model.ss in MATLAB). "
            "These are used by cam2world", "",
            f"{self.pol.size} {row(self.pol)}", "",
            "#polynomial coefficients for the inverse mapping function (ocam_model.invpol in MATLAB). "
            "These are used by world2cam", "",
            f"{self.invpol.size} {row(self.invpol)}", "",
            '#center: "row" and "column", starting from 0 (C convention)', "",
            f"{self.xc:.15e} {self.yc:.15e}", "",
            '#affine parameters "c", "d", "e"', "",
            f"{self.c:.15e} {self.d:.15e} {self.e:.15e}", "",
            '#image size: "height" and "width"', "",
            f"{self.height} {self.width}", "",
        ])

    def write(self, path: str | os.PathLike) -> Path:
        from omnibench.fs.atomic import atomic_write_text

        return atomic_write_text(path, self.to_text())

    @classmethod
    def read(cls, path: str | os.PathLike, fov_deg: float = 360.0) -> "OCamCalib":
        """Parse an OCamCalib ``calib_results.txt`` (same rules as ``ocamcamera``)."""
        p = Path(path)
        try:
            lines = p.read_text().splitlines()
        except OSError as e:
            raise InputError(f"cannot read OCamCalib file {p}: {e}") from None
        data = []
        for line in lines:
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            try:
                data.append([float(t) for t in line.split()])
            except ValueError:
                raise InputError(f"{p}: non-numeric line {line!r}") from None
        if len(data) < 5 or len(data[2]) < 2 or len(data[3]) < 3 or len(data[4]) < 2:
            raise InputError(f"{p}: expected 5 data lines (pol, invpol, centre, affine, size), got {len(data)}")
        pol, invpol = data[0], data[1]
        if int(pol[0]) != len(pol) - 1 or int(invpol[0]) != len(invpol) - 1:
            raise InputError(f"{p}: a polynomial line's count does not match its coefficients")
        return cls(pol[1:], invpol[1:], data[2][0], data[2][1], int(data[4][1]), int(data[4][0]),
                   *data[3][:3], fov_deg=fov_deg)


@dataclass
class OCamFit:
    """An OCamCalib model fitted to another camera, with its errors against that camera.

    max_reprojection_px: largest pixel distance between the two models' projections of the sampled
    rays; max_ray_error_deg: largest angle between the two models' unprojections of those pixels.
    """

    model: OCamCalib
    max_reprojection_px: float
    max_ray_error_deg: float


def fit_ocam(camera: CameraModel, fov_deg: float | None = None, pol_degree: int = 12,
             invpol_degree: int = 14, samples: int = 600, azimuths: int = 16,
             tolerance_px: float = 0.05) -> OCamFit:
    """Fit an OCamCalib model to a radially symmetric ``camera`` (e.g. equidistant, KB, Double
    Sphere with fx = fy) over the field of view ``fov_deg`` (default: the camera's ``max_fov_deg``).

    The optical centre is the projection of +z; the radial profile rho(theta) is measured along
    ``azimuths`` directions; ``invpol`` is a least-squares polynomial of rho in theta - 90 deg, ``pol``
    one of -r cot(theta) in r with a_1 = 0 (OCamCalib's form). Raises :class:`InputError` when the
    camera is not radially symmetric or the fit misses the camera by more than ``tolerance_px``.
    """
    fov = float(fov_deg if fov_deg is not None else camera.max_fov_deg)
    fov = min(fov, camera.max_fov_deg, 359.0)
    centre, ok = camera.project(np.array([0.0, 0.0, 1.0]))
    if not ok:
        raise InputError(f"fit_ocam: {camera!r} does not project its optical axis")
    t_max = math.radians(fov) / 2 * (1 + 1e-3)
    t_max = min(t_max, math.radians(camera.max_fov_deg) / 2)
    theta = np.linspace(0.0, t_max, samples)
    phi = np.linspace(0.0, 2 * math.pi, azimuths, endpoint=False)
    T, PHI = np.meshgrid(theta, phi, indexing="ij")
    rays = np.stack([np.sin(T) * np.cos(PHI), np.sin(T) * np.sin(PHI), np.cos(T)], axis=-1)
    px, valid = camera.project(rays)
    if not valid.all():
        raise InputError(f"fit_ocam: {camera!r} does not project every ray within {fov:g} deg")
    offs = px - centre
    rho_all = np.linalg.norm(offs, axis=-1)
    rho = rho_all.mean(axis=1)
    # radial symmetry: same radius and the same direction as the ray's azimuth
    expected = np.stack([np.cos(PHI), np.sin(PHI)], axis=-1) * rho[:, None, None]
    asym = float(np.abs(offs - expected).max())
    if asym > tolerance_px:
        raise InputError(f"fit_ocam: {type(camera).__name__} is not radially symmetric about its centre "
                         f"(deviation {asym:.3g} px): OCamCalib with identity affine cannot represent it")
    theta_oc = theta - math.pi / 2
    invpol = np.polynomial.polynomial.polyfit(theta_oc, rho, invpol_degree)
    # pol: z = -pol(r) for the ray (u, v, z) with |(u, v)| = r, i.e. pol(r) = -r cot(theta)
    sel = theta > 1e-6
    r = rho[sel]
    target = -r * np.cos(theta[sel]) / np.sin(theta[sel])
    powers = np.array([0] + list(range(2, pol_degree + 1)))
    A = r[:, None] ** powers[None, :]
    scale = np.abs(A).max(axis=0)
    coef, *_ = np.linalg.lstsq(A / scale, target, rcond=None)
    coef = coef / scale
    pol = np.zeros(pol_degree + 1)
    pol[powers] = coef
    model = OCamCalib(pol, invpol, xc=float(centre[1]), yc=float(centre[0]), width=camera.width,
                      height=camera.height, fov_deg=fov)
    # errors against the source camera on the sampled rays (inside the FOV)
    inside = T <= math.radians(fov) / 2
    px2, ok2 = model.project(rays[inside])
    reproj = float(np.nanmax(np.linalg.norm(px2 - px[inside], axis=-1))) if ok2.all() else math.inf
    back, ok3 = model.unproject(px[inside])
    cosang = np.clip(np.sum(back * rays[inside], axis=-1), -1.0, 1.0)
    ray_err = float(np.degrees(np.nanmax(np.arccos(cosang)))) if ok3.all() else math.inf
    if not (reproj <= tolerance_px):
        raise InputError(f"fit_ocam: the OCamCalib fit misses {type(camera).__name__} by {reproj:.3g} px "
                         f"(> {tolerance_px} px); raise the polynomial degrees")
    return OCamFit(model, reproj, ray_err)


__all__ = ["OCamCalib", "OCamFit", "fit_ocam"]
