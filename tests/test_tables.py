"""``omnibench tables``: the paper's three tables with reported and measured rows side by side."""

import csv
import re
from pathlib import Path

import pytest

from omnibench.eval.leaderboard import LEADERBOARD_COLUMNS, append_rows
from omnibench.eval.tables import build_tables, load_reference, render_markdown

REPO = Path(__file__).resolve().parent.parent
REFERENCE = REPO / "leaderboard" / "paper_reference.csv"
PAPER_TEX = Path("/work/shared/paper/FastViDAR.tex")


def lb_row(method, abs_rel, variant="", mode="fused", fusion="mean", alignment="none", date="2026-01-01T00:00:00"):
    r = {c: "" for c in LEADERBOARD_COLUMNS}
    r.update(method=method, variant=variant, mode=mode, fusion=fusion, alignment=alignment, dataset="demo",
             split="test", n_groups="8", abs_rel=str(abs_rel), rmse=str(abs_rel * 3), log10=str(abs_rel / 3),
             delta1=str(1 - abs_rel), delta2="0.99", delta3="1.0", coverage="0.97", source="measured", date=date,
             run_id=f"{method}-{variant}-{mode}-{fusion}-{alignment}-{date}")
    return r


@pytest.fixture
def small_leaderboard(tmp_path):
    lb = tmp_path / "leaderboard.csv"
    append_rows(lb, [
        lb_row("vggt", 0.61), lb_row("vggt", 0.31, alignment="median"),
        lb_row("lightstereo", 0.22),
        lb_row("fastvidar", 0.5, variant="aha", date="2025-01-01T00:00:00"),  # older: superseded
        lb_row("fastvidar", 0.15, variant="aha"),
        lb_row("fastvidar", 0.18, variant="no-global"),
        lb_row("fastvidar", 0.16, variant="aha", mode="per-view", fusion="none"),
        lb_row("fastvidar", 0.17, variant="aha", fusion="nearest"),
        lb_row("fastvidar", 0.152, variant="aha", fusion="weighted"),
        lb_row("sgbm", 0.4),
    ])
    timings = tmp_path / "timings.csv"
    cols = ["method", "variant", "preset", "weights", "backend", "device", "precision", "frames", "height", "width",
            "warmup", "iters", "median_ms", "p90_ms", "mean_ms", "std_ms", "fps", "e2e_median_ms", "e2e_p90_ms",
            "e2e_mean_ms", "peak_mem_mb", "threads", "driver", "versions", "power_mode", "source", "date", "git_commit"]
    with open(timings, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerow({**{c: "" for c in cols}, "method": "fastvidar", "variant": "aha", "backend": "torch",
                    "device": "dev CPU X", "precision": "fp32", "frames": "4", "height": "320", "width": "640",
                    "iters": "100", "median_ms": "412.5", "source": "measured", "date": "2026-01-02"})
        w.writerow({**{c: "" for c in cols}, "method": "fastvidar", "variant": "no-global", "backend": "onnxruntime",
                    "device": "dev CPU X", "precision": "fp32", "frames": "4", "height": "320", "width": "640",
                    "iters": "100", "median_ms": "398", "source": "measured", "date": "2026-01-02"})
    return tmp_path, lb, timings


def test_reference_csv_transcribes_the_paper():
    ref = load_reference(REFERENCE)
    assert {r["table"] for r in ref} == {"main", "ablation_hierarchy", "fusion"}
    assert len(ref) == 10 and all(r["source"] == "reported" for r in ref)
    if not PAPER_TEX.exists():
        pytest.skip("paper source not available to cross-check the transcription")
    tex = PAPER_TEX.read_text()
    for r in ref:
        nums = [r["abs_rel"], r["rmse"], r["log10"], r["delta1"]] + ([r["time_ms"]] if r["time_ms"] else [])
        # the paper's row: label cell then the numbers (possibly \textbf-wrapped) separated by &
        pattern = r"\s*&\s*".join(r"(?:\\textbf\{)?" + re.escape(n) + r"\}?" for n in nums)
        assert re.search(pattern, tex), f"{r['table']}/{r['row']}: {nums} not found in the paper"


def test_three_tables_with_paper_and_measured_rows(small_leaderboard):
    from omnibench.cli import main

    tmp, lb, timings = small_leaderboard
    out = tmp / "tables"
    assert main(["tables", "--leaderboard", str(lb), "--reference", str(REFERENCE), "--timings", str(timings),
                 "--out", str(out)]) == 0
    for key in ("main", "ablation_hierarchy", "fusion"):
        assert (out / f"{key}.tex").exists() and (out / f"{key}.md").exists()
    main_md = (out / "main.md").read_text()
    lines = {tuple(c.strip() for c in ln.strip("|").split("|")[:2]): ln for ln in main_md.splitlines()
             if ln.startswith("|")}
    # paper rows are reported, with the paper's numbers
    assert "0.557" in lines[("VGGT", "reported")] and "120" in lines[("VGGT", "reported")]
    assert "**0.119**" in lines[("FastViDAR", "reported")]
    # measured rows carry our numbers, the latest row wins, time from timings.csv
    assert "0.150" in lines[("FastViDAR", "measured")] and "412.5" in lines[("FastViDAR", "measured")]
    assert "0.500" not in main_md
    assert "0.610" in lines[("VGGT", "measured")]
    # never measured -> missing, never the paper's number
    om = lines[("OmniStereo", "missing")]
    assert "missing" in om and "0.619" not in om
    # extras: a labelled median-aligned VGGT row and SGBM
    assert ("VGGT (median-aligned)", "measured") in lines and ("SGBM", "measured") in lines
    assert "dev CPU X" in main_md and "torch" in main_md
    tex = (out / "main.tex").read_text()
    assert r"\toprule" in tex and r"\midrule" in tex and r"\bottomrule" in tex
    # best measured AbsRel (FastViDAR 0.150) bold; best reported (0.119) bold; LightStereo 0.220 not bold
    assert r"\textbf{0.150}" in tex and r"\textbf{0.119}" in tex and r"\textbf{0.220}" not in tex

    hier = (out / "ablation_hierarchy.md").read_text()
    assert "| No-Global (w+f) | measured |" in hier and "| AHA (w+f+g) | measured |" in hier
    assert "398" in hier and "**0.150**" in hier and "0.135" in hier
    fusion = (out / "fusion.md").read_text()
    for label, val in (("No-fusion", "0.160"), ("Nearest", "0.170"), ("Weighted", "0.152"), ("Mean", "0.150")):
        assert f"| {label} | measured |" in fusion and val in fusion
        assert f"| {label} | reported |" in fusion
    assert "Time" not in fusion.splitlines()[2]


def test_empty_leaderboard_shows_every_measured_row_missing():
    tables = build_tables([], load_reference(REFERENCE), [])
    for t in tables.values():
        sources = [r.source for r in t.rows]
        assert sources.count("reported") == sources.count("missing") == len(sources) // 2
        md = render_markdown(t)
        assert "measured" not in [c.strip() for ln in md.splitlines() for c in ln.split("|")]


def test_timing_filters_pick_the_device(small_leaderboard):
    from omnibench.eval.tables import load_timings

    tmp, lb, timings = small_leaderboard
    from omnibench.eval.leaderboard import read_leaderboard

    rows = read_leaderboard(lb)
    t = build_tables(rows, load_reference(REFERENCE), load_timings(timings), timing_backend="onnxruntime")
    md = render_markdown(t["ablation_hierarchy"])
    assert "398" in md and "412.5" not in md  # only the onnxruntime timing (no-global) is used
    t2 = build_tables(rows, load_reference(REFERENCE), load_timings(timings), timing_device="Orin")
    assert "412.5" not in render_markdown(t2["main"]) and "none recorded" in render_markdown(t2["main"])
