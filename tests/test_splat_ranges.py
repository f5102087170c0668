"""``--splat-ranges``: the paper splatting rule's thresholds, set on the command line, validated,
recorded with results and used by the harness's fusion."""

from __future__ import annotations

import numpy as np
import pytest

from omnibench.errors import InputError
from omnibench.eval.protocol import EvalConfig, protocol_differences


def _sparse_group(h=16):
    """One view at the origin seeing range 0.3 m on every 8th ERP column (0 = no prediction elsewhere)."""
    from omnibench.methods.base import GroupInput, MethodOutput

    w = 2 * h
    depth = np.zeros((1, h, w), np.float32)
    depth[:, :, ::8] = 0.3
    gi = GroupInput(group_id="g", scene_id="s", rgb=np.zeros((1, h, w, 3), np.uint8),
                    fov_mask=np.ones((1, h, w), bool), fov_deg=[360.0], T_ref_cam=np.eye(4)[None])
    return gi, MethodOutput(depth=depth, confidence=np.ones_like(depth))


def test_thresholds_reach_the_fusion():
    """At 16 rows a 0.3 m point has x = (1/0.3)(16/320) = 0.17 / m: k = 1 under the default thresholds
    (k = 3 needs x >= 2), k = 7 under 10,20,40 m (x >= 0.1). k = 1 covers 1/8 of the sphere (the light
    hole filling needs 4 hit neighbours: a pixel beside a hit column has 3); a 7-wide footprint around
    every 8th column covers 7/8 and the one column left has 6 hit neighbours, so it is filled."""
    from omnibench.eval.harness import scored_prediction

    gi, out = _sparse_group()
    default, _ = scored_prediction(out, gi, EvalConfig(splat="paper"), "m")
    wide, _ = scored_prediction(out, gi, EvalConfig(splat="paper", splat_ranges=(10.0, 20.0, 40.0)), "m")
    cover = lambda d: float((d[0] > 0).mean())  # noqa: E731
    assert cover(default) == pytest.approx(1 / 8)
    assert cover(wide) == 1.0
    assert np.allclose(wide[0][wide[0] > 0], 0.3, atol=1e-4)


def test_config_checks_and_records_the_thresholds():
    with pytest.raises(InputError, match="--splat paper"):
        EvalConfig(splat_ranges=(0.1, 0.2, 0.3))  # the footprint rule has no thresholds
    for bad in ((0.2, 0.1, 0.3), (0.0, 0.1, 0.2), (0.1, 0.2), (0.1, 0.2, float("inf"))):
        with pytest.raises(InputError, match="three increasing positive"):
            EvalConfig(splat="paper", splat_ranges=bad)
    plain, set_ = EvalConfig(splat="paper"), EvalConfig(splat="paper", splat_ranges=(0.5, 0.9, 1.6))
    assert plain.paper_ranges_m == (0.125, 0.25, 0.5) and set_.paper_ranges_m == (0.5, 0.9, 1.6)
    # the default thresholds keep the scoring key of results written before the setting existed
    old = plain.to_dict()
    old.pop("splat_ranges")
    assert plain.scoring_key() != set_.scoring_key()
    assert protocol_differences(old, plain.to_dict()) == []
    assert protocol_differences(plain.to_dict(), set_.to_dict()) == [
        "--splat-ranges: unset on disk, [0.5, 0.9, 1.6] requested"]
    import json
    assert protocol_differences(json.loads(json.dumps(set_.to_dict())), set_.to_dict()) == []


def test_leaderboard_row_and_cli_parse():
    from omnibench.cli.eval import parse_splat_ranges
    from omnibench.eval.leaderboard import summary_row

    assert parse_splat_ranges("0.5,0.9,1.6") == (0.5, 0.9, 1.6) and parse_splat_ranges(None) is None
    for bad in ("0.5,0.9", "a,b,c"):
        with pytest.raises(InputError, match="--splat-ranges"):
            parse_splat_ranges(bad)
    rows = [summary_row("m", {}, {}, cfg, {"dataset": "d"}) for cfg in
            (EvalConfig(), EvalConfig(splat="paper"), EvalConfig(splat="paper", splat_ranges=(0.5, 0.9, 1.6)))]
    assert [r["splat_ranges"] for r in rows] == ["", "0.125,0.25,0.5", "0.5,0.9,1.6"]
    assert len({r["run_id"] for r in rows}) == 3


def test_cli_refuses_ranges_without_the_paper_rule(tmp_path, capsys):
    from omnibench.cli import main

    rc = main(["eval", "--data", str(tmp_path), "--out", str(tmp_path / "o"), "--method", "sgbm",
               "--splat-ranges", "0.5,0.9,1.6"])
    err = capsys.readouterr().err
    assert rc != 0 and "--splat paper" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()
