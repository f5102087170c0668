"""``sgbm``: OpenCV StereoSGBM on spherically rectified ring pairs — on a rendered demo-test group, on the
analytic textured box room, and through ``omnibench eval`` (a leaderboard row)."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest
from test_rectify import gt_erp_range, ring_poses, textured_erp

from omnibench.geometry import erp
from omnibench.methods.base import GroupInput
from omnibench.methods.registry import build_method


@pytest.fixture(scope="module")
def demo_dataset(tmp_path_factory):
    """One demo-test scene, two groups of the demo-test preset (its resolution and level random rig)."""
    from omnibench.generate.job import RenderJob
    from omnibench.generate.pipeline import render_dataset

    out = tmp_path_factory.mktemp("demo_test")
    render_dataset(RenderJob.from_options(out=str(out), preset="demo-test", max_scenes=1, groups_per_scene=2))
    return out


def group_input(group):
    T = group.T_ref_cam
    fm = np.stack([erp.fov_mask(group.height, v.fov_deg) for v in group.views])
    rgb = np.stack([v.rgb for v in group.views])
    return GroupInput(group.group_id, group.scene_id, np.where(fm[..., None], rgb, 0).astype(np.uint8), fm,
                      group.fov_deg, T)


def delta1(pred, gt):
    r = np.maximum(pred / gt, gt / pred)
    return float((r < 1.25).mean())


def test_sgbm_on_rendered_demo_group_beats_constant_and_random(demo_dataset):
    from omnibench.data import open_dataset

    reader = open_dataset(demo_dataset)
    group = reader[0]
    g = group_input(group)
    gt = np.stack([v.depth for v in group.views])
    out = build_method("sgbm").predict(g)
    cov = (out.depth > 0) & (gt > 0)
    assert cov.sum() > 0
    p, t = out.depth[cov], gt[cov]
    d1 = delta1(p, t)
    const = delta1(np.full_like(t, np.median(gt[gt > 0])), t)  # the best single constant, even told the GT median
    rng = np.random.default_rng(0)
    rand = delta1(rng.uniform(t.min(), t.max(), size=t.shape), t)
    # recorded in the report: coverage, delta1 of sgbm / constant / random on the covered pixels
    print(f"sgbm demo group {group.group_id}: coverage {cov.sum() / (gt > 0).sum():.3f} delta1 {d1:.3f} "
          f"constant {const:.3f} random {rand:.3f} abs_rel {np.mean(np.abs(p - t) / t):.3f}")
    assert d1 > const + 0.2
    assert d1 > rand + 0.2


def test_sgbm_on_textured_box_room_is_accurate_and_deterministic():
    H = 96
    T = ring_poses(radius=0.1)
    fm = np.stack([erp.fov_mask(H, 220)] * 4)
    rgb = textured_erp(T, H)
    g = GroupInput("room/0", "room", np.where(fm[..., None], rgb, 0).astype(np.uint8), fm, [220.0] * 4, T)
    method = build_method("sgbm")
    out = method.predict(g)
    gt = gt_erp_range(T, H)
    cov = out.depth > 0
    assert cov.mean() > 0.4
    p, t = out.depth[cov], gt[cov]
    assert delta1(p, t) > 0.9
    assert np.median(np.abs(p - t) / t) < 0.08
    again = method.predict(g)
    np.testing.assert_array_equal(again.depth, out.depth)


def test_num_disparities_follow_the_baseline():
    """The 2D-3D-S ring (adjacent cameras 20 sqrt(2) mm apart) at 320 rows, oversample 2: a point at
    0.3 m has atan(0.02828 / 0.3) = 0.0940 rad = 19.2 rectified pixels of pi/640 -> 2 px margin -> 32."""
    from omnibench.geometry.poses import rot_y, se3
    from omnibench.geometry.rectify import rectify_pair
    from omnibench.methods.sgbm import SGBMMatcher

    def cam(k):
        R = rot_y(math.pi / 2 * k)
        return se3(R, R @ np.array([0, 0, 0.02]))

    pair = rectify_pair(cam(0), cam(1), math.pi / 640, 220, 220)
    assert pair.baseline == pytest.approx(0.02 * math.sqrt(2))
    md = pair.max_disparity_px(0.3)
    assert md == pytest.approx(math.atan(0.02 * math.sqrt(2) / 0.3) / (math.pi / 640))
    assert SGBMMatcher().num_disparities(md) == 32
    assert SGBMMatcher().num_disparities(pair.max_disparity_px(0.6)) == 16


def test_omnibench_eval_sgbm_writes_a_leaderboard_row(demo_dataset, tmp_path, capsys):
    from omnibench.cli import main

    lb = tmp_path / "leaderboard.csv"
    rc = main(["eval", "--method", "sgbm", "--data", str(demo_dataset), "--out", str(tmp_path / "eval"),
               "--leaderboard", str(lb), "--limit", "1"])
    assert rc == 0
    rows = list(csv.DictReader(lb.open()))
    assert len(rows) == 1 and rows[0]["method"] == "sgbm"
    assert float(rows[0]["coverage"]) > 0
    assert 0 < float(rows[0]["delta1"]) <= 1


def test_pairs_without_shared_view_are_skipped_with_a_warning():
    from omnibench.errors import InputError
    from omnibench.geometry.poses import rot_y, se3

    H = 32
    T = np.stack([se3(np.eye(3), [0, 0, 0]), se3(rot_y(math.pi), [0.1, 0, 0])])  # back to back
    fm = np.stack([erp.fov_mask(H, 90)] * 2)
    g = GroupInput("x/0", "x", np.zeros((2, H, 2 * H, 3), np.uint8), fm, [90.0, 90.0], T)
    out = build_method("sgbm").predict(g)
    assert (out.depth == 0).all()
    assert any("share no field of view" in w for w in out.info["warnings"])
    with pytest.raises(InputError, match="rectification"):
        build_method("sgbm", rectification="cubemap")
