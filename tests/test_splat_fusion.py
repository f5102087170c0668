"""Splatting and ERP fusion against closed-form scenes: an axis-aligned box room whose ERP range
from any camera pose is computed analytically (independent of the renderers), plus hand-made cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from omnibench.geometry import erp, poses
from omnibench.geometry.splat import footprint_sizes, splat_to_erp
from omnibench.model.fusion import export_point_clouds, fuse_views, write_ply


pytestmark = pytest.mark.usefixtures("one_torch_thread")


LO, HI = np.array([-2.0, -3.0, -1.2]), np.array([3.0, 2.5, 1.5])


def box_range(height, T_world_cam, lo=LO, hi=HI):
    """Closed-form ERP range (metres) from a camera inside the box [lo, hi] (world frame)."""
    d = erp.ray_grid(height).astype(np.float64) @ T_world_cam[:3, :3].T
    c = T_world_cam[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d > 0, (hi - c) / d, np.where(d < 0, (lo - c) / d, np.inf))
    return t.min(-1).astype(np.float32)


def rig(views=4, seed=0, spread=0.3):
    rng = np.random.default_rng(seed)
    T = [poses.se3(poses.camera_rotation(rng.uniform(-math.pi, math.pi), rng.uniform(-0.5, 0.5),
                                         rng.uniform(-0.3, 0.3)), rng.uniform(-spread, spread, 3))
         for _ in range(views)]
    return np.stack(T)


# ---------------------------------------------------------------- splat
def test_splat_own_points_reproduce_the_range_image_numpy_and_torch():
    h = 32
    T = rig(1)[0]
    D = box_range(h, T)
    pts = erp.ray_grid(h) * D[..., None]
    # "auto" with each point's source range as reference: magnification 1 -> 1 x 1 footprints
    res = splat_to_erp(pts.reshape(-1, 3), h, reference_range=D.reshape(-1))
    assert isinstance(res.range, np.ndarray) and res.hit.all() and (res.count == 1).all()
    np.testing.assert_allclose(res.range, D, rtol=1e-5)
    rt = splat_to_erp(torch.from_numpy(pts.reshape(-1, 3)), h, footprint=1)
    assert isinstance(rt.range, torch.Tensor)
    np.testing.assert_allclose(rt.range.numpy(), D, rtol=1e-5)


def test_splat_z_buffer_keeps_the_nearest_surface_and_averages_its_values():
    h = 16
    d = erp.pixel_to_ray(np.array([10.5, 10.5, 10.5, 10.2]), np.array([5.5, 5.5, 5.5, 5.7]), h)
    pts = d * np.array([3.0, 1.0, 1.005, 9.0])[:, None]
    vals = np.array([[10.0], [1.0], [3.0], [7.0]])
    res = splat_to_erp(pts, h, values=vals, footprint=1)
    assert res.count[5, 10] == 2  # 1.0 and 1.005 are the same surface (1 % tolerance)
    assert res.range[5, 10] == pytest.approx(1.0025, rel=1e-6)
    assert res.values[5, 10, 0] == pytest.approx(2.0)
    assert res.hit.sum() == 1
    # an invalid point is ignored
    res2 = splat_to_erp(pts, h, values=vals, footprint=1, valid=np.array([True, False, False, True]))
    assert res2.range[5, 10] == pytest.approx(3.0) and res2.values[5, 10, 0] == pytest.approx(10.0)


def test_footprint_is_monotone_in_inverse_distance_and_wraps_longitude():
    r = torch.tensor([0.1, 0.2, 0.4, 0.99, 2.0, 10.0])  # ratios 10, 5, 2.5, 1.01, 0.5, 0.1
    k = footprint_sizes(r, torch.tensor(1.0))
    assert k.tolist() == [7, 5, 3, 1, 1, 1]
    assert set(footprint_sizes(torch.rand(1000) + 0.01, torch.tensor(1.0)).unique().tolist()) <= {1, 3, 5, 7}
    h = 16
    p = erp.pixel_to_ray(np.array([0.5]), np.array([8.5]), h) * 0.1  # near point at column 0
    res = splat_to_erp(p, h, reference_range=1.0)  # ratio 10 -> 7 x 7
    assert res.hit.sum() == 49
    assert res.hit[8, 2 * h - 3:].all() and res.hit[8, :4].all()  # wraps across the seam
    res = splat_to_erp(p, h, reference_range=1.0, max_footprint=3)
    assert res.hit.sum() == 9


def test_splat_layers_are_independent_z_buffers():
    h = 8
    d = erp.pixel_to_ray(np.array([3.5, 3.5]), np.array([2.5, 2.5]), h)
    pts = d * np.array([1.0, 2.0])[:, None]
    res = splat_to_erp(pts, h, footprint=1, layer=np.array([0, 1]), num_layers=2)
    assert res.range.shape == (2, h, 2 * h)
    assert res.range[0, 2, 3] == pytest.approx(1.0) and res.range[1, 2, 3] == pytest.approx(2.0)


# ---------------------------------------------------------------- fusion
def _group(h=64, views=4, fovs=(200, 180, 250, 160), seed=0):
    Tw = rig(views, seed)
    D = np.stack([box_range(h, T) for T in Tw])
    fov = np.stack([erp.fov_mask(h, f) for f in fovs[:views]])
    return Tw, poses.invert(Tw[0])[None] @ Tw, D, fov


@pytest.mark.parametrize("strategy", ["mean", "nearest", "weighted"])
def test_fusing_gt_depths_reproduces_view0_gt_where_covered(strategy):
    h = 64
    Tw, Tref, D, fov = _group(h)
    res = fuse_views(D, Tref, fov, confidence=np.ones_like(D) * 2, strategy=strategy)
    rel = np.abs(res.depth - D[0]) / D[0]
    assert res.coverage.mean() > 0.95
    assert np.median(rel[res.coverage]) < 0.01
    assert np.percentile(rel[res.coverage], 90) < 0.01  # tangent-plane splatting: planar walls exact
    # coverage = union of the reprojected FOV cones, checked against geometry: the box point seen by
    # view 0's pixel, expressed in view s's frame, lies inside view s's cone
    X = erp.ray_grid(h) * D[0][..., None]  # view-0 frame
    expect = np.zeros((h, 2 * h), bool)
    for s, f in enumerate((200, 180, 250, 160)):
        Xs = poses.transform_points(poses.invert(Tref[s]), X)
        expect |= erp.angle_to_axis(Xs) <= math.radians(f) / 2
    assert (res.coverage == expect).mean() > 0.98


def test_surface_aware_splatting_removes_the_sub_pixel_range_error():
    h = 64
    _, Tref, D, fov = _group(h)
    plain = fuse_views(D, Tref, fov, surface_aware=False)
    aware = fuse_views(D, Tref, fov)
    err = [np.median((np.abs(r.depth - D[0]) / D[0])[r.coverage & (fov[1] | fov[2] | fov[3])]) for r in (plain, aware)]
    assert err[1] < 1e-4 < err[0]


def test_fusing_a_rendered_group_reproduces_view0_gt():
    """A group rendered by the real pipeline (procedural demo scene, random rig, Mitsuba)."""
    try:
        from omnibench.render import make_renderer
        from omnibench.render.base import RenderConfig
        from omnibench.rigs import load_rig, sample_group_poses
        from omnibench.rigs.raycast import caster_for_renderer
        from omnibench.scenes.spec import parse_scene_spec

        scene = parse_scene_spec("demo:test")[0].load()
        renderer = make_renderer("mitsuba", scene)
        gp = sample_group_poses(scene, load_rig("random"), seed=3, caster=caster_for_renderer(renderer))
        views = renderer.render(list(gp.T_world_cam), RenderConfig(height=48), seed=3)
    except ImportError as e:  # DependencyError is an ImportError
        pytest.skip(f"render stack unavailable: {e}")
    h = 48
    D = np.stack([v.depth for v in views])
    Tref = poses.invert(gp.T_world_cam[0])[None] @ gp.T_world_cam
    fov = np.stack([erp.fov_mask(h, f) for f in gp.fov_deg])
    res = fuse_views(D, Tref, fov)
    ok = res.coverage & (D[0] > 0)
    rel = np.abs(res.depth - D[0])[ok] / D[0][ok]
    assert ok.mean() > 0.8 and len(views) == 4
    assert np.median(rel) < 0.01
    assert np.mean(rel < 0.05) > 0.9  # the rest: depth edges and occlusions at 3.75 deg pixels


def test_fusion_of_torch_inputs_matches_numpy():
    Tw, Tref, D, fov = _group(32, views=2)
    a = fuse_views(D, Tref, fov)
    b = fuse_views(torch.from_numpy(D), torch.from_numpy(Tref), torch.from_numpy(fov))
    np.testing.assert_allclose(b.depth.numpy(), a.depth, rtol=1e-6)


def test_single_view_fused_is_itself():
    h = 32
    _, Tref, D, fov = _group(h, views=1)
    res = fuse_views(D, Tref, fov)
    assert (res.coverage == fov[0]).all()
    np.testing.assert_allclose(res.depth[fov[0]], D[0][fov[0]], rtol=1e-6)
    assert (res.depth[~fov[0]] == 0).all()
    res = fuse_views(D, Tref, fov, uncovered="all")
    np.testing.assert_allclose(res.depth, D[0], rtol=1e-6)


def test_strategies_differ_as_specified_on_a_hand_made_two_view_case():
    """Two co-located cameras (identity poses): view 0 sees 2 m everywhere with confidence 1;
    view 1 sees 4 m with confidence 3 but only within a 180 deg FOV; view 0's FOV is 200 deg."""
    h = 32
    D = np.stack([np.full((h, 2 * h), 2.0, np.float32), np.full((h, 2 * h), 4.0, np.float32)])
    C = np.stack([np.ones((h, 2 * h), np.float32), np.full((h, 2 * h), 3.0, np.float32)])
    fov = np.stack([erp.fov_mask(h, 200), erp.fov_mask(h, 180)])
    T = np.stack([np.eye(4), np.eye(4)])
    rgb = np.stack([np.zeros((h, 2 * h, 3), np.float32), np.ones((h, 2 * h, 3), np.float32)])
    both, only0 = fov[0] & fov[1], fov[0] & ~fov[1]
    mean = fuse_views(D, T, fov, confidence=C, rgb=rgb, strategy="mean", fill_holes=False)
    near = fuse_views(D, T, fov, confidence=C, rgb=rgb, strategy="nearest", fill_holes=False)
    wtd = fuse_views(D, T, fov, confidence=C, rgb=rgb, strategy="weighted", fill_holes=False)
    np.testing.assert_allclose(mean.depth[both], 3.0)
    np.testing.assert_allclose(near.depth[both], 2.0)
    np.testing.assert_allclose(wtd.depth[both], (2 * 1 + 4 * 3) / 4.0)
    for r in (mean, near, wtd):  # where only view 0's FOV reaches, only view 0 counts
        np.testing.assert_allclose(r.depth[only0], 2.0)
        assert not r.coverage[~(fov[0] | fov[1])].any()
    np.testing.assert_allclose(mean.confidence[both], 2.0)
    np.testing.assert_allclose(near.confidence[both], 1.0)
    np.testing.assert_allclose(wtd.confidence[both], (1 + 9) / 4.0)
    np.testing.assert_allclose(mean.rgb[both], 0.5)
    np.testing.assert_allclose(near.rgb[both], 0.0)


