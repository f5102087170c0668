"""Kalibr camchain reading: models, intrinsics order, the T_cn_cnm1 chain, and clear errors."""

import math

import numpy as np
import pytest
import yaml

from omnibench.errors import InputError
from omnibench.geometry import cameras as C
from omnibench.geometry import poses
from omnibench.geometry.kalibr import load_camchain, parse_camchain


def _T(rv, t):
    return poses.se3(poses.rotvec_to_matrix(rv), t)


T_C1_C0 = _T([0.0, 1.2, 0.1], [-0.1, 0.0, 0.05])
T_C2_C1 = _T([0.05, 1.5, -0.1], [-0.08, 0.01, -0.02])
T_C3_C2 = _T([0.0, -0.3, 0.0], [0.02, 0.0, 0.0])
T_C4_C3 = _T([0.1, 0.0, 0.0], [0.0, 0.03, 0.0])

CHAIN = {
    "cam0": {"camera_model": "ds", "intrinsics": [-0.18, 0.59, 160.0, 161.0, 320.5, 240.2],
             "distortion_model": "none", "distortion_coeffs": [], "resolution": [640, 480],
             "rostopic": "/cam0/image_raw",
             "T_cam_imu": _T([0.01, 0.02, 0.03], [0.1, 0.2, 0.3]).tolist()},
    "cam1": {"camera_model": "pinhole", "intrinsics": [190.0, 191.0, 319.0, 241.0],
             "distortion_model": "equidistant", "distortion_coeffs": [0.01, -0.004, 0.0008, -0.0001],
             "resolution": [640, 480], "T_cn_cnm1": T_C1_C0.tolist()},
    "cam2": {"camera_model": "eucm", "intrinsics": [0.6, 1.05, 170.0, 171.0, 321.0, 239.0],
             "distortion_model": "none", "distortion_coeffs": [], "resolution": [640, 480],
             "T_cn_cnm1": T_C2_C1.tolist()},
    "cam3": {"camera_model": "omni", "intrinsics": [1.1, 420.0, 421.0, 322.0, 238.0],
             "distortion_model": "radtan", "distortion_coeffs": [-0.05, 0.005, 1e-4, 2e-4],
             "resolution": [640, 480], "T_cn_cnm1": T_C3_C2.tolist()},
    "cam4": {"camera_model": "pinhole", "intrinsics": [300.0, 301.0, 319.5, 239.5],
             "distortion_model": "radtan", "distortion_coeffs": [-0.2, 0.04, 1e-4, 2e-4],
             "resolution": [640, 480], "T_cn_cnm1": T_C4_C3.tolist()},
}


