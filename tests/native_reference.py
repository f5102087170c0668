"""Independent references for the ``render --native`` tests: per-model unprojection written from the
published formulas (reading Kalibr camchain keys directly, never omnibench's camera classes), and
a mesh ray cast with trimesh's pure-numpy intersector.

Frames and units: pixels in the OpenCV / Kalibr convention (centres at integers, (column, row));
rays unit length in the camera frame (OpenCV: +x right, +y down, +z forward); the world is the
scene's Z-up frame in metres; poses ``T_world_cam`` [4, 4] map camera points into the world.

Sources of the formulas:

* pinhole + radtan: OpenCV's Brown-Conrady model; undistortion by ``cv2.undistortPoints`` (iterated
  to convergence), validity where the radial part r (1 + k1 r^2 + k2 r^4) is still increasing;
* Kannala-Brandt (and the equidistant special case): Kannala & Brandt, PAMI 2006,
  d(θ) = θ + k1 θ^3 + k2 θ^5 + k3 θ^7 + k4 θ^9; θ is the smallest real root of d(θ) - |m| in
  [0, θ_max] (companion-matrix eigenvalues, as ``numpy.roots`` finds them);
* Double Sphere: Usenko, Demmel, Cremers, 3DV 2018, closed-form unprojection (eqs. 45-47) and the
  projection's valid set Ω (eq. 43);
* UCM through Mei's ξ form (Mei & Rives, ICRA 2007: ξ = α / (1 - α), m_mei = (1 - α) m), lifted to
  the unit sphere; EUCM by Khomutenko et al. 2016 in Usenko's form (eqs. 24-27);
* Kalibr ``omni`` (Mei): radtan removed by ``cv2.undistortPoints`` on the normalized plane, then
  the unit-sphere lift; valid where s_z > -w (w = ξ for ξ <= 1, else 1/ξ), Kalibr's rule;
* OCamCalib: Scaramuzza's ``cam2world`` (point (row, column), affine [c d; e 1], direct
  polynomial ``pol``), re-oriented to OpenCV axes as ``ocamcamera`` does (x = column axis,
  y = row axis, z = -OCamCalib z); valid within half of ``fov_deg`` of the optical axis.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import trimesh

# ----------------------------------------------------------------------------- unprojection


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _plane(entry: dict, px: np.ndarray, first: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Normalized plane coordinates (mx, my) of pixels with intrinsics fu fv pu pv at ``first``."""
    fu, fv, pu, pv = entry["intrinsics"][first:first + 4]
    return (px[:, 0] - pu) / fu, (px[:, 1] - pv) / fv


def _cv2_undistort(mx: np.ndarray, my: np.ndarray, coeffs) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted normalized coordinates by OpenCV (identity camera matrix), iterated until the
    re-distorted point is within 1e-13 of the input (OpenCV's own stopping test)."""
    pts = np.stack([mx, my], axis=-1).reshape(-1, 1, 2).astype(np.float64)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 2000, 1e-13)
    out = cv2.undistortPoints(pts, np.eye(3), np.asarray(coeffs, np.float64), None, None, None, crit)
    out = out.reshape(-1, 2)
    return out[:, 0], out[:, 1]


def _radtan(x, y, coeffs):
    k1, k2, p1, p2 = coeffs
    r2 = x * x + y * y
    rad = 1 + k1 * r2 + k2 * r2 * r2
    return (x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)


def _radtan_ok(x, y, coeffs, mx, my) -> np.ndarray:
    """The undistorted point re-distorts onto the input and lies where the radial part of the
    distortion still increases (d/dr [r (1 + k1 r^2 + k2 r^4)] > 0 on [0, r], sampled)."""
    k1, k2 = coeffs[0], coeffs[1]
    dx, dy = _radtan(x, y, coeffs)
    close = np.hypot(dx - mx, dy - my) <= 1e-9 * np.maximum(1.0, np.hypot(mx, my))
    r = np.hypot(x, y)
    s = np.linspace(0.0, 1.0, 65)[None, :] * r[:, None]
    rising = np.all(1 + 3 * k1 * s ** 2 + 5 * k2 * s ** 4 > 0, axis=1)
    return close & rising & np.isfinite(r)


def _pinhole_radtan(entry, px):
    mx, my = _plane(entry, px)
    coeffs = list(entry.get("distortion_coeffs") or [0, 0, 0, 0])
    x, y = _cv2_undistort(mx, my, coeffs)
    ok = _radtan_ok(x, y, coeffs, mx, my)
    return _unit(np.stack([x, y, np.ones_like(x)], axis=-1)), ok


