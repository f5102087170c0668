"""``omnibench tables``: the paper's three tables regenerated, paper rows beside measured rows."""

from __future__ import annotations

from omnibench.cli._style import add_output_options, info, print_json

ORDER = 60


def register(sub) -> None:
    p = sub.add_parser(
        "tables", help="regenerate the paper's tables (LaTeX + Markdown) from the leaderboards",
        description="Write main.{tex,md} (zero-shot comparison), ablation_hierarchy.{tex,md} (No-Global vs AHA) "
                    "and fusion.{tex,md} (fusion strategies) into --out. Paper numbers come from the paper's "
                    "reference table that ships with omnibench and are labelled reported; measured rows come "
                    "from --leaderboard, only when measured on the table's data and protocol (2D-3D-S zero-shot "
                    "for main, HM3D test for the others; a method never measured shows as missing); other "
                    "measured data gets tables of its own (TABLE.DATASET.{tex,md}), common-mask rows "
                    "TABLE.common-mask; times from --timings, only of the same method, variant, preset and input "
                    "size.")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--leaderboard", default=None, metavar="CSV",
                   help="measured results written by 'omnibench eval' (default: none, every measured row "
                        "shows as missing)")
    p.add_argument("--reference", default=None, metavar="CSV",
                   help="the paper's reported numbers (default: the table shipped with omnibench, identical "
                        "to leaderboard/paper_reference.csv of the source tree)")
    p.add_argument("--timings", default=None, metavar="CSV",
                   help="measured timings written by 'omnibench bench' (default: none, no measured times)")
    p.add_argument("--dataset", default=None, help="only measured rows on this dataset name")
    p.add_argument("--split", default=None, help="only measured rows of this split")
    p.add_argument("--timing-device", default=None, help="only timings whose device contains this text (e.g. 4090, Orin)")
    p.add_argument("--timing-backend", default=None, help="only timings of this backend (torch, onnxruntime, tensorrt)")
    p.add_argument("--print", dest="show", action="store_true", help="also print the Markdown tables")
    p.add_argument("--json", action="store_true", help="print the written files (and with --print their "
                                                      "Markdown) as JSON")
    add_output_options(p, progress=False)
    p.set_defaults(func=run)


def run(args) -> int:
    from omnibench.errors import InputError
    from omnibench.eval.leaderboard import read_leaderboard
    from omnibench.eval.tables import load_reference, load_timings, write_tables
    from omnibench.fs.guard import output_folder

    from pathlib import Path

    for flag, path in (("--leaderboard", args.leaderboard), ("--timings", args.timings)):
        if path is not None and not Path(path).is_file():
            raise InputError(f"{flag} {path}: file not found")
    output_folder(args.out, "--out", create=False)
    measured = read_leaderboard(args.leaderboard) if args.leaderboard else []
    timings = load_timings(args.timings) if args.timings else []
    reference = load_reference(args.reference) if args.reference else load_reference()
    paths = write_tables(args.out, measured, reference, timings, dataset=args.dataset, split=args.split,
                         timing_device=args.timing_device, timing_backend=args.timing_backend)
    if args.json:
        print_json({"files": [str(p) for p in paths],
                    "markdown": {str(p): p.read_text() for p in paths if args.show and p.suffix == ".md"},
                    "leaderboard": args.leaderboard, "timings": args.timings})
        return 0
    if not args.leaderboard:
        info(args, "note: no --leaderboard given; measured rows show as missing")
    for p in paths:
        info(args, p)
        if args.show and p.suffix == ".md":
            print(p.read_text())
    return 0