def _write(tmp_path, data, name="camchain.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return p


def test_models_and_intrinsics_order(tmp_path):
    chain = load_camchain(_write(tmp_path, CHAIN))
    assert chain.names == ["cam0", "cam1", "cam2", "cam3", "cam4"] and len(chain) == 5
    ds = chain["cam0"].model
    assert isinstance(ds, C.DoubleSphere)
    assert (ds.xi, ds.alpha, ds.fx, ds.fy, ds.cx, ds.cy) == (-0.18, 0.59, 160.0, 161.0, 320.5, 240.2)
    assert (ds.width, ds.height) == (640, 480)  # resolution is [width, height]
    kb = chain["cam1"].model
    assert isinstance(kb, C.KannalaBrandt) and kb.k == (0.01, -0.004, 0.0008, -0.0001) and kb.cx == 319.0
    eu = chain["cam2"].model
    assert isinstance(eu, C.EUCM) and (eu.alpha, eu.beta, eu.fx) == (0.6, 1.05, 170.0)
    om = chain["cam3"].model
    assert isinstance(om, C.Omni) and om.xi == 1.1 and om.fx == 420.0 and om.dist.k1 == -0.05 and om.dist.p2 == 2e-4
    ph = chain["cam4"].model
    assert isinstance(ph, C.Pinhole) and ph.dist.k2 == 0.04 and ph.fy == 301.0
    assert chain["cam0"].rostopic == "/cam0/image_raw"
    np.testing.assert_allclose(chain["cam0"].T_cam_imu, CHAIN["cam0"]["T_cam_imu"], atol=1e-12)
    assert chain[2] is chain.cameras[2]
    assert 180 < chain["cam0"].fov_deg < 252


def test_extrinsic_chain(tmp_path):
    chain = load_camchain(_write(tmp_path, CHAIN))
    np.testing.assert_allclose(chain["cam0"].T_cam0_cam, np.eye(4), atol=1e-12)
    # a point in cam3's frame, carried back to cam0 one link at a time with the inverse links
    p3 = np.array([0.3, -0.2, 1.7])
    p2 = poses.transform_points(np.linalg.inv(T_C3_C2), p3)
    p1 = poses.transform_points(np.linalg.inv(T_C2_C1), p2)
    p0 = poses.transform_points(np.linalg.inv(T_C1_C0), p1)
    np.testing.assert_allclose(poses.transform_points(chain["cam3"].T_cam0_cam, p3), p0, atol=1e-9)
    np.testing.assert_allclose(chain["cam1"].T_cam0_cam, np.linalg.inv(T_C1_C0), atol=1e-9)
    for cam in chain.cameras:
        assert poses.is_rigid(cam.T_cam0_cam)


def test_real_kalibr_layout_with_rounded_matrices(tmp_path):
    # the way Kalibr prints it: flow lists, 8 decimals (rotation orthonormal only to ~1e-8)
    R = np.round(poses.rotvec_to_matrix([0.0, math.pi / 2, 0.0]), 8)
    text = f"""cam0:
  cam_overlaps: [1]
  camera_model: ds
  distortion_coeffs: []
  distortion_model: none
  intrinsics: [-0.2, 0.6, 250.0, 250.0, 511.5, 511.5]
  resolution: [1024, 1024]
  rostopic: /cam0/image_raw
cam1:
  T_cn_cnm1:
  - [{R[0, 0]}, {R[0, 1]}, {R[0, 2]}, -0.1]
  - [{R[1, 0]}, {R[1, 1]}, {R[1, 2]}, 0.0]
  - [{R[2, 0]}, {R[2, 1]}, {R[2, 2]}, -0.1]
  - [0.0, 0.0, 0.0, 1.0]
  cam_overlaps: [0]
  camera_model: pinhole
  distortion_coeffs: [0.0, 0.0, 0.0, 0.0]
  distortion_model: equi
  intrinsics: [300.0, 300.0, 511.5, 511.5]
  resolution: [1024, 1024]
  rostopic: /cam1/image_raw
"""
    chain = load_camchain(_write(tmp_path, text))
    assert isinstance(chain["cam1"].model, C.KannalaBrandt)
    # cam1 looks along cam0's -x... its optical axis in cam0 = R^T z
    np.testing.assert_allclose(chain["cam1"].T_cam0_cam[:3, :3] @ [0, 0, 1], [-1, 0, 0], atol=1e-7)


@pytest.mark.parametrize("mutate, needle", [
    (lambda d: d["cam1"].pop("intrinsics"), "cam1 has no 'intrinsics'"),
    (lambda d: d["cam0"].update(intrinsics=[1.0, 2.0]), "cam0.intrinsics"),
    (lambda d: d["cam2"].update(camera_model="fisheye62"), "cam2.camera_model"),
    (lambda d: d["cam1"].update(distortion_model="fov"), "cam1.distortion_model"),
    (lambda d: d["cam3"].update(distortion_coeffs=[0.1]), "cam3.distortion_coeffs"),
    (lambda d: d["cam4"].update(resolution=[640]), "cam4.resolution"),
    (lambda d: d["cam2"].pop("T_cn_cnm1"), "cam2 has no 'T_cn_cnm1'"),
    (lambda d: d["cam2"].update(T_cn_cnm1=(2 * np.eye(4)).tolist()), "cam2.T_cn_cnm1"),
    (lambda d: d["cam1"].update(intrinsics=[190.0, "x", 1.0, 2.0]), "cam1.intrinsics"),
    (lambda d: d["cam0"].update(intrinsics=[1.5, 0.59, 160.0, 161.0, 320.5, 240.2]), "cam0"),
    (lambda d: d.pop("cam1"), "without gaps"),
])
def test_bad_files_name_the_file_and_the_key(tmp_path, mutate, needle):
    data = yaml.safe_load(yaml.safe_dump(CHAIN))
    mutate(data)
    p = _write(tmp_path, data)
    with pytest.raises(InputError) as e:
        load_camchain(p)
    assert str(p) in str(e.value) and needle in str(e.value)


def test_missing_or_broken_files(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_camchain(tmp_path / "nope.yaml")
    with pytest.raises(InputError, match="not valid YAML"):
        load_camchain(_write(tmp_path, "cam0: [unclosed"))
    with pytest.raises(InputError, match="cam0"):
        load_camchain(_write(tmp_path, "foo: 1\n"))
    with pytest.raises(InputError):
        parse_camchain([1, 2])
    with pytest.raises(InputError, match="no camera 'cam9'"):
        load_camchain(_write(tmp_path, CHAIN))["cam9"]
