"""Camera models: round trips, validity sets, and cross-checks against OpenCV and hand computation."""

import math

import cv2
import numpy as np
import pytest

from omnibench.errors import InputError
from omnibench.geometry import cameras as C


def _rays_in_cone(theta_max, n=4000, seed=0):
    """Unit rays uniform on the sphere cap of half-angle ``theta_max`` about +z, and their angles."""
    rng = np.random.default_rng(seed)
    ct = 1.0 - rng.uniform(0, 1, n) * (1.0 - math.cos(theta_max))
    th = np.arccos(ct)
    ph = rng.uniform(0, 2 * math.pi, n)
    d = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1)
    return d, th


MODELS = {
    "pinhole": C.Pinhole(500.0, 510.0, 319.5, 239.5, 640, 480),
    "pinhole-radtan": C.Pinhole(500.0, 510.0, 320.2, 241.1, 640, 480, k1=-0.28, k2=0.07, p1=1e-3, p2=-4e-4),
    "equidistant": C.Equidistant(200.0, 200.0, 639.5, 639.5, 1280, 1280),
    "kb4": C.KannalaBrandt(380.0, 381.0, 640.3, 511.2, 1280, 1024, 0.012, -0.004, 0.0009, -0.0001),
    "kb4-folding": C.KannalaBrandt(300.0, 300.0, 640.0, 640.0, 1280, 1280, -0.05, 0.0, 0.0, 0.0),
    "ds-habitat": C.DoubleSphere(300.0, 300.0, 640.0, 640.0, 1280, 1280, -0.18, 0.59),
    "ds-wide": C.DoubleSphere(300.0, 300.0, 640.0, 640.0, 1280, 1280, 0.9, 0.3),
    "ds-narrow": C.DoubleSphere(300.0, 300.0, 640.0, 640.0, 1280, 1280, -0.2, 0.7),
    "ucm-low": C.UCM(300.0, 300.0, 640.0, 640.0, 1280, 1280, 0.3),
    "ucm-high": C.UCM(300.0, 300.0, 640.0, 640.0, 1280, 1280, 0.65),
    "eucm": C.EUCM(300.0, 300.0, 640.0, 640.0, 1280, 1280, 0.62, 1.1),
    "eucm-low": C.EUCM(300.0, 300.0, 640.0, 640.0, 1280, 1280, 0.4, 0.8),
    "omni": C.Omni(600.0, 601.0, 640.0, 512.0, 1280, 1024, 1.3),
    "omni-radtan": C.Omni(600.0, 601.0, 640.0, 512.0, 1280, 1024, 0.85, -0.2, 0.04, 2e-4, -1e-4),
}


@pytest.mark.parametrize("name", list(MODELS))
def test_ray_pixel_ray_round_trip_over_valid_fov(name):
    cam = MODELS[name]
    theta_max = math.radians(cam.max_fov_deg) / 2
    d, _ = _rays_in_cone(min(theta_max * 0.999, math.pi * (1 - 1e-6)))
    px, ok = cam.project(d)
    assert ok.all(), f"{name}: rays inside the valid FOV must project validly"
    rays, ok2 = cam.unproject(px)
    assert ok2.all(), f"{name}: projected pixels must unproject validly"
    assert np.max(np.linalg.norm(rays - d, axis=-1)) < 1e-6
    np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0, atol=1e-12)
    # scale invariance: points at any positive distance project like their ray
    px2, _ = cam.project(d * 7.5)
    np.testing.assert_allclose(px2, px, atol=1e-8)


@pytest.mark.parametrize("name", list(MODELS))
def test_pixel_ray_pixel_round_trip_on_the_image(name):
    cam = MODELS[name]
    grid = cam.pixel_grid()[::9, ::9].copy()
    grid += np.random.default_rng(3).uniform(-0.5, 0.5, grid.shape)
    rays, ok = cam.unproject(grid)
    assert ok.any()
    px, ok2 = cam.project(rays[ok])
    assert ok2.all()
    assert np.max(np.abs(px - grid[ok])) < 1e-6
    assert np.isnan(rays[~ok]).all()


