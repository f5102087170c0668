"""Methods on the cameras' own images (``--option input=native``): GroupInput.native from the harness,
the option's parsing, the adapters reading the native pixels, and the default left as it was.

Native images here are rendered in closed form from the box room of test_rectify (the wall texture
at each pixel ray's hit point), independently of the resampling code under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_rectify import box_range, gt_erp_range, ring_poses, textured_erp, wall_colour

from omnibench.errors import InputError
from omnibench.geometry import erp
from omnibench.geometry.cameras import Equidistant
from omnibench.methods.base import GroupInput, NativeInput

H = 32
FOV = 220.0
NATIVE = 96


def native_fisheye(size=NATIVE, fov=FOV):
    """The equidistant fisheye ``render --native`` makes for a FOV-only camera: the image circle
    spans the FOV and touches the image border."""
    f = (size / 2.0) / (math.radians(fov) / 2.0)
    return Equidistant(f, f, (size - 1) / 2.0, (size - 1) / 2.0, size, size)


def room_native(T, cam, fov=FOV):
    """What camera ``cam`` at pose T (ref <- cam) sees of the box room: (rgb uint8, FOV-cone mask)."""
    rays, ok = cam.ray_grid()
    ok &= np.nan_to_num(rays[..., 2], nan=-2.0) >= math.cos(math.radians(fov) / 2)
    d = np.nan_to_num(rays) @ T[:3, :3].T
    P = T[:3, 3] + d * np.where(ok, box_range(T[:3, 3], np.where(ok[..., None], d, [0, 0, 1.0])), 0)[..., None]
    return np.where(ok[..., None], wall_colour(P), 0).astype(np.uint8), ok


def room_group(T, native=True, height=H, size=NATIVE):
    fm = np.stack([erp.fov_mask(height, FOV)] * len(T))
    rgb = np.where(fm[..., None], textured_erp(T, height), 0).astype(np.uint8)
    nat = None
    if native:
        cam = native_fisheye(size)
        nat = [NativeInput(*room_native(t, cam), camera=cam) for t in T]
    return GroupInput("room/0", "room", rgb, fm, [FOV] * len(T), np.asarray(T, np.float64), dataset="roomset",
                      native=nat)


def rectified_truth(pair, T):
    """The walls' colour along every left rectified ray of ``pair`` (closed form)."""
    Ti = T[pair.left]
    rays = pair.rays()
    d = np.nan_to_num(rays) @ (Ti[:3, :3] @ pair.R_left_rect).T
    r = box_range(Ti[:3, 3], np.where(np.isfinite(rays), d, [0, 0, 1.0]))
    return wall_colour(Ti[:3, 3] + d * r[..., None])


# =============================================================================== the harness fills it


def test_make_group_input_carries_native_images_masked_without_depth():
    from omnibench.eval.protocol import make_group_input
    from omnibench.records import Group, NativeView, View

    cam = native_fisheye(32)
    views = []
    for k in range(2):
        native = NativeView(rgb=np.full((32, 32, 3), 200, np.uint8), depth=np.full((32, 32), 2.0, np.float32),
                            camera=cam)
        views.append(View(rgb=np.zeros((16, 32, 3), np.uint8), depth=np.ones((16, 32), np.float32),
                          valid=np.ones((16, 32), bool), fov_deg=180.0 + 20 * k, T_world_cam=np.eye(4), native=native))
    gi = make_group_input(Group("s/0", "ds", "s", "test", views))
    assert gi.dataset == "ds" and len(gi.native) == 2
    for k, n in enumerate(gi.native):
        assert not hasattr(n, "depth") and n.camera is cam
        rays, ok = cam.ray_grid()
        inside = ok & (np.degrees(np.arccos(np.clip(np.nan_to_num(rays[..., 2], nan=-1), -1, 1))) <= (180 + 20 * k) / 2)
        np.testing.assert_array_equal(n.valid, inside)  # the model and FOV, not the depth (2 m everywhere)
        assert (n.rgb[~inside] == 0).all() and (n.rgb[inside] == 200).all()
    assert gi.native[0].valid.sum() < gi.native[1].valid.sum()  # 180 vs 200 degrees
    for v in views:
        v.native = None
    assert make_group_input(Group("s/0", "ds", "s", "test", views)).native is None


# =============================================================================== the option


@pytest.mark.parametrize("method", ["omnistereo", "lightstereo", "sgbm"])
def test_input_option_is_declared_parsed_and_checked(method):
    from omnibench.methods.registry import check_method_options

    assert check_method_options(method, {"input": "native"})["input"] == "native"
    assert check_method_options(method, {"input": "resampled"})["input"] == "resampled"
    with pytest.raises(InputError, match=r"--option input='erp'.*resampled\|native"):
        check_method_options(method, {"input": "erp"})


def test_adapters_refuse_an_unknown_input():
    from omnibench.methods.omnistereo import OmniStereoMethod
    from omnibench.methods.stereo_common import StereoConfig

    with pytest.raises(InputError, match="resampled, native"):
        StereoConfig(input="erp")
    with pytest.raises(InputError, match="resampled, native"):
        OmniStereoMethod(lambda i: None, input="erp")