def test_hole_filling_closes_magnification_holes():
    """View 1 sits 2 m from view 0, so the walls near view 0 are magnified up to ~2x in view 0's ERP;
    the distance-aware footprint + light filling leave (almost) no pinholes. With such a baseline at
    H = 64 (3 deg pixels) nearest-sample splatting errs by a fraction of a pixel's range slope."""
    h = 64
    T0 = poses.se3(t=[0.5, 0, 0])
    T1 = poses.se3(t=[-1.5, 0, 0])
    D = np.stack([box_range(h, T0), box_range(h, T1)])
    Tref = poses.invert(T0)[None] @ np.stack([T0, T1])
    fov = np.stack([np.zeros((h, 2 * h), bool), np.ones((h, 2 * h), bool)])  # only view 1 counts
    res = fuse_views(D, Tref, fov)
    rel = np.abs(res.depth - D[0]) / D[0]
    assert res.coverage[4:-4].mean() > 0.98
    assert np.median(rel[res.coverage]) < 0.02
    bare = fuse_views(D, Tref, fov, footprint=1, fill_holes=False)
    assert bare.coverage[4:-4].mean() < 0.9  # what the footprint and filling repair


def test_ply_export(tmp_path):
    h = 16
    _, Tref, D, fov = _group(h, views=2)
    rgb = np.random.default_rng(0).integers(0, 255, (2, h, 2 * h, 3), dtype=np.uint8)
    files = export_point_clouds(tmp_path, D, Tref, fov, rgb=rgb)
    assert [f.name for f in files] == ["view_0.ply", "view_1.ply", "fused.ply"]
    data = files[0].read_bytes()
    head, body = data.split(b"end_header\n", 1)
    n = int([l for l in head.decode().splitlines() if l.startswith("element vertex")][0].split()[-1])
    assert n == fov[0].sum() and len(body) == n * 15
    arr = np.frombuffer(body, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
    np.testing.assert_allclose(np.linalg.norm(np.stack([arr["x"], arr["y"], arr["z"]], -1), axis=-1),
                               D[0][fov[0]], rtol=1e-5)
    assert (arr["r"] == rgb[0][fov[0]][:, 0]).all()
    p = write_ply(tmp_path / "x.ply", np.zeros((3, 3)))
    assert b"element vertex 3" in p.read_bytes()


# ------------------------------------------------------------------ the paper's splatting rule (--splat paper)

def test_paper_footprint_is_k_from_distance_only_monotone_in_inverse_distance():
    from omnibench.geometry.splat import PAPER_HEIGHT, PAPER_RANGES_M, paper_footprint_sizes

    d = torch.linspace(0.01, 20.0, 4001, dtype=torch.float64)
    k = paper_footprint_sizes(d, PAPER_HEIGHT)
    assert set(k.tolist()) == {1, 3, 5, 7}
    assert bool((k[1:] <= k[:-1]).all())  # farther -> never larger: monotone in 1/d
    near, mid, far = PAPER_RANGES_M
    at = lambda x, h=PAPER_HEIGHT: int(paper_footprint_sizes(torch.tensor([x], dtype=torch.float64), h))  # noqa: E731
    assert (at(near * 0.99), at(near * 1.01), at(mid * 1.01), at(far * 1.01)) == (7, 5, 3, 1)
    # the thresholds are in pixels of the 320-row ERP: at 64 rows they move 5x closer
    assert at(far * 0.99, 64) == 1 and at(far * 0.99 / 5, 64) == 3
    assert int(paper_footprint_sizes(torch.tensor([0.01]), PAPER_HEIGHT, max_footprint=3)) == 3
    with pytest.raises(Exception, match="increasing"):
        paper_footprint_sizes(d, 320, ranges_m=(1.0, 0.5, 2.0))


def test_paper_splat_is_a_k_by_k_window_with_amin_depth_and_sum_count_values():
    h = 320
    w = 2 * h
    # one point straight ahead at 0.1 m: k = 7 -> a 7 x 7 window of that range
    res = splat_to_erp(np.array([[0.0, 0.0, 0.1]]), h, rule="paper")
    assert int(res.hit.sum()) == 49 and np.allclose(res.range[res.hit], 0.1)
    rows, cols = np.nonzero(res.hit)
    assert rows.max() - rows.min() == 6 and cols.max() - cols.min() == 6
    # two points on one pixel within the z tolerance: depth = the nearest (amin), colour = plain mean;
    # a farther point on the same pixel (occluded) adds nothing
    d = erp.ray_grid(h)[h // 2, w // 2 + 3]
    pts = np.stack([d * 5.0, d * 5.08, d * 9.0])
    vals = np.array([[0.0], [1.0], [7.0]])
    res = splat_to_erp(pts, h, values=vals, rule="paper", footprint=1, rel_tolerance=0.01)
    v, u = h // 2, w // 2 + 3
    assert res.hit.sum() == 1 and res.count[v, u] == 1
    assert res.range[v, u] == pytest.approx(5.0, rel=1e-6) and res.values[v, u, 0] == pytest.approx(0.0)
    res = splat_to_erp(pts, h, values=vals, rule="paper", footprint=1, rel_tolerance=0.05)
    assert res.count[v, u] == 2 and res.range[v, u] == pytest.approx(5.0, rel=1e-6)
    assert res.values[v, u, 0] == pytest.approx(0.5)  # sum / count, no offset weighting
    # the footprint rule's weighted mean range differs from the bare minimum
    foot = splat_to_erp(pts, h, values=vals, footprint=1, rel_tolerance=0.05)
    assert foot.range[v, u] == pytest.approx(5.04, rel=1e-4)


def test_paper_rule_rejects_normals_and_unknown_rules():
    pts = np.array([[0.0, 0.0, 1.0]])
    with pytest.raises(Exception, match="normals"):
        splat_to_erp(pts, 16, rule="paper", normals=np.array([[0.0, 0.0, -1.0]]))
    with pytest.raises(Exception, match="rule"):
        splat_to_erp(pts, 16, rule="gaussian")
    with pytest.raises(Exception, match="splat"):
        fuse_views(np.ones((1, 8, 16)), np.eye(4)[None], np.ones((1, 8, 16), bool), splat="gaussian")


@pytest.mark.parametrize("strategy", ["mean", "nearest"])
def test_paper_splat_fusion_of_gt_reproduces_view0_gt(strategy):
    h = 64
    Tw, Tref, D, fov = _group(h)
    res = fuse_views(D, Tref, fov, strategy=strategy, splat="paper")
    rel = np.abs(res.depth - D[0]) / D[0]
    assert res.coverage.mean() > 0.95
    assert np.median(rel[res.coverage]) < 0.02
    # the footprint rule (tangent-plane ranges) is the more exact of the two on planar walls
    foot = fuse_views(D, Tref, fov, strategy=strategy)
    both = res.coverage & foot.coverage
    assert np.mean(np.abs(foot.depth - D[0])[both] / D[0][both]) < np.mean(rel[both])
