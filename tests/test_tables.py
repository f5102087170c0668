"""``omnibench tables``: the paper's three tables with reported and measured rows side by side."""

import csv
import re
from pathlib import Path

import pytest

from omnibench.eval.leaderboard import append_rows, leaderboard_columns
from omnibench.eval.tables import build_tables, load_reference, render_markdown

REPO = Path(__file__).resolve().parent.parent
REFERENCE = REPO / "leaderboard" / "paper_reference.csv"
PAPER_TEX = Path("/work/shared/paper/FastViDAR.tex")


def lb_row(method, abs_rel, variant="", mode="fused", fusion="mean", alignment="none", date="2026-01-01T00:00:00",
           dataset="s2d3ds-zeroshot", paper_data=None, preset="", input_size="4x320x640", mask="per-method"):
    r = {c: "" for c in leaderboard_columns()}
    r.update(method=method, variant=variant, mode=mode, fusion=fusion, alignment=alignment, dataset=dataset,
             split="test", n_groups="8", abs_rel=str(abs_rel), rmse=str(abs_rel * 3), log10=str(abs_rel / 3),
             delta1=str(1 - abs_rel), delta2="0.99", delta3="1.0", coverage="0.97", source="measured", date=date,
             paper_data=dataset if paper_data is None else paper_data, preset=preset, input_size=input_size,
             mask=mask, averaging="scene", range_cap="none", min_depth="none", clamp="none", area_weighting="none",
             eps="1e-06", limit="none", run_id=f"{dataset}-{method}-{variant}-{mode}-{fusion}-{alignment}-{mask}-{date}")
    return r


def fv(abs_rel, dataset, **kw):
    kw.setdefault("variant", "aha")
    kw.setdefault("preset", "base")
    return lb_row("fastvidar", abs_rel, dataset=dataset, **kw)


