"""Read a Kalibr camera-chain YAML (``camchain.yaml``, the output of ``kalibr_calibrate_cameras``).

Supported ``camera_model`` / ``distortion_model`` pairs and their ``intrinsics`` order (Kalibr wiki,
"Supported models"):

* ``pinhole`` [fu, fv, pu, pv] with ``radtan`` [k1, k2, r1, r2] -> :class:`Pinhole`,
  ``equidistant`` (or ``equi``) [k1, k2, k3, k4] -> :class:`KannalaBrandt`, ``none`` -> :class:`Pinhole`;
* ``omni`` [xi, fu, fv, pu, pv] with ``radtan`` or ``none`` -> :class:`Omni`;
* ``ds`` [xi, alpha, fu, fv, pu, pv] with ``none`` -> :class:`DoubleSphere`;
* ``eucm`` [alpha, beta, fu, fv, pu, pv] with ``none`` -> :class:`EUCM`.

``resolution`` is [width, height]. Kalibr pixel coordinates use the OpenCV convention (centres at
integers), as the camera models here do, so intrinsics are taken as they are.

Extrinsics: camera n >= 1 carries ``T_cn_cnm1`` (4x4), which maps points in camera n-1's frame to
camera n's (p_cn = T_cn_cnm1 p_cnm1, metres). Chaining gives T_cn_cam0, and each camera's
``T_cam0_cam`` = inverse(T_cn_cam0) maps its frame into cam0's, so cam0 is the rig frame.
``T_cam_imu`` is kept when present. Every error is an :class:`InputError` naming the file and key.
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from omnibench.errors import InputError
from omnibench.geometry import poses
from omnibench.geometry.cameras import (EUCM, CameraModel, DoubleSphere, KannalaBrandt, Omni, Pinhole)


@dataclass
class CalibratedCamera:
    """One camera of a calibrated rig.

    name: the camchain key ("cam0", "cam1", ...); model: its :class:`CameraModel` (OpenCV pixel
    convention); T_cam0_cam: [4, 4] float64, maps this camera's frame into cam0's (metres);
    T_cam_imu: [4, 4] or None; rostopic: the topic Kalibr recorded, or "".
    """

    name: str
    model: CameraModel
    T_cam0_cam: np.ndarray
    T_cam_imu: np.ndarray | None = None
    rostopic: str = ""

    @functools.cached_property
    def fov_deg(self) -> float:
        """Full cone angle (degrees) about the optical axis that this camera's image spans
        (:meth:`CameraModel.image_fov_deg`: twice the largest ray angle among valid pixels)."""
        return self.model.image_fov_deg()


@dataclass
class Camchain:
    """A calibrated rig read from a Kalibr camchain: cameras in file order (cam0 first)."""

    cameras: list[CalibratedCamera]
    path: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def __len__(self) -> int:
        return len(self.cameras)

    def __getitem__(self, name_or_index) -> CalibratedCamera:
        """A camera by name ("cam1") or by index."""
        if isinstance(name_or_index, (int, np.integer)):
            return self.cameras[int(name_or_index)]
        for c in self.cameras:
            if c.name == name_or_index:
                return c
        raise InputError(f"{self.path or 'camchain'}: no camera {name_or_index!r}; it has {self.names}")


def _numbers(path: str, key: str, value, n: int | None = None) -> list[float]:
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                        for v in value):
        raise InputError(f"{path}: '{key}' must be a list of numbers, got {value!r}")
    vals = [float(v) for v in value]
    if not all(math.isfinite(v) for v in vals):
        raise InputError(f"{path}: '{key}' holds a non-finite value: {value!r}")
    if n is not None and len(vals) != n:
        raise InputError(f"{path}: '{key}' must hold {n} numbers, got {len(vals)}: {value!r}")
    return vals


def rigid_matrix(path: str, key: str, value) -> np.ndarray:
    """``value`` (4 rows of 4 finite numbers) as a rigid 4x4 transform (metres), re-orthonormalized;
    InputError naming ``path`` and ``key`` otherwise."""
    if not isinstance(value, (list, tuple)) or len(value) != 4:
        raise InputError(f"{path}: '{key}' must be a 4x4 matrix (4 rows of 4 numbers), got {value!r}")
    T = np.array([_numbers(path, key, row, 4) for row in value], dtype=np.float64)
    if not poses.is_rigid(T, atol=1e-4):
        raise InputError(f"{path}: '{key}' is not a rigid transform (rotation must be orthonormal with "
                         f"det +1, last row 0 0 0 1): {T.tolist()}")
    # re-orthonormalize: YAML files carry ~1e-6 rounding
    U, _, Vt = np.linalg.svd(T[:3, :3])
    T[:3, :3] = U @ Vt
    return T


def _make_model(path: str, name: str, entry: dict) -> CameraModel:
    def get(key):
        if key not in entry:
            raise InputError(f"{path}: {name} has no '{key}'")
        return entry[key]

    model = str(get("camera_model")).strip().lower()
    dist = str(entry.get("distortion_model", "none")).strip().lower()
    intr = get("intrinsics")
    res = _numbers(path, f"{name}.resolution", get("resolution"), 2)
    w, h = res
    if w != int(w) or h != int(h) or w <= 0 or h <= 0:
        raise InputError(f"{path}: '{name}.resolution' must be two positive integers [width, height], got {res}")
    w, h = int(w), int(h)
    coeffs = entry.get("distortion_coeffs", [])
    coeffs = [] if coeffs is None else coeffs
    k = f"{name}.distortion_coeffs"
    try:
        if model == "pinhole":
            fx, fy, cx, cy = _numbers(path, f"{name}.intrinsics", intr, 4)
            if dist in ("equidistant", "equi"):
                return KannalaBrandt(fx, fy, cx, cy, w, h, *_numbers(path, k, coeffs, 4))
            if dist == "radtan":
                return Pinhole(fx, fy, cx, cy, w, h, *_numbers(path, k, coeffs, 4))
            if dist == "none":
                return Pinhole(fx, fy, cx, cy, w, h)
        elif model == "omni":
            xi, fx, fy, cx, cy = _numbers(path, f"{name}.intrinsics", intr, 5)
            if dist == "radtan":
                return Omni(fx, fy, cx, cy, w, h, xi, *_numbers(path, k, coeffs, 4))
            if dist == "none":
                return Omni(fx, fy, cx, cy, w, h, xi)
        elif model == "ds":
            xi, alpha, fx, fy, cx, cy = _numbers(path, f"{name}.intrinsics", intr, 6)
            if dist == "none":
                return DoubleSphere(fx, fy, cx, cy, w, h, xi, alpha)
        elif model == "eucm":
            alpha, beta, fx, fy, cx, cy = _numbers(path, f"{name}.intrinsics", intr, 6)
            if dist == "none":
                return EUCM(fx, fy, cx, cy, w, h, alpha, beta)
        else:
            raise InputError(f"{path}: '{name}.camera_model' is {model!r}; supported: pinhole, omni, ds, eucm")
    except InputError as e:
        if str(e).startswith(path):
            raise
        raise InputError(f"{path}: {name}: {e}") from None
    raise InputError(f"{path}: '{name}.distortion_model' {dist!r} is not supported with camera_model {model!r} "
                     f"(supported: pinhole + equidistant/radtan/none, omni + radtan/none, ds + none, eucm + none)")


def parse_camchain(data, path: str = "camchain") -> Camchain:
    """Build a :class:`Camchain` from an already-loaded camchain mapping (see module docstring)."""
    if not isinstance(data, dict) or not data:
        raise InputError(f"{path}: not a Kalibr camchain (expected a mapping with keys cam0, cam1, ...)")
    names = [k for k in data if isinstance(k, str) and re.fullmatch(r"cam\d+", k)]
    if not names:
        raise InputError(f"{path}: no 'cam0', 'cam1', ... keys found (keys: {list(data)[:8]})")
    names.sort(key=lambda s: int(s[3:]))
    expected = [f"cam{i}" for i in range(len(names))]
    if names != expected:
        raise InputError(f"{path}: camera keys must be cam0..cam{len(names) - 1} without gaps, got {names}")
    cameras = []
    T_cn_cam0 = np.eye(4)
    for i, name in enumerate(names):
        entry = data[name]
        if not isinstance(entry, dict):
            raise InputError(f"{path}: '{name}' must be a mapping, got {type(entry).__name__}")
        model = _make_model(path, name, entry)
        if i > 0:
            if "T_cn_cnm1" not in entry:
                raise InputError(f"{path}: {name} has no 'T_cn_cnm1' (its pose relative to cam{i - 1})")
            T_cn_cam0 = rigid_matrix(path, f"{name}.T_cn_cnm1", entry["T_cn_cnm1"]) @ T_cn_cam0
        T_imu = rigid_matrix(path, f"{name}.T_cam_imu", entry["T_cam_imu"]) if "T_cam_imu" in entry else None
        cameras.append(CalibratedCamera(name=name, model=model, T_cam0_cam=poses.invert(T_cn_cam0),
                                        T_cam_imu=T_imu, rostopic=str(entry.get("rostopic", ""))))
    extra = {k: v for k, v in data.items() if k not in names}
    return Camchain(cameras=cameras, path=path, extra=extra)


def load_camchain(path) -> Camchain:
    """Read a Kalibr camchain YAML file into a :class:`Camchain` (cameras in cam0, cam1, ... order;
    cam0's frame is the rig frame). Raises :class:`InputError` naming the file and key on bad input."""
    import yaml

    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: camchain file not found")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise InputError(f"{p}: not valid YAML: {e}") from None
    except RecursionError:  # the YAML composer recurses once per nesting level
        raise InputError(f"{p}: not valid YAML: nested too deeply") from None
    except UnicodeDecodeError:
        raise InputError(f"{p}: not a text file (expected a Kalibr camchain YAML)") from None
    return parse_camchain(data, str(p))