@pytest.mark.parametrize("name", [n for n in MODELS if MODELS[n].max_fov_deg < 359.9])
def test_validity_false_outside_the_valid_fov(name):
    cam = MODELS[name]
    theta_max = math.radians(cam.max_fov_deg) / 2
    d, th = _rays_in_cone(math.pi, n=20000, seed=5)
    px, ok = cam.project(d)
    assert not ok[th > theta_max * 1.001].any()
    assert ok[th < theta_max * 0.999].all()
    assert np.isnan(px[~ok]).all()


def test_models_with_full_sphere_reject_only_the_backward_pole():
    cam = MODELS["equidistant"]
    assert cam.max_fov_deg == pytest.approx(360.0)
    _, ok = cam.project(np.array([[0.0, 0.0, -1.0], [1e-3, 0.0, -1.0]]))
    assert ok.tolist() == [False, True]  # the pole maps to the whole rim: no unique pixel
    # equidistant: radius = f * theta (theta = 100 deg > 90 deg works)
    t = math.radians(100)
    px, ok = cam.project(np.array([math.sin(t), 0.0, math.cos(t)]))
    assert ok and px[0] == pytest.approx(639.5 + 200.0 * t) and px[1] == pytest.approx(639.5)


def test_unprojection_invalid_outside_the_image_circle():
    ds = MODELS["ds-narrow"]  # alpha > 0.5: valid pixels satisfy r^2 <= 1 / (2 alpha - 1)
    r_lim = math.sqrt(1 / (2 * 0.7 - 1))
    px = np.array([[640 + 300 * r_lim * 0.999, 640.0], [640 + 300 * r_lim * 1.001, 640.0]])
    assert ds.unproject(px)[1].tolist() == [True, False]
    eu = MODELS["eucm"]  # r^2 <= 1 / (beta (2 alpha - 1))
    r_lim = math.sqrt(1 / (1.1 * (2 * 0.62 - 1)))
    px = np.array([[640.0, 640 + 300 * r_lim * 0.999], [640.0, 640 + 300 * r_lim * 1.001]])
    assert eu.unproject(px)[1].tolist() == [True, False]
    kb = MODELS["kb4-folding"]  # beyond d(theta_max) there is no ray
    px = np.array([[640 + 300 * kb.d_max * 0.999, 640.0], [640 + 300 * kb.d_max * 1.001, 640.0]])
    assert kb.unproject(px)[1].tolist() == [True, False]


def test_kb4_agrees_with_opencv_fisheye_below_180_degrees():
    cam = MODELS["kb4"]
    d, _ = _rays_in_cone(math.radians(85), n=3000, seed=7)
    pts = d * np.random.default_rng(8).uniform(0.5, 20.0, (len(d), 1))
    K = np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1.0]])
    D = np.array(cam.k, dtype=np.float64).reshape(4, 1)
    ref, _ = cv2.fisheye.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
    px, ok = cam.project(pts)
    assert ok.all()
    assert np.max(np.abs(px - ref.reshape(-1, 2))) < 1e-6
    # and OpenCV's inverse agrees with our Newton unprojection
    und = cv2.fisheye.undistortPoints(ref.reshape(-1, 1, 2), K, D).reshape(-1, 2)
    rays, ok = cam.unproject(px)
    np.testing.assert_allclose(rays[:, :2] / rays[:, 2:], und, atol=1e-6)


def test_kb4_beyond_180_degrees_uses_atan2():
    cam = MODELS["kb4"]
    t = math.radians(120)  # 240 deg FOV; z < 0, where OpenCV's atan(r/z) would fold back
    k1, k2, k3, k4 = cam.k
    d_t = t + k1 * t ** 3 + k2 * t ** 5 + k3 * t ** 7 + k4 * t ** 9
    px, ok = cam.project(np.array([0.0, math.sin(t), math.cos(t)]))
    assert ok and px[1] == pytest.approx(cam.cy + cam.fy * d_t, abs=1e-9) and px[0] == pytest.approx(cam.cx)


def test_kb4_monotonicity_bound():
    cam = MODELS["kb4-folding"]  # d(t) = t - 0.05 t^3: d'(t) = 1 - 0.15 t^2 = 0 at t = sqrt(1/0.15)
    assert cam.theta_max == pytest.approx(math.sqrt(1 / 0.15))
    assert cam.max_fov_deg == pytest.approx(math.degrees(2 * math.sqrt(1 / 0.15)))
    # d'(t) = 1 + 0.03 t^2 + 0.005 t^4 > 0 everywhere: valid up to pi (360 deg)
    assert C.KannalaBrandt(300, 300, 640, 640, 1280, 1280, 0.01, 0.001).theta_max == pytest.approx(math.pi)
    # the calibrated-looking kb4 folds at d'(t) = 0 (checked numerically here)
    kb = MODELS["kb4"]
    assert kb.theta_max < math.pi and abs(kb._dd(kb.theta_max)) < 1e-9 and (kb._dd(np.linspace(0, kb.theta_max, 500)[:-1]) > 0).all()


