"""Bring-your-own predictions: the save → re-score round trip and the documented bad-input treatment."""

import numpy as np
import pytest
from test_eval_harness import GTOracle, make_group, reader_of, write_dataset

from omnibench.errors import InputError
from omnibench.errors import PredictionWarning
from omnibench.eval.per_group import read_per_group
from omnibench.eval.runner import run_eval
from omnibench.eval.protocol import EvalConfig
from omnibench.methods.predictions import read_depth_exr, view_path, write_depth_exr


class NoisyOracle(GTOracle):
    """GT with multiplicative noise, holes and a confidence map (float32 values that must survive EXR)."""

    def predict(self, gi):
        out = super().predict(gi)
        rng = np.random.default_rng(abs(hash(gi.group_id)) % 2**32)
        out.depth = (out.depth * rng.uniform(0.8, 1.25, out.depth.shape)).astype(np.float32)
        out.depth[:, :2, :5] = 0
        out.confidence = rng.uniform(0.1, 1.0, out.depth.shape).astype(np.float32)
        return out


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("ds"), [make_group("a", 0, radius=0.02),
                                                         make_group("b", 3, offset=(0.3, 0.1, 0), radius=0.02)])


@pytest.mark.parametrize("cfg", [EvalConfig(), EvalConfig(fusion="weighted"), EvalConfig(mode="per-view")],
                         ids=["fused-mean", "fused-weighted", "per-view"])
def test_round_trip_gives_identical_rows(dataset, tmp_path, cfg):
    r = reader_of(dataset)
    pred = tmp_path / "pred"
    res, _ = run_eval(None, dataset, tmp_path / "o1", cfg, {}, methods={"noisy": NoisyOracle(r)},
                      save_predictions=pred)
    assert view_path(pred, "a/0", 3).exists() and (pred / "a/0" / "view0_confidence.exr").exists()
    res2, _ = run_eval(["predictions"], dataset, tmp_path / "o2", cfg, {"pred_dir": str(pred)})
    strip = lambda rows: [{k: v for k, v in x.items() if k not in ("method", "runtime_s")} for x in rows]  # noqa: E731
    assert strip(read_per_group(res.per_group_csv)) == strip(read_per_group(res2.per_group_csv))
    assert res.summaries["noisy"] == res2.summaries["predictions"]


def test_exr_float32_round_trip_is_exact(tmp_path):
    a = np.random.default_rng(0).uniform(0, 80, (8, 16)).astype(np.float32)
    write_depth_exr(tmp_path / "x.exr", a)
    assert np.array_equal(read_depth_exr(tmp_path / "x.exr"), a)


def _write_gt_predictions(root, reader, mutate=None):
    for g in reader.iter_groups():
        for k, v in enumerate(g.views):
            d = v.depth.copy()
            if mutate:
                d = mutate(g.group_id, k, d)
            if d is not None:
                write_depth_exr(view_path(root, g.group_id, k), d)


def test_missing_file_is_a_clear_error(dataset, tmp_path):
    r = reader_of(dataset)
    pred = tmp_path / "p"
    _write_gt_predictions(pred, r, lambda gid, k, d: None if (gid == "b/3" and k == 2) else d)
    with pytest.raises(InputError, match=r"prediction file missing: .*b/3/view2\.exr"):
        run_eval(["predictions"], dataset, tmp_path / "o", EvalConfig(), {"pred_dir": str(pred)})
    with pytest.raises(InputError, match="not a directory"):
        run_eval(["predictions"], dataset, tmp_path / "o", EvalConfig(), {"pred_dir": str(tmp_path / "none")})


def test_wrong_size_is_a_clear_error(dataset, tmp_path):
    r = reader_of(dataset)
    pred = tmp_path / "p"
    _write_gt_predictions(pred, r, lambda gid, k, d: d[:, :-2] if k == 1 else d)
    with pytest.raises(InputError, match=r"view1\.exr: prediction is 16x30 .* 16x32"):
        run_eval(["predictions"], dataset, tmp_path / "o", EvalConfig(), {"pred_dir": str(pred)})


def test_nan_and_negative_are_not_predicted_with_a_warning(dataset, tmp_path):
    r = reader_of(dataset)
    pred = tmp_path / "p"

    def spoil(gid, k, d):
        d[0, :4] = np.nan
        d[1, :2] = -1.0
        return d

    _write_gt_predictions(pred, r, spoil)
    with pytest.warns(PredictionWarning) as rec:
        res, _ = run_eval(["predictions"], dataset, tmp_path / "o", EvalConfig(mode="per-view"), {"pred_dir": str(pred)})
    msgs = [str(w.message) for w in rec if issubclass(w.category, PredictionWarning)]
    assert len(msgs) == 8 and all("4 NaN/inf and 2 negative values treated as not predicted" in m for m in msgs)
    assert any(m.endswith("a/0/view0.exr: 4 NaN/inf and 2 negative values treated as not predicted") or
               "a/0/view0.exr:" in m for m in msgs)
    H = r[0].height
    s = res.summaries["predictions"]
    assert s["coverage"] == pytest.approx(1 - 6 / (H * 2 * H))  # counted in coverage
    assert s["abs_rel"] == 0.0  # the rest is the GT itself
    assert len(res.warnings) == 8  # one per file, none silent


def test_fused_only_predictions(dataset, tmp_path):
    r = reader_of(dataset)
    pred = tmp_path / "p"
    for g in r.iter_groups():
        write_depth_exr(pred / g.group_id / "fused.exr", g.views[0].depth * np.float32(1.2))
    res, _ = run_eval(["predictions"], dataset, tmp_path / "o", EvalConfig(), {"pred_dir": str(pred)})
    assert res.summaries["predictions"]["abs_rel"] == pytest.approx(0.2, rel=1e-5)
    with pytest.raises(InputError, match="only fused"):
        run_eval(["predictions"], dataset, tmp_path / "o2", EvalConfig(mode="per-view"), {"pred_dir": str(pred)})


def test_fastvidar_round_trip_through_predictions(dataset, tmp_path):
    """The real FastViDAR adapter (random tiny weights) → saved predictions → identical rows."""
    import torch

    from omnibench.model import build_model
    from omnibench.model.checkpoint import save_checkpoint

    torch.manual_seed(1)
    ckpt = save_checkpoint(tmp_path / "run" / "last.safetensors", build_model("tiny", "aha"))
    pred = tmp_path / "pred"
    res, rows = run_eval(["fastvidar"], dataset, tmp_path / "o1", EvalConfig(), {"checkpoint": str(ckpt.parent)},
                         save_predictions=pred)
    assert rows[0]["variant"] == "aha" and len(rows[0]["checkpoint_sha256"]) == 64
    res2, _ = run_eval(["predictions"], dataset, tmp_path / "o2", EvalConfig(), {"pred_dir": str(pred)})
    strip = lambda rs: [{k: v for k, v in x.items() if k not in ("method", "runtime_s")} for x in rs]  # noqa: E731
    assert strip(read_per_group(res.per_group_csv)) == strip(read_per_group(res2.per_group_csv))