def _kb_theta_max(k) -> float:
    """Smallest of π and the first θ > 0 where d'(θ) = 0 (beyond it d is not invertible)."""
    k1, k2, k3, k4 = k
    # d'(θ) = 1 + 3 k1 θ² + 5 k2 θ⁴ + 7 k3 θ⁶ + 9 k4 θ⁸, as a polynomial in θ (highest power first)
    roots = np.roots([9 * k4, 0, 7 * k3, 0, 5 * k2, 0, 3 * k1, 0, 1]) if any(k) else []
    real = [r.real for r in np.atleast_1d(roots) if abs(r.imag) < 1e-9 and r.real > 0]
    return min([math.pi] + real)


def _kannala_brandt(entry, px):
    mx, my = _plane(entry, px)
    k = list(entry.get("distortion_coeffs") or [0, 0, 0, 0])
    k1, k2, k3, k4 = k
    t_max = _kb_theta_max(k)
    theta_d = np.hypot(mx, my)
    # k4 θ⁹ + k3 θ⁷ + k2 θ⁵ + k1 θ³ + θ - θ_d = 0: the eigenvalues of its companion matrix, one
    # matrix per pixel (what numpy.roots does, batched)
    coeffs = np.trim_zeros(np.array([k4, 0, k3, 0, k2, 0, k1, 0, 1, 0], np.float64), "f")
    n = len(coeffs) - 1
    comp = np.zeros((len(theta_d), n, n))
    comp[:, 0, :] = -coeffs[1:] / coeffs[0]
    comp[:, 0, -1] = theta_d / coeffs[0]
    comp[:, np.arange(1, n), np.arange(n - 1)] = 1.0
    roots = np.linalg.eigvals(comp) if n > 1 else theta_d[:, None].astype(complex)
    real = (np.abs(roots.imag) < 1e-7) & (roots.real >= -1e-12) & (roots.real <= t_max)
    theta = np.where(real, roots.real, np.inf).min(axis=1)
    theta = np.where(np.isfinite(theta), np.maximum(theta, 0.0), np.nan)
    ok = np.isfinite(theta)
    phi = np.arctan2(my, mx)
    t = np.where(ok, theta, 0.0)
    rays = np.stack([np.sin(t) * np.cos(phi), np.sin(t) * np.sin(phi), np.cos(t)], axis=-1)
    return rays, ok


def _double_sphere(entry, px):
    xi, alpha = entry["intrinsics"][:2]
    mx, my = _plane(entry, px, 2)
    r2 = mx * mx + my * my
    theta_ok = np.ones(r2.shape, bool) if alpha <= 0.5 else r2 <= 1.0 / (2 * alpha - 1)
    with np.errstate(invalid="ignore"):
        mz = (1 - alpha ** 2 * r2) / (alpha * np.sqrt(1 - (2 * alpha - 1) * r2) + 1 - alpha)
        scale = (mz * xi + np.sqrt(mz ** 2 + (1 - xi ** 2) * r2)) / (mz ** 2 + r2)
    rays = np.stack([scale * mx, scale * my, scale * mz - xi], axis=-1)
    # Ω: z > -w2 |p|, w1 = α / (1 - α) (α <= 1/2) else (1 - α) / α, w2 = (w1 + ξ) / sqrt(2 w1 ξ + ξ² + 1)
    w1 = alpha / (1 - alpha) if alpha <= 0.5 else (1 - alpha) / alpha
    w2 = (w1 + xi) / math.sqrt(2 * w1 * xi + xi ** 2 + 1)
    ok = theta_ok & np.all(np.isfinite(rays), axis=-1)
    rays = _unit(np.where(ok[:, None], rays, [0.0, 0.0, 1.0]))
    return rays, ok & (rays[:, 2] > -w2)


def _mei_lift(x, y, xi):
    """Unit-sphere point of Mei's normalized plane point (x, y): the sphere-centred ray."""
    r2 = x * x + y * y
    disc = 1 + (1 - xi * xi) * r2
    with np.errstate(invalid="ignore"):
        f = (xi + np.sqrt(disc)) / (1 + r2)
    return np.stack([f * x, f * y, f - xi], axis=-1), disc >= 0


def _ucm(entry, px):
    alpha = entry["intrinsics"][0]
    mx, my = _plane(entry, px, 1)
    xi = alpha / (1 - alpha)
    rays, ok = _mei_lift((1 - alpha) * mx, (1 - alpha) * my, xi)
    w = xi if xi <= 1 else 1 / xi
    ok = ok & np.all(np.isfinite(rays), axis=-1)
    rays = _unit(np.where(ok[:, None], rays, [0.0, 0.0, 1.0]))
    return rays, ok & (rays[:, 2] > -w)


