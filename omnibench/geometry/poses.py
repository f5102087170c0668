"""SE(3) helpers and the world / camera orientation conventions (docs/design.md §3).

* ``T_a_b`` is a 4x4 float64 matrix mapping points in frame b to frame a: ``p_a = T_a_b @ p_b``.
* World frame: right-handed, metres, +Z up. Camera frame: OpenCV (+x right, +y down, +z forward).
* Poses travel in files as 16 floats, row-major.

Poses are choices (where a rig stands), so every product that makes one is :func:`matmul` /
:func:`matvec`: plain IEEE multiplies and adds in a fixed order, which give the same bits on every
CPU. ``np.matmul``/``einsum`` call BLAS kernels that OpenBLAS picks per CPU, and those round
differently (docs/design.md §4, "What is identical on every CPU").
"""

from __future__ import annotations

import math
from typing import Iterable, Sequence

import numpy as np

from omnibench.errors import InputError

#: R_world_cam of an upright camera with yaw = pitch = roll = 0: it looks along world +X, its +y
#: (down) is world -Z and its +x (right) is world -Y. Columns are the camera axes in world coordinates.
R_WORLD_CAM_LEVEL = np.array(
    [[0.0, 0.0, 1.0],
     [-1.0, 0.0, 0.0],
     [0.0, -1.0, 0.0]]
)

#: Rotation taking a Y-up source frame (glTF, HM3D) to omnibench's Z-up world:
#: +90 deg about X, (x, y, z) -> (x, -z, y).
R_ZUP_FROM_YUP = np.array(
    [[1.0, 0.0, 0.0],
     [0.0, 0.0, -1.0],
     [0.0, 1.0, 0.0]]
)


def se3(R: np.ndarray | None = None, t: Sequence[float] | np.ndarray | None = None) -> np.ndarray:
    """Build a 4x4 float64 transform from a 3x3 rotation and a translation (metres)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = np.asarray(R, dtype=np.float64)
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def matmul(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``A @ B`` for (stacks of) small matrices, [..., n, k] @ [..., k, m] -> [..., n, m] float64.

    Sums the k products left to right with separate multiplies and adds (no BLAS, no fused
    multiply-add), so the result has the same bits on every CPU; frames and units are the operands'.
    """
    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    if A.shape[-1] != B.shape[-2]:
        raise ValueError(f"matmul: shapes {A.shape} and {B.shape} do not chain")
    out = A[..., :, 0, None] * B[..., 0, None, :]
    for k in range(1, A.shape[-1]):
        out = out + A[..., :, k, None] * B[..., k, None, :]
    return out


def matvec(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``A @ v`` for (stacks of) small matrices and vectors, [..., n, k] x [..., k] -> [..., n], summed
    in a fixed order like :func:`matmul` (same bits on every CPU)."""
    A = np.asarray(A, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    out = A[..., :, 0] * v[..., None, 0]
    for k in range(1, A.shape[-1]):
        out = out + A[..., :, k] * v[..., None, k]
    return out


def norm3(v: np.ndarray) -> np.ndarray:
    """Euclidean length over the last axis, summed in a fixed order (same bits on every CPU;
    ``np.linalg.norm`` of a vector is a BLAS dot product)."""
    v = np.asarray(v, dtype=np.float64)
    acc = v[..., 0] * v[..., 0]
    for k in range(1, v.shape[-1]):
        acc = acc + v[..., k] * v[..., k]
    return np.sqrt(acc)


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (or a stack [..., 4, 4]): T_b_a from T_a_b, exact for SE(3)."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -matvec(Rt, t)
    out[..., 3, 3] = 1.0
    return out


def compose(*Ts: np.ndarray) -> np.ndarray:
    """Compose transforms left to right: ``compose(T_a_b, T_b_c) = T_a_c``."""
    if not Ts:
        return np.eye(4)
    out = np.asarray(Ts[0], dtype=np.float64)
    for T in Ts[1:]:
        out = matmul(out, T)
    return out


def transform_points(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply T_a_b to points [..., 3] in frame b, giving points in frame a (same units)."""
    T = np.asarray(T, dtype=np.float64)
    return p @ T[:3, :3].T + T[:3, 3]


def to_flat16(T: np.ndarray) -> list[float]:
    """4x4 -> 16 floats, row-major (the Parquet column layout, docs/design.md §4)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise InputError(f"expected a 4x4 transform, got shape {T.shape}")
    return [float(x) for x in T.reshape(16)]


def from_flat16(values: Iterable[float]) -> np.ndarray:
    """16 floats, row-major -> 4x4 float64 (a multiple of 16 gives a stack [S, 4, 4])."""
    a = np.asarray(list(values) if not isinstance(values, np.ndarray) else values, dtype=np.float64)
    if a.size % 16 or a.size == 0:
        raise InputError(f"pose data must hold a multiple of 16 floats, got {a.size}")
    return a.reshape(4, 4) if a.size == 16 else a.reshape(-1, 4, 4)


def rot_x(a: float) -> np.ndarray:
    """Right-handed rotation by ``a`` radians about +X."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)


def rot_y(a: float) -> np.ndarray:
    """Right-handed rotation by ``a`` radians about +Y."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float64)


def rot_z(a: float) -> np.ndarray:
    """Right-handed rotation by ``a`` radians about +Z."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)


def camera_rotation(yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """R_world_cam of a camera in the Z-up world, angles in radians.

    Order: ``R = Rz(yaw) @ R_WORLD_CAM_LEVEL @ Rx(pitch) @ Rz(roll)``, i.e. roll about the camera's
    optical axis first, then pitch about its +x axis (positive pitch looks *up*, since Rx(a) sends +z
    to (0, -sin a, cos a) and -y is up), then the level camera, then yaw about world +Z
    (yaw = 0 looks along world +X, yaw = pi/2 along world +Y).
    """
    return matmul(matmul(matmul(rot_z(yaw), R_WORLD_CAM_LEVEL), rot_x(pitch)), rot_z(roll))


def rotation_angle(R: np.ndarray) -> float:
    """Geodesic angle (radians) of a rotation matrix."""
    c = (np.trace(np.asarray(R)[:3, :3]) - 1.0) / 2.0
    return float(math.acos(max(-1.0, min(1.0, c))))


def is_rigid(T: np.ndarray, atol: float = 1e-6) -> bool:
    """True when ``T`` is a proper rigid transform (orthonormal rotation, det +1, last row 0 0 0 1)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return (np.allclose(R @ R.T, np.eye(3), atol=atol) and abs(np.linalg.det(R) - 1.0) < atol
            and np.allclose(T[3], [0, 0, 0, 1], atol=atol))


def rotvec_to_matrix(rv: Sequence[float]) -> np.ndarray:
    """Rodrigues: rotation vector (axis * angle, radians) -> 3x3."""
    rv = np.asarray(rv, dtype=np.float64)
    a = float(np.linalg.norm(rv))
    if a < 1e-15:
        return np.eye(3)
    k = rv / a
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * (K @ K)


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rotvec_to_matrix` (angle in [0, pi])."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(R, dtype=np.float64)[:3, :3]).as_rotvec()
