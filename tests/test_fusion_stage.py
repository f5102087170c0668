"""Fusion has one stage, the harness's, driven by ``EvalConfig`` (docs/design.md §6-§7).

The real FastViDAR adapter (random tiny weights) returns per-view range and confidence; ``omnibench
eval`` fuses them. Its rows are checked against the network called directly and its outputs fused by
``omnibench.model.fusion.fuse_views`` (torch tensors, as the network returns them), scored with
``compute_metrics``: the scores the harness records are those of the fusion it was asked for.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_eval_harness import GTOracle, make_group, reader_of, write_dataset

from omnibench.errors import InputError
from omnibench.eval.per_group import read_per_group
from omnibench.eval.runner import run_eval
from omnibench.eval.metrics import compute_metrics
from omnibench.eval.protocol import EvalConfig, make_group_input
from omnibench.methods.base import MethodOutput


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    import torch

    from omnibench.model import build_model
    from omnibench.model.checkpoint import save_checkpoint

    root = tmp_path_factory.mktemp("fusion")
    data = write_dataset(root / "ds", [make_group("a", 0, radius=0.05),
                                       make_group("b", 1, offset=(0.3, 0.1, 0), radius=0.05)])
    torch.manual_seed(3)
    ckpt = save_checkpoint(root / "run" / "last.safetensors", build_model("tiny", "aha"))
    return data, ckpt


@pytest.mark.parametrize("fusion, splat", [("mean", "footprint"), ("nearest", "footprint"),
                                           ("weighted", "footprint"), ("weighted", "paper")])
def test_harness_fusion_equals_model_fusion_called_directly(rig, tmp_path, fusion, splat):
    import torch

    from omnibench.model.checkpoint import load_model
    from omnibench.model.fusion import fuse_views

    data, ckpt = rig
    res, rows = run_eval(["fastvidar"], data, tmp_path / "o", EvalConfig(fusion=fusion, splat=splat),
                         {"checkpoint": str(ckpt)})
    assert rows[0]["fusion"] == fusion and rows[0]["splat"] == splat
    scored = {r["group_id"]: r for r in read_per_group(res.per_group_csv)}
    model, _ = load_model(ckpt)
    for g in reader_of(data).iter_groups():
        gi = make_group_input(g)
        images = torch.from_numpy(gi.rgb).permute(0, 3, 1, 2).float().div(255.0)[None]
        fov = torch.from_numpy(gi.fov_mask)
        with torch.inference_mode():
            out = model(images, fov[None])
        f = fuse_views(out["depth"][0].float(), torch.from_numpy(gi.T_ref_cam), fov,
                       confidence=out["confidence"][0].float(), rgb=torch.from_numpy(gi.rgb).float(),
                       strategy=fusion, splat=splat)
        depth = f.depth.numpy()
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0).astype(np.float32)
        v0 = g.views[0]
        want = compute_metrics(depth, np.where(v0.valid, v0.depth, 0).astype(np.float32))
        row = scored[g.group_id]
        assert row["n_pixels"] == int(want["n_pixels"]) > 0
        for key in ("abs_rel", "rmse", "log10", "delta1", "coverage"):
            assert row[key] == pytest.approx(float(want[key]), rel=1e-6, abs=1e-9), key


class Biased(GTOracle):
    """The GT per view, but view 1 at twice its range with a tiny confidence: only ``weighted``
    fusion, which weights by the confidences the method returns, nearly ignores it."""

    name = "biased"

    def predict(self, gi):
        out = super().predict(gi)
        out.depth[1] *= 2
        out.confidence = np.ones_like(out.depth)
        out.confidence[1] = 1e-4
        return out


def test_weighted_fusion_uses_the_confidences_the_method_returns(tmp_path):
    data = write_dataset(tmp_path / "ds", [make_group("a", 0, radius=0.05)])
    r = reader_of(data)
    rel = {}
    for fusion in ("mean", "weighted"):
        res, _ = run_eval(None, data, tmp_path / fusion, EvalConfig(fusion=fusion), {},
                          methods={"biased": Biased(r)})
        rel[fusion] = res.summaries["biased"]["abs_rel"]
    assert rel["weighted"] < 0.01 < rel["mean"]


def test_fusion_splat_align_are_never_method_options(rig, tmp_path, capsys):
    from omnibench.cli import main

    data, ckpt = rig
    for key, value in (("fusion", "weighted"), ("splat", "paper"), ("align", "median")):
        with pytest.raises(InputError, match=f"{key} is an evaluation setting"):
            run_eval(["fastvidar"], data, tmp_path / key, EvalConfig(), {"checkpoint": str(ckpt), key: value})
        capsys.readouterr()
        assert main(["eval", "--method", "sgbm", "--data", str(data), "--out", str(tmp_path / f"cli-{key}"),
                     "--no-leaderboard", "--option", f"{key}={value}"]) == 2
        err = capsys.readouterr().err
        assert f"--{key}" in err and "Traceback" not in err


def test_an_output_against_the_declaration_is_refused(tmp_path):
    data = write_dataset(tmp_path / "ds", [make_group("a", 0)])
    r = reader_of(data)

    class AlsoFused(GTOracle):
        def predict(self, gi):
            out = super().predict(gi)
            return MethodOutput(depth=out.depth, fused_depth=out.depth[0])

    class Undeclared(GTOracle):
        def predict(self, gi):
            return MethodOutput(fused_depth=super().predict(gi).depth[0])

    with pytest.raises(InputError, match="leave fusion to the harness"):
        run_eval(None, data, tmp_path / "o1", EvalConfig(), {}, methods={"m": AlsoFused(r)})
    with pytest.raises(InputError, match="must declare fuses_itself"):
        run_eval(None, data, tmp_path / "o2", EvalConfig(), {}, methods={"m": Undeclared(r)})


def test_self_fusing_methods_declare_it_on_their_registry_entry():
    from omnibench.methods.registry import available_methods

    entries = available_methods()
    assert {n for n, e in entries.items() if e.fuses_itself} >= {"vggt", "omnistereo"}
    assert not entries["fastvidar"].fuses_itself and not entries["sgbm"].fuses_itself


def test_a_predictions_folder_never_mixes_per_view_and_fused_files(tmp_path):
    from omnibench.methods.predictions import PredictionsMethod, fused_path, view_path, write_depth_exr

    write_depth_exr(view_path(tmp_path, "a/0", 0), np.ones((8, 16), np.float32))
    write_depth_exr(fused_path(tmp_path, "b/0"), np.ones((8, 16), np.float32))
    with pytest.raises(InputError, match="both per-view predictions"):
        PredictionsMethod(tmp_path)
