"""``omnibench infer`` on synthetic fisheye photos of a calibrated 2-camera rig.

The photos are rendered from the analytic box room's ERP through
``erp_to_camera`` (equidistant fisheye, 220°), the camchain is a Kalibr YAML; the network has random
weights (this tests the pipeline's frames, files and shapes, not accuracy).
"""

import json
import math

import numpy as np
import pytest
from test_eval_harness import box_view

from omnibench.geometry.poses import R_WORLD_CAM_LEVEL, invert, rot_z, se3

H_ERP = 32


def cv2_read(path):
    import cv2

    return cv2.imread(str(path))[:, :, ::-1]


def _camchain(path, T_c1_c0):
    rows = "\n".join(f"    - [{', '.join(f'{v:.12f}' for v in row)}]" for row in T_c1_c0)
    cam = ("  camera_model: pinhole\n  distortion_model: equidistant\n  intrinsics: [16.7, 16.7, 31.5, 31.5]\n"
           "  distortion_coeffs: [0.0, 0.0, 0.0, 0.0]\n  resolution: [64, 64]\n")
    path.write_text(f"cam0:\n{cam}cam1:\n{cam}  T_cn_cnm1:\n{rows}\n")
    return path


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    import cv2

    from omnibench.geometry.kalibr import load_camchain
    from omnibench.geometry.resample import erp_to_camera

    tmp = tmp_path_factory.mktemp("rig")
    T_w_c0 = se3(R_WORLD_CAM_LEVEL, [0.1, 0.0, 0.0])
    T_w_c1 = se3(rot_z(math.pi) @ R_WORLD_CAM_LEVEL, [0.06, 0.0, 0.0])  # back-to-back, 4 cm apart
    calib = _camchain(tmp / "camchain.yaml", invert(T_w_c1) @ T_w_c0)
    chain = load_camchain(calib)
    photos = {}
    for name, T in (("cam0", T_w_c0), ("cam1", T_w_c1)):
        v = box_view(T, 64, 360.0)
        img, _ = erp_to_camera(v.rgb, chain[name].model)
        photos[name] = tmp / f"{name}.png"
        cv2.imwrite(str(photos[name]), img[:, :, ::-1])
    return tmp, calib, photos, invert(T_w_c0) @ T_w_c1


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    import torch

    from omnibench.model import build_model
    from omnibench.model.checkpoint import save_checkpoint

    torch.manual_seed(0)
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "random.safetensors", build_model("tiny", "aha"))


def test_infer_writes_views_fused_depth_and_cloud(rig, checkpoint, tmp_path):
    trimesh = pytest.importorskip("trimesh")
    from omnibench.cli import main
    from omnibench.methods.predictions import read_depth_exr

    tmp, calib, photos, T_c0_c1 = rig
    out = tmp_path / "out"
    # cam1 listed first: the reference is still cam0
    rc = main(["infer", "--checkpoint", str(checkpoint), "--calib", str(calib), "--image", f"cam1={photos['cam1']}",
               "--image", f"cam0={photos['cam0']}", "--height", str(H_ERP), "--out", str(out)])
    assert rc == 0
    info = json.loads((out / "info.json").read_text())
    assert info["reference"] == "cam0" and info["order"] == ["cam0", "cam1"]
    assert np.allclose(np.array(info["T_ref_cam"])[1], T_c0_c1, atol=1e-6)
    from omnibench.geometry.kalibr import load_camchain

    assert info["fov_deg"][0] == pytest.approx(load_camchain(calib)["cam0"].fov_deg)
    erp0 = cv2_read(out / "cam0_erp.png")
    # the FOV-masked input is black where the fisheye photo does not see (behind the camera)
    assert (erp0.sum(-1) == 0).mean() > 0.05 and (erp0.sum(-1) > 0).mean() > 0.5
    for cam in ("cam0", "cam1"):
        d = read_depth_exr(out / f"{cam}_range.exr")
        assert d.shape == (H_ERP, 2 * H_ERP) and (d > 0).all()  # range > 0 by construction
        assert (out / f"{cam}_depth.png").exists() and (out / f"{cam}_erp.png").exists()
    fused = read_depth_exr(out / "fused_range.exr")
    assert fused.shape == (H_ERP, 2 * H_ERP)
    n = int((fused > 0).sum())
    assert n > 0.5 * fused.size  # two back-to-back 220° views cover most of cam0's sphere
    cloud = trimesh.load(out / "fused.ply")
    assert len(cloud.vertices) == n
    assert np.allclose(np.sort(np.linalg.norm(cloud.vertices, axis=1)), np.sort(fused[fused > 0]), rtol=1e-5)


def test_infer_bad_inputs(rig, checkpoint, tmp_path):
    from omnibench.cli import main

    tmp, calib, photos, _ = rig
    base = ["infer", "--checkpoint", str(checkpoint), "--calib", str(calib), "--out", str(tmp_path / "o")]
    assert main(base + ["--image", f"cam5={photos['cam0']}"]) == 2  # unknown camera
    assert main(base + ["--image", "cam0=/nonexistent.png"]) == 2
    assert main(base + ["--image", str(photos["cam0"])]) == 2  # missing CAM=
    import cv2

    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((10, 10, 3), np.uint8))
    assert main(base + ["--image", f"cam0={small}"]) == 2  # wrong resolution