def test_kb4_strong_distortion_newton_converges():
    cam = C.KannalaBrandt(300, 300, 640, 640, 1280, 1280, 0.3, -0.12, 0.03, -0.003)
    assert cam.theta_max < math.pi
    d, _ = _rays_in_cone(cam.theta_max * 0.995, seed=9)
    px, ok = cam.project(d)
    rays, ok2 = cam.unproject(px)
    assert ok.all() and ok2.all()
    assert np.max(np.linalg.norm(rays - d, axis=-1)) < 1e-6


def test_double_sphere_matches_hand_computation_from_the_paper():
    """Usenko et al. 2018, eq. (40)-(47), evaluated by hand for fx=350, fy=340, cx=640, cy=512,
    xi=-0.2, alpha=0.6."""
    cam = C.DoubleSphere(350.0, 340.0, 640.0, 512.0, 1280, 1024, -0.2, 0.6)
    # point (1, 2, 3):
    #   d1 = sqrt(1 + 4 + 9) = sqrt(14) = 3.7416573867739413
    #   xi d1 + z = -0.2 * 3.7416573867739413 + 3 = 2.2516685226452116
    #   d2 = sqrt(1 + 4 + 2.2516685226452116^2) = sqrt(10.0700114...) = 3.1733280851294383
    #   den = alpha d2 + (1 - alpha)(xi d1 + z) = 0.6 * 3.17332808512944 + 0.4 * 2.25166852264521 = 2.8046642601357474
    #   u = 350 * 1 / 2.8046642601357474 + 640 = 764.7921203884346
    #   v = 340 * 2 / 2.8046642601357474 + 512 = 754.4532624689587
    # point (0.5, -0.3, -0.2) (behind the image plane, still inside Omega):
    #   d1 = sqrt(0.38) = 0.6164414002968976, xi d1 + z = -0.32328828005937954
    #   d2 = sqrt(0.34 + 0.10451531...) = 0.6667198152325696
    #   den = 0.6 * 0.6667198152325696 + 0.4 * (-0.32328828005937954) = 0.2707165771157899
    #   u = 350 * 0.5 / 0.2707165771157899 + 640 = 1286.4325231371022
    #   v = 340 * -0.3 / 0.2707165771157899 + 512 = 135.22218651437464
    # point (-2, 0, 1):
    #   d1 = sqrt(5) = 2.23606797749979, xi d1 + z = 0.552786404500042
    #   d2 = sqrt(4 + 0.30557280900...) = 2.074987423817331
    #   den = 0.6 * 2.074987423817331 + 0.4 * 0.552786404500042 = 1.4661070160904155
    #   u = 350 * -2 / 1.4661070160904155 + 640 = 162.54508551043546, v = 512
    pts = np.array([[1.0, 2.0, 3.0], [0.5, -0.3, -0.2], [-2.0, 0.0, 1.0]])
    expected = np.array([[764.7921203884346, 754.4532624689587],
                         [1286.4325231371022, 135.22218651437464],
                         [162.54508551043546, 512.0]])
    # the same numbers, recomputed step by step with the paper's formulas
    xi, alpha = -0.2, 0.6
    for (x, y, z), (u, v) in zip(pts, expected):
        d1 = math.sqrt(x * x + y * y + z * z)
        d2 = math.sqrt(x * x + y * y + (xi * d1 + z) ** 2)
        den = alpha * d2 + (1 - alpha) * (xi * d1 + z)
        assert 350 * x / den + 640 == pytest.approx(u, abs=1e-9)
        assert 340 * y / den + 512 == pytest.approx(v, abs=1e-9)
    px, ok = cam.project(pts)
    assert ok.all()
    np.testing.assert_allclose(px, expected, atol=1e-9)
    # validity: w1 = (1 - alpha) / alpha = 2/3 (alpha > 0.5), w2 = (w1 + xi) / sqrt(2 w1 xi + xi^2 + 1)
    #   = 0.4666... / sqrt(-0.2666... + 0.04 + 1) = 0.5306686305052325; valid iff z > -w2 d1
    w2 = (2 / 3 - 0.2) / math.sqrt(2 * (2 / 3) * (-0.2) + 0.04 + 1)
    assert w2 == pytest.approx(0.5306686305052325)
    assert cam.max_fov_deg == pytest.approx(math.degrees(2 * math.acos(-w2)))
    _, ok = cam.project(np.array([[0.1, 0.0, -1.0], [0.0, 0.9, -0.5]]))  # z = -1 < -w2 * 1.005; -0.5 > -w2 * 1.03
    assert ok.tolist() == [False, True]
    # unprojection, paper eq. (47)-(49), for the first pixel: recovers the direction of (1, 2, 3)
    mx, my = (764.7921203884346 - 640) / 350, (754.4532624689587 - 512) / 340
    r2 = mx * mx + my * my
    mz = (1 - alpha ** 2 * r2) / (alpha * math.sqrt(1 - (2 * alpha - 1) * r2) + 1 - alpha)
    s = (mz * xi + math.sqrt(mz * mz + (1 - xi * xi) * r2)) / (mz * mz + r2)
    ray_hand = np.array([s * mx, s * my, s * mz - xi])
    np.testing.assert_allclose(ray_hand, np.array([1, 2, 3]) / math.sqrt(14), atol=1e-12)
    np.testing.assert_allclose(cam.unproject(expected[:1])[0][0], ray_hand, atol=1e-12)


