"""Provenance of a model's training data in result rows: recorded by ``omnibench train``, carried
into leaderboard rows, and used to keep a row whose training scenes are among its test scenes out
of the paper tables; training presets refuse the zero-shot test scenes as ``--extra-scenes``."""

from __future__ import annotations

import json

import pytest

from omnibench.cli import main as cli
from omnibench.errors import InputError
from test_paper_fidelity import s2d3ds_tree  # noqa: F401  (the 2D-3D-S layout fixture)



def _tiny_run(tmp_path, scenes: str):
    data = tmp_path / "train-data"
    assert cli(["render", "--scenes", scenes, "--groups-per-scene", "1", "--height", "16", "--no-progress", "-q",
                "--out", str(data)]) == 0
    run = tmp_path / "run"
    assert cli(["train", "--data", str(data), "--out", str(run), "--model-size", "tiny", "--override", "channels=8",
                "--override", "heads=2", "--batch-size", "1", "--max-steps", "1", "--threads", "1", "-q",
                "--no-progress"]) == 0
    return data, run


def test_train_records_its_scenes_and_eval_rows_carry_the_overlap(tmp_path, one_torch_thread):
    data, run = _tiny_run(tmp_path, "demo:0,demo:1")
    cfg = json.loads((run / "config.json").read_text())
    assert [s["scene_id"] for s in cfg["data_scenes"]] == ["demo_0000", "demo_0001"]
    # test on a dataset sharing one scene with the training data
    test = tmp_path / "test-data"
    assert cli(["render", "--scenes", "demo:1,demo:2", "--groups-per-scene", "1", "--height", "16", "--no-progress",
                "-q", "--out", str(test)]) == 0
    lb = tmp_path / "lb.csv"
    assert cli(["eval", "--method", "fastvidar", "--checkpoint", str(run), "--method", "sgbm", "--data", str(test),
                "--out", str(tmp_path / "ev"), "--leaderboard", str(lb), "--no-progress", "-q"]) == 0
    from omnibench.eval.leaderboard import read_leaderboard

    rows = {r["method"]: r for r in read_leaderboard(lb)}
    fv = rows["fastvidar"]
    assert fv["train_test_overlap"] == "1 (demo_0001)" and fv["train_sets"] == "demo:train"
    assert fv["train_data_sha256"] == cfg["data_manifest_sha256"]
    assert rows["sgbm"]["train_test_overlap"] == ""   # a method that was not trained on anything recorded


def test_an_overlapping_row_stays_out_of_the_paper_tables():
    from test_tables import REFERENCE, _lines, fv
    from omnibench.eval.tables import build_tables, load_reference, render_markdown

    clean = {**fv(0.14, "hm3d-test"), "train_test_overlap": "0", "train_sets": "hm3d:train"}
    leaky = {**fv(0.0777, "hm3d-test", date="2026-02-01T00:00:00"), "run_id": "leaky",
             "train_test_overlap": "2 (00800-TEEsavR23oF, 00801-HaxA7YrQdEC)", "train_sets": "hm3d:train+hm3d:val"}
    t = build_tables([clean, leaky], load_reference(REFERENCE), [])
    hier = render_markdown(t["ablation_hierarchy"])
    assert "0.140" in _lines(hier)[("AHA (w+f+g)", "measured")] and "0.078" not in hier
    own = [render_markdown(x) for k, x in t.items() if k.startswith("ablation_hierarchy.") and "0.078" in
           render_markdown(x)]
    assert len(own) == 1 and "trained on 2 (00800-TEEsavR23oF" in own[0].splitlines()[0]


def test_a_training_preset_refuses_zero_shot_test_scenes(tmp_path, monkeypatch, s2d3ds_tree):
    from omnibench.generate.job import RenderJob

    hm3d = tmp_path / "hm3d"
    for split, name in (("train", "00001-aaaaaaaaaaa"), ("val", "00800-TEEsavR23oF")):
        d = hm3d / split / name
        d.mkdir(parents=True)
        (d / f"{name.split('-')[1]}.glb").write_bytes(b"")
    monkeypatch.setenv("OMNIBENCH_HM3D_ROOT", str(hm3d))
    with pytest.raises(InputError, match="zero-shot test set.*training set"):
        RenderJob.from_options(str(tmp_path / "o"), preset="hm3d-zeroshot-train",
                               extra_scenes=f"s2d3ds:{s2d3ds_tree}:area_1")
    # other extra scenes are fine, and a test preset may hold 2D-3D-S scenes
    job = RenderJob.from_options(str(tmp_path / "o"), preset="hm3d-zeroshot-train", extra_scenes="demo:3")
    assert job.scenes.endswith(",demo:3")
    monkeypatch.setenv("OMNIBENCH_S2D3DS_ROOT", str(s2d3ds_tree))
    RenderJob.from_options(str(tmp_path / "p"), preset="s2d3ds-zeroshot", extra_scenes=f"s2d3ds:{s2d3ds_tree}:area_2")