def test_sgbm_build_passes_input_to_its_config():
    from omnibench.methods.registry import build_method

    assert build_method("sgbm").config.input == "resampled"
    m = build_method("sgbm", input="native")
    assert m.config.input == "native" and "native images" in m.describe()["notes"]
    assert "native" not in build_method("sgbm").describe()["notes"]


@pytest.mark.parametrize("which", ["stereo", "omnistereo"])
def test_native_input_without_native_views_names_the_dataset_and_the_flag(which):
    from omnibench.methods.omnistereo import OmniStereoMethod
    from omnibench.methods.stereo_common import StereoConfig, StereoMethod

    g = room_group(ring_poses(radius=0.1), native=False, height=16)
    m = (StereoMethod(None, StereoConfig(input="native"), name="sgbm") if which == "stereo"
         else OmniStereoMethod(lambda i: None, input="native"))
    with pytest.raises(InputError) as e:
        m.prepare(g)
    msg = str(e.value)
    assert "\n" not in msg and "'roomset'" in msg and "omnibench render --native" in msg and "room/0" in msg


# =============================================================================== stereo pairs


def test_stereo_native_pairs_use_the_native_pixels_and_agree_with_the_erp_ones():
    from omnibench.methods.stereo_common import StereoConfig, StereoMethod

    T = ring_poses(radius=0.1, tilt=0.08)
    g = room_group(T)
    native = StereoMethod(None, StereoConfig(input="native"), name="sgbm")
    resampled = StereoMethod(None, StereoConfig(), name="sgbm")
    a, b = native.prepare(g), resampled.prepare(g)
    assert [p.pair.left for p in a] == [p.pair.left for p in b]
    for x, y in zip(a, b):
        # same rectified geometry and coverage; against the walls' colour at each rectified ray, the
        # 96 px native fisheyes are closer than the 32-row ERP views
        both = x.left_valid & y.left_valid
        assert both.mean() > 0.5 and abs(x.left_valid.mean() - y.left_valid.mean()) < 0.03
        truth = rectified_truth(x.pair, T).astype(int)
        err_native = np.median(np.abs(x.left.astype(int) - truth)[both])
        err_erp = np.median(np.abs(y.left.astype(int) - truth)[both])
        assert err_native <= 8 and err_native < err_erp, (err_native, err_erp)
    # alter view 1's native image: pair (0, 1)'s right image changes, its left image does not; the
    # ERP views are untouched and the resampled pairs stay what they were
    erp_before = g.rgb.copy()
    g.native[1].rgb[...] = 255 - g.native[1].rgb
    a2, b2 = native.prepare(g), resampled.prepare(g)
    np.testing.assert_array_equal(a2[0].left, a[0].left)
    changed = a2[0].right_valid
    assert np.abs(a2[0].right.astype(int) - a[0].right.astype(int))[changed].mean() > 40
    np.testing.assert_array_equal(g.rgb, erp_before)
    for x, y in zip(b, b2):
        np.testing.assert_array_equal(x.left, y.left)
        np.testing.assert_array_equal(x.right, y.right)


def test_stereo_oracle_on_native_pairs_matches_ground_truth():
    from test_adapters_oracle import gt_disparity, median_rel

    from omnibench.methods.stereo_common import StereoConfig, StereoMethod

    T = ring_poses(radius=0.1, tilt=0.08)
    g = room_group(T)
    out = StereoMethod(lambda inp: gt_disparity(inp.pair, T), StereoConfig(input="native"), name="oracle").predict(g)
    gt = gt_erp_range(T, H)
    for k in range(4):
        assert median_rel(out.depth[k], gt[k]) < 0.01
    assert (out.depth > 0).mean() > 0.4


def test_stereo_default_ignores_native_views():
    from omnibench.methods.stereo_common import StereoConfig, StereoMethod

    T = ring_poses(radius=0.1)
    with_native, without = room_group(T, height=16), room_group(T, native=False, height=16)
    m = StereoMethod(None, StereoConfig(), name="sgbm")
    for x, y in zip(m.prepare(with_native), m.prepare(without)):
        np.testing.assert_array_equal(x.left, y.left)
        np.testing.assert_array_equal(x.right_valid, y.right_valid)


# =============================================================================== OmniStereo


