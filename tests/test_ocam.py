"""OCamCalib camera model: round trips, a hand-built exact model against the equidistant camera,
fits to other models, the calib_results.txt layout, resizing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnibench.errors import InputError
from omnibench.geometry.cameras import CameraModel, DoubleSphere, Equidistant, KannalaBrandt, Pinhole
from omnibench.geometry.ocam import OCamCalib, fit_ocam


def random_rays(n, max_angle_deg, seed=0):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ang = np.degrees(np.arccos(np.clip(d[:, 2], -1, 1)))
    return d[ang <= max_angle_deg]


def test_exact_equidistant_invpol_projects_like_equidistant_camera():
    """invpol(theta) = f (theta + pi/2) is the equidistant profile rho = f * angle-to-axis exactly."""
    f, n = 180.0, 640
    eq = Equidistant(f, f, 319.5, 300.25, n, 600)
    oc = OCamCalib(pol=[-f], invpol=[f * math.pi / 2, f], xc=300.25, yc=319.5, width=n, height=600, fov_deg=220)
    assert isinstance(oc, CameraModel) and oc.max_fov_deg == 220
    rays = random_rays(4000, 109.9)
    a, va = eq.project(rays)
    b, vb = oc.project(rays)
    assert va.all() and vb.all()
    np.testing.assert_allclose(b, a, atol=1e-9)
    # beyond the FOV: invalid; the optical axis lands on the centre (column yc, row xc)
    _, v = oc.project(np.array([[0.0, 0.0, -1.0], [1.0, 0.0, -1.0]]))
    assert not v.any()
    c, v = oc.project(np.array([0.0, 0.0, 2.0]))
    assert v and np.allclose(c, [319.5, 300.25])


@pytest.mark.parametrize("camera", [
    Equidistant(230.0, 230.0, 399.5, 383.5, 800, 768),
    KannalaBrandt(230.0, 230.0, 400.2, 384.7, 800, 768, 0.02, -0.003, 0.0005, 0.0),
    DoubleSphere(300.0, 300.0, 399.5, 399.5, 800, 800, -0.2, 0.6),
])
def test_fit_matches_source_camera_and_round_trips(camera):
    fov = min(220.0, camera.max_fov_deg - 1)
    fit = fit_ocam(camera, fov_deg=fov)
    assert fit.max_reprojection_px < 0.05
    assert fit.max_ray_error_deg < 0.05  # pol (unprojection) is the harder fit for double sphere
    rays = random_rays(3000, fov / 2 - 0.01, seed=1)
    a, _ = camera.project(rays)
    b, ok = fit.model.project(rays)
    assert ok.all()
    assert np.abs(a - b).max() < 0.05
    # round trip ray -> pixel -> ray with the fitted model alone (pol and invpol agree)
    back, ok = fit.model.unproject(b)
    assert ok.all()
    assert np.degrees(np.arccos(np.clip((back * rays).sum(-1), -1, 1))).max() < 0.05


def test_round_trip_with_affine():
    base = fit_ocam(Equidistant(200.0, 200.0, 299.5, 299.5, 600, 600), fov_deg=200).model
    oc = OCamCalib(base.pol, base.invpol, base.xc + 3.2, base.yc - 1.7, 600, 600, c=1.004, d=0.002, e=-0.003,
                   fov_deg=200)
    rays = random_rays(2000, 99.0, seed=2)
    px, ok = oc.project(rays)
    assert ok.all()
    back, ok = oc.unproject(px)
    assert ok.all()
    assert np.degrees(np.arccos(np.clip((back * rays).sum(-1), -1, 1))).max() < 0.01
    # pixels -> rays -> pixels over the image circle
    grid = oc.pixel_grid()[::7, ::7].reshape(-1, 2)
    r, ok = oc.unproject(grid)
    p2, ok2 = oc.project(r[ok])
    assert ok.sum() > 1000 and ok2.all()
    np.testing.assert_allclose(p2, grid[ok], atol=0.02)


def test_file_layout_round_trip_and_hand_written_file(tmp_path):
    fit = fit_ocam(Equidistant(210.0, 210.0, 383.5, 399.5, 768, 800), fov_deg=220).model
    path = fit.write(tmp_path / "ocam1.txt")
    back = OCamCalib.read(path, fov_deg=220)
    np.testing.assert_allclose(back.pol, fit.pol, rtol=1e-13)
    np.testing.assert_allclose(back.invpol, fit.invpol, rtol=1e-13)
    assert (back.xc, back.yc, back.width, back.height) == (fit.xc, fit.yc, 768, 800)
    # the layout ocamcamera reads: comments, 'N coeffs...' lines, "row col" centre, "c d e", "height width"
    hand = ("#polynomial coefficients for the DIRECT mapping function\n\n5 -2.0e+02 0.0 1.0e-03 0 0\n\n"
            "#polynomial coefficients for the inverse mapping function\n\n2 314.159265358979 200\n\n"
            "#center: \"row\" and \"column\", starting from 0 (C convention)\n\n480.5 640.25\n\n"
            "#affine parameters \"c\", \"d\", \"e\"\n\n1.0 0.0 0.0\n\n#image size: \"height\" and \"width\"\n\n960 1280\n")
    (tmp_path / "hand.txt").write_text(hand)
    oc = OCamCalib.read(tmp_path / "hand.txt", fov_deg=200)
    assert (oc.width, oc.height) == (1280, 960)
    assert (oc.cx, oc.cy) == (640.25, 480.5)  # column = yc, row = xc
    np.testing.assert_allclose(oc.pol, [-200, 0, 1e-3, 0, 0])
    (tmp_path / "bad.txt").write_text("3 1 2\n")
    with pytest.raises(InputError, match="bad.txt"):
        OCamCalib.read(tmp_path / "bad.txt")


def test_matches_ocamcamera_package_if_installed(tmp_path):
    ocamcamera = pytest.importorskip("ocamcamera", reason="ocamcamera (matsuren/ocamcalib_undistort) not installed")
    fit = fit_ocam(KannalaBrandt(230.0, 230.0, 400.2, 384.7, 800, 768, 0.02, -0.003, 0.0005, 0.0), 220).model
    ref = ocamcamera.OcamCamera(str(fit.write(tmp_path / "o.txt")), 220)
    rays = random_rays(500, 105)
    ours, _ = fit.project(rays)
    theirs = ref.world2cam(rays.T).T
    np.testing.assert_allclose(ours, theirs, atol=1e-3)


def test_resized_scales_pixels_in_corner_convention():
    oc = fit_ocam(Equidistant(200.0, 200.0, 299.5, 299.5, 600, 600), fov_deg=200).model
    big = oc.resized(1200, 1200)
    rays = random_rays(500, 95)
    a, _ = oc.project(rays)
    b, _ = big.project(rays)
    np.testing.assert_allclose(b, (a + 0.5) * 2 - 0.5, atol=1e-6)
    # rounded sizes scale the two axes differently (1280x1024 at 0.3 -> 384x307): each axis by its own factor
    wide = oc.resized(384, 307)
    c, _ = wide.project(rays)
    np.testing.assert_allclose(c, (a + 0.5) * [384 / 600, 307 / 600] - 0.5, atol=1e-6)
    back, ok = wide.unproject(c)
    np.testing.assert_allclose(back[ok], rays[ok], atol=1e-6)


def test_fit_rejects_a_non_radially_symmetric_camera():
    with pytest.raises(InputError, match="radially symmetric"):
        fit_ocam(KannalaBrandt(230.0, 200.0, 399.5, 383.5, 800, 768), fov_deg=200)
    with pytest.raises(InputError):
        fit_ocam(Pinhole(300, 300, 320, 240, 640, 480), fov_deg=220)
