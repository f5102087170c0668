"""Read a Kalibr camera-chain YAML (``camchain.yaml``, the output of ``kalibr_calibrate_cameras``).

Supported ``camera_model`` / ``distortion_model`` pairs and their ``intrinsics`` order (Kalibr wiki,
"Supported models"):

* ``pinhole`` [fu, fv, pu, pv] with ``radtan`` [k1, k2, r1, r2] -> :class:`Pinhole`,
  ``equidistant`` (or ``equi``) [k1, k2, k3, k4] -> :class:`KannalaBrandt`, ``none`` -> :class:`Pinhole`;
* ``omni`` [xi, fu, fv, pu, pv] with ``radtan`` or ``none`` -> :class:`Omni`;
* ``ds`` [xi, alpha, fu, fv, pu, pv] with ``none`` -> :class:`DoubleSphere`;
* ``eucm`` [alpha, beta, fu, fv, pu, pv] with ``none`` -> :class:`EUCM`;
* beyond Kalibr's list (the same keys, so that every model of :mod:`omnibench.geometry.cameras` has
  one description): ``ucm`` [alpha, fu, fv, pu, pv] with ``none`` -> :class:`UCM`, and ``ocam``
  [xc, yc, c, d, e] with ``none`` plus the keys ``pol``, ``invpol`` (OCamCalib's polynomials) and
  ``fov_deg`` -> :class:`~omnibench.geometry.ocam.OCamCalib` (OCamCalib's order: ``xc`` is the centre's
  row and ``yc`` its column, in 0-based OpenCV pixels). ``pinhole`` + ``equidistant`` with
  four zero coefficients reads as :class:`Equidistant`.

:func:`camera_to_camchain` writes one camera in these keys (``camera_model``, ``intrinsics``,
``distortion_model``, ``distortion_coeffs``, ``resolution``); :func:`camera_from_camchain` reads one.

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
from omnibench.geometry.cameras import (EUCM, UCM, CameraModel, DoubleSphere, Equidistant, KannalaBrandt, Omni,
                                        Pinhole)
from omnibench.geometry.ocam import OCamCalib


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


def camera_from_camchain(entry: dict, path: str = "camchain", name: str = "camera") -> CameraModel:
    """One camera of a camchain (or a ``native_camera`` JSON mapping) -> its :class:`CameraModel`
    (OpenCV pixel convention); an :class:`InputError` names ``path``, ``name`` and the key."""
    if not isinstance(entry, dict):
        raise InputError(f"{path}: {name} must be a mapping of camchain keys, got {type(entry).__name__}")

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
    coeffs = entry.get("distortion_coeffs", [])
    try:
        made = _model_of(path, name, model, dist, intr, [] if coeffs is None else coeffs, int(w), int(h), entry)
    except InputError as e:
        if str(e).startswith(path):
            raise
        raise InputError(f"{path}: {name}: {e}") from None
    if made is None:
        raise InputError(f"{path}: '{name}.distortion_model' {dist!r} is not supported with camera_model "
                         f"{model!r} (supported: pinhole + equidistant/radtan/none, omni + radtan/none, "
                         "ds/eucm/ucm/ocam + none)")
    return made


def _model_of(path, name, model, dist, intr, coeffs, w, h, entry) -> CameraModel | None:
    """The model of one camchain entry's parsed keys; None for an unsupported distortion model."""
    k = f"{name}.distortion_coeffs"
    n = {"pinhole": 4, "omni": 5, "ds": 6, "eucm": 6, "ucm": 5, "ocam": 5}
    if model not in n:
        raise InputError(f"{path}: '{name}.camera_model' is {model!r}; supported: {', '.join(n)}")
    vals = _numbers(path, f"{name}.intrinsics", intr, n[model])
    if model == "pinhole":
        if dist in ("equidistant", "equi"):
            kb = _numbers(path, k, coeffs, 4)
            return Equidistant(*vals, w, h) if not any(kb) else KannalaBrandt(*vals, w, h, *kb)
        if dist in ("radtan", "none"):
            return Pinhole(*vals, w, h, *(_numbers(path, k, coeffs, 4) if dist == "radtan" else ()))
        return None
    if model == "omni" and dist in ("radtan", "none"):
        return Omni(*vals[1:], w, h, vals[0], *(_numbers(path, k, coeffs, 4) if dist == "radtan" else ()))
    if dist != "none":
        return None
    if model == "ds":
        return DoubleSphere(*vals[2:], w, h, vals[0], vals[1])
    if model == "eucm":
        return EUCM(*vals[2:], w, h, vals[0], vals[1])
    if model == "ucm":
        return UCM(*vals[1:], w, h, vals[0])
    if model == "ocam":
        xc, yc, c, d, e = vals
        pol = _numbers(path, f"{name}.pol", entry.get("pol"))
        invpol = _numbers(path, f"{name}.invpol", entry.get("invpol"))
        fov = _numbers(path, f"{name}.fov_deg", [entry.get("fov_deg", 360.0)], 1)[0]
        return OCamCalib(pol, invpol, xc, yc, w, h, c, d, e, fov)
    return None


def camera_to_camchain(model: CameraModel) -> dict:
    """The camchain keys of ``model`` (``camera_model``, ``intrinsics``, ``distortion_model``,
    ``distortion_coeffs``, ``resolution`` [W, H]; OpenCV pixel convention, pixels): the inverse of
    :func:`camera_from_camchain`, JSON- and YAML-able (plain floats and ints)."""
    p = {k: float(v) for k, v in model.params.items()}
    f = [p["fx"], p["fy"], p["cx"], p["cy"]]
    if isinstance(model, OCamCalib):
        out = {"camera_model": "ocam", "intrinsics": [model.xc, model.yc, model.c, model.d, model.e],
               "distortion_model": "none", "distortion_coeffs": [],
               "pol": [float(x) for x in model.pol], "invpol": [float(x) for x in model.invpol],
               "fov_deg": float(model.fov_deg)}
    elif isinstance(model, KannalaBrandt):   # Equidistant included: its coefficients are zero
        out = {"camera_model": "pinhole", "intrinsics": f, "distortion_model": "equidistant",
               "distortion_coeffs": [float(x) for x in model.k]}
    elif isinstance(model, Pinhole):
        out = {"camera_model": "pinhole", "intrinsics": f, "distortion_model": "radtan",
               "distortion_coeffs": [p["k1"], p["k2"], p["p1"], p["p2"]]}
    elif isinstance(model, Omni):
        out = {"camera_model": "omni", "intrinsics": [p["xi"]] + f, "distortion_model": "radtan",
               "distortion_coeffs": [p["k1"], p["k2"], p["p1"], p["p2"]]}
    elif isinstance(model, DoubleSphere):
        out = {"camera_model": "ds", "intrinsics": [p["xi"], p["alpha"]] + f, "distortion_model": "none",
               "distortion_coeffs": []}
    elif isinstance(model, UCM):
        out = {"camera_model": "ucm", "intrinsics": [p["alpha"]] + f, "distortion_model": "none",
               "distortion_coeffs": []}
    elif isinstance(model, EUCM):
        out = {"camera_model": "eucm", "intrinsics": [p["alpha"], p["beta"]] + f, "distortion_model": "none",
               "distortion_coeffs": []}
    else:
        raise InputError(f"camera model {type(model).__name__} has no camchain description")
    out["resolution"] = [int(model.width), int(model.height)]
    return out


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
        model = camera_from_camchain(entry, path, name)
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
