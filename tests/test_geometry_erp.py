"""ERP conventions of docs/design.md §3, pinned: pixel <-> ray, orientation, row weights, FOV cone, solid angle."""

import math

import numpy as np
import pytest
import torch

from omnibench.geometry import erp


def test_pixel_ray_pixel_round_trip_to_1e6_px():
    H = 64
    W = 2 * H
    rng = np.random.default_rng(0)
    x = rng.uniform(0.0, W, 20000)
    y = rng.uniform(1e-3, H - 1e-3, 20000)  # the poles themselves have no longitude
    d = erp.pixel_to_ray(x, y, H)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-12)
    x2, y2 = erp.ray_to_pixel(d, H)
    assert np.max(np.abs(x2 - x)) < 1e-6
    assert np.max(np.abs(y2 - y)) < 1e-6
    # and every pixel centre of the grid
    g = erp.ray_grid(H, dtype=np.float64)
    xg, yg = erp.ray_to_pixel(g, H)
    assert np.max(np.abs(xg - (np.arange(W) + 0.5)[None, :])) < 1e-6
    assert np.max(np.abs(yg - (np.arange(H) + 0.5)[:, None])) < 1e-6


def test_ray_pixel_ray_round_trip():
    rng = np.random.default_rng(1)
    d = rng.normal(size=(5000, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    x, y = erp.ray_to_pixel(d, 100)
    np.testing.assert_allclose(erp.pixel_to_ray(x, y, 100), d, atol=1e-12)


def test_orientation_centre_top_and_quarter_column():
    H, W = 90, 180
    # the centre column looks along +z (at the equator exactly +z)
    np.testing.assert_allclose(erp.pixel_to_ray(W / 2, H / 2, H), [0, 0, 1], atol=1e-15)
    col = erp.pixel_to_ray(np.full(H, W / 2), np.arange(H) + 0.5, H)
    assert np.all(np.abs(col[:, 0]) < 1e-15) and np.all(col[1:-1, 2] > 0)
    # the top edge looks up (-y), the top row's centres almost so
    np.testing.assert_allclose(erp.pixel_to_ray(10.0, 0.0, H), [0, -1, 0], atol=1e-15)
    top = erp.ray_grid(H, dtype=np.float64)[0]
    assert np.all(top[:, 1] < -math.cos(math.pi / H))
    bottom = erp.ray_grid(H, dtype=np.float64)[-1]
    assert np.all(bottom[:, 1] > math.cos(math.pi / H))
    # column W/4 looks along -x, 3W/4 along +x, the left edge backwards (-z)
    np.testing.assert_allclose(erp.pixel_to_ray(W / 4, H / 2, H), [-1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(erp.pixel_to_ray(3 * W / 4, H / 2, H), [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(erp.pixel_to_ray(0.0, H / 2, H), [0, 0, -1], atol=1e-15)
    # and the inverse direction
    x, y = erp.ray_to_pixel(np.array([[0, 0, 1.0], [-1, 0, 0], [1, 0, 0], [0, 0, -1.0], [0, -1, 0]]), H)
    np.testing.assert_allclose(x[:4], [W / 2, W / 4, 3 * W / 4, 0.0], atol=1e-12)  # -z wraps to lon = -pi
    np.testing.assert_allclose(y, [H / 2] * 4 + [0.0], atol=1e-12)


def test_latitude_and_longitude_formulas():
    d = np.array([0.3, -0.4, 0.5])
    d /= np.linalg.norm(d)
    lon, lat = erp.ray_to_angles(d)
    assert lon == pytest.approx(math.atan2(d[0], d[2]))
    assert lat == pytest.approx(math.asin(-d[1]))
    x, y = erp.ray_to_pixel(d, 50)
    assert x == pytest.approx((lon / (2 * math.pi) + 0.5) * 100)
    assert y == pytest.approx((0.5 - lat / math.pi) * 50)


def test_pixel_index_is_floor_and_clamped():
    H = 8
    u, v = erp.ray_to_pixel_index(erp.ray_grid(H, dtype=np.float64), H)
    assert np.array_equal(u, np.broadcast_to(np.arange(2 * H), (H, 2 * H)))
    assert np.array_equal(v, np.broadcast_to(np.arange(H)[:, None], (H, 2 * H)))
    u, v = erp.ray_to_pixel_index(np.array([[0.0, 1.0, 0.0]]), H)  # south pole: row H -> H-1
    assert v[0] == H - 1


def test_row_weights_sum_is_analytic():
    for H in (7, 64, 513):
        w = erp.row_weights(H)
        assert w.shape == (H,)
        # sum_v cos(phi_v) = sum_v sin((v + 1/2) pi / H) = 1 / sin(pi / 2H)   (exact identity)
        assert w.sum() == pytest.approx(1.0 / math.sin(math.pi / (2 * H)), rel=1e-12)
        # and the quadrature of the sphere's area: sum cos(phi) dphi dlambda -> 4 pi
        total = w.sum() * (math.pi / H) * (2 * math.pi)
        assert total == pytest.approx(4 * math.pi, rel=2 * (math.pi / H) ** 2 / 24 + 1e-12)


def test_solid_angle_sums_to_4pi_and_is_proportional_to_cos_phi():
    H = 100
    sa = erp.solid_angle(H)
    assert sa.shape == (H, 2 * H)
    assert sa.sum() == pytest.approx(4 * math.pi, rel=1e-12)
    # exact: dlambda * 2 sin(dphi / 2) cos(phi_v)
    dphi, dlam = math.pi / H, 2 * math.pi / (2 * H)
    np.testing.assert_allclose(sa[:, 0], dlam * 2 * math.sin(dphi / 2) * erp.row_weights(H), rtol=1e-12)


@pytest.mark.parametrize("fov", [160, 220, 300, 360])
def test_fov_cone_covers_analytic_share_of_sphere(fov):
    H = 512
    mask = erp.fov_mask(H, fov)
    share = erp.solid_angle(H)[mask].sum() / (4 * math.pi)
    expected = (1 - math.cos(math.radians(fov) / 2)) / 2
    assert erp.fov_solid_angle_fraction(fov) == pytest.approx(expected)
    assert abs(share - expected) / expected < 0.005
    # the mask is exactly the angle test on pixel centres
    ang = np.degrees(np.arccos(np.clip(erp.ray_grid(H, dtype=np.float64)[..., 2], -1, 1)))
    inner, outer = ang < fov / 2 - 0.01, ang > fov / 2 + 0.01
    assert mask[inner].all() and not mask[outer].any()


def test_fov_mask_rejects_bad_fov_and_360_is_full():
    assert erp.fov_mask(16, 360).all()
    with pytest.raises(ValueError):
        erp.fov_mask(16, 0)
    with pytest.raises(ValueError):
        erp.erp_width(0)
    with pytest.raises(ValueError):
        erp.pixel_to_ray(0.0, 0.0, 10, 30)  # W != 2H


def test_torch_matches_numpy():
    H = 16
    g = erp.ray_grid(H, dtype=np.float64)
    gt = erp.ray_grid_torch(H, dtype=torch.float64)
    np.testing.assert_allclose(gt.numpy(), g, atol=1e-7)
    x = torch.tensor([0.5, 3.25, 31.9], dtype=torch.float64)
    y = torch.tensor([0.5, 7.0, 15.5], dtype=torch.float64)
    dt = erp.pixel_to_ray(x, y, H)
    assert isinstance(dt, torch.Tensor)
    np.testing.assert_allclose(dt.numpy(), erp.pixel_to_ray(x.numpy(), y.numpy(), H), atol=1e-12)
    xt, yt = erp.ray_to_pixel(dt, H)
    np.testing.assert_allclose(xt.numpy(), x.numpy(), atol=1e-9)
    np.testing.assert_allclose(yt.numpy(), y.numpy(), atol=1e-9)
    ut, vt = erp.ray_to_pixel_index(dt, H)
    un, vn = erp.ray_to_pixel_index(dt.numpy(), H)
    assert np.array_equal(ut.numpy(), un) and np.array_equal(vt.numpy(), vn)
    np.testing.assert_array_equal(erp.fov_mask_torch(H, 200).numpy(), erp.fov_mask(H, 200))
    assert erp.fov_mask_torch(H, [200, 360]).shape == (2, H, 2 * H)
    np.testing.assert_allclose(erp.angle_to_axis(gt).numpy(), erp.angle_to_axis(g), atol=1e-9)


def test_ray_grid_float64_is_exact_and_read_only():
    g = erp.ray_grid(32, dtype=np.float64)
    assert g.dtype == np.float64
    u, v = np.meshgrid(np.arange(64) + 0.5, np.arange(32) + 0.5)
    np.testing.assert_array_equal(g, erp.pixel_to_ray(u, v, 32))
    with pytest.raises(ValueError):
        g[0, 0, 0] = 1.0
    assert erp.ray_grid(32).dtype == np.float32
