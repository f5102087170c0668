"""Rig samplers: random rigid rigs, the 2D-3D-S ring, fixed YAML rigs and Kalibr camchains.

Frames and units: rig frame Z-up (metres); cameras in the OpenCV frame; ``T_rig_cam`` maps camera
to rig. Level cameras use ``omnibench.geometry.poses.camera_rotation`` (yaw about rig +Z, yaw 0
looks along rig +X, positive pitch looks up). YAML angles are degrees; code uses radians.
"""

from __future__ import annotations

import math
import os
from typing import Any, Sequence

import numpy as np

from omnibench.errors import DependencyError, InputError
from omnibench.geometry import poses
from omnibench.rigs.spec import RigCamera, RigSampler, RigSpec


def _fov(value, where: str) -> float:
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{where}: fov_deg must be a number of degrees, got {value!r}") from None
    if not (0.0 < f <= 360.0):
        raise InputError(f"{where}: fov_deg must be in (0, 360], got {f}")
    return f


def _degrees(value, where: str, key: str) -> float:
    """``value`` as a finite number of degrees (a NaN pitch would fail every scene at render time)."""
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{where}: {key} must be a number of degrees, got {value!r}") from None
    if not math.isfinite(f):
        raise InputError(f"{where}: {key} must be a finite number of degrees, got {value!r}")
    return f