def _eucm(entry, px):
    alpha, beta = entry["intrinsics"][:2]
    mx, my = _plane(entry, px, 2)
    r2 = mx * mx + my * my
    theta_ok = np.ones(r2.shape, bool) if alpha <= 0.5 else r2 <= 1.0 / (beta * (2 * alpha - 1))
    with np.errstate(invalid="ignore"):
        mz = (1 - beta * alpha ** 2 * r2) / (alpha * np.sqrt(1 - (2 * alpha - 1) * beta * r2) + 1 - alpha)
    rays = np.stack([mx, my, mz], axis=-1)
    ok = theta_ok & np.all(np.isfinite(rays), axis=-1)
    # Ω: z > -w sqrt(β (x² + y²) + z²), w = α / (1 - α) (α <= 1/2) else (1 - α) / α
    w = alpha / (1 - alpha) if alpha <= 0.5 else (1 - alpha) / alpha
    rays = np.where(ok[:, None], rays, [0.0, 0.0, 1.0])
    inside = rays[:, 2] > -w * np.sqrt(beta * (rays[:, 0] ** 2 + rays[:, 1] ** 2) + rays[:, 2] ** 2)
    return _unit(rays), ok & inside


def _omni(entry, px):
    xi = entry["intrinsics"][0]
    mx, my = _plane(entry, px, 1)
    coeffs = list(entry.get("distortion_coeffs") or [0, 0, 0, 0])
    x, y = _cv2_undistort(mx, my, coeffs)
    ok = _radtan_ok(x, y, coeffs, mx, my)
    rays, lift_ok = _mei_lift(x, y, xi)
    w = xi if xi <= 1 else 1 / xi
    ok = ok & lift_ok & np.all(np.isfinite(rays), axis=-1)
    rays = _unit(np.where(ok[:, None], rays, [0.0, 0.0, 1.0]))
    return rays, ok & (rays[:, 2] > -w)


def _ocam(entry, px):
    xc, yc, c, d, e = entry["intrinsics"]
    pol = np.asarray(entry["pol"], np.float64)
    row, col = px[:, 1] - xc, px[:, 0] - yc
    invdet = 1.0 / (c - d * e)
    xp = invdet * (row - d * col)
    yp = invdet * (-e * row + c * col)
    rho = np.hypot(xp, yp)
    zp = np.polynomial.polynomial.polyval(rho, pol)
    rays = _unit(np.stack([yp, xp, -zp], axis=-1))   # OCamCalib (row, column, z) -> OpenCV
    angle = np.arccos(np.clip(rays[:, 2], -1.0, 1.0))
    return rays, angle <= math.radians(entry.get("fov_deg", 360.0)) / 2


def reference_unproject(entry: dict, pixels) -> tuple[np.ndarray, np.ndarray]:
    """(unit rays [N, 3] camera frame, valid [N] bool) of OpenCV-convention ``pixels`` [N, 2] for the
    camera described by the Kalibr camchain keys ``entry``; rays where invalid are meaningless."""
    px = np.asarray(pixels, np.float64).reshape(-1, 2)
    model, dist = entry["camera_model"], entry.get("distortion_model", "none")
    if model == "pinhole" and dist in ("radtan", "none"):
        return _pinhole_radtan(entry, px)
    if model == "pinhole" and dist in ("equidistant", "equi"):
        return _kannala_brandt(entry, px)
    table = {"ds": _double_sphere, "ucm": _ucm, "eucm": _eucm, "omni": _omni, "ocam": _ocam}
    return table[model](entry, px)


def reference_grid(entry: dict) -> tuple[np.ndarray, np.ndarray]:
    """Rays [h, w, 3] and validity [h, w] of every pixel centre of the camchain camera ``entry``."""
    w, h = entry["resolution"]
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays, ok = reference_unproject(entry, np.stack([xs, ys], axis=-1).reshape(-1, 2))
    return rays.reshape(h, w, 3), ok.reshape(h, w)


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (radians) between unit vectors, accurate for tiny angles (atan2 of |a x b| and a . b)."""
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


# ----------------------------------------------------------------------------- mesh ray cast


class MeshCaster:
    """Ray casts against one triangle mesh (world frame, metres) by trimesh's pure-numpy
    Möller-Trumbore intersector (no Embree)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False)
        self._ix = trimesh.ray.ray_triangle.RayMeshIntersector(mesh)

    def ranges(self, T_world_cam: np.ndarray, rays_cam: np.ndarray, max_range: float) -> np.ndarray:
        """Range (m) [N] of the nearest hit from the camera centre of ``T_world_cam`` along unit
        camera-frame ``rays_cam`` [N, 3]; 0 for no hit within ``max_range``."""
        T = np.asarray(T_world_cam, np.float64)
        d = np.asarray(rays_cam, np.float64) @ T[:3, :3].T
        o = np.broadcast_to(T[:3, 3], d.shape)
        out = np.zeros(len(d))
        if len(d) == 0:
            return out
        loc, ray_idx, _ = self._ix.intersects_location(o, d, multiple_hits=False)
        out[ray_idx] = np.linalg.norm(loc - o[ray_idx], axis=-1)
        return np.where(out <= max_range, out, 0.0)
