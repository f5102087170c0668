"""SE(3) helpers and the orientation conventions of docs/design.md §3 (T_a_b maps b -> a, Z-up world)."""

import math

import numpy as np
import pytest

from omnibench.geometry import poses


def _random_T(rng):
    rv = rng.normal(size=3)
    return poses.se3(poses.rotvec_to_matrix(rv), rng.normal(size=3))


def test_invert_and_compose():
    rng = np.random.default_rng(0)
    T_a_b, T_b_c = _random_T(rng), _random_T(rng)
    np.testing.assert_allclose(poses.compose(T_a_b, poses.invert(T_a_b)), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(poses.invert(T_a_b), np.linalg.inv(T_a_b), atol=1e-12)
    # compose left to right: T_a_c = T_a_b @ T_b_c maps a point of c into a
    p_c = rng.normal(size=(10, 3))
    p_b = poses.transform_points(T_b_c, p_c)
    p_a = poses.transform_points(T_a_b, p_b)
    np.testing.assert_allclose(poses.transform_points(poses.compose(T_a_b, T_b_c), p_c), p_a, atol=1e-12)
    assert np.array_equal(poses.compose(), np.eye(4))
    # stacked inverse
    stack = np.stack([T_a_b, T_b_c])
    np.testing.assert_allclose(poses.invert(stack), np.linalg.inv(stack), atol=1e-12)


def test_transform_points_matches_homogeneous_product():
    rng = np.random.default_rng(1)
    T = _random_T(rng)
    p = rng.normal(size=(7, 3))
    ph = np.concatenate([p, np.ones((7, 1))], axis=1)
    np.testing.assert_allclose(poses.transform_points(T, p), (T @ ph.T).T[:, :3], atol=1e-12)


def test_flat16_is_row_major():
    T = poses.se3(poses.rot_z(0.3), [1.0, 2.0, 3.0])
    flat = poses.to_flat16(T)
    assert flat[3] == 1.0 and flat[7] == 2.0 and flat[11] == 3.0 and flat[15] == 1.0
    np.testing.assert_array_equal(poses.from_flat16(flat), T)
    stack = poses.from_flat16(flat + flat)
    assert stack.shape == (2, 4, 4)
    with pytest.raises(ValueError):
        poses.from_flat16([1.0] * 15)
    with pytest.raises(ValueError):
        poses.to_flat16(np.eye(3))


def test_elementary_rotations_are_right_handed():
    np.testing.assert_allclose(poses.rot_z(math.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(poses.rot_x(math.pi / 2) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(poses.rot_y(math.pi / 2) @ [0, 0, 1], [1, 0, 0], atol=1e-15)


def test_level_camera_looks_along_world_x_with_z_up():
    R = poses.camera_rotation(0.0)
    np.testing.assert_allclose(R @ [0, 0, 1], [1, 0, 0], atol=1e-15)  # optical axis -> +X
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 0, -1], atol=1e-15)  # image down -> -Z (gravity)
    np.testing.assert_allclose(R @ [1, 0, 0], [0, -1, 0], atol=1e-15)  # image right -> -Y
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_yaw_pitch_roll_order_and_signs():
    # yaw about world +Z: pi/2 looks along +Y
    np.testing.assert_allclose(poses.camera_rotation(math.pi / 2) @ [0, 0, 1], [0, 1, 0], atol=1e-15)
    # positive pitch looks up, by exactly the pitch angle
    a = 0.4
    fwd = poses.camera_rotation(0.0, a) @ [0, 0, 1]
    np.testing.assert_allclose(fwd, [math.cos(a), 0, math.sin(a)], atol=1e-15)
    # roll spins about the optical axis and leaves it in place
    R = poses.camera_rotation(0.7, 0.2, 0.5)
    np.testing.assert_allclose(R @ [0, 0, 1], poses.camera_rotation(0.7, 0.2, 0.0) @ [0, 0, 1], atol=1e-15)
    # documented order: Rz(yaw) @ level @ Rx(pitch) @ Rz(roll)
    y, p, r = 0.3, -0.2, 0.9
    np.testing.assert_allclose(poses.camera_rotation(y, p, r),
                               poses.rot_z(y) @ poses.R_WORLD_CAM_LEVEL @ poses.rot_x(p) @ poses.rot_z(r), atol=1e-15)
    # pitch is applied in the camera frame after yaw: pitching a yawed camera still tilts it up
    fwd = poses.camera_rotation(math.pi / 2, a) @ [0, 0, 1]
    np.testing.assert_allclose(fwd, [0, math.cos(a), math.sin(a)], atol=1e-15)


def test_y_up_to_z_up():
    np.testing.assert_allclose(poses.R_ZUP_FROM_YUP @ [0, 1, 0], [0, 0, 1])  # up stays up
    np.testing.assert_allclose(poses.R_ZUP_FROM_YUP @ [1, 2, 3], [1, -3, 2])  # (x, y, z) -> (x, -z, y)
    np.testing.assert_allclose(poses.R_ZUP_FROM_YUP, poses.rot_x(math.pi / 2), atol=1e-15)


def test_rotvec_and_angle_and_rigidity():
    rng = np.random.default_rng(2)
    for _ in range(20):
        rv = rng.normal(size=3)
        rv *= rng.uniform(0.01, 3.1) / np.linalg.norm(rv)
        R = poses.rotvec_to_matrix(rv)
        np.testing.assert_allclose(poses.matrix_to_rotvec(R), rv, atol=1e-9)
        assert poses.rotation_angle(R) == pytest.approx(np.linalg.norm(rv), abs=1e-9)
        assert poses.is_rigid(poses.se3(R, rv))
    assert poses.is_rigid(np.eye(4))
    assert not poses.is_rigid(np.diag([1.0, 1.0, -1.0, 1.0]))  # a reflection
    bad = np.eye(4)
    bad[3, 0] = 1.0
    assert not poses.is_rigid(bad)
    assert not poses.is_rigid(np.full((4, 4), np.nan))
    np.testing.assert_array_equal(poses.rotvec_to_matrix([0, 0, 0]), np.eye(3))
