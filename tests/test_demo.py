"""``omnibench demo``: the training decides by steps. A wall-clock cap that fires (1e-6 minutes: the
first step always runs, then the cap stops the call) leaves a run that the summary calls cut short,
whose leaderboard rows say so, and that the next run continues instead of reusing; the continued
model equals one trained without interruption; a run without a cap reaches its planned steps and
is reused by the next run. Tiny sizes: 3 scenes x 2 groups at 32 rows, batch 2, 1 epoch = 3 steps.
"""

from __future__ import annotations

import functools
import json

import pytest

SMALL = {"max_scenes": 3, "groups_per_scene": 2, "height": 32}


def test_demo_training_step_reuses_only_a_finished_run(tmp_path, monkeypatch):
    """The demo's training step without training: a finished run (demo_train.json) is reused, a
    cut-short one is resumed (never reused), another run's settings are refused."""
    import omnibench.train.config
    import omnibench.train.loop
    from omnibench.errors import OmnibenchError
    from omnibench.workflows import demo

    cfg = demo.DemoConfig(root=str(tmp_path))
    assert cfg.train_minutes is None  # the steps decide by default
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    calls = []
    outcome = {"steps": 3, "stopped_by": "max_minutes"}

    def fake_train(tc, progress=None):
        calls.append(tc)
        (run_dir / "last.safetensors").write_bytes(b"x")
        (run_dir / "train_state.pt").write_bytes(b"x")
        stopped = outcome["stopped_by"]
        return omnibench.train.config.TrainResult(run_dir, 1, outcome["steps"], 8, [], None, "skipped", stopped is not None,
                                           None, None, stopped_by=stopped)

    monkeypatch.setattr(omnibench.train.loop, "train", fake_train)
    first = demo._train(tmp_path / "data", run_dir, cfg, None)
    assert (first.steps, first.planned, first.cut_short, first.reused) == (3, 8, True, False)
    assert first.stopped_by == "train_minutes" and "CUT SHORT at step 3 of 8" in first.describe(cfg)
    assert calls[0].max_minutes is None and calls[0].resume is False
    outcome.update(steps=8, stopped_by=None)
    second = demo._train(tmp_path / "data", run_dir, cfg, None)
    assert len(calls) == 2 and calls[1].resume is True  # continued, not reused
    assert (second.steps, second.start, second.cut_short, second.reused) == (8, 3, False, False)
    third = demo._train(tmp_path / "data", run_dir, cfg, None)
    assert len(calls) == 2 and third.reused and not third.cut_short
    with pytest.raises(OmnibenchError, match="other settings"):
        demo._train(tmp_path / "data", run_dir, demo.DemoConfig(root=str(tmp_path), lr=0.5), None)
    # a cut-short marker whose checkpoint is gone cannot be continued: said, not retrained from scratch
    marker = json.loads((run_dir / "demo_train.json").read_text())
    (run_dir / "demo_train.json").write_text(json.dumps({**marker, "steps": 3, "stopped_early": True}))
    (run_dir / "train_state.pt").unlink()
    with pytest.raises(OmnibenchError, match="cut-short"):
        demo._train(tmp_path / "data", run_dir, cfg, None)


def _demo_cli(root, *extra):
    return ["demo", "--root", str(root), "--epochs", "1", "--batch-size", "2", "--figures", "0", "--no-progress",
            *extra]


def _fastvidar_notes(leaderboard):
    from omnibench.eval.leaderboard import read_leaderboard

    return [r["notes"] for r in read_leaderboard(leaderboard) if r["method"] == "fastvidar"]