def _count(value, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise InputError(f"{where}: num_cameras must be a positive integer, got {value!r}")
    return value


def _metres(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (value >= 0 and math.isfinite(value)):
        raise InputError(f"{where}: radius must be >= 0 metres, got {value!r}")
    return float(value)


def uniform_rotation(rng: np.random.Generator) -> np.ndarray:
    """A rotation matrix drawn uniformly from SO(3) (normalised Gaussian quaternion)."""
    q = rng.standard_normal(4)
    q /= poses.norm3(q)
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def uniform_in_ball(rng: np.random.Generator, radius: float, n: int) -> np.ndarray:
    """[n, 3] points uniform in a ball of ``radius`` metres around the origin."""
    d = rng.standard_normal((n, 3))
    d /= poses.norm3(d)[:, None]
    # math.cbrt per draw: numpy's array power/cbrt take CPU-specific SIMD routines (SVML on AVX-512)
    r = radius * np.array([math.cbrt(u) for u in rng.random(n)])
    return d * r[:, None]


class RandomRigSampler(RigSampler):
    """The paper's HM3D rig: S cameras with random relative poses and FOV ~ U[fov_min, fov_max].

    Per draw: each camera's FOV is uniform in ``fov_deg`` (degrees), its centre uniform in a ball of
    ``radius`` metres around the rig origin, and its orientation
    ``rotation="uniform"`` (uniform on SO(3), the default: arbitrary orientations) or ``"level"``
    (upright cameras with uniform yaw and pitch/roll uniform within ±``max_tilt_deg``).
    """

    def __init__(self, num_cameras: int = 4, fov_deg: Sequence[float] = (160.0, 360.0), radius: float = 0.1,
                 rotation: str = "uniform", max_tilt_deg: float = 15.0, name: str = "random"):
        where = f"rig {name!r}"
        num_cameras = _count(num_cameras, where)
        if not isinstance(fov_deg, (list, tuple)) or len(fov_deg) != 2:
            raise InputError(f"rig {name!r}: fov_deg must be [min, max] degrees, got {fov_deg!r}")
        lo, hi = _fov(fov_deg[0], where), _fov(fov_deg[1], where)
        if lo > hi:
            raise InputError(f"rig {name!r}: fov_deg min {lo} exceeds max {hi}")
        radius = _metres(radius, where)
        if rotation not in ("uniform", "level"):
            raise InputError(f"rig {name!r}: rotation must be 'uniform' or 'level', got {rotation!r}")
        self.name = name
        self.num_cameras, self.fov_range, self.radius = num_cameras, (lo, hi), radius
        self.rotation, self.max_tilt_deg = rotation, _degrees(max_tilt_deg, where, "max_tilt_deg")
        self.params = {"type": "random", "num_cameras": self.num_cameras, "fov_deg": [lo, hi],
                       "radius": self.radius, "rotation": rotation, "max_tilt_deg": self.max_tilt_deg}

    def sample(self, rng: np.random.Generator) -> RigSpec:
        S = self.num_cameras
        fov = rng.uniform(self.fov_range[0], self.fov_range[1], size=S)
        centres = uniform_in_ball(rng, self.radius, S)
        cams = []
        for s in range(S):
            if self.rotation == "uniform":
                R = uniform_rotation(rng)
            else:
                tilt = math.radians(self.max_tilt_deg)
                yaw, pitch, roll = rng.uniform(0, 2 * math.pi), rng.uniform(-tilt, tilt), rng.uniform(-tilt, tilt)
                R = poses.camera_rotation(yaw, pitch, roll)
            cams.append(RigCamera(poses.se3(R, centres[s]), float(fov[s]), name=f"cam{s}"))
        return RigSpec(cams, name=self.name, params=self.params)


class RingRigSampler(RigSampler):
    """A fixed ring: camera k at azimuth ``360°/S·k`` on a horizontal circle of ``radius`` metres
    (rig XY plane), level (plus ``pitch_deg``), looking outward along its radius.

    The 2D-3D-S zero-shot rig is S = 4, 220°, radius 20 mm: adjacent centres 20√2 mm apart.
    """

    def __init__(self, num_cameras: int = 4, fov_deg: float = 220.0, radius: float = 0.02,
                 pitch_deg: float = 0.0, name: str = "ring"):
        where = f"rig {name!r}"
        self.name = name
        self.num_cameras, self.fov, self.radius = _count(num_cameras, where), _fov(fov_deg, where), _metres(radius, where)
        self.pitch_deg = _degrees(pitch_deg, where, "pitch_deg")
        self.params = {"type": "ring", "num_cameras": self.num_cameras, "fov_deg": self.fov,
                       "radius": self.radius, "pitch_deg": self.pitch_deg}
        cams = []
        for k in range(self.num_cameras):
            a = 2.0 * math.pi * k / self.num_cameras
            R = poses.camera_rotation(a, math.radians(self.pitch_deg))
            t = self.radius * np.array([math.cos(a), math.sin(a), 0.0])
            cams.append(RigCamera(poses.se3(R, t), self.fov, name=f"cam{k}"))
        self._spec = RigSpec(cams, name=self.name, params=self.params)

    def sample(self, rng: np.random.Generator) -> RigSpec:
        return self._spec


class FixedRigSampler(RigSampler):
    """A rig given camera by camera (YAML ``type: fixed``); the same rig for every group."""

    def __init__(self, cameras: list[RigCamera], name: str = "fixed", params: dict[str, Any] | None = None):
        if not cameras:
            raise InputError(f"rig {name!r} has no cameras")
        self.name = name
        self.params = params if params is not None else {
            "type": "fixed", "cameras": [_camera_params(c) for c in cameras]}
        self._spec = RigSpec(list(cameras), name=name, params=self.params)
        self.num_cameras = len(cameras)

    def sample(self, rng: np.random.Generator) -> RigSpec:
        return self._spec


def _camera_params(c: RigCamera) -> dict[str, Any]:
    """A fixed rig camera as the manifest records it (its ``camera`` model only when it has one)."""
    out = {"name": c.name, "fov_deg": c.fov_deg, "T_rig_cam": poses.to_flat16(c.T_rig_cam)}
    if c.model is not None:
        from omnibench.geometry.kalibr import camera_to_camchain

        out["camera"] = camera_to_camchain(c.model)
    return out


def camera_from_yaml(entry: dict, where: str) -> RigCamera:
    """One YAML camera: ``fov_deg`` plus either ``T_rig_cam`` (16 floats row-major or 4x4 nested,
    camera OpenCV -> rig Z-up, metres) or ``position`` [x, y, z] m with ``yaw_deg``/``pitch_deg``/
    ``roll_deg`` (``poses.camera_rotation`` order; yaw 0 looks along rig +X). Optional ``camera``:
    the camera's own model in Kalibr camchain keys (``omnibench.geometry.kalibr.camera_from_camchain``;
    ``render --native`` renders it); ``fov_deg`` then defaults to the cone its image spans."""
    if not isinstance(entry, dict):
        raise InputError(f"{where}: each camera must be a mapping, got {entry!r}")
    known = {"name", "fov_deg", "T_rig_cam", "position", "yaw_deg", "pitch_deg", "roll_deg", "camera"}
    unknown = set(entry) - known
    if unknown:
        raise InputError(f"{where}: unknown camera keys {sorted(unknown)} (allowed: {sorted(known)})")
    model = None
    if "camera" in entry:
        from omnibench.geometry.kalibr import camera_from_camchain

        model = camera_from_camchain(entry["camera"], where, "camera")
    if "fov_deg" not in entry and model is None:
        raise InputError(f"{where}: camera needs fov_deg (or a camera: model)")
    fov = _fov(entry["fov_deg"], where) if "fov_deg" in entry else _calibrated_fov(model)
    if "T_rig_cam" in entry:
        try:
            T = np.asarray(entry["T_rig_cam"], dtype=np.float64).reshape(4, 4)
        except (TypeError, ValueError):
            raise InputError(f"{where}: T_rig_cam must be 16 numbers (row-major) or a 4x4 list") from None
        if not poses.is_rigid(T, atol=1e-5):
            raise InputError(f"{where}: T_rig_cam is not a rigid transform: {T.tolist()}")
    else:
        pos = entry.get("position", [0.0, 0.0, 0.0])
        try:
            t = np.asarray(pos, dtype=np.float64).reshape(3)
        except (TypeError, ValueError):
            raise InputError(f"{where}: position must be [x, y, z] metres") from None
        if not np.all(np.isfinite(t)):
            raise InputError(f"{where}: position must be finite metres, got {pos!r}")
        R = poses.camera_rotation(*(math.radians(_degrees(entry.get(k, 0.0), where, k))
                                    for k in ("yaw_deg", "pitch_deg", "roll_deg")))
        T = poses.se3(R, t)
    return RigCamera(T, fov, name=str(entry.get("name", "")), model=model)


def _calibrated_fov(model) -> float:
    """FOV of a calibrated camera model: the cone its image spans (``image_fov_deg``), never more
    than the model's ``max_fov_deg``, capped at 360 degrees."""
    fov = float(model.max_fov_deg)
    image_fov = model.image_fov_deg()
    if image_fov > 0:
        fov = min(fov, float(image_fov))
    return min(fov, 360.0)


def kalibr_rig(camchain_path: str, fov_deg: float | Sequence[float] | None = None,
               T_rig_cam0: np.ndarray | None = None, name: str | None = None) -> FixedRigSampler:
    """A fixed rig from a Kalibr camchain (``omnibench.geometry.kalibr.load_camchain``).

    Camera i's pose is ``T_rig_cam0 @ T_cam0_cam_i``. ``T_rig_cam0`` defaults to cam0 at the rig
    origin, level, looking along rig +X (``poses.camera_rotation(0)``). FOV per camera: ``fov_deg``
    if given (one value or one per camera), else :func:`_calibrated_fov`.
    """
    try:
        from omnibench.geometry.kalibr import load_camchain
    except ImportError as e:
        raise DependencyError(f"reading Kalibr camchain {camchain_path} needs omnibench.geometry.kalibr ({e})") from e
    chain = load_camchain(camchain_path)
    cams_in = list(chain.cameras)
    if not cams_in:
        raise InputError(f"Kalibr camchain {camchain_path} has no cameras")
    if fov_deg is None:
        fovs = [_calibrated_fov(c.model) for c in cams_in]
    elif np.ndim(fov_deg) == 0:
        fovs = [float(fov_deg)] * len(cams_in)
    else:
        fovs = [float(f) for f in fov_deg]
        if len(fovs) != len(cams_in):
            raise InputError(f"rig {name or camchain_path}: {len(fovs)} fov_deg values for {len(cams_in)} cameras")
    T0 = poses.se3(poses.camera_rotation(0.0)) if T_rig_cam0 is None else np.asarray(T_rig_cam0, dtype=np.float64)
    cams = [RigCamera(poses.matmul(T0, c.T_cam0_cam), _fov(f, f"{camchain_path} {c.name}"),
                      name=str(c.name), model=c.model) for c, f in zip(cams_in, fovs)]
    label = name or os.path.splitext(os.path.basename(camchain_path))[0]
    params = {"type": "kalibr", "camchain": os.path.abspath(camchain_path),
              "cameras": [{"name": c.name, "fov_deg": c.fov_deg, "T_rig_cam": poses.to_flat16(c.T_rig_cam)}
                          for c in cams]}
    return FixedRigSampler(cams, name=label, params=params)