@pytest.fixture
def small_leaderboard(tmp_path):
    """A leaderboard with 2D-3D-S-like (Table III's data), HM3D-like (Tables I-II) and demo rows."""
    lb = tmp_path / "leaderboard.csv"
    s2, hm, demo = "s2d3ds-zeroshot", "hm3d-test", "demo"
    append_rows(lb, [
        lb_row("vggt", 0.61), lb_row("vggt", 0.31, alignment="median"),
        lb_row("lightstereo", 0.22),
        fv(0.5, s2, date="2025-01-01T00:00:00"),  # older: superseded
        fv(0.15, s2),
        lb_row("sgbm", 0.4),
        fv(0.14, hm), fv(0.18, hm, variant="no-global"), fv(0.16, hm, mode="per-view", fusion="none"),
        fv(0.17, hm, fusion="nearest"), fv(0.152, hm, fusion="weighted"),
        fv(0.145, hm, mask="common"),
        {**fv(0.141, hm), "splat": "paper", "run_id": "hm-paper-splat"},
        fv(0.36, demo, paper_data="", preset="tiny", input_size="4x64x128"),
        fv(0.35, demo, paper_data="", preset="tiny", input_size="4x64x128", fusion="nearest"),
        lb_row("sgbm", 0.21, dataset=demo, paper_data="", input_size="4x64x128"),
    ])
    timings = tmp_path / "timings.csv"
    cols = ["method", "variant", "preset", "weights", "backend", "device", "precision", "frames", "height", "width",
            "warmup", "iters", "median_ms", "p90_ms", "mean_ms", "std_ms", "fps", "e2e_median_ms", "e2e_p90_ms",
            "e2e_mean_ms", "peak_mem_mb", "threads", "driver", "versions", "power_mode", "source", "date", "git_commit"]
    with open(timings, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        base = {**{c: "" for c in cols}, "method": "fastvidar", "device": "dev CPU X", "precision": "fp32",
                "frames": "4", "height": "320", "width": "640", "iters": "100", "source": "measured",
                "date": "2026-01-02"}
        w.writerow({**base, "variant": "aha", "preset": "base", "backend": "torch", "median_ms": "412.5"})
        w.writerow({**base, "variant": "no-global", "preset": "base", "backend": "onnxruntime", "median_ms": "398"})
        # VGGT times at its own protocol size (4 x 518 x 518), whatever the ERP data's size
        w.writerow({**base, "method": "vggt", "height": "518", "width": "518", "backend": "torch",
                    "median_ms": "1200.5"})
        # the tiny preset timed at another input size than the demo rows: never their Time
        w.writerow({**base, "variant": "aha", "preset": "tiny", "backend": "onnxruntime", "median_ms": "3483.4",
                    "date": "2026-01-03"})
    return tmp_path, lb, timings


def _lines(md):
    return {tuple(c.strip() for c in ln.strip("|").split("|")[:2]): ln for ln in md.splitlines() if ln.startswith("|")}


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
    lines = _lines(main_md)
    # paper rows are reported, with the paper's numbers
    assert "0.557" in lines[("VGGT", "reported")] and "120" in lines[("VGGT", "reported")]
    assert "**0.119**" in lines[("FastViDAR", "reported")]
    # measured rows carry our numbers, the latest row wins, time from the timing of the same preset and size
    assert "0.150" in lines[("FastViDAR", "measured")] and "412.5" in lines[("FastViDAR", "measured")]
    assert "| per-method | none |" in lines[("FastViDAR", "measured")]
    assert "0.500" not in main_md
    assert "0.610" in lines[("VGGT", "measured")] and "1200.5" in lines[("VGGT", "measured")]
    # never measured -> missing in every cell (no Time either), never the paper's number
    om = lines[("OmniStereo", "missing")]
    assert "0.619" not in om and not any(ch.isdigit() for ch in om)
    # extras: a labelled median-aligned VGGT row and SGBM; a row with no timing of its kind is "not timed"
    assert "| median |" in lines[("VGGT (median-aligned)", "measured")] and ("SGBM", "measured") in lines
    assert "not timed" in lines[("SGBM", "measured")]
    assert "dev CPU X" in main_md and "torch" in main_md
    # nothing from the HM3D-like or demo data enters Table III
    assert "0.140" not in main_md and "0.360" not in main_md and "0.210" not in main_md
    tex = (out / "main.tex").read_text()
    assert r"\toprule" in tex and r"\midrule" in tex and r"\bottomrule" in tex
    # best measured AbsRel (FastViDAR 0.150) bold; best reported (0.119) bold; LightStereo 0.220 not bold
    assert r"\textbf{0.150}" in tex and r"\textbf{0.119}" in tex and r"\textbf{0.220}" not in tex

    hier = (out / "ablation_hierarchy.md").read_text()
    hl = _lines(hier)
    assert "0.180" in hl[("No-Global (w+f)", "measured")] and "398" in hl[("No-Global (w+f)", "measured")]
    assert "0.140" in hl[("AHA (w+f+g)", "measured")] and "412.5" in hl[("AHA (w+f+g)", "measured")]
    assert "0.135" in hier and "0.150" not in hier and "0.145" not in hier
    fusion = (out / "fusion.md").read_text()
    for label, val in (("No-fusion", "0.160"), ("Nearest", "0.170"), ("Weighted", "0.152"), ("Mean", "0.140")):
        assert f"| {label} | measured |" in fusion and val in _lines(fusion)[(label, "measured")]
        assert f"| {label} | reported |" in fusion
    assert "Time" not in fusion.splitlines()[2] and "0.360" not in fusion
    # the common-mask row gets a table of its own, beside the paper's rows
    common = (out / "fusion.common-mask.md").read_text()
    assert "0.145" in _lines(common)[("Mean", "measured")] and "| common |" in common
    assert "| Mean | reported |" in common and "0.145" not in fusion
    # so does the paper-splat row; the default table keeps the footprint rule's
    paper_splat = (out / "fusion.paper-splat.md").read_text()
    assert "0.141" in _lines(paper_splat)[("Mean", "measured")] and "0.141" not in fusion
    assert "fusion splatting: paper" in paper_splat

    # demo data: tables of their own, same columns, no reported rows, no borrowed timing
    demo_main = (out / "main.demo.md").read_text()
    dl = _lines(demo_main)
    assert "0.360" in dl[("FastViDAR", "measured")] and "not timed" in dl[("FastViDAR", "measured")]
    assert "3483.4" not in demo_main and "reported" not in demo_main and "demo:test" in demo_main
    assert "not comparable" in demo_main
    assert demo_main.splitlines()[2] == main_md.splitlines()[2]  # the same columns
    demo_fusion = (out / "fusion.demo.md").read_text()
    assert "0.350" in _lines(demo_fusion)[("Nearest", "measured")]
    # only what was measured on the demo data: no "missing" rows of methods never run on it
    assert ("Weighted", "missing") not in _lines(demo_fusion) and "missing" not in demo_fusion
    assert not any(src == "missing" for _, src in dl)
    # titled by its data and methods, never by the paper's caption
    assert demo_main.startswith("**FastViDAR, SGBM on demo:test, columns as the paper's Table III (not the paper's data")
    assert "2D-3D-S" not in demo_main.splitlines()[0]
    assert main_md.startswith("**Table III of the paper: Performance and efficiency comparison on 2D-3D-S")


def test_measured_rows_off_the_paper_protocol_never_enter_paper_tables():
    rows = [fv(0.14, "hm3d-test")]
    capped = fv(0.11, "hm3d-test", date="2026-02-01T00:00:00")
    capped.update(range_cap="10.0", run_id="capped")
    t = build_tables(rows + [capped], load_reference(REFERENCE), [])
    assert "0.140" in render_markdown(t["fusion"]) and "0.110" not in render_markdown(t["fusion"])
    other = [k for k in t if k.startswith("fusion.")]
    assert other == ["fusion.hm3d-test"] and "range cap 10.0" in render_markdown(t["fusion.hm3d-test"])


def test_paper_data_of_manifests():
    from omnibench.eval.paper_data import paper_data_of

    hm = {"scenes": [{"dataset": "hm3d", "split": "test"}] * 2, "config": {"rig": "random"}}
    s2 = {"scenes": [{"dataset": "s2d3ds", "split": "test"}], "config": {"rig": "s2d3ds-ring"}}
    assert paper_data_of(hm) == "hm3d-test" and paper_data_of(s2) == "s2d3ds-zeroshot"
    assert paper_data_of({**s2, "config": {"rig": "random"}}) == ""
    assert paper_data_of({"scenes": [{"dataset": "hm3d", "split": "train"}]}) == ""
    assert paper_data_of({"scenes": [{"dataset": "demo", "split": "test"}]}) == "" and paper_data_of({}) == ""


def test_empty_leaderboard_shows_every_measured_row_missing():
    tables = build_tables([], load_reference(REFERENCE), [])
    for t in tables.values():
        sources = [r.source for r in t.rows]
        assert sources.count("reported") == sources.count("missing") == len(sources) // 2
        assert all(c.text == "missing" for r in t.rows if r.source == "missing" for c in r.cells)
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
    assert "not timed" in _lines(render_markdown(t2["main"]))[("FastViDAR", "measured")]


def test_every_protocol_setting_is_checked_from_the_row():
    """A row enters a paper table only when each recorded setting is the paper's; each deviation (or a
    setting the row does not record) sends it to a table of its own that names the deviation."""
    from omnibench.eval.tables import PAPER_PROTOCOL

    ok = fv(0.14, "hm3d-test")
    off = {"eps": "0.5", "range_cap": "10.0", "min_depth": "0.1", "clamp": "0.1:10", "mask": "weird",
           "averaging": "group", "area_weighting": "cos_lat", "limit": "4"}
    assert set(off) == {col for col, _, _ in PAPER_PROTOCOL}
    for col, value in off.items():
        for v, said in ((value, f"{col.replace('_', ' ')} {value}"), ("", f"{col.replace('_', ' ')} not recorded")):
            bad = {**fv(0.0777, "hm3d-test", date="2026-02-01T00:00:00"), col: v, "run_id": f"{col}-{v}"}
            t = build_tables([ok, bad], load_reference(REFERENCE), [])
            hier = render_markdown(t["ablation_hierarchy"])
            assert "0.140" in _lines(hier)[("AHA (w+f+g)", "measured")], (col, v)
            assert "0.078" not in hier, (col, v)  # the later, better row stays out of Table I
            own = [render_markdown(x) for k, x in t.items() if k.startswith("ablation_hierarchy.") and "0.078" in
                   render_markdown(x)]
            assert len(own) == 1 and said in own[0].splitlines()[0] and "under another protocol" in own[0], (col, v)


def test_eps_half_row_stays_out_of_table_one(tmp_path):
    """An ``omnibench eval --eps 0.5`` row, as the leaderboard writes it, never enters Table I."""
    from omnibench.eval.leaderboard import read_leaderboard, summary_row
    from omnibench.eval.metrics import MetricConfig
    from omnibench.eval.protocol import EvalConfig

    summary = {"abs_rel": 0.1, "rmse": 0.3, "log10": 0.04, "delta1": 0.9, "delta2": 0.95, "delta3": 0.99,
               "coverage": 1.0, "n_groups": 3, "n_scenes": 2}
    data = {"dataset": "hm3d-test", "paper_data": "hm3d-test", "input_size": "4x320x640"}
    desc = {"variant": "aha", "preset": "base"}
    rows = [summary_row("fastvidar", desc, summary, EvalConfig(metrics=MetricConfig(eps=e), limit=lim), data)
            for e, lim in ((1e-6, None), (0.5, None), (1e-6, 2))]
    assert [r["limit"] for r in rows] == ["none", "none", "2"] and rows[1]["eps"] == "0.5"
    lb = tmp_path / "lb.csv"
    append_rows(lb, rows[1:])
    t = build_tables(read_leaderboard(lb), load_reference(REFERENCE), [])
    assert ("AHA (w+f+g)", "missing") in _lines(render_markdown(t["ablation_hierarchy"]))
    append_rows(lb, rows[:1])
    t = build_tables(read_leaderboard(lb), load_reference(REFERENCE), [])
    assert ("AHA (w+f+g)", "measured") in _lines(render_markdown(t["ablation_hierarchy"]))
    others = " ".join(render_markdown(x).splitlines()[0] for k, x in t.items() if k.startswith("ablation_hierarchy."))
    assert "eps 0.5 (the paper's: 1e-06)" in others and "limit 2 (the paper's: none" in others


def test_old_leaderboard_without_the_new_columns_reads(tmp_path):
    """A leaderboard written before ``limit`` / ``splat_ranges`` existed still reads; its rows, whose
    split completeness is not recorded, stay out of the paper tables."""
    from omnibench.eval.leaderboard import read_leaderboard

    cols = [c for c in leaderboard_columns() if c not in ("limit", "splat_ranges")]
    lb = tmp_path / "old.csv"
    with open(lb, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        w.writerow(fv(0.14, "hm3d-test"))
    rows = read_leaderboard(lb)
    assert rows[0]["limit"] == "" and rows[0]["abs_rel"] == "0.14"
    t = build_tables(rows, load_reference(REFERENCE), [])
    assert "0.140" not in render_markdown(t["ablation_hierarchy"])
    assert "limit not recorded" in render_markdown(t["ablation_hierarchy.hm3d-test"])