def test_cut_short_demo_is_reported_marked_and_continued(tmp_path, monkeypatch, capsys):
    from omnibench.cli import main
    from omnibench.model.checkpoint import read_checkpoint
    from omnibench.train.config import TrainConfig
    from omnibench.train.loop import train
    from omnibench.workflows import demo

    monkeypatch.setattr(demo, "DemoConfig", functools.partial(demo.DemoConfig, render_overrides=SMALL))
    root = tmp_path / "demo"
    lb = root / "leaderboard.csv"

    assert main(_demo_cli(root, "--train-minutes", "1e-6")) == 0
    out = capsys.readouterr().out
    assert "train          CUT SHORT at step 1 of 3 by --train-minutes 1e-06" in out
    assert "training cut short at step 1 of 3" in out
    notes = _fastvidar_notes(lb)
    assert len(notes) == 4 and all(n.endswith("; training cut short at step 1 of 3") for n in notes)

    # the next run with the same cap continues (one more step) and still says cut short, never reused/done
    assert main(_demo_cli(root, "--train-minutes", "1e-6")) == 0
    out = capsys.readouterr().out
    assert "CUT SHORT at step 2 of 3" in out
    assert "train          reused" not in out and "train          done" not in out
    notes = _fastvidar_notes(lb)
    # the cut-short rows of step 1 stay in the leaderboard, marked; the step-2 rows are marked too
    assert sum(n.endswith("step 1 of 3") for n in notes) == 4 and sum(n.endswith("step 2 of 3") for n in notes) == 4

    # without a cap it trains to the planned steps; the final rows carry no mark
    assert main(_demo_cli(root)) == 0
    out = capsys.readouterr().out
    assert "train          done (3/3 steps, from step 2)" in out and "CUT SHORT" not in out
    extra = read_checkpoint(root / "run-tiny-aha" / "last.safetensors")[2]
    assert (extra["step"], extra["total_steps"]) == (3, 3)
    assert sum("cut short" not in n for n in _fastvidar_notes(lb)) == 4

    # the continued model is the model of one uninterrupted training (same data, recipe and seed)
    d = demo.DemoConfig()
    ref = train(TrainConfig(data=str(root / "demo-train"), out=str(tmp_path / "ref"), preset="tiny", variant="aha",
                            epochs=1, batch_size=2, lr=d.lr, seed=d.seed, val_fraction=0.0, loss_space=d.loss_space,
                            huber_delta=d.huber_delta, augment=tuple(d.augment), num_threads=d.threads))
    assert ref.steps == 3 and not ref.stopped_early
    import torch

    cont = read_checkpoint(root / "run-tiny-aha" / "last.safetensors")[0]
    for k, v in read_checkpoint(tmp_path / "ref" / "last.safetensors")[0].items():
        assert torch.allclose(v.float(), cont[k].float(), atol=1e-6), k

    # finished: the next run reuses it
    assert main(_demo_cli(root)) == 0
    assert "train          reused (3/3 steps)" in capsys.readouterr().out


def test_demo_end_to_end_small(tmp_path):
    """The whole demo on a shrunken preset without a time cap: render → train to the planned steps →
    evaluate fastvidar and sgbm → tables; a second run reuses every step and reprints the same rows."""
    from omnibench.workflows.demo import DemoConfig, run_demo

    cfg = DemoConfig(root=str(tmp_path / "demo"), epochs=1, batch_size=2, figures=1, render_overrides=SMALL)
    res = run_demo(cfg)
    assert (res.training.steps, res.training.planned, res.training.cut_short) == (3, 3, False)
    methods = [r["method"] for r in res.rows]
    assert methods[0] == "fastvidar" and res.figures and (res.run_dir / "last.safetensors").exists()
    assert "cut short" not in res.rows[0]["notes"]
    if "sgbm" not in res.skipped:
        assert "sgbm" in methods
    fv = res.rows[0]
    assert fv["split"] == "test" and fv["mode"] == "fused" and int(fv["n_groups"]) >= 1
    assert {p.name for p in res.tables} >= {"main.md", "main.tex", "fusion.md", "ablation_hierarchy.tex",
                                            "main.demo-test.md", "fusion.demo-test.md"}
    # demo data never enters the paper's tables; it fills tables of their own, every fusion strategy measured
    tables = res.root / "tables"
    assert "| FastViDAR | measured |" not in (tables / "main.md").read_text()
    assert "| FastViDAR | measured |" in (tables / "main.demo-test.md").read_text()
    fusion = (tables / "fusion.demo-test.md").read_text()
    for label in ("No-fusion", "Nearest", "Weighted", "Mean"):
        assert f"| {label} | measured |" in fusion
    assert sorted(r["fusion"] for r in res.rows if r["method"] == "fastvidar") == ["mean", "nearest", "none",
                                                                                   "weighted"]
    again = run_demo(cfg)
    assert all(again.reused.values()), again.reused
    assert [r["abs_rel"] for r in again.rows] == [r["abs_rel"] for r in res.rows]


def test_demo_refuses_a_bad_time_cap(tmp_path):
    from omnibench.errors import InputError
    from omnibench.workflows.demo import DemoConfig, run_demo

    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(InputError, match="--train-minutes"):
            run_demo(DemoConfig(root=str(tmp_path / "d"), train_minutes=bad))
    assert not (tmp_path / "d").exists()
