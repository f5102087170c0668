"""The evaluation harness on a real dataset on disk (written through the shard writer).

The scene is analytic: an axis-aligned box room, so every view's range GT is exact (ray-box
intersection) and the views of a group are geometrically consistent. The rig is the 4 x 220° ring;
with zero translation and 90° yaws the views' ERP grids map pixel centre to pixel centre, so fusing
the GT of all views into view 0 must reproduce view 0's GT exactly.
"""

import csv
import math
import warnings

import numpy as np
import pytest

from omnibench.errors import InputError, PredictionWarning
from omnibench.eval.harness import evaluate
from omnibench.eval.per_group import read_per_group
from omnibench.eval.runner import run_eval
from omnibench.eval.leaderboard import leaderboard_columns, read_leaderboard
from omnibench.eval.metrics import MetricConfig, compute_metrics
from omnibench.eval.protocol import EvalConfig, summarize
from omnibench.geometry.erp import ray_grid
from omnibench.geometry.poses import R_WORLD_CAM_LEVEL, rot_z, se3
from omnibench.methods.base import Method, MethodOutput
from omnibench.records import Group, View

BOX_LO = np.array([-2.0, -1.5, -1.0])
BOX_HI = np.array([3.0, 2.0, 1.5])


def box_view(T_world_cam, H, fov):
    """Range (metres) from the camera to the box room along each ERP ray (camera frame OpenCV)."""
    d = ray_grid(H).astype(np.float64) @ T_world_cam[:3, :3].T
    c = T_world_cam[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d > 0, (BOX_HI - c) / d, np.where(d < 0, (BOX_LO - c) / d, np.inf))
    rng = t.min(-1)
    hit = c + rng[..., None] * d
    chk = np.floor(hit * 2).astype(int).sum(-1) % 2
    rgb = np.stack([60 + 150 * chk, 80 + 40 * (hit[..., 2] > 0), 120 + 100 * (hit[..., 0] > 0)], -1)
    return View(rgb=rgb.astype(np.uint8), depth=rng.astype(np.float32), valid=np.ones(rng.shape, bool),
                fov_deg=fov, T_world_cam=T_world_cam)


def make_group(scene, idx, H=16, radius=0.0, offset=(0.0, 0.0, 0.0), split="test", fov=220.0, yaw0=0.0):
    """A 4-camera ring group: camera k yawed by 90°·k about world +Z, ``radius`` metres outward."""
    views = []
    for k in range(4):
        R = rot_z(yaw0 + math.pi / 2 * k) @ R_WORLD_CAM_LEVEL
        t = np.asarray(offset, float) + radius * (R @ np.array([0.0, 0.0, 1.0]))
        views.append(box_view(se3(R, t), H, fov))
    return Group(group_id=f"{scene}/{idx}", dataset="box", scene_id=scene, split=split, views=views)


def write_dataset(root, groups):
    """Write ``groups`` as an omnibench dataset folder (one shard) with the shard writer."""
    from omnibench.data.manifest import FORMAT_NAME, SHARDS_DIR, save_manifest
    from omnibench.data.schema import group_to_row, rows_to_table
    from omnibench.data.writer import atomic_write_bytes, sha256_bytes, table_to_parquet_bytes

    (root / SHARDS_DIR).mkdir(parents=True, exist_ok=True)
    name = "shard-00000.parquet"
    data = table_to_parquet_bytes(rows_to_table([group_to_row(g) for g in groups]), "test", name)
    atomic_write_bytes(root / SHARDS_DIR / name, data)
    save_manifest(root, {"format": FORMAT_NAME, "name": "box", "config_sha256": "test",
                         "shards": {name: {"sha256": sha256_bytes(data), "rows": len(groups)}}})
    return root


def standard_groups():
    return [make_group("a", 0), make_group("a", 1, offset=(0.5, 0.2, 0.0), yaw0=0.3),
            make_group("b", 0, offset=(-0.4, 0.6, 0.3)), make_group("c", 0, split="train", offset=(1, 0, 0))]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("ds"), standard_groups())


class GTOracle(Method):
    """Returns each view's ground truth (looked up by group id), times ``scale``, with optional holes —
    the prediction a perfect network would make. Test-only: real methods never see the GT."""

    name = "oracle"

    def __init__(self, reader, scale=1.0, hole=None, nan_rows=0, fail_after=None):
        self.reader, self.scale, self.hole, self.nan_rows, self.fail_after = reader, scale, hole, nan_rows, fail_after
        self.calls = 0

    def predict(self, gi):
        self.calls += 1
        if self.fail_after is not None and self.calls > self.fail_after:
            raise KeyboardInterrupt  # an interrupted run
        g = self.reader.get(gi.group_id)
        d = np.stack([v.depth for v in g.views]).astype(np.float32) * self.scale
        if self.hole is not None:
            d[:, self.hole] = 0
        if self.nan_rows:
            d[:, :self.nan_rows] = np.nan
            d[:, -1, 0] = -3.0
        return MethodOutput(depth=d, confidence=np.ones_like(d))

    def describe(self):
        return {"variant": f"x{self.scale}", "checkpoint_sha256": "", "notes": ""}


