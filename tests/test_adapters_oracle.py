"""Oracle tests of the baseline adapters' geometry: each adapter is input adapter -> forward -> output
adapter, and here the forward is replaced by an oracle that returns what a perfect network would,
computed from the closed-form box room of test_rectify (independent of the adapters' code paths).

The adapter's final ERP depth must match the ground truth on the pixels it covers (median relative
error < 1 %), and its coverage must match what its cameras can geometrically see.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_rectify import ROOM_MAX, ROOM_MIN, box_range, gt_erp_range, ring_poses, textured_erp

from omnibench.geometry import erp
from omnibench.methods.base import GroupInput

H = 96  # the demo datasets' resolution


def make_group(T, fov=220.0, height=H):
    fm = np.stack([erp.fov_mask(height, fov)] * len(T))
    rgb = textured_erp(T, height)
    return GroupInput("room/0", "room", np.where(fm[..., None], rgb, 0).astype(np.uint8), fm,
                      [fov] * len(T), np.asarray(T, dtype=np.float64))


def dilate(mask):
    """One-pixel 3x3 dilation (columns wrap): coverage may spill one pixel over a boundary, since a
    splatted point and the pixel centre it lands on see slightly different surface points."""
    from scipy.ndimage import binary_dilation

    padded = np.concatenate([mask[:, -1:], mask, mask[:, :1]], axis=1)
    return binary_dilation(padded, np.ones((3, 3), bool))[:, 1:-1]


def median_rel(est, gt):
    m = est > 0
    return float(np.median(np.abs(est[m] - gt[m]) / gt[m]))


def p90_rel(est, gt):
    """90th percentile of the relative error: a wrong frame or centre shows up here even when the
    median survives (errors then concentrate in some directions)."""
    m = est > 0
    return float(np.percentile(np.abs(est[m] - gt[m]) / gt[m], 90))


# =============================================================================== stereo adapters


def gt_disparity(pair, T):
    """Disparity a perfect matcher finds on a rectified pair: from the box room's range along each
    left rectified ray, through the right camera's geometry."""
    rays = pair.rays()
    d_ref = rays @ (T[pair.left][:3, :3] @ pair.R_left_rect).T
    r = box_range(T[pair.left][:3, 3], d_ref)
    return pair.range_to_disparity(np.where(np.isfinite(r), r, 0.0))


def expected_stereo_coverage(T, fov, height, pairs, alpha_max_deg=80.0):
    """Per view: ERP pixels inside the view's FOV whose surface point the partner camera of one of its
    pairs sees inside *its* FOV, with the pixel's ray at most ``alpha_max`` from the pair's baseline normal."""
    rays = erp.ray_grid(height, dtype=np.float64)
    gt = gt_erp_range(T, height)
    cover = np.zeros(gt.shape, dtype=bool)
    for i, j in pairs:
        b = T[j][:3, 3] - T[i][:3, 3]
        b /= np.linalg.norm(b)
        for me, other in ((i, j), (j, i)):
            d_ref = rays @ T[me][:3, :3].T
            P = T[me][:3, 3] + d_ref * gt[me][..., None]
            d_other = (P - T[other][:3, 3]) @ T[other][:3, :3]
            seen = erp.angle_to_axis(d_other) <= math.radians(fov) / 2
            alpha_ok = np.abs(d_ref @ b) <= math.sin(math.radians(alpha_max_deg))
            cover[me] |= erp.fov_mask(height, fov) & seen & alpha_ok
    return cover


