"""--json prints one JSON document on stdout (eval, tables, render --dry-run); defaults write under --out,
never into the working folder."""

import json
import os

import pytest

from omnibench.cli import main


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("json") / "ds"
    assert main(["render", "--scenes", "demo:1000", "--groups-per-scene", "1", "--height", "32", "--out", str(out),
                 "--quiet"]) == 0
    return out


def test_render_dry_run_json_is_the_plan(tmp_path, capsys):
    assert main(["render", "--scenes", "demo:0,demo:1", "--groups-per-scene", "3", "--height", "32",
                 "--groups-per-shard", "2", "--out", str(tmp_path / "x"), "--dry-run", "--json"]) == 0
    plan = json.loads(capsys.readouterr().out)
    assert plan["num_groups"] == 6 and len(plan["shards"]) == 4 and plan["job"]["render"]["height"] == 32
    assert [s["scene_id"] for s in plan["scenes"]] == ["demo_0000", "demo_0001"]
    assert plan["estimate"]["bytes"] > 0
    assert not (tmp_path / "x").exists()


def test_eval_json_and_leaderboard_under_out(dataset, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "res"
    assert main(["eval", "--method", "sgbm", "--data", str(dataset), "--out", str(out), "--json", "-q"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["groups"] == 1 and res["rows"] and res["leaderboard"] == str(out / "leaderboard.csv")
    assert (out / "leaderboard.csv").is_file() and not (tmp_path / "leaderboard").exists()
    assert main(["tables", "--leaderboard", str(out / "leaderboard.csv"), "--out", str(tmp_path / "t"),
                 "--json"]) == 0
    tables = json.loads(capsys.readouterr().out)
    assert {os.path.basename(f) for f in tables["files"]} >= {"main.md", "main.tex", "fusion.md"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res", "t"]


def test_tables_names_a_missing_leaderboard(tmp_path, capsys):
    assert main(["tables", "--leaderboard", str(tmp_path / "nope.csv"), "--out", str(tmp_path / "t")]) == 2
    assert "nope.csv: file not found" in capsys.readouterr().err


def test_tables_refuses_a_file_as_out_folder(tmp_path, capsys):
    f = tmp_path / "lb.csv"
    f.write_text("keep me\n")
    assert main(["tables", "--out", str(f)]) == 2
    assert "not a folder" in capsys.readouterr().err and f.read_text() == "keep me\n"


def test_verify_without_a_dataset_says_so(capsys):
    assert main(["verify"]) == 2
    captured = capsys.readouterr()
    assert "pass --data DIR" in captured.err and "shard" not in captured.err.split("error")[0]


def test_eval_error_before_the_first_group_draws_no_bar(dataset, tmp_path, capsys):
    assert main(["eval", "--method", "sgbm", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("omnibench eval: error: ") and len(err.strip().splitlines()) == 1, err
    assert main(["eval", "--method", "sgbm", "--data", str(dataset), "--split", "nope",
                 "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "--split 'nope'" in err and len(err.strip().splitlines()) == 1, err
    # a run that gets going still draws its bar, with the total
    assert main(["eval", "--method", "sgbm", "--data", str(dataset), "--out", str(tmp_path / "c")]) == 0
    assert "eval: 100%" in capsys.readouterr().err
