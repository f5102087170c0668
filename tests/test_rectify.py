"""Stereo rectification (omnibench.geometry.rectify) against an analytic box room.

The helpers here (closed-form range of a box room seen from any centre along any ray, a ring rig)
are also used by the adapter oracle tests.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnibench.geometry import erp
from omnibench.geometry.poses import rot_y, se3
from omnibench.geometry.rectify import (erp_alpha, range_to_left_erp, range_to_right_erp, rectify_images,
                                        rectify_pair, right_match_valid)

# A room in the reference frame (view 0's camera frame: +x right, +y down, +z forward), metres.
ROOM_MIN = np.array([-2.6, -1.3, -2.2])
ROOM_MAX = np.array([3.1, 1.4, 3.4])


def box_range(center, rays, lo=ROOM_MIN, hi=ROOM_MAX):
    """Closed-form distance from ``center`` (inside the box) along unit ``rays`` [..., 3] to the
    walls of the axis-aligned box [lo, hi] (all in the reference frame, metres)."""
    d = np.asarray(rays, dtype=np.float64)
    c = np.asarray(center, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hi = (hi - c) / d
        t_lo = (lo - c) / d
    t = np.where(d > 0, t_hi, np.where(d < 0, t_lo, np.inf))
    return t.min(axis=-1)


def ring_poses(n=4, radius=0.3, tilt=0.0):
    """T_ref_cam of ``n`` cameras on a horizontal circle looking outward (2D-3D-S-like ring), view 0
    at the origin with the identity rotation. ``tilt`` adds a small per-camera pitch (radians)."""
    from omnibench.geometry.poses import rot_x

    centre = np.array([0.0, 0.0, -radius])
    Ts = []
    for k in range(n):
        R = rot_y(2 * math.pi * k / n) @ rot_x(tilt * (k % 2))
        c = centre + rot_y(2 * math.pi * k / n) @ np.array([0.0, 0.0, radius])
        Ts.append(se3(R, c))
    return np.stack(Ts)


def gt_erp_range(T_ref_cam, height):
    """Ground-truth whole-sphere ERP range [S, H, W] of every view (its own frame)."""
    rays = erp.ray_grid(height, dtype=np.float64)
    return np.stack([box_range(T[:3, 3], rays @ T[:3, :3].T) for T in T_ref_cam]).astype(np.float32)


def wall_colour(P, seed=0):
    """The box room's procedural wall texture at 3D points P [..., 3] (reference frame, metres):
    [..., 3] uint8, a function of the point only, so any camera sees the same colours there."""
    rng = np.random.default_rng(seed)
    freqs = rng.uniform(2.0, 9.0, size=(6, 3))
    phases = rng.uniform(0, 2 * math.pi, size=6)
    s = sum(np.sin(P @ freqs[i] + phases[i]) for i in range(6))
    cells = (np.floor(P * 4).sum(-1) % 2) * 0.6
    g = 0.5 + 0.12 * s + 0.2 * cells
    img = np.stack([g, 0.8 * g + 0.1, 1.1 * g - 0.05], axis=-1)
    return np.clip(img * 255, 0, 255).astype(np.uint8)


def textured_erp(T_ref_cam, height, seed=0):
    """Colour ERP views of the box room with a procedural texture fixed to the walls (a function of the
    3D hit point), so that stereo can match: [S, H, W, 3] uint8."""
    rays = erp.ray_grid(height, dtype=np.float64)
    out = []
    for T in T_ref_cam:
        d = rays @ T[:3, :3].T
        out.append(wall_colour(T[:3, 3] + d * box_range(T[:3, 3], d)[..., None], seed))
    return np.stack(out)


def _rect_gt_range(pair, T_ref_left):
    rays = pair.rays()
    R_ref_rect = T_ref_left[:3, :3] @ pair.R_left_rect
    d = rays @ R_ref_rect.T
    r = box_range(T_ref_left[:3, 3], d)
    return np.where(np.isfinite(r), r, 0.0)


@pytest.mark.parametrize("projection", ["spherical", "pinhole"])
def test_epipolar_lines_are_rows_and_disparity_triangulates(projection):
    T = ring_poses()
    pair = rectify_pair(T[0], T[1], math.pi / 64, 220, 220, projection=projection)
    # random points in the room: their left and right rectified projections share the row
    rng = np.random.default_rng(1)
    P_ref = rng.uniform(ROOM_MIN + 0.5, ROOM_MAX - 0.5, size=(200, 3))
    R_ref_rect = T[0][:3, :3] @ pair.R_left_rect
    P_rect = (P_ref - T[0][:3, 3]) @ R_ref_rect
    px_l, ok_l = pair.camera.project(P_rect)
    px_r, ok_r = pair.camera.project(P_rect - np.array([pair.baseline, 0, 0]))
    ok = ok_l & ok_r & pair.camera.in_image(px_l) & pair.camera.in_image(px_r)
    assert ok.sum() > 20
    np.testing.assert_allclose(px_l[ok, 1], px_r[ok, 1], atol=1e-6)
    assert np.all(px_l[ok, 0] - px_r[ok, 0] > 0)  # right image shifted left
    # the right camera's centre in the rect frame is +baseline along x
    c_rect = (T[1][:3, 3] - T[0][:3, 3]) @ R_ref_rect
    np.testing.assert_allclose(c_rect, [pair.baseline, 0, 0], atol=1e-9)
    # law-of-sines / f*B/d triangulation inverts the geometric disparity on the rectified grid
    gt = _rect_gt_range(pair, T[0])
    disp = pair.range_to_disparity(gt)
    rec, valid = pair.disparity_to_range(disp)
    good = valid & (gt > 0)
    assert good.mean() > 0.5
    np.testing.assert_allclose(rec[good], gt[good], rtol=1e-4)


def test_spherical_disparity_formula_by_hand():
    """B = 1, a point straight ahead of the left camera at 1 m: the right camera sees it 45 deg to its
    left, so the angular disparity is 45 deg and range = cos(0 - 45) / sin 45 = 1."""
    T0 = se3(np.eye(3), [0, 0, 0])
    T1 = se3(np.eye(3), [1, 0, 0])
    step = math.pi / 180
    pair = rectify_pair(T0, T1, step, 360, 360)
    disp = np.full((pair.height, pair.width), 45.0)
    rng, ok = pair.disparity_to_range(disp)
    alpha = np.arcsin(pair.rays()[..., 0])
    col = np.argmin(np.abs(alpha[pair.height // 2]))
    assert abs(alpha[pair.height // 2, col]) < step
    expect = math.cos(alpha[pair.height // 2, col] - math.radians(45)) / math.sin(math.radians(45))
    assert rng[pair.height // 2, col] == pytest.approx(expect, rel=1e-6)


def test_back_to_erp_matches_ground_truth_and_geometry():
    H = 128
    T = ring_poses()
    gt = gt_erp_range(T, H)
    pair = rectify_pair(T[0], T[1], math.pi / H / 2, 220, 220)
    r = _rect_gt_range(pair, T[0])
    fov0 = erp.fov_mask(H, 220)
    fov1 = erp.fov_mask(H, 220)
    _, _, Lv, Rv = rectify_images(pair, np.zeros((H, 2 * H, 3), np.uint8), np.zeros((H, 2 * H, 3), np.uint8),
                                  fov0, fov1)
    disp = pair.range_to_disparity(r)
    valid = Lv & right_match_valid(pair, disp, Rv) & (r > 0)
    left = range_to_left_erp(pair, r, valid, H)
    right = range_to_right_erp(pair, r, valid, H, oversample=2)
    for k, est in ((0, left), (1, right)):
        m = est > 0
        rel = np.abs(est[m] - gt[k][m]) / gt[k][m]
        assert np.median(rel) < 5e-3, (k, np.median(rel))  # nearest lookup / splat on a 1.4-degree grid
    # coverage of the left view = pixels inside both FOVs (the point seen by the right camera within its
    # FOV) away from the epipoles: computed here directly from the scene
    rays = erp.ray_grid(H, dtype=np.float64)
    P = T[0][:3, 3] + rays * gt[0][..., None]
    d1 = (P - T[1][:3, 3]) @ T[1][:3, :3]
    seen1 = erp.angle_to_axis(d1) <= math.radians(110)
    a = erp_alpha(pair, "left", H)
    expect = fov0 & seen1 & (np.abs(a) <= math.radians(80))
    got = left > 0
    assert abs(got.mean() - expect.mean()) < 0.02 * expect.mean() + 0.005
    assert (got & ~expect).mean() < 0.005


def test_pinhole_rectification_has_limited_coverage():
    H = 64
    T = ring_poses()
    gt = gt_erp_range(T, H)
    sph = rectify_pair(T[0], T[1], math.pi / H / 2, 220, 220, projection="spherical")
    pin = rectify_pair(T[0], T[1], math.pi / H / 2, 220, 220, projection="pinhole", pinhole_fov_deg=100)
    cover = []
    for pair in (sph, pin):
        r = _rect_gt_range(pair, T[0])
        out = range_to_left_erp(pair, r, r > 0, H)
        m = out > 0
        assert np.median(np.abs(out[m] - gt[0][m]) / gt[0][m]) < 5e-3
        cover.append(m.mean())
    # a 100 deg square pinhole covers ~ 4 tan^2(50 deg) / (4 pi) sr... well under the spherical grid
    assert cover[1] < 0.5 * cover[0]
    assert cover[1] > 0.05


def test_rectification_errors():
    from omnibench.errors import InputError

    T0 = se3(np.eye(3), [0, 0, 0])
    with pytest.raises(InputError, match="apart"):
        rectify_pair(T0, T0, 0.01)
    with pytest.raises(InputError, match="share no field of view"):
        rectify_pair(T0, se3(rot_y(math.pi), [0.1, 0, 0]), 0.01, 60, 60)
    with pytest.raises(InputError, match="unknown rectification"):
        rectify_pair(T0, se3(np.eye(3), [0.1, 0, 0]), 0.01, projection="fisheye")
