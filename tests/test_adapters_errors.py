"""Missing packages, checkouts, weights or a GPU give one clear error (exit 2 from the CLI, no
traceback); the weights manifest is checked; shape tests with random weights run where VGGT or
OpenStereo is importable and are skipped with the reason otherwise."""

from __future__ import annotations

import hashlib
import importlib.util
import os
from pathlib import Path

import numpy as np
import pytest

from omnibench.errors import DependencyError, InputError
from omnibench.methods.registry import available_methods, build_method


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    from omnibench.generate.job import RenderJob
    from omnibench.generate.pipeline import render_dataset

    out = tmp_path_factory.mktemp("tiny")
    render_dataset(RenderJob.from_options(str(out), preset="demo-test", max_scenes=1, groups_per_scene=1, height=32))
    return out


def test_all_four_adapters_are_registered():
    names = available_methods()
    for n in ("sgbm", "vggt", "lightstereo", "omnistereo"):
        assert n in names and names[n].help


@pytest.mark.skipif(importlib.util.find_spec("vggt") is not None, reason="vggt is installed here")
def test_vggt_without_package_or_weights_names_the_fix(tmp_path):
    with pytest.raises(DependencyError) as e:
        build_method("vggt")
    msg = str(e.value)
    assert "pip install -e" in msg and "facebookresearch/vggt" in msg
    assert "--weights" in msg and "baselines/README.md" in msg
    with pytest.raises(DependencyError, match="does not exist"):
        build_method("vggt", weights=str(tmp_path / "model.pt"))


def test_lightstereo_without_checkout_or_weights_names_the_fix(tmp_path, monkeypatch):
    monkeypatch.delenv("OMNIBENCH_OPENSTEREO_REPO", raising=False)
    with pytest.raises(DependencyError) as e:
        build_method("lightstereo")
    msg = str(e.value)
    assert "--repo" in msg and "OpenStereo" in msg and "--weights" in msg
    with pytest.raises(DependencyError, match="is not a checkout"):
        build_method("lightstereo", repo=str(tmp_path), weights=str(tmp_path))


def test_omnistereo_states_its_gpu_and_checkout_limits(tmp_path, monkeypatch):
    import torch

    monkeypatch.delenv("OMNIBENCH_OMNISTEREO_REPO", raising=False)
    with pytest.raises(DependencyError) as e:
        build_method("omnistereo")
    msg = str(e.value)
    assert "DengJiaxi1/OmniStereo" in msg
    if not torch.cuda.is_available():
        assert "CUDA" in msg
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "omnistereo.py").write_text("")
    ck = tmp_path / "checkpoints" / "finetune"
    ck.mkdir(parents=True)
    (ck / "epoch29.tar").write_text("version https://git-lfs.github.com/spec/v1\noid sha256:0\n")
    with pytest.raises(DependencyError, match="Git LFS pointer, not the checkpoint .*plain git file"):
        build_method("omnistereo", repo=str(tmp_path), device="cuda")


@pytest.mark.parametrize("method,extra", [("vggt", []), ("lightstereo", []), ("omnistereo", [])])
def test_cli_reports_one_line_and_exits_2(tiny_dataset, tmp_path, capsys, method, extra, monkeypatch):
    if method == "vggt" and importlib.util.find_spec("vggt") is not None:
        pytest.skip("vggt is installed here")
    for var in ("OMNIBENCH_OPENSTEREO_REPO", "OMNIBENCH_OMNISTEREO_REPO"):
        monkeypatch.delenv(var, raising=False)
    from omnibench.cli import main

    rc = main(["eval", "--method", method, "--data", str(tiny_dataset), "--out", str(tmp_path / "o"),
               "--no-leaderboard", *extra])
    err = capsys.readouterr().err
    assert rc == 2
    assert "Traceback" not in err
    lines = [ln for ln in err.strip().splitlines() if "error:" in ln]
    assert len(lines) == 1 and ("baselines/README.md" in lines[0] or "CUDA" in lines[0])


# =============================================================================== weights manifest


def test_weights_manifest_verifies_and_rejects(tmp_path, monkeypatch):
    from omnibench.methods.stereo_common import check_weights, read_manifest

    w = tmp_path / "model.pt"
    w.write_bytes(b"not really weights")
    good = hashlib.sha256(w.read_bytes()).hexdigest()
    man = tmp_path / "weights.sha256"
    man.write_text(f"# comment\n\n{good}  model.pt\n")
    assert read_manifest(man) == {"model.pt": good}
    checked = check_weights(w, "vggt", manifest=man)
    assert checked.status == "verified" and checked.sha256 == good
    man.write_text(f"{'0' * 64}  model.pt\n")
    with pytest.raises(InputError, match="different or corrupt"):
        check_weights(w, "vggt", manifest=man)
    other = tmp_path / "other.pt"
    other.write_bytes(b"x")
    assert check_weights(other, "vggt", manifest=man).status == "unlisted"
    man.write_text("deadbeef model.pt\n")
    with pytest.raises(InputError, match="weights.sha256:1"):
        read_manifest(man)
    # the shipped manifest parses
    read_manifest(Path(__file__).resolve().parents[1] / "baselines" / "weights.sha256")


# =============================================================================== shape tests


@pytest.mark.skipif(importlib.util.find_spec("vggt") is None,
                    reason="vggt not importable (clone facebookresearch/vggt and pip install -e .)")
def test_vggt_shapes_with_random_weights():
    from vggt.models.vggt import VGGT
    from test_adapters_oracle import make_group
    from test_rectify import ring_poses

    from omnibench.methods.vggt import VGGTMethod, VGGTNetwork

    g = make_group(ring_poses(n=2, radius=0.1), height=32)
    method = VGGTMethod(VGGTNetwork(VGGT().eval(), "cpu"), image_size=70)
    out = method.predict(g)
    assert out.fused_depth.shape == (32, 64) and out.info["pinhole_views"] == 4


def _openstereo_repo():
    r = os.environ.get("OMNIBENCH_OPENSTEREO_REPO")
    if not r or not Path(r, "stereo/modeling/models/lightstereo/lightstereo.py").is_file():
        return None
    if importlib.util.find_spec("timm") is None:
        return None
    return Path(r)


@pytest.mark.skipif(_openstereo_repo() is None,
                    reason="no OpenStereo checkout in $OMNIBENCH_OPENSTEREO_REPO (with timm installed)")
def test_lightstereo_shapes_with_random_weights():
    from test_adapters_oracle import make_group
    from test_rectify import ring_poses

    from omnibench.methods.lightstereo import LightStereoMatcher, build_lightstereo_model
    from omnibench.methods.stereo_common import StereoConfig, StereoMethod

    model, cfg = build_lightstereo_model(_openstereo_repo(), None)
    g = make_group(ring_poses(radius=0.1), height=32)
    method = StereoMethod(LightStereoMatcher(model), StereoConfig())
    inputs = method.prepare(g)
    disp = method.matcher(inputs[0])
    assert disp.shape == (inputs[0].pair.height, inputs[0].pair.width) and np.isfinite(disp).all()
    assert method.finish(g, inputs, [method.matcher(i) for i in inputs]).depth.shape == (4, 32, 64)
