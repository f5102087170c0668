"""``omnibench complexity``: counts come from the modules as they run, match the closed-form
per-block sizes at 640 x 320 (S = 4, 7 x 7 windows: 6 windows of 49 tokens, 24 summaries, 800 dense
tokens), the paper's formula value, and the exact --json object."""

from __future__ import annotations

import json

import pytest

from omnibench.model.complexity import complexity_report, json_object, paper_ratio


pytestmark = pytest.mark.usefixtures("one_torch_thread")



@pytest.fixture(scope="module")
def report():
    return complexity_report(320, 4, 7, preset="tiny")


def test_counts_match_closed_form_block_sizes(report):
    d, heads = 128, 4  # tiny: width 8C = 128, 4 heads
    el = {"window": heads * 24 * 49 ** 2, "frame": heads * 4 * 6 ** 2, "global": heads * 24 ** 2,
          "full": heads * 800 ** 2}
    v = report["variants"]
    assert v["window"]["attention_elements"] == el["window"]
    assert v["no-global"]["attention_elements"] == el["window"] + el["frame"]
    assert v["aha"]["attention_elements"] == el["window"] + el["frame"] + el["global"]
    assert v["full"]["attention_elements"] == el["full"]
    for name in v:  # QK^T + AV: 2 products x 2 FLOPs per multiply-add x head_dim per element
        assert v[name]["attention_flops"] == 4 * (d // heads) * v[name]["attention_elements"] > 0
    assert report["tokens"] == 200 and report["padded_tokens"] == 294 and report["windows"] == 6


def test_paper_formula_and_overhead(report):
    assert report["paper_ratio"] == pytest.approx(0.0617, abs=5e-5)
    assert paper_ratio(4, 200, 49) == pytest.approx(49 / 800 + 1 / 49 ** 2)
    # measured with padding: (24*49^2 + 4*36 + 24^2) / 800^2
    assert report["measured_ratio_flops"] == pytest.approx((24 * 49 ** 2 + 144 + 576) / 800 ** 2)
    assert 0 < report["aha_over_window_flops"] < 0.10  # the paper's "< 10 %" at 640 x 320


def test_shape_only_counting_equals_executed_counting():
    run = complexity_report(160, 3, 5, preset="tiny")
    dry = complexity_report(160, 3, 5, preset="tiny", execute=False)
    assert json_object(dry) == json_object(run)
    assert run["variants"]["aha"]["by_kind"]["window"]["length"] == 25


def test_cli_json_is_exactly_the_issue_object(capsys):
    from omnibench.cli import main

    assert main(["complexity", "--height", "96", "--frames", "2", "--model-size", "tiny", "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert set(obj) == {"height", "width", "frames", "window", "variants", "paper_ratio"}
    assert obj["height"] == 96 and obj["width"] == 192 and obj["frames"] == 2 and obj["window"] == 7
    assert set(obj["variants"]) == {"window", "no-global", "aha", "full"}
    for v in obj["variants"].values():
        assert set(v) == {"attention_flops", "attention_elements"} and v["attention_flops"] > 0
