"""Paper fidelity: 2D-3D-S area 5 (meshes 5a + 5b) is one scene when averaging, on a fixture tree of the
dataset's layout; the zero-shot training preset and ``--extra-scenes``."""

from __future__ import annotations

import numpy as np
import pytest

from omnibench.eval.metrics import metric_keys
from omnibench.eval.protocol import averaging_scene, summarize
from omnibench.scenes.spec import parse_scene_spec

AREAS = ("area_1", "area_2", "area_3", "area_4", "area_5a", "area_5b", "area_6")


@pytest.fixture
def s2d3ds_tree(tmp_path):
    """ROOT/area_N/3d/rgb.obj (one triangle each): the 2D-3D-S layout omnibench reads."""
    root = tmp_path / "s2d3ds"
    for a in AREAS:
        d = root / a / "3d"
        d.mkdir(parents=True)
        (d / "rgb.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    return root


def _rows(scene_id, abs_rel, groups):
    base = {k: 0.0 for k in metric_keys()}
    return [{**base, "abs_rel": abs_rel, "n_pixels": 10, "method": "m", "group_id": f"{scene_id}/{i:05d}",
             "scene_id": scene_id, "view": 0} for i in range(groups)]


def test_area_5a_and_5b_average_as_one_scene(s2d3ds_tree):
    refs = parse_scene_spec(f"s2d3ds:{s2d3ds_tree}")
    ids = [r.scene_id for r in refs]
    assert len(ids) == 7 and "s2d3ds_area_5a" in ids and "s2d3ds_area_5b" in ids
    assert {averaging_scene(i) for i in ids} == {f"s2d3ds_area_{n}" for n in (1, 2, 3, 4, 5, 6)}
    # areas 1-4 and 6 score 1.0 (4 groups each); 5a: 0.1 over 3 groups, 5b: 0.4 over 1 group
    value = {i: 1.0 for i in ids} | {"s2d3ds_area_5a": 0.1, "s2d3ds_area_5b": 0.4}
    groups = {i: 4 for i in ids} | {"s2d3ds_area_5a": 3, "s2d3ds_area_5b": 1}
    rows = [r for i in ids for r in _rows(i, value[i], groups[i])]
    s = summarize(rows, "scene")
    area5 = (3 * 0.1 + 1 * 0.4) / 4  # one scene: the mean over its 4 groups
    assert s["n_scenes"] == 6 and s["n_groups"] == 24
    assert s["abs_rel"] == pytest.approx((5 * 1.0 + area5) / 6)
    # seven scenes would weigh area 5 2/7: a different number
    assert s["abs_rel"] != pytest.approx((5 * 1.0 + 0.1 + 0.4) / 7)
    assert summarize(rows, "group")["abs_rel"] == pytest.approx(np.mean([r["abs_rel"] for r in rows]))


def test_other_scene_ids_are_their_own_scenes():
    for sid in ("demo_0003", "00800-TEEsavR23oF", "s2d3ds_area_1", "area_5a", "mesh_area_5b"):
        assert averaging_scene(sid) == sid


def test_zero_shot_preset_and_extra_scenes(tmp_path, monkeypatch):
    from omnibench.generate.job import RenderJob

    root = tmp_path / "hm3d"
    for split, name in (("train", "00001-aaaaaaaaaaa"), ("val", "00800-TEEsavR23oF")):
        d = root / split / name
        d.mkdir(parents=True)
        (d / f"{name.split('-')[1]}.glb").write_bytes(b"")
    monkeypatch.setenv("OMNIBENCH_HM3D_ROOT", str(root))
    job = RenderJob.from_options(out=str(tmp_path / "out"), preset="hm3d-zeroshot-train", extra_scenes="demo:3")
    assert job.scenes == f"hm3d:{root}:train,hm3d:{root}:val,demo:3"
    assert job.groups_per_scene == 526 and job.rig == "random" and job.render.height == 320
    refs = parse_scene_spec(job.scenes)
    assert [(r.dataset, r.split) for r in refs] == [("hm3d", "train"), ("hm3d", "val"), ("demo", "train")]
    assert RenderJob.from_options(out="o", scenes="demo:1", extra_scenes="demo:2", groups_per_scene=1).scenes == \
        "demo:1,demo:2"


def test_design_section_10_names_every_deviation():
    """docs/design.md §10 lists each choice the paper leaves open, with the paper's place for it."""
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    text = (root / "docs" / "design.md").read_text()
    sec10 = text[text.index("## 10. Deviations from the paper"):]
    for needle in ("FOV mask", "(x − 0.45)/0.25", "Linear(s − s0)", "log-spaced", "8C", "16C",
                   "10 cm ball", "SO(3)", "per group", "never\n  pooled", "Table I", "0.111", "0.108",
                   "518", "512", "every 2^r-th row", "H/2^r", "--splat-ranges", "ε = 1e-6", "--limit"):
        assert needle in sec10, needle
    sec6 = text[text.index("## 6. FastViDAR"):text.index("## 7.")]
    assert "B×S×4×H×W" in sec6 and "(x − 0.45)/0.25" in sec6 and "B×S×3×H×W ERP" not in sec6
    # the code's attribution matches what the paper says (no figure gives the bias's form)
    assert "Fig. 4" not in (root / "omnibench" / "model" / "attention.py").read_text()
