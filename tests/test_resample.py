"""Resampling between calibrated cameras, ERP and pinhole views, checked against analytic images."""

import math

import numpy as np
import pytest

from omnibench.errors import InputError
from omnibench.geometry import cameras as C
from omnibench.geometry import erp, poses
from omnibench.geometry.resample import (camera_to_erp, erp_to_camera, erp_to_erp, erp_to_pinhole,
                                         range_to_zdepth, sample_erp, zdepth_to_range)


def pattern(d):
    """A smooth colour in [0, 1]^3 as a function of the ray direction."""
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return np.stack([0.5 + 0.45 * d[..., 0], 0.5 + 0.45 * d[..., 1], 0.5 + 0.3 * d[..., 2] + 0.15 * d[..., 0] * d[..., 1]], -1)


def fisheye_image(cam, dtype=np.uint8):
    rays, ok = cam.ray_grid()
    img = np.zeros((cam.height, cam.width, 3), np.float64)
    img[ok] = pattern(rays[ok])
    return (np.rint(img * 255).astype(np.uint8) if dtype == np.uint8 else img.astype(dtype)), ok


CAMS = {
    "kb4": C.KannalaBrandt(190.0, 190.0, 399.5, 399.5, 800, 800, 0.01, -0.004, 0.0008, -0.0001),
    "ds": C.DoubleSphere(160.0, 162.0, 401.0, 398.0, 800, 800, -0.18, 0.59),
    "eucm": C.EUCM(170.0, 170.0, 400.0, 400.0, 800, 800, 0.6, 1.05),
    "omni": C.Omni(420.0, 420.0, 400.0, 380.0, 800, 760, 1.1, -0.05, 0.005, 1e-4, 1e-4),
    "pinhole": C.Pinhole(300.0, 300.0, 319.5, 239.5, 640, 480, k1=-0.2, k2=0.04, p1=1e-4, p2=2e-4),
}


@pytest.mark.parametrize("name", list(CAMS))
def test_camera_to_erp_reproduces_the_analytic_pattern(name):
    cam = CAMS[name]
    img, _ = fisheye_image(cam)
    H = 200
    out, valid = camera_to_erp(img, cam, H)
    assert out.shape == (H, 2 * H, 3) and out.dtype == np.uint8 and valid.shape == (H, 2 * H)
    assert valid.mean() > 0.1
    ref = pattern(erp.ray_grid(H, dtype=np.float64)) * 255
    err = np.abs(out[valid].astype(np.float64) - ref[valid])
    assert err.mean() < 2.0
    # no black bleeding in from outside the image circle: even the rim is right
    assert np.percentile(err, 99.5) < 2.0
    assert (out[~valid] == 0).all()
    # float images keep float precision: only bilinear interpolation error remains
    imgf, _ = fisheye_image(cam, np.float32)
    outf, validf = camera_to_erp(imgf, cam, H)
    assert np.array_equal(validf, valid)
    inner = valid & ~_touches_invalid(valid)
    assert np.median(np.abs(outf[inner] - ref[inner] / 255)) < 2e-3


def _touches_invalid(valid, k=3):
    """Pixels within k pixels of an invalid one (bilinear there may mix in the black outside)."""
    import cv2

    return cv2.dilate((~valid).astype(np.uint8), np.ones((2 * k + 1, 2 * k + 1), np.uint8)).astype(bool)


def test_erp_valid_mask_matches_independent_equidistant_geometry():
    # equidistant: pixel = c + f * theta * (x, y) / r; valid iff on the sensor rectangle
    f, cx, cy, W, Hc = 150.0, 319.5, 239.5, 640, 480
    cam = C.Equidistant(f, f, cx, cy, W, Hc)
    _, valid = camera_to_erp(np.zeros((Hc, W), np.uint8), cam, 90)
    d = erp.ray_grid(90, dtype=np.float64)
    theta = np.arccos(np.clip(d[..., 2], -1, 1))
    r = np.hypot(d[..., 0], d[..., 1])
    u = cx + f * theta * d[..., 0] / r
    v = cy + f * theta * d[..., 1] / r
    expected = (u >= -0.5) & (u < W - 0.5) & (v >= -0.5) & (v < Hc - 0.5)
    assert np.array_equal(valid, expected)


def test_camera_to_erp_nearest_copies_the_containing_pixel():
    cam = CAMS["ds"]
    labels = np.arange(cam.width * cam.height, dtype=np.int64).reshape(cam.height, cam.width)
    out, valid = camera_to_erp(labels, cam, 64, mode="nearest")
    px, _ = cam.project(erp.ray_grid(64, dtype=np.float64))
    px = np.nan_to_num(px)
    col = np.floor(px[..., 0] + 0.5).astype(np.int64)  # OpenCV convention: nearest integer centre
    row = np.floor(px[..., 1] + 0.5).astype(np.int64)
    assert np.array_equal(out[valid], labels[row[valid], col[valid]])
    # bool masks resample with nearest; bilinear on bool is refused
    m, _ = camera_to_erp(np.ones((cam.height, cam.width), bool), cam, 64, mode="nearest")
    assert m.dtype == bool and np.array_equal(m, valid)
    with pytest.raises(InputError):
        camera_to_erp(np.ones((cam.height, cam.width), bool), cam, 64)