@pytest.mark.parametrize("projection", ["spherical", "pinhole"])
def test_stereo_oracle_matches_ground_truth(projection):
    from omnibench.methods.stereo_common import StereoConfig, StereoMethod, ring_pairs

    T = ring_poses(radius=0.1, tilt=0.08)
    g = make_group(T)
    cfg = StereoConfig(projection=projection, oversample=2.0)
    method = StereoMethod(lambda inp: gt_disparity(inp.pair, T), cfg, name="oracle")
    out = method.predict(g)
    gt = gt_erp_range(T, H)
    assert out.depth.shape == (4, H, 2 * H)
    for k in range(4):
        assert median_rel(out.depth[k], gt[k]) < 0.01, k
        assert p90_rel(out.depth[k], gt[k]) < 0.05, k
    cov = out.depth > 0
    if projection == "spherical":
        expect = expected_stereo_coverage(T, 220.0, H, ring_pairs(4))
        for k in range(4):
            assert abs(cov[k].mean() - expect[k].mean()) < 0.03 * expect[k].mean(), (k, cov[k].mean(), expect[k].mean())
            assert (cov[k] & ~dilate(expect[k])).mean() < 0.001
        assert cov.mean() > 0.5  # near-full coverage of what two 220-deg neighbours share
    else:
        sph = StereoMethod(lambda inp: gt_disparity(inp.pair, T), StereoConfig(oversample=2.0)).predict(g)
        assert 0.05 < cov.mean() < 0.6 * (sph.depth > 0).mean()  # pinhole: limited coverage


def test_lightstereo_oracle_pads_normalises_and_crops():
    """The LightStereo matcher's own pre/post-processing around an oracle network: the network sees the
    ImageNet-normalised rectified images padded to x32 on the top/right, and its padded disparity is
    cropped back to the pair."""
    torch = pytest.importorskip("torch")
    from omnibench.methods.lightstereo import IMAGENET_MEAN, IMAGENET_STD, LightStereoMatcher
    from omnibench.methods.stereo_common import StereoConfig, StereoMethod

    T = ring_poses(radius=0.1, tilt=0.08)
    g = make_group(T)
    method = StereoMethod(None, StereoConfig(oversample=1.0), name="lightstereo")
    inputs = method.prepare(g)
    queue = list(inputs)
    seen_shapes = []

    def oracle_network(data):
        inp = queue.pop(0)
        left = data["left"][0].numpy().transpose(1, 2, 0)
        hp, wp = left.shape[:2]
        h, w = inp.left.shape[:2]
        assert hp % 32 == 0 and wp % 32 == 0 and hp >= h and wp >= w
        pt = hp - h
        unnorm = left[pt:, :w] * IMAGENET_STD + IMAGENET_MEAN
        np.testing.assert_allclose(unnorm, inp.left.astype(np.float32) / 255.0, atol=1e-5)
        seen_shapes.append((hp, wp))
        disp = np.full((hp, wp), 1e3, dtype=np.float32)  # garbage in the padding must be cropped away
        disp[pt:, :w] = gt_disparity(inp.pair, T)
        return {"disp_pred": torch.from_numpy(disp)[None, None]}

    method.matcher = LightStereoMatcher(oracle_network)
    out = method.finish(g, inputs, [method.matcher(inp) for inp in inputs])
    assert not queue and len(seen_shapes) == 4
    gt = gt_erp_range(T, H)
    for k in range(4):
        assert median_rel(out.depth[k], gt[k]) < 0.01
        assert p90_rel(out.depth[k], gt[k]) < 0.05
        assert out.depth[k].max() < 1.2 * gt[k].max()
    assert (out.depth > 0).mean() > 0.4


# =============================================================================== VGGT