def reader_of(path):
    from omnibench.data import open_dataset

    return open_dataset(path)


def gt_stack(group):
    return np.stack([v.depth for v in group.views])


def test_fused_gt_scores_perfect_on_covered_pixels(dataset, tmp_path):
    r = reader_of(dataset)
    res, rows = run_eval(None, dataset, tmp_path / "out", EvalConfig(), {}, leaderboard=tmp_path / "lb.csv",
                         methods={"oracle": GTOracle(r)})
    s = res.summaries["oracle"]
    assert s["abs_rel"] < 1e-6 and s["rmse"] < 1e-5 and s["delta1"] == 1.0
    assert s["coverage"] == 1.0  # 4 x 220° cover view 0's sphere
    assert s["n_groups"] == 4 and s["n_scenes"] == 3
    per = read_per_group(res.per_group_csv)
    assert {p["view"] for p in per} == {"fused"} and len(per) == 4


def test_fused_gt_with_baseline_is_close(tmp_path):
    # the 2D-3D-S ring: 20 mm radius -> parallax; reprojection is then approximate (splat quantisation)
    ds = write_dataset(tmp_path / "ds", [make_group("r", 0, H=32, radius=0.02)])
    res, _ = run_eval(None, ds, tmp_path / "out", EvalConfig(), {}, methods={"oracle": GTOracle(reader_of(ds))})
    s = res.summaries["oracle"]
    assert s["delta1"] > 0.99 and s["abs_rel"] < 0.01 and s["coverage"] > 0.95


def test_per_view_mode_and_fusion_none(dataset, tmp_path):
    r = reader_of(dataset)
    res, rows = run_eval(None, dataset, tmp_path / "o1", EvalConfig(mode="per-view"), {},
                         methods={"oracle": GTOracle(r, scale=1.1)})
    per = read_per_group(res.per_group_csv)
    assert sorted({p["view"] for p in per}) == ["0", "1", "2", "3"] and len(per) == 16
    assert all(p["abs_rel"] == pytest.approx(0.1, rel=1e-4) for p in per)
    assert rows[0]["mode"] == "per-view" and rows[0]["fusion"] == "none"
    # fusion none = the paper's "No-fusion (per-frame)": the same rows as per-view mode
    res2, rows2 = run_eval(None, dataset, tmp_path / "o2", EvalConfig(fusion="none"), {},
                           methods={"oracle": GTOracle(r, scale=1.1)})
    def timeless(rows):
        return [{k: v for k, v in x.items() if k != "runtime_s"} for x in rows]

    assert timeless(read_per_group(res2.per_group_csv)) == timeless(per)
    assert all(p["runtime_s"] >= 0 and p["scale"] == "metric" for p in per)
    assert rows2[0]["mode"] == "per-view" and rows2[0]["fusion"] == "none"


