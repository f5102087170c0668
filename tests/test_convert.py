"""``omnibench convert``: calibrated fisheye photos -> ERP, checked on analytic patterns."""

import cv2
import numpy as np
import pytest
import yaml

from omnibench.cli import main
from omnibench.geometry import erp, poses
from omnibench.geometry.kalibr import load_camchain
from omnibench.geometry.resample import camera_to_erp


def pattern(d):
    """Colour (3 channels in [0, 1]) as a smooth function of a ray direction."""
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return np.stack([0.5 + 0.45 * d[..., 0], 0.5 + 0.45 * d[..., 1], 0.5 + 0.25 * d[..., 2] + 0.2 * d[..., 0] * d[..., 2]], -1)


T_C1_C0 = poses.se3(poses.rotvec_to_matrix([0.0, np.pi / 2, 0.0]), [-0.05, 0.0, -0.05])
CHAIN = {
    "cam0": {"camera_model": "ds", "intrinsics": [-0.18, 0.59, 150.0, 151.0, 320.5, 239.5],
             "distortion_model": "none", "distortion_coeffs": [], "resolution": [640, 480]},
    "cam1": {"camera_model": "pinhole", "intrinsics": [160.0, 160.0, 319.5, 240.5],
             "distortion_model": "equidistant", "distortion_coeffs": [0.01, -0.004, 0.0008, -0.0001],
             "resolution": [640, 480], "T_cn_cnm1": T_C1_C0.tolist()},
}


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """A camchain and two synthetic photos whose colour is pattern(ray in cam0's frame)."""
    tmp_path = tmp_path_factory.mktemp("rig")
    calib = tmp_path / "camchain.yaml"
    calib.write_text(yaml.safe_dump(CHAIN))
    chain = load_camchain(calib)
    photos = {}
    for cam in chain.cameras:
        rays, ok = cam.model.ray_grid()
        img = np.zeros(rays.shape, np.float64)
        img[ok] = pattern(rays[ok] @ cam.T_cam0_cam[:3, :3].T)
        img = np.rint(img * 255).astype(np.uint8)
        p = tmp_path / f"{cam.name}.png"
        cv2.imwrite(str(p), img)
        photos[cam.name] = p
    return calib, chain, photos


def _err_inside(erp_img, valid, R_ref_erp=np.eye(3)):
    H = erp_img.shape[0]
    ref = pattern(erp.ray_grid(H, dtype=np.float64) @ R_ref_erp.T) * 255
    return np.abs(erp_img[valid].astype(np.float64) - ref[valid]).mean()


def test_synthetic_fisheye_converts_to_the_analytic_erp(rig):
    calib, chain, photos = rig
    cam = chain["cam0"]
    photo = cv2.imread(str(photos["cam0"]), cv2.IMREAD_UNCHANGED)
    out, valid = camera_to_erp(photo, cam.model, 160)
    assert valid.mean() > 0.3
    assert _err_inside(out, valid) < 2.0  # mean error < 2/255 inside the FOV


def test_cli_single_image_end_to_end(rig, tmp_path, capsys):
    calib, chain, photos = rig
    out, mask = tmp_path / "o" / "erp.png", tmp_path / "o" / "mask.png"
    rc = main(["convert", "--calib", str(calib), "--image", str(photos["cam0"]), "--height", "128",
               "--out", str(out), "--mask-out", str(mask)])
    assert rc == 0
    assert "cam0" in capsys.readouterr().out
    e = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    m = cv2.imread(str(mask), cv2.IMREAD_UNCHANGED)
    assert e.shape == (128, 256, 3) and e.dtype == np.uint8 and m.shape == (128, 256)
    assert set(np.unique(m)) <= {0, 255}
    valid = m == 255
    # the mask is exactly the library's validity: projects validly and lands inside the photo
    _, lib_valid = camera_to_erp(cv2.imread(str(photos["cam0"])), chain["cam0"].model, 128)
    assert np.array_equal(valid, lib_valid)
    assert (e[~valid] == 0).all()
    assert _err_inside(e, valid) < 2.0