def vggt_oracle(T, scale=1.0):
    """A perfect VGGT: ground-truth world points in pinhole 0's frame, z-depth, cameras (camera-from-
    world with pinhole 0 as world) and intrinsics, at a global ``scale``."""
    from omnibench.methods.vggt import VGGTPrediction

    def forward(inp):
        n, h, w = inp.valid.shape
        R_ref_pin0 = T[0][:3, :3] @ inp.R_erp_pin[0]
        pts, depth, extr, intr = [], [], [], []
        for k in range(n):
            s = int(inp.view_of[k])
            cam = inp.cameras[k]
            rays, _ = cam.ray_grid()
            R_ref_pin = T[s][:3, :3] @ inp.R_erp_pin[k]
            d_ref = rays @ R_ref_pin.T
            r = box_range(T[s][:3, 3], d_ref)
            P_ref = T[s][:3, 3] + d_ref * r[..., None]
            pts.append((P_ref - T[0][:3, 3]) @ R_ref_pin0 * scale)
            depth.append(r * rays[..., 2] * scale)
            R_kw = R_ref_pin.T @ R_ref_pin0
            t_kw = R_ref_pin.T @ (T[0][:3, 3] - T[s][:3, 3]) * scale
            extr.append(np.concatenate([R_kw, t_kw[:, None]], axis=1))
            intr.append(np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1.0]]))
        # the two heads' confidences differ (2 for points, 5 for depth) so the adapter's choice shows
        return VGGTPrediction(np.stack(pts), np.full((n, h, w), 2, np.float32), np.stack(depth), np.stack(extr),
                              np.stack(intr), depth_conf=np.full((n, h, w), 5, np.float32))

    return forward


def expected_vggt_coverage(T, fov, height, inp):
    """View-0 ERP pixels whose surface point some pinhole sees (inside its image, in front, and inside
    the FOV of the ERP camera it was cut from); the box room is convex, so nothing is occluded."""
    gt = gt_erp_range(T, height)[0]
    P = T[0][:3, 3] + erp.ray_grid(height, dtype=np.float64) @ T[0][:3, :3].T * gt[..., None]
    cover = np.zeros(gt.shape, dtype=bool)
    for k, cam in enumerate(inp.cameras):
        s = int(inp.view_of[k])
        d_cam = (P - T[s][:3, 3]) @ T[s][:3, :3]
        d_pin = d_cam @ inp.R_erp_pin[k]
        px, ok = cam.project(d_pin)
        ok &= cam.in_image(px) & (erp.angle_to_axis(d_cam) <= math.radians(fov) / 2)
        cover |= ok
    return cover


@pytest.mark.parametrize("points_from", ["points", "depth"])
def test_vggt_oracle_matches_ground_truth(points_from):
    from omnibench.methods.vggt import VGGTMethod

    T = ring_poses(radius=0.1, tilt=0.08)
    g = make_group(T)
    method = VGGTMethod(vggt_oracle(T), image_size=126, points_from=points_from)
    inp = method.prepare(g)
    assert inp.images.shape == (8, 3, 126, 126)
    assert inp.images.min() >= 0 and inp.images.max() <= 1
    out = method.finish(g, inp, method.network(inp))
    assert method.fuses_itself and out.depth is None and out.info["scale_free"] is True
    gt = gt_erp_range(T, H)[0]
    assert median_rel(out.fused_depth, gt) < 0.01
    assert p90_rel(out.fused_depth, gt) < 0.05
    cov = out.fused_depth > 0
    expect = expected_vggt_coverage(T, 220.0, H, inp)
    assert 0.4 < expect.mean() < 0.95  # 8 x 100 deg views leave the poles uncovered
    assert abs(cov.mean() - expect.mean()) < 0.02 * expect.mean()
    assert (cov & ~dilate(expect)).mean() < 0.001
    # depth-derived points carry the depth head's confidence, point-head points the point head's
    assert np.all(out.fused_confidence[cov] == (5 if points_from == "depth" else 2))


def test_vggt_scale_is_passed_through_for_alignment():
    from omnibench.methods.vggt import VGGTMethod

    T = ring_poses(radius=0.1)
    g = make_group(T)
    out = VGGTMethod(vggt_oracle(T, scale=0.37), image_size=70).predict(g)
    gt = gt_erp_range(T, H)[0]
    m = out.fused_depth > 0
    ratio = out.fused_depth[m] / gt[m]
    assert np.median(ratio) == pytest.approx(0.37, rel=0.01)
    assert np.percentile(np.abs(ratio / 0.37 - 1), 90) < 0.03


def test_vggt_loader_size_rule():
    from omnibench.methods.vggt import vggt_loader_size

    assert vggt_loader_size(1024, 768, "crop") == (518, 392)  # round(768 * 518 / 1024 / 14) * 14
    assert vggt_loader_size(518, 1036, "crop") == (518, 518)  # centre-cropped to 518
    assert vggt_loader_size(1024, 768, "pad") == (518, 518)
    assert vggt_loader_size(512, 512) == (518, 518)