def test_rotation_into_the_erp_frame():
    cam = CAMS["kb4"]
    img, _ = fisheye_image(cam)
    R = poses.rot_y(math.pi / 2)  # the camera looks along the ERP's +x
    out, valid = camera_to_erp(img, cam, 128, R_erp_cam=R)
    # the ERP pixel looking along +x (column 3W/4, equator) sees the camera's optical axis
    u, v = 3 * 256 // 4, 64
    assert valid[v, u] and not valid[64, 256 // 4]
    d_erp = erp.ray_grid(128, dtype=np.float64)
    ref = pattern(d_erp @ R) * 255  # the colour belongs to the camera-frame ray R^T d
    assert np.abs(out[valid].astype(float) - ref[valid]).mean() < 2.0
    with pytest.raises(InputError):
        camera_to_erp(img, cam, 128, R_erp_cam=np.diag([1.0, 1.0, -1.0]))


def test_erp_to_camera_samples_the_ray_direction():
    H = 256
    erp_rays = erp.ray_grid(H).copy()  # an ERP whose "colour" is its own ray
    for name in ("kb4", "ds", "omni"):
        cam = CAMS[name]
        out, valid = erp_to_camera(erp_rays, cam)
        rays, ok = cam.ray_grid()
        assert np.array_equal(valid, ok)
        err = np.linalg.norm(out[valid] - rays[valid], axis=-1)
        assert np.median(err) < 1e-3 and err.max() < 2e-2
        assert (out[~valid] == 0).all()


def test_erp_sampling_wraps_at_the_seam_and_across_the_poles():
    H = 64
    erp_rays = erp.ray_grid(H).copy()
    probes = np.array([[0.0, 0.0, -1.0], [1e-4, 0.0, -1.0], [-1e-4, 0.0, -1.0], [0.0, -1.0, 0.0],
                       [0.0, 1.0, 0.0], [0.01, -1.0, 0.01]])
    probes /= np.linalg.norm(probes, axis=-1, keepdims=True)
    got = sample_erp(erp_rays, probes)
    # bilinear of a smooth function: close to the true direction, never an average across the seam
    ang = np.degrees(np.arccos(np.clip((got * probes).sum(-1) / np.linalg.norm(got, axis=-1), -1, 1)))
    assert ang.max() < 0.5
    # nearest picks the pixel containing the ray
    lab = np.arange(H * 2 * H).reshape(H, 2 * H)
    u, v = erp.ray_to_pixel_index(probes, H)
    assert np.array_equal(sample_erp(lab, probes, "nearest"), lab[v, u])


def test_round_trip_camera_erp_camera():
    cam = CAMS["ds"]
    img, ok = fisheye_image(cam, np.float32)
    e, ev = camera_to_erp(img, cam, 400)
    back, bv = erp_to_camera(e, cam)
    inner = bv & ~_touches_invalid(ok, 6)
    assert np.median(np.abs(back[inner] - img[inner])) < 2e-3


def test_erp_to_pinhole_geometry():
    H = 256
    erp_rays = erp.ray_grid(H).copy()
    yaw, pitch = 2.5, 0.4
    img, valid, cam, R = erp_to_pinhole(erp_rays, 100.0, (160, 120), yaw=yaw, pitch=pitch)
    assert img.shape == (120, 160, 3) and valid.all()
    assert cam.width == 160 and cam.height == 120 and cam.cx == 79.5 and cam.cy == 59.5
    # horizontal FOV: the left/right image edges are 50 deg off-axis
    assert math.degrees(math.atan((cam.width / 2) / cam.fx)) == pytest.approx(50.0)
    # the optical axis points at longitude yaw, latitude pitch
    axis = R @ [0, 0, 1]
    lon, lat = erp.ray_to_angles(axis)
    assert lon == pytest.approx(yaw) and lat == pytest.approx(pitch)
    np.testing.assert_allclose(R, poses.rot_y(yaw) @ poses.rot_x(pitch), atol=1e-15)
    # every pixel samples the ERP along R @ its pinhole ray
    rays, _ = cam.ray_grid()
    err = np.linalg.norm(img - rays @ R.T, axis=-1)
    assert err.max() < 1e-2
    with pytest.raises(InputError):
        erp_to_pinhole(erp_rays, 100.0, 64, yaw=180.0)  # degrees by mistake
    with pytest.raises(InputError):
        erp_to_pinhole(erp_rays, 190.0, 64)


def test_erp_to_erp_pure_rotation_is_exact_resampling():
    H = 128
    src = erp.ray_grid(H).copy()
    R = poses.rotvec_to_matrix([0.3, -1.1, 0.5])
    T = poses.se3(R)  # T_dst_src: p_dst = R p_src
    depth = (2.0 + src[..., 0] + 0.5 * src[..., 2]).astype(np.float32)
    res = erp_to_erp(src, T, depth=depth)
    d_dst = erp.ray_grid(H, dtype=np.float64)
    # the destination pixel with ray d sees the source ray R^T d
    err = np.linalg.norm(res.image - d_dst @ R, axis=-1)
    assert res.valid.all() and np.median(err) < 1e-3 and err.max() < 3e-2
    # depth (range) is rotation invariant and nearest-sampled: exactly source values
    assert set(np.unique(res.depth)) <= set(np.unique(depth))
    expect = (2.0 + (d_dst @ R)[..., 0] + 0.5 * (d_dst @ R)[..., 2])
    assert np.median(np.abs(res.depth - expect)) < 0.02
    # rotating back gives the original (smooth image)
    back = erp_to_erp(res.image, poses.invert(T))
    assert np.median(np.linalg.norm(back.image - src, axis=-1)) < 2e-3
    assert back.depth is None
    # source validity (e.g. a FOV mask) travels with the pixels
    fov = erp.fov_mask(H, 180)
    r2 = erp_to_erp(src, poses.se3(poses.rot_y(math.pi)), valid=fov)
    assert np.array_equal(r2.valid, erp.fov_mask(H, 180)[:, np.r_[H:2 * H, 0:H]])


def _hit_sphere(o, d, c, r):
    oc = o - c
    b = (d * oc).sum(-1)
    disc = b * b - (oc * oc).sum() + r * r
    sq = np.sqrt(np.maximum(disc, 0))
    t0, t1 = -b - sq, -b + sq
    t = np.where(t0 > 1e-9, t0, t1)
    return np.where((disc > 0) & (t > 1e-9), t, np.inf)


def _cast(o, d):
    """Range from o along unit rays d in a scene: a room sphere (r = 5 at 0) and a ball (r = 0.6 at (0, 0, 2))."""
    return np.minimum(_hit_sphere(o, d, np.zeros(3), 5.0), _hit_sphere(o, d, np.array([0.0, 0.0, 2.0]), 0.6))


def test_erp_to_erp_translation_reprojects_points_and_leaves_disocclusions_empty():
    H = 96
    d = erp.ray_grid(H, dtype=np.float64)
    src_depth = _cast(np.zeros(3), d).astype(np.float32)
    src_rgb = np.rint(pattern(d * src_depth[..., None] + 1e-9) * 255).astype(np.uint8)
    c = np.array([0.7, -0.1, 0.2])  # destination centre in the source frame
    T_src_dst = poses.se3(poses.rot_z(0.2), c)
    T_dst_src = poses.invert(T_src_dst)
    res = erp_to_erp(src_rgb, T_dst_src, depth=src_depth)
    # analytic truth from the destination centre
    d_in_src = d @ T_src_dst[:3, :3].T
    truth = _cast(c, d_in_src)
    # disoccluded: the true surface point is hidden from the source (the ball is in the way)
    P = c + d_in_src * truth[..., None]
    seen_from_src = _cast(np.zeros(3), P / np.linalg.norm(P, axis=-1, keepdims=True)) >= np.linalg.norm(P, axis=-1) * 0.995
    dis = ~seen_from_src
    assert dis.sum() > 20  # the set-up really has disocclusions
    # nothing is invented there: the splat footprint may bleed one pixel into the hole, its core is empty
    import cv2

    core = cv2.erode(dis.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert core.sum() > 20 and res.valid[core].mean() < 0.1
    assert (res.depth[~res.valid] == 0).all() and (res.image[~res.valid] == 0).all()
    vis = res.valid & seen_from_src
    assert vis.sum() / seen_from_src.sum() > 0.97  # visible surfaces are (almost) all covered
    rel = np.abs(res.depth[vis] - truth[vis]) / truth[vis]
    assert np.median(rel) < 0.01
    # colour travels with the 3D point
    ref = pattern(P) * 255
    assert np.median(np.abs(res.image[vis].astype(float) - ref[vis])) < 4.0
    with pytest.raises(InputError):
        erp_to_erp(src_rgb, T_dst_src)  # a translation needs depth


def test_depth_conventions():
    cam = C.Pinhole(100.0, 100.0, 31.5, 23.5, 64, 48)
    rays, _ = cam.ray_grid()
    z = np.full((48, 64), 3.0, np.float32)
    r = zdepth_to_range(z, cam)
    np.testing.assert_allclose(r, 3.0 / rays[..., 2], rtol=1e-6)
    np.testing.assert_allclose(range_to_zdepth(r, cam), z, rtol=1e-6)
    assert (zdepth_to_range(np.zeros_like(z), cam) == 0).all()


def test_many_channels_and_bad_inputs():
    cam = CAMS["kb4"]
    img = np.random.default_rng(0).uniform(0, 1, (cam.height, cam.width, 7)).astype(np.float32)
    out, valid = camera_to_erp(img, cam, 32)
    out4, _ = camera_to_erp(np.ascontiguousarray(img[..., 4:]), cam, 32)
    assert out.shape == (32, 64, 7) and np.array_equal(out[..., 4:], out4)
    with pytest.raises(InputError):
        camera_to_erp(img[:10], cam, 32)
    with pytest.raises(InputError):
        camera_to_erp(img, cam, 32, mode="cubic")
    with pytest.raises(InputError):
        erp_to_camera(np.zeros((10, 10)), cam)