def test_common_mask_changes_scores_only_through_the_mask(dataset, tmp_path):
    r = reader_of(dataset)
    H = r[0].height
    hole = np.zeros((H, 2 * H), bool)
    hole[: H // 2, : H // 2] = True  # method B predicts nothing in one corner of every view
    cfg = EvalConfig(mode="per-view", mask="common")
    methods = {"a": GTOracle(r, scale=1.2), "b": GTOracle(r, scale=0.9, hole=hole)}
    res, _ = run_eval(None, dataset, tmp_path / "common", cfg, {}, methods=methods)
    res_pm, _ = run_eval(None, dataset, tmp_path / "pm", EvalConfig(mode="per-view"), {},
                         methods={"a": GTOracle(r, scale=1.2), "b": GTOracle(r, scale=0.9, hole=hole)})
    common = {(p["method"], p["group_id"], p["view"]): p for p in read_per_group(res.per_group_csv)}
    permeth = {(p["method"], p["group_id"], p["view"]): p for p in read_per_group(res_pm.per_group_csv)}
    for g in r.iter_groups():
        gt = gt_stack(g)
        for k in range(4):
            a_pred = gt[k] * np.float32(1.2)
            expect = compute_metrics(a_pred, gt[k], mask=~hole)
            got = common[("a", g.group_id, str(k))]
            for key in ("abs_rel", "rmse", "log10", "delta1", "n_pixels"):
                assert got[key] == pytest.approx(expect[key], rel=1e-9)
            assert got["n_pixels"] < permeth[("a", g.group_id, str(k))]["n_pixels"]
            assert got["coverage"] == 1.0  # coverage stays the method's own
            b_common, b_own = (dict(d[("b", g.group_id, str(k))]) for d in (common, permeth))
            assert b_common.pop("runtime_s") >= 0 and b_own.pop("runtime_s") >= 0
            assert b_common == b_own


def test_resume_does_not_double_count(dataset, tmp_path):
    r = reader_of(dataset)
    fresh, _ = run_eval(None, dataset, tmp_path / "fresh", EvalConfig(), {}, methods={"m": GTOracle(r, 1.3)})
    out = tmp_path / "resumed"
    with pytest.raises(KeyboardInterrupt):
        run_eval(None, dataset, out, EvalConfig(), {}, methods={"m": GTOracle(r, 1.3, fail_after=2)})
    assert len(read_per_group(out / "per_group.csv")) == 2
    again = GTOracle(r, 1.3)
    res, _ = run_eval(None, dataset, out, EvalConfig(), {}, methods={"m": again})
    assert again.calls == 2 and res.n_groups_computed == 2 and res.n_groups_reused == 2
    rows = read_per_group(res.per_group_csv)
    assert len(rows) == 4 and len({(x["group_id"], x["view"]) for x in rows}) == 4
    assert res.summaries == fresh.summaries
    # a third run computes nothing and gives the same summary
    third = GTOracle(r, 1.3)
    res3, _ = run_eval(None, dataset, out, EvalConfig(), {}, methods={"m": third})
    assert third.calls == 0 and res3.summaries == fresh.summaries
    # a cut last line (interrupted write) is dropped and recomputed
    text = (out / "per_group.csv").read_text().rstrip("\n")
    (out / "per_group.csv").write_text(text[: text.rfind(",")] + "\n")
    res4, _ = run_eval(None, dataset, out, EvalConfig(), {}, methods={"m": GTOracle(r, 1.3)})
    assert res4.n_groups_computed == 1 and res4.summaries == fresh.summaries


def test_resume_refuses_another_protocol(dataset, tmp_path):
    r = reader_of(dataset)
    run_eval(None, dataset, tmp_path / "o", EvalConfig(), {}, methods={"m": GTOracle(r)})
    with pytest.raises(InputError, match=r"another protocol \(--max-range: unset on disk, 3.0 requested\)"):
        run_eval(None, dataset, tmp_path / "o", EvalConfig(metrics=MetricConfig(max_depth=3.0)), {},
                 methods={"m": GTOracle(r)})
    # every differing setting is named with both values; settings that only select rows are not
    with pytest.raises(InputError) as e:
        run_eval(None, dataset, tmp_path / "o", EvalConfig(mask="common", fusion="nearest", limit=1), {},
                 methods={"m": GTOracle(r)})
    msg = str(e.value)
    assert "--mask: per-method on disk, common requested" in msg
    assert "--fusion: mean on disk, nearest requested" in msg and "limit" not in msg and "--force" in msg
    with pytest.raises(InputError, match="other settings"):
        run_eval(None, dataset, tmp_path / "o", EvalConfig(), {}, methods={"m": GTOracle(r, scale=2.0)})


def test_split_limit_and_averaging(dataset, tmp_path):
    r = reader_of(dataset)
    res, rows = run_eval(None, dataset, tmp_path / "o", EvalConfig(split="test", align="none"), {},
                         methods={"m": GTOracle(r, 1.5)})
    assert res.n_groups_selected == 3 and rows[0]["split"] == "test"
    res_l, _ = run_eval(None, dataset, tmp_path / "o", EvalConfig(split="test", limit=1), {},
                        methods={"m": GTOracle(r, 1.5)})
    assert res_l.n_groups_selected == 1 and res_l.summaries["m"]["n_groups"] == 1
    # scene vs group averaging from hand-made rows: scene a has two groups, b one
    rows_h = [{"method": "m", "group_id": "a/0", "scene_id": "a", "view": "fused", "abs_rel": 0.1},
              {"method": "m", "group_id": "a/1", "scene_id": "a", "view": "fused", "abs_rel": 0.3},
              {"method": "m", "group_id": "b/0", "scene_id": "b", "view": "fused", "abs_rel": 0.5}]
    for x in rows_h:
        x.update(rmse=1.0, log10=0.0, delta1=1.0, delta2=1.0, delta3=1.0, coverage=1.0, n_pixels=10)
    assert summarize(rows_h, "scene")["abs_rel"] == pytest.approx((0.2 + 0.5) / 2)
    assert summarize(rows_h, "group")["abs_rel"] == pytest.approx(0.3)
    with pytest.raises(InputError, match="split"):
        run_eval(None, dataset, tmp_path / "o3", EvalConfig(split="val"), {}, methods={"m": GTOracle(r)})


def test_median_alignment(dataset, tmp_path):
    r = reader_of(dataset)
    res, rows = run_eval(None, dataset, tmp_path / "o", EvalConfig(align="median"), {},
                         methods={"m": GTOracle(r, 3.0)})
    assert res.summaries["m"]["abs_rel"] < 1e-5 and rows[0]["alignment"] == "median"


def test_nan_and_negative_outputs_are_not_predicted_with_warning(dataset, tmp_path):
    r = reader_of(dataset)
    with pytest.warns(PredictionWarning, match="treated as not predicted"):
        res, _ = run_eval(None, dataset, tmp_path / "o", EvalConfig(mode="per-view"), {},
                          methods={"m": GTOracle(r, nan_rows=2)})
    H = r[0].height
    expected_cov = 1 - (2 * 2 * H + 1) / (H * 2 * H)
    assert res.summaries["m"]["coverage"] == pytest.approx(expected_cov)
    assert res.summaries["m"]["abs_rel"] < 1e-6
    assert res.warnings and "NaN" in res.warnings[0]


def test_leaderboard_rows_have_every_column_and_rerun_replaces(dataset, tmp_path):
    r = reader_of(dataset)
    lb = tmp_path / "lb.csv"
    for _ in range(2):
        run_eval(None, dataset, tmp_path / "o", EvalConfig(), {}, leaderboard=lb, methods={"m": GTOracle(r, 1.5)})
    rows = read_leaderboard(lb)
    assert len(rows) == 1
    with open(lb) as f:
        header = next(csv.reader(f))
    assert tuple(header) == leaderboard_columns()
    row = rows[0]
    for col in ("method", "variant", "checkpoint_sha256", "dataset", "split", "manifest_sha256", "mode", "fusion",
                "mask", "alignment", "averaging", "range_cap", "n_groups", "abs_rel", "rmse", "log10", "delta1",
                "delta2", "delta3", "coverage", "omnibench_version", "git_commit", "date"):
        assert col in row
    assert row["variant"] == "x1.5" and row["manifest_sha256"] == r.content_sha256
    assert row["mode"] == "fused" and row["fusion"] == "mean" and row["range_cap"] == "none"
    assert float(row["abs_rel"]) == pytest.approx(0.5, rel=1e-5) and row["source"] == "measured"
    # another setting is another row
    run_eval(None, dataset, tmp_path / "o2", EvalConfig(average="group"), {}, leaderboard=lb,
             methods={"m": GTOracle(r, 1.5)})
    assert len(read_leaderboard(lb)) == 2


def test_cli_eval_with_predictions(dataset, tmp_path):
    from omnibench.cli import main

    r = reader_of(dataset)
    pred = tmp_path / "pred"
    from omnibench.methods.predictions import save_method_output

    for g in r.iter_groups():
        save_method_output(pred, g.group_id, MethodOutput(depth=gt_stack(g) * np.float32(1.1)))
    lb = tmp_path / "lb.csv"
    rc = main(["eval", "--method", "predictions", "--pred-dir", str(pred), "--data", str(dataset), "--out",
               str(tmp_path / "out"), "--leaderboard", str(lb), "--split", "test", "--figures", "1"])
    assert rc == 0
    row = read_leaderboard(lb)[0]
    assert row["method"] == "predictions" and row["n_groups"] == "3"
    assert float(row["abs_rel"]) == pytest.approx(0.1, rel=1e-4)
    assert (tmp_path / "out" / "figures" / "a__0.png").exists()
    # bad input: a clear one-line error and exit 2, not a traceback
    assert main(["eval", "--method", "fastvidar", "--data", str(dataset), "--out", str(tmp_path / "o2")]) == 2
    assert main(["eval", "--method", "nosuch", "--data", str(dataset), "--out", str(tmp_path / "o3")]) == 2


def test_evaluate_takes_any_iterable_of_groups(tmp_path):
    groups = [make_group("x", 0), make_group("x", 1, offset=(0.2, 0, 0))]

    class Const(Method):
        name = "const"  # not registered: the class states what a registry entry would declare
        fuses_itself = True

        def predict(self, gi):
            return MethodOutput(fused_depth=np.full((gi.height, gi.width), 2.0, np.float32))

    res = evaluate({"const": Const()}, iter(groups), EvalConfig(), tmp_path / "o")
    gt = groups[0].views[0].depth
    assert read_per_group(res.per_group_csv)[0]["abs_rel"] == pytest.approx(
        compute_metrics(np.full_like(gt, 2.0), gt)["abs_rel"], rel=1e-9)
    with pytest.raises(InputError, match="only fused"):
        evaluate({"const": Const()}, iter(groups), EvalConfig(mode="per-view"), tmp_path / "o2")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        evaluate({"const": Const()}, iter(groups), EvalConfig(), tmp_path / "o")  # resumed, silent