def test_double_sphere_special_case_is_stereographic():
    cam = C.DoubleSphere(100.0, 100.0, 0.0, 0.0, 10, 10, 0.0, 0.5)  # r = 2 f tan(theta / 2)
    for t in (0.3, 1.5, 2.8):
        px, ok = cam.project(np.array([math.sin(t), 0.0, math.cos(t)]))
        assert ok and px[0] == pytest.approx(200.0 * math.tan(t / 2))
    assert cam.max_fov_deg == pytest.approx(360.0)


def test_unified_models_agree_with_each_other():
    d, _ = _rays_in_cone(math.radians(110), seed=11)
    # Mei's xi form (Kalibr omni without distortion) == Usenko's alpha form with
    # alpha = xi / (1 + xi) and f_ucm = f_mei / (1 + xi)
    xi = 0.9
    omni = C.Omni(600.0, 610.0, 640.0, 512.0, 1280, 1024, xi)
    ucm = C.UCM(600.0 / (1 + xi), 610.0 / (1 + xi), 640.0, 512.0, 1280, 1024, xi / (1 + xi))
    np.testing.assert_allclose(omni.project(d)[0], ucm.project(d)[0], atol=1e-9)
    assert omni.max_fov_deg == pytest.approx(ucm.max_fov_deg)
    # EUCM with beta = 1 is UCM; UCM with alpha = 0 is the pinhole
    eucm = C.EUCM(300.0, 300.0, 640.0, 640.0, 1280, 1280, 0.6, 1.0)
    ucm = C.UCM(300.0, 300.0, 640.0, 640.0, 1280, 1280, 0.6)
    np.testing.assert_allclose(eucm.project(d)[0], ucm.project(d)[0], atol=1e-9)
    d80, _ = _rays_in_cone(math.radians(80), seed=12)
    np.testing.assert_allclose(C.UCM(300, 300, 640, 640, 1280, 1280, 0.0).project(d80)[0],
                               C.Pinhole(300, 300, 640, 640, 1280, 1280).project(d80)[0], atol=1e-9)
    # KB4 with zero coefficients is the equidistant model
    np.testing.assert_allclose(C.KannalaBrandt(200, 200, 639.5, 639.5, 1280, 1280).project(d)[0],
                               MODELS["equidistant"].project(d)[0], atol=1e-12)


def test_pinhole_radtan_agrees_with_opencv():
    cam = MODELS["pinhole-radtan"]
    d, _ = _rays_in_cone(math.radians(40), n=2000, seed=13)
    K = np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1.0]])
    D = np.array([cam.dist.k1, cam.dist.k2, cam.dist.p1, cam.dist.p2])
    ref, _ = cv2.projectPoints(d.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
    px, ok = cam.project(d)
    assert ok.all() and np.max(np.abs(px - ref.reshape(-1, 2))) < 1e-6
    # pinhole validity: z > 0 only (no distortion)
    _, ok = MODELS["pinhole"].project(np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]))
    assert ok.tolist() == [True, False, False]


