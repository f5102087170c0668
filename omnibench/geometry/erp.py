"""Equirectangular (ERP) projection: the one ray grid everything in omnibench uses.

Conventions (docs/design.md §3), camera frame OpenCV (+x right, +y down, +z forward):

* W = 2H, origin top-left, pixel (u, v) covers [u, u+1) x [v, v+1); its centre is (u+0.5, v+0.5).
* A unit ray d = (x, y, z) has longitude lambda = atan2(x, z) in [-pi, pi) and latitude
  phi = asin(-y) in [-pi/2, pi/2] (up is positive).
* Continuous column coordinate = (lambda/2pi + 1/2)·W, row coordinate = (1/2 - phi/pi)·H.
* The centre column looks along +z, the top row looks up (-y), column W/4 looks along -x.

Every function works on numpy arrays; the ones marked "array-generic" also accept torch tensors and
return the same type, so the model and fusion share this single implementation.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from omnibench.errors import InputError


def _xp(a: Any):
    """Return the array namespace (numpy or torch) of ``a``."""
    if type(a).__module__.startswith("torch"):
        import torch

        return torch
    return np


def erp_width(height: int) -> int:
    """ERP width for a given height (W = 2H). Raises InputError (a ValueError) for a bad height."""
    if int(height) != height or height <= 0:
        raise InputError(f"ERP height must be a positive integer, got {height!r}")
    return 2 * int(height)


#: Largest ERP height ``render``, ``convert`` and ``infer`` produce (width 2x): 8192 x 16384 is 134 M pixels per
#: image, several GB of float32 rays and maps; more is a typo, not a panorama.
MAX_HEIGHT = 8192


def check_height(height, flag: str = "--height") -> int:
    """``height`` when it is an integer ERP height in 1..:data:`MAX_HEIGHT`, else InputError naming ``flag``."""
    if isinstance(height, bool) or not isinstance(height, int) or not 1 <= height <= MAX_HEIGHT:
        raise InputError(f"{flag} must be an integer in 1..{MAX_HEIGHT} (ERP height in pixels, width 2x), "
                         f"got {height!r}")
    return height


def _check_hw(height: int, width: int | None) -> tuple[int, int]:
    width = erp_width(height) if width is None else int(width)
    if width != 2 * height:
        raise InputError(f"ERP images are W = 2H; got H={height}, W={width}")
    return int(height), width


def pixel_to_angles(x, y, height: int, width: int | None = None):
    """Continuous pixel coordinates -> (longitude, latitude) in radians. Array-generic.

    ``x`` is the column coordinate and ``y`` the row coordinate, both continuous, so the centre
    of pixel (u, v) is (u + 0.5, v + 0.5).
    """
    height, width = _check_hw(height, width)
    lon = 2.0 * math.pi * (x / width - 0.5)
    lat = math.pi * (0.5 - y / height)
    return lon, lat


def angles_to_ray(lon, lat):
    """(longitude, latitude) in radians -> unit rays [..., 3] in the camera frame. Array-generic."""
    xp = _xp(lon)
    cl = xp.cos(lat)
    parts = [xp.sin(lon) * cl, -xp.sin(lat), xp.cos(lon) * cl]
    return np.stack(parts, axis=-1) if xp is np else xp.stack(parts, dim=-1)


def pixel_to_ray(x, y, height: int, width: int | None = None):
    """Continuous pixel coordinates -> unit rays [..., 3] in the camera frame. Array-generic."""
    lon, lat = pixel_to_angles(x, y, height, width)
    return angles_to_ray(lon, lat)


def ray_to_angles(d):
    """Rays [..., 3] in the camera frame (any positive length) -> (longitude, latitude). Array-generic.

    Longitude is in [-pi, pi]; a ray exactly along -z gets +pi from atan2 and is wrapped to -pi so the
    result lies in [-pi, pi) as docs/design.md §3 states.
    """
    xp = _xp(d)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    lon = xp.arctan2(x, z) if xp is np else xp.atan2(x, z)
    lon = xp.where(lon >= math.pi, lon - 2.0 * math.pi, lon)
    horiz = xp.sqrt(x * x + z * z)
    lat = xp.arctan2(-y, horiz) if xp is np else xp.atan2(-y, horiz)
    return lon, lat


def ray_to_pixel(d, height: int, width: int | None = None):
    """Rays [..., 3] in the camera frame -> continuous pixel coordinates (x, y). Array-generic.

    The result lies in [0, W) x [0, H]; the centre of pixel (u, v) is (u + 0.5, v + 0.5), so
    ``floor`` of the result gives the pixel index (clamp the row at H - 1 for the exact south pole).
    """
    height, width = _check_hw(height, width)
    lon, lat = ray_to_angles(d)
    x = (lon / (2.0 * math.pi) + 0.5) * width
    y = (0.5 - lat / math.pi) * height
    return x, y


def ray_to_pixel_index(d, height: int, width: int | None = None):
    """Rays [..., 3] -> integer pixel indices (u, v), clamped inside the image. Array-generic."""
    height, width = _check_hw(height, width)
    xp = _xp(d)
    x, y = ray_to_pixel(d, height, width)
    if xp is np:
        u = np.clip(np.floor(x).astype(np.int64), 0, width - 1)
        v = np.clip(np.floor(y).astype(np.int64), 0, height - 1)
    else:
        u = xp.clamp(xp.floor(x).long(), 0, width - 1)
        v = xp.clamp(xp.floor(y).long(), 0, height - 1)
    return u, v


@functools.lru_cache(maxsize=8)
def _ray_grid_cached(height: int, width: int, dtype_name: str) -> np.ndarray:
    # computed in float64 and cast once, so float64 callers get exact rays (not float32 rounded).
    # Longitude depends on the column and latitude on the row only, so the W + H sines and cosines
    # come from ``math`` (glibc: the same bits on every x86-64 CPU; numpy's array trigonometry
    # dispatches per CPU) and the grid is their products, in angles_to_ray's order.
    lon, lat = pixel_to_angles(np.arange(width, dtype=np.float64) + 0.5,
                               np.arange(height, dtype=np.float64) + 0.5, height, width)
    sin_lon, cos_lon = (np.array([f(a) for a in lon]) for f in (math.sin, math.cos))
    sin_lat, cos_lat = (np.array([f(a) for a in lat]) for f in (math.sin, math.cos))
    grid = np.empty((height, width, 3), dtype=np.float64)
    grid[..., 0] = sin_lon[None, :] * cos_lat[:, None]
    grid[..., 1] = -sin_lat[:, None]
    grid[..., 2] = cos_lon[None, :] * cos_lat[:, None]
    grid = grid.astype(dtype_name)
    grid.setflags(write=False)
    return grid


def ray_grid(height: int, width: int | None = None, dtype=np.float32) -> np.ndarray:
    """Unit ray through every pixel centre (u + 0.5, v + 0.5), shape [H, W, 3], camera frame
    (OpenCV axes). Read-only and cached; computed in float64, then cast to ``dtype``."""
    height, width = _check_hw(height, width)
    return _ray_grid_cached(height, width, np.dtype(dtype).name)


def ray_grid_torch(height: int, width: int | None = None, device=None, dtype=None):
    """Torch copy of :func:`ray_grid` on ``device`` ([H, W, 3], camera frame)."""
    import torch

    g = torch.from_numpy(np.array(ray_grid(height, width)))
    return g.to(device=device, dtype=dtype or torch.float32)


def row_latitudes(height: int) -> np.ndarray:
    """Latitude phi (radians, up positive) of each row's pixel centres, shape [H], float64."""
    v = np.arange(height, dtype=np.float64) + 0.5
    return math.pi * (0.5 - v / height)