def test_cli_whole_rig_into_a_folder_and_cam0_frame(rig, tmp_path):
    calib, chain, photos = rig
    outdir = tmp_path / "rig"
    args = ["convert", "--calib", str(calib), "--image", str(photos["cam1"]), "--cam", "cam1",
            "--image", str(photos["cam0"]), "--cam", "cam0", "--height", "96", "--out", str(outdir),
            "--mask-out", str(outdir)]
    assert main(args) == 0
    for name in ("cam0", "cam1"):
        e = cv2.imread(str(outdir / f"{name}_erp.png"), cv2.IMREAD_UNCHANGED)
        valid = cv2.imread(str(outdir / f"{name}_mask.png"), cv2.IMREAD_UNCHANGED) == 255
        # in its own frame, camera n's ERP shows pattern(R_cam0_camn d)
        assert _err_inside(e, valid, chain[name].T_cam0_cam[:3, :3]) < 2.0
    # --frame cam0 with a {cam} template: every ERP shows pattern(d) in cam0's orientation
    assert main(args[:-4] + ["--out", str(tmp_path / "f_{cam}.png"), "--mask-out", str(tmp_path / "m_{cam}.png"),
                             "--frame", "cam0"]) == 0
    e = cv2.imread(str(tmp_path / "f_cam1.png"), cv2.IMREAD_UNCHANGED)
    valid = cv2.imread(str(tmp_path / "m_cam1.png"), cv2.IMREAD_UNCHANGED) == 255
    assert _err_inside(e, valid) < 2.0
    # cam1 looks along cam0's -x: in cam0's orientation its FOV centre is column W/4, not W/2
    assert valid[48, 48] and not valid[48, 144]


def test_cli_resized_photo_rescales_intrinsics(rig, tmp_path):
    calib, chain, photos = rig
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), cv2.resize(cv2.imread(str(photos["cam0"])), (320, 240), interpolation=cv2.INTER_AREA))
    out = tmp_path / "small_erp.png"
    assert main(["convert", "--calib", str(calib), "--image", str(small), "--height", "64", "--out", str(out),
                 "--mask-out", str(tmp_path / "small_mask.png")]) == 0
    valid = cv2.imread(str(tmp_path / "small_mask.png"), cv2.IMREAD_UNCHANGED) == 255
    assert _err_inside(cv2.imread(str(out)), valid) < 3.0


@pytest.mark.parametrize("extra, needle", [
    (["--cam", "cam7"], "no camera 'cam7'"),
    (["--cam", "cam0", "--cam", "cam1"], "--cam"),
])
def test_cli_errors_are_one_line_and_exit_2(rig, tmp_path, capsys, extra, needle):
    calib, _, photos = rig
    rc = main(["convert", "--calib", str(calib), "--image", str(photos["cam0"]), "--height", "32",
               "--out", str(tmp_path / "x.png")] + extra)
    assert rc == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1
    assert not (tmp_path / "x.png").exists()


def test_cli_rejects_wrong_aspect_and_missing_files(rig, tmp_path, capsys):
    calib, _, _ = rig
    odd = tmp_path / "odd.png"
    cv2.imwrite(str(odd), np.zeros((100, 300, 3), np.uint8))
    assert main(["convert", "--calib", str(calib), "--image", str(odd), "--height", "32", "--out", str(tmp_path / "o.png")]) == 2
    assert "aspect ratio" in capsys.readouterr().err
    assert main(["convert", "--calib", str(calib), "--image", str(tmp_path / "none.png"), "--height", "32",
                 "--out", str(tmp_path / "o.png")]) == 2
    assert "not found" in capsys.readouterr().err
    assert main(["convert", "--calib", str(tmp_path / "none.yaml"), "--image", str(odd), "--height", "32",
                 "--out", str(tmp_path / "o.png")]) == 2
    assert "none.yaml" in capsys.readouterr().err
