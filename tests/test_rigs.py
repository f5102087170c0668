"""Rig samplers and presets: geometry of the 2D-3D-S ring, the random rig's distributions,
fixed YAML rigs, Kalibr camchains, and clear errors for bad rig files."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnibench.errors import InputError
from omnibench.geometry import poses
from omnibench.rigs import RandomRigSampler, list_presets, load_rig


def test_presets_exist():
    assert {"random", "s2d3ds-ring", "ring4-190"} <= set(list_presets())


def test_s2d3ds_ring_geometry():
    rig = load_rig("s2d3ds-ring").sample(np.random.default_rng(0))
    assert rig.num_cameras == 4 and np.all(rig.fov_deg == 220.0)
    c = rig.centres
    for k in range(4):
        a = math.radians(90 * k)
        assert np.allclose(c[k], [0.02 * math.cos(a), 0.02 * math.sin(a), 0.0], atol=1e-12)
        R = rig.cameras[k].T_rig_cam[:3, :3]
        # optical axis (+z) points outward along the radius, image down (+y) is rig -Z (level)
        assert np.allclose(R[:, 2], [math.cos(a), math.sin(a), 0.0], atol=1e-12)
        assert np.allclose(R[:, 1], [0.0, 0.0, -1.0], atol=1e-12)
        assert poses.is_rigid(rig.cameras[k].T_rig_cam)
    adjacent = np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)
    assert np.allclose(adjacent, 0.02 * math.sqrt(2), atol=1e-12)   # 20·sqrt(2) mm
    # relative rotation between neighbours is 90 degrees about the rig's vertical
    R0, R1 = rig.cameras[0].T_rig_cam[:3, :3], rig.cameras[1].T_rig_cam[:3, :3]
    assert math.degrees(poses.rotation_angle(R0.T @ R1)) == pytest.approx(90.0)


def test_random_rig_distribution_and_determinism():
    sampler = load_rig("random")
    assert sampler.params["fov_deg"] == [160.0, 360.0] and sampler.params["num_cameras"] == 4
    a = sampler.sample(np.random.default_rng(5))
    b = sampler.sample(np.random.default_rng(5))
    c = sampler.sample(np.random.default_rng(6))
    assert np.array_equal(a.T_rig_cam, b.T_rig_cam) and np.array_equal(a.fov_deg, b.fov_deg)
    assert not np.array_equal(a.T_rig_cam, c.T_rig_cam)
    rng = np.random.default_rng(0)
    fovs, radii, axes = [], [], []
    for _ in range(300):
        r = sampler.sample(rng)
        assert r.num_cameras == 4
        assert all(poses.is_rigid(cam.T_rig_cam) for cam in r.cameras)
        fovs += list(r.fov_deg)
        radii += list(np.linalg.norm(r.centres, axis=1))
        axes += [cam.T_rig_cam[:3, 2] for cam in r.cameras]
    fovs, radii, axes = np.array(fovs), np.array(radii), np.array(axes)
    assert fovs.min() >= 160 and fovs.max() <= 360
    assert abs(fovs.mean() - 260) < 5 and fovs.min() < 165 and fovs.max() > 355     # uniform on [160, 360]
    assert radii.max() <= 0.1 + 1e-12 and np.median(radii) == pytest.approx(0.1 * 0.5 ** (1 / 3), rel=0.08)
    assert np.all(np.abs(axes.mean(axis=0)) < 0.1)  # orientations spread over the sphere


def test_random_rig_options():
    s = RandomRigSampler(num_cameras=6, fov_deg=(180, 200), radius=0.3, rotation="level", max_tilt_deg=0)
    r = s.sample(np.random.default_rng(1))
    assert r.num_cameras == 6 and np.all((r.fov_deg >= 180) & (r.fov_deg <= 200))
    for cam in r.cameras:   # level: image down is rig -Z
        assert np.allclose(cam.T_rig_cam[:3, 1], [0, 0, -1], atol=1e-12)
    with pytest.raises(InputError, match="fov_deg"):
        RandomRigSampler(fov_deg=(200, 100))
    with pytest.raises(InputError, match="rotation"):
        RandomRigSampler(rotation="spin")


def test_fixed_yaml_rig(tmp_path):
    r = load_rig("ring4-190").sample(np.random.default_rng(0))
    assert r.num_cameras == 4 and np.all(r.fov_deg == 190)
    assert np.allclose(r.cameras[0].T_rig_cam[:3, 3], [0.05, 0.05, 0.0])
    assert np.allclose(r.cameras[0].T_rig_cam[:3, 2], [math.sqrt(0.5), math.sqrt(0.5), 0.0])
    T = poses.se3(poses.camera_rotation(0.3, 0.1), [0.1, 0.2, 0.3])
    p = tmp_path / "mine.yaml"
    p.write_text("type: fixed\ncameras:\n"
                 f"  - {{fov_deg: 200, T_rig_cam: {poses.to_flat16(T)}}}\n"
                 "  - {fov_deg: 180, position: [0, 0, 0.1], yaw_deg: 180, pitch_deg: 10}\n")
    s = load_rig(str(p))
    assert s.name == "mine"
    rig = s.sample(np.random.default_rng(0))
    assert np.allclose(rig.cameras[0].T_rig_cam, T)
    assert np.allclose(rig.cameras[1].T_rig_cam[:3, :3], poses.camera_rotation(math.pi, math.radians(10)))


@pytest.mark.parametrize("text,match", [
    ("type: fixed\ncameras:\n  - {fov_deg: 400}\n", "fov_deg"),
    ("type: fixed\ncameras:\n  - {fov: 200}\n", "unknown camera keys"),
    ("type: random\nnum_cams: 4\n", "unknown keys"),
    ("type: teleport\n", "'type' must be one of"),
    ("type: fixed\ncameras: []\n", "non-empty"),
    ("[1, 2", "not valid YAML"),
    ("type: fixed\ncameras:\n  - {fov_deg: 200, T_rig_cam: [1, 2, 3]}\n", "T_rig_cam"),
])
def test_bad_rig_files(tmp_path, text, match):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(InputError, match=match) as e:
        load_rig(str(p))
    assert "bad.yaml" in str(e.value)


def test_unknown_rig_name_and_missing_file():
    with pytest.raises(InputError, match="unknown rig 'nope'.*random"):
        load_rig("nope")
    with pytest.raises(InputError, match="does not exist"):
        load_rig("/tmp/definitely/missing_rig.yaml")


CAMCHAIN = """cam0:
  camera_model: ds
  intrinsics: [-0.2, 0.59, 350.0, 350.0, 640.0, 512.0]
  distortion_model: none
  distortion_coeffs: []
  resolution: [1280, 1024]