# =============================================================================== OmniStereo


def omnistereo_oracle(inp):
    """A perfect OmniStereo: range from its rig origin on its own ERP grid (320 x 640), written from
    its convention (lon = -pi + (u + .5) 2pi / W, lat = -pi/2 + (v + .5) pi / H, ray = (sin lon cos lat,
    sin lat, cos lon cos lat)) in its rig frame."""
    h, w = 320, 640
    lon = -math.pi + (np.arange(w) + 0.5) * 2 * math.pi / w
    lat = -math.pi / 2 + (np.arange(h) + 0.5) * math.pi / h
    LON, LAT = np.meshgrid(lon, lat)
    rays_rig = np.stack([np.sin(LON) * np.cos(LAT), np.sin(LAT), np.cos(LON) * np.cos(LAT)], axis=-1)
    d_ref = rays_rig @ inp.T_ref_rig[:3, :3].T
    return box_range(inp.T_ref_rig[:3, 3], d_ref).astype(np.float32)


def test_omnistereo_oracle_matches_ground_truth():
    from omnibench.geometry.poses import rotvec_to_matrix
    from omnibench.methods.omnistereo import OmniStereoMethod

    T = ring_poses(radius=0.3, tilt=0.08)  # the rig centre is 30 cm from view 0: frames must be right
    g = make_group(T)
    method = OmniStereoMethod(omnistereo_oracle, fisheye_size=192)
    inp = method.prepare(g)
    # inputs in OmniStereo's units: rotation vectors + centimetres, camera -> rig, rig origin centred
    lines = [np.array(l.split(), float) for l in inp.poses_txt.strip().splitlines()]
    assert len(lines) == 4
    for k, v in enumerate(lines):
        np.testing.assert_allclose(rotvec_to_matrix(v[:3]), inp.T_rig_cam[k][:3, :3], atol=1e-8)
        np.testing.assert_allclose(v[3:] / 100.0, inp.T_rig_cam[k][:3, 3], atol=1e-8)
        np.testing.assert_allclose(inp.T_ref_rig @ inp.T_rig_cam[k], T[k], atol=1e-9)
    np.testing.assert_allclose(np.mean([v[3:] for v in lines], axis=0), 0, atol=1e-6)
    assert all(im.shape == (192, 192, 3) for im in inp.images)
    # the fitted OCamCalib files project like the fisheyes the images were rendered with
    rng = np.random.default_rng(0)
    rays = rng.normal(size=(500, 3))
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    rays = rays[erp.angle_to_axis(rays) < math.radians(105)]
    for cam, oc in zip(inp.cameras, inp.ocams):
        a, _ = cam.project(rays)
        b, _ = oc.project(rays)
        assert np.abs(a - b).max() < 0.05
    out = method.finish(g, inp, method.network(inp))
    assert method.fuses_itself and out.depth is None
    gt = gt_erp_range(T, H)[0]
    assert median_rel(out.fused_depth, gt) < 0.01
    assert p90_rel(out.fused_depth, gt) < 0.05
    assert (out.fused_depth > 0).mean() > 0.98  # OmniStereo predicts the whole sphere


def test_omnistereo_needs_exactly_four_cameras():
    from omnibench.errors import InputError
    from omnibench.methods.omnistereo import OmniStereoMethod

    T = ring_poses(n=3, radius=0.1)
    with pytest.raises(InputError, match="exactly 4 cameras"):
        OmniStereoMethod(omnistereo_oracle, fisheye_size=64).prepare(make_group(T))


def test_room_is_inside_bounds():
    # guard for the helpers: every camera of the test rigs is inside the box room
    for T in ring_poses(radius=0.1, tilt=0.08):
        assert np.all(T[:3, 3] > ROOM_MIN) and np.all(T[:3, 3] < ROOM_MAX)