def test_omnistereo_native_uses_the_native_fisheye_as_rendered():
    from omnibench.methods.omnistereo import OmniStereoMethod

    T = ring_poses(radius=0.1)
    g = room_group(T, height=16)
    inp = OmniStereoMethod(lambda i: None, input="native").prepare(g)
    assert inp.sources == ["native"] * 4
    for k in range(4):
        assert inp.images[k] is g.native[k].rgb or np.array_equal(inp.images[k], g.native[k].rgb)
        assert inp.cameras[k] is g.native[k].camera
        # the OCamCalib model was fitted to the native camera
        rays = np.array([[0.3, -0.2, 0.9], [0.9, 0.1, -0.2]])
        np.testing.assert_allclose(inp.ocams[k].project(rays)[0], g.native[k].camera.project(rays)[0], atol=0.05)
    g.native[2].rgb[...] = 7
    again = OmniStereoMethod(lambda i: None, input="native").prepare(g)
    assert (again.images[2][g.native[2].valid] == 7).all()
    np.testing.assert_array_equal(again.images[1], inp.images[1])
    # the resampled input does not see the native images
    before = OmniStereoMethod(lambda i: None, fisheye_size=64).prepare(room_group(T, native=False, height=16))
    after = OmniStereoMethod(lambda i: None, fisheye_size=64).prepare(g)
    assert after.sources == ["resampled"] * 4
    for x, y in zip(before.images, after.images):
        np.testing.assert_array_equal(x, y)


def test_omnistereo_native_resamples_the_native_image_to_another_size():
    """fisheye_size other than the native side: the native image is resampled fisheye -> fisheye; it
    then agrees with the fisheye resampled from the ERP of the same room (same camera), and changes
    with the native pixels."""
    from omnibench.methods.omnistereo import OmniStereoMethod

    T = ring_poses(radius=0.1)
    g = room_group(T, height=64, size=160)
    nat = OmniStereoMethod(lambda i: None, fisheye_size=80, input="native").prepare(g)
    ref = OmniStereoMethod(lambda i: None, fisheye_size=80).prepare(g)
    assert nat.sources == ["native-resampled"] * 4
    for k in range(4):
        assert nat.cameras[k] == ref.cameras[k] and nat.images[k].shape == (80, 80, 3)
        truth, ok = room_native(T[k], nat.cameras[k])
        for img, tol in ((nat.images[k], 8), (ref.images[k], 12)):
            assert np.median(np.abs(img.astype(int) - truth.astype(int))[ok]) <= tol
    g.native[0].rgb[...] = 0
    assert not OmniStereoMethod(lambda i: None, fisheye_size=80, input="native").prepare(g).images[0].any()


def test_omnistereo_native_camera_that_ocam_cannot_take_is_resampled():
    from omnibench.methods.omnistereo import OmniStereoMethod, native_fits

    # a fisheye whose 220-degree cone overflows the image (circle larger than the image)
    f = 0.9 * (NATIVE / 2.0) / (math.radians(FOV) / 2.0)
    cropped = Equidistant(f * 1.3, f * 1.3, (NATIVE - 1) / 2, (NATIVE - 1) / 2, NATIVE, NATIVE)
    assert native_fits(cropped, FOV) is None and native_fits(native_fisheye(), FOV) is not None
    T = ring_poses(radius=0.1)
    g = room_group(T, height=16)
    for n in g.native:
        n.camera = cropped
    inp = OmniStereoMethod(lambda i: None, input="native").prepare(g)
    assert inp.sources == ["native-resampled"] * 4 and inp.images[0].shape == (NATIVE, NATIVE, 3)


# =============================================================================== camera -> camera


def test_camera_to_camera_matches_the_scene_under_a_rotation():
    """An image of a camera resampled into a rotated camera of another model agrees with that
    camera's own closed-form image of the room (same centre; d_src = R_src_dst d_dst)."""
    from omnibench.geometry.cameras import Pinhole
    from omnibench.geometry.poses import rot_y, se3
    from omnibench.geometry.resample import camera_to_camera

    src = native_fisheye(192)
    T_src = se3(np.eye(3), np.array([0.2, 0.1, 0.3]))
    img, ok = room_native(T_src, src)
    R_src_dst = rot_y(0.6)
    dst = Pinhole.from_fov(90.0, 64, 64)
    out, valid = camera_to_camera(img, src, dst, R_src_dst=R_src_dst, src_valid=ok)
    truth, tok = room_native(se3(R_src_dst, T_src[:3, 3]), dst, fov=179.0)
    assert valid.all() and tok.all()
    assert np.median(np.abs(out.astype(int) - truth.astype(int))) <= 6
    with pytest.raises(InputError, match="does not match the source camera"):
        camera_to_camera(img[:10], src, dst)


def test_evaluate_names_the_dataset_folder_when_native_views_are_missing(tmp_path):
    from omnibench.eval.harness import evaluate
    from omnibench.eval.protocol import EvalConfig
    from omnibench.methods.registry import build_method
    from omnibench.records import Group, View

    T = ring_poses(n=2, radius=0.1)
    views = [View(rgb=np.zeros((16, 32, 3), np.uint8), depth=np.ones((16, 32), np.float32),
                  valid=np.ones((16, 32), bool), fov_deg=FOV, T_world_cam=t) for t in T]
    group = Group("s_0/0", "ds", "s_0", "test", views)
    with pytest.raises(InputError, match=r"dataset '.*my-data'.*omnibench render --native"):
        evaluate({"sgbm": build_method("sgbm", input="native")}, [group], EvalConfig(), tmp_path / "out",
                 dataset={"path": str(tmp_path / "my-data")})