def row_weights(height: int) -> np.ndarray:
    """ERP area weight cos(phi) of each row, shape [H], float64 (docs/design.md §3)."""
    return np.cos(row_latitudes(height))


def solid_angle(height: int, width: int | None = None) -> np.ndarray:
    """Exact solid angle (steradians) of each pixel, shape [H, W]; sums to 4*pi.

    Row v spans latitudes [phi_v - dphi/2, phi_v + dphi/2] and dlambda = 2*pi/W, so its pixels cover
    dlambda * (sin(phi_top) - sin(phi_bottom)).
    """
    height, width = _check_hw(height, width)
    edges = math.pi * (0.5 - np.arange(height + 1, dtype=np.float64) / height)
    per_row = (2.0 * math.pi / width) * (np.sin(edges[:-1]) - np.sin(edges[1:]))
    return np.broadcast_to(per_row[:, None], (height, width)).copy()


def angle_to_axis(d):
    """Angle (radians) between rays [..., 3] and the camera's +z axis. Array-generic."""
    xp = _xp(d)
    n = xp.sqrt((d * d).sum(-1))
    c = d[..., 2] / xp.where(n > 0, n, xp.ones_like(n))
    return xp.arccos(xp.clip(c, -1.0, 1.0)) if xp is np else xp.acos(xp.clamp(c, -1.0, 1.0))


def fov_mask(height: int, fov_deg: float, width: int | None = None) -> np.ndarray:
    """Boolean [H, W] mask of the pixels a camera with field of view ``fov_deg`` sees (docs/design.md §3).

    A pixel is inside when the angle between its centre ray and +z is <= fov/2; 360 deg (or more)
    sees the whole sphere.
    """
    if not (0 < fov_deg):
        raise InputError(f"fov_deg must be positive, got {fov_deg}")
    if fov_deg >= 360.0:
        height, width = _check_hw(height, width)
        return np.ones((height, width), dtype=bool)
    return angle_to_axis(ray_grid(height, width)) <= math.radians(fov_deg) / 2.0


def fov_mask_torch(height: int, fov_deg, width: int | None = None, device=None):
    """FOV masks as a torch bool tensor; ``fov_deg`` scalar -> [H, W], sequence of S -> [S, H, W]."""
    import torch

    if np.ndim(fov_deg) == 0:
        return torch.from_numpy(fov_mask(height, float(fov_deg), width)).to(device)
    return torch.stack([torch.from_numpy(fov_mask(height, float(f), width)) for f in fov_deg]).to(device)


def fov_solid_angle_fraction(fov_deg: float) -> float:
    """Analytic share of the sphere's solid angle inside a cone of full angle ``fov_deg``."""
    return (1.0 - math.cos(math.radians(min(fov_deg, 360.0)) / 2.0)) / 2.0
