"""``omnibench tables``: the paper's three tables regenerated, paper rows beside measured rows."""

from __future__ import annotations

import argparse

ORDER = 60


def register(sub) -> None:
    p = sub.add_parser(
        "tables", help="regenerate the paper's tables (LaTeX + Markdown) from the leaderboards",
        description="Write main.{tex,md} (zero-shot comparison), ablation_hierarchy.{tex,md} (No-Global vs AHA) "
                    "and fusion.{tex,md} (fusion strategies) into --out. Paper numbers come from "
                    "paper_reference.csv and are labelled reported; measured rows come from the leaderboard, "
                    "only when measured on the table's data and protocol (2D-3D-S zero-shot for main, HM3D test "
                    "for the others; a method never measured shows as missing); other measured data gets "
                    "tables of its own (TABLE.DATASET.{tex,md}), common-mask rows TABLE.common-mask; times "
                    "from timings.csv, only of the same method, variant, preset and input size.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--leaderboard", default="leaderboard/leaderboard.csv", help="measured results (omnibench eval)")
    p.add_argument("--reference", default="leaderboard/paper_reference.csv", help="the paper's reported numbers")
    p.add_argument("--timings", default="leaderboard/timings.csv", help="measured timings (omnibench bench)")
    p.add_argument("--dataset", default=None, help="only measured rows on this dataset name")
    p.add_argument("--split", default=None, help="only measured rows of this split")
    p.add_argument("--timing-device", default=None, help="only timings whose device contains this text (e.g. 4090, Orin)")
    p.add_argument("--timing-backend", default=None, help="only timings of this backend (torch, onnxruntime, tensorrt)")
    p.add_argument("--out", default="leaderboard/tables", help="output folder")
    p.add_argument("--print", dest="show", action="store_true", help="also print the Markdown tables")
    p.set_defaults(func=run)


def run(args) -> int:
    from omnibench.eval.leaderboard import read_leaderboard
    from omnibench.eval.tables import load_reference, load_timings, write_tables

    paths = write_tables(args.out, read_leaderboard(args.leaderboard), load_reference(args.reference),
                         load_timings(args.timings), dataset=args.dataset, split=args.split,
                         timing_device=args.timing_device, timing_backend=args.timing_backend)
    for p in paths:
        print(p)
        if args.show and p.suffix == ".md":
            print(p.read_text())
    return 0