cam1:
  T_cn_cnm1:
  - [0.0, 0.0, -1.0, 0.02]
  - [0.0, 1.0, 0.0, 0.0]
  - [1.0, 0.0, 0.0, -0.02]
  - [0.0, 0.0, 0.0, 1.0]
  camera_model: ds
  intrinsics: [-0.2, 0.59, 350.0, 350.0, 640.0, 512.0]
  distortion_model: none
  distortion_coeffs: []
  resolution: [1280, 1024]
"""


def test_kalibr_camchain_rig(tmp_path):
    from omnibench.geometry.kalibr import load_camchain

    p = tmp_path / "camchain.yaml"
    p.write_text(CAMCHAIN)
    chain = load_camchain(p)
    rig = load_rig(str(p)).sample(np.random.default_rng(0))
    assert rig.num_cameras == 2
    T0 = poses.se3(poses.camera_rotation(0.0))
    T_cn = np.array([[0, 0, -1, 0.02], [0, 1, 0, 0], [1, 0, 0, -0.02], [0, 0, 0, 1]], float)
    assert np.allclose(rig.cameras[0].T_rig_cam, T0)
    assert np.allclose(rig.cameras[1].T_rig_cam, T0 @ np.linalg.inv(T_cn))
    for cam, cal in zip(rig.cameras, chain.cameras):
        assert 0 < cam.fov_deg <= min(360.0, cal.model.max_fov_deg) + 1e-9
        assert cam.fov_deg > 180  # a DS fisheye of this size sees beyond a hemisphere
    # the same camchain referenced from a rig YAML, with an explicit FOV and mounting
    y = tmp_path / "myrig.yaml"
    y.write_text("type: kalibr\ncamchain: camchain.yaml\nfov_deg: 200\n")
    rig2 = load_rig(str(y)).sample(np.random.default_rng(0))
    assert np.all(rig2.fov_deg == 200) and np.allclose(rig2.T_rig_cam, rig.T_rig_cam)