def test_radtan_monotonicity_bound():
    cam = C.Pinhole(500, 500, 320, 240, 640, 480, k1=-0.4)  # d/dr[r(1 - 0.4 r^2)] = 0 at r^2 = 1/1.2
    assert cam.dist.r_max == pytest.approx(math.sqrt(1 / 1.2))
    assert cam.max_fov_deg == pytest.approx(math.degrees(2 * math.atan(math.sqrt(1 / 1.2))))
    _, ok = cam.project(np.array([[0.9, 0.0, 1.0], [0.95, 0.0, 1.0]]))
    assert ok.tolist() == [True, False]


def test_pixel_convention_conversion_and_resize():
    assert C.pixel_centers_opencv_to_erp(0.0) == 0.5
    assert C.pixel_centers_erp_to_opencv(np.array([0.5, 10.5])).tolist() == [0.0, 10.0]
    cam = MODELS["ds-habitat"]
    half = cam.resized(640, 640)
    assert half.cx == pytest.approx(319.75) and half.fx == pytest.approx(150.0)
    d, _ = _rays_in_cone(1.5, seed=14)
    p_full, _ = cam.project(d)
    p_half, _ = half.project(d)
    # the same ray hits the same spot of the image rectangle: corner coordinates scale by 1/2
    np.testing.assert_allclose(C.pixel_centers_opencv_to_erp(p_half),
                               C.pixel_centers_opencv_to_erp(p_full) / 2, atol=1e-9)


def test_in_image_uses_half_pixel_border():
    cam = C.Pinhole(100, 100, 1.5, 1.5, 4, 4)
    px = np.array([[-0.5, 0.0], [-0.51, 0.0], [3.49, 3.49], [3.5, 0.0], [np.nan, 0.0]])
    assert cam.in_image(px).tolist() == [True, False, True, False, False]


def test_image_fov_and_serialisation():
    cam = C.Equidistant(200.0, 200.0, 639.5, 639.5, 1280, 1280)
    # the inscribed circle has radius 640 px = f * theta -> theta = 3.2 rad > pi, so the corners cover
    # everything up to the backward direction
    assert cam.image_fov_deg() == pytest.approx(360.0, abs=1.0)
    small = C.Equidistant(400.0, 400.0, 639.5, 639.5, 1280, 1280)
    corner = math.hypot(640, 640) / 400  # theta at the corner pixel edge
    assert small.image_fov_deg() == pytest.approx(math.degrees(2 * corner), abs=0.2)
    for cam in MODELS.values():
        again = C.camera_from_dict(cam.to_dict())
        assert again == cam and type(again) is type(cam)
    with pytest.raises(InputError):
        C.camera_from_dict({"model": "nope"})


def test_bad_parameters_and_shapes_raise_input_error():
    with pytest.raises(InputError):
        C.DoubleSphere(300, 300, 640, 640, 1280, 1280, 1.5, 0.5)
    with pytest.raises(InputError):
        C.EUCM(300, 300, 640, 640, 1280, 1280, 0.5, -1.0)
    with pytest.raises(InputError):
        C.Pinhole(-1, 300, 0, 0, 10, 10)
    with pytest.raises(InputError):
        C.Pinhole(1, 1, 0, 0, 0, 10)
    with pytest.raises(InputError):
        MODELS["kb4"].project(np.zeros((5, 2)))
    with pytest.raises(InputError):
        MODELS["kb4"].unproject(np.zeros((5, 3)))


def test_valid_pixel_mask_is_the_unprojection_validity_and_follows_parameter_changes():
    cam = C.DoubleSphere(30.0, 30.0, 63.5, 63.5, 128, 128, -0.2, 0.7)  # image circle r = 30 sqrt(2.5) px
    m = cam.valid_pixel_mask()
    assert np.array_equal(m, cam.ray_grid()[1]) and not m.all() and m.any()
    assert cam.valid_pixel_mask() is m  # cached
    cam.fx = cam.fy = 100.0  # a different camera now (circle beyond the corners): the cache must not be reused
    assert not np.array_equal(cam.valid_pixel_mask(), m)
