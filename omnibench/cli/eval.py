"""``omnibench eval``: score methods on a dataset under the paper's protocol (docs/design.md §7)."""

from __future__ import annotations

import argparse

from omnibench.cli._style import LazyBar, add_output_options, info, print_json, show_progress

ORDER = 40


def add_protocol_args(p: argparse.ArgumentParser) -> None:
    """Protocol options shared by ``eval`` and ``figures``."""
    p.add_argument("--split", default=None, help="only groups of this split (default: every group)")
    p.add_argument("--mode", choices=("fused", "per-view"), default="fused",
                   help="fused: all views' predictions in view 0's frame vs view 0's whole-sphere GT (the "
                        "paper's tables); per-view: each view in its own frame")
    p.add_argument("--fusion", choices=("mean", "nearest", "weighted", "none"), default="mean",
                   help="how per-view predictions are fused into view 0 (mean is the paper's); none = "
                        "no fusion, each view scored in its own frame (the paper's No-fusion row)")
    p.add_argument("--splat", choices=("footprint", "paper"), default="footprint",
                   help="splatting rule of the ERP fusion: footprint (omnibench's: k from the source pixel's "
                        "magnification, tangent-plane ranges) or paper (FastViDAR §III-C: k from distance only, "
                        "amin depth, sum/count colour); see docs/eval.md")
    p.add_argument("--splat-ranges", default=None, metavar="R7,R5,R3",
                   help="--splat paper only: its three distance thresholds in metres at 320 ERP rows (k = 7, 5, 3 "
                        "nearer than each, else 1; scaled by H/320), e.g. 0.5,0.9,1.6; choose them on training or "
                        "validation data (benchmarks/bench_splat_ranges.py); default 0.125,0.25,0.5")
    p.add_argument("--mask", choices=("per-method", "common"), default="per-method",
                   help="per-method: M = GT-valid ∧ method-available; common: one M for all --method values "
                        "per group (the paper's 'same M for all methods')")
    p.add_argument("--align", choices=("none", "median"), default="none",
                   help="none (metric) or median scale per item (scale-free methods, e.g. VGGT)")
    p.add_argument("--average", choices=("scene", "group"), default="scene",
                   help="scene: mean over each scene's groups, then over scenes (the paper's); "
                        "group: mean over groups")
    p.add_argument("--max-range", type=float, default=None, metavar="M",
                   help="GT range cap in metres: pixels with GT > M are not scored (default: none)")
    p.add_argument("--min-range", type=float, default=None, metavar="M",
                   help="pixels with GT range < M metres are not scored (default: none)")
    p.add_argument("--clamp", default=None, metavar="LO:HI",
                   help="clamp predictions to [LO, HI] metres before scoring, e.g. 0.1:10 (either side may be "
                        "empty; default: no clamping)")
    p.add_argument("--area-weighting", action="store_true",
                   help="weight pixels by cos(latitude), normalised by the sum of weights (default: off)")
    p.add_argument("--eps", type=float, default=1e-6, help="ε in AbsRel's denominator")
    p.add_argument("--limit", type=int, default=None, metavar="N", help="evaluate at most N groups")


def add_method_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--method", action="append", required=True, metavar="NAME",
                   help="method to evaluate (repeatable); see 'omnibench eval --list-methods'")
    p.add_argument("--checkpoint", default=None, help="fastvidar: run directory or .safetensors file")
    p.add_argument("--weights", default=None, help="baselines: local weight file/folder")
    p.add_argument("--repo", default=None, help="baselines: path of the method's own checkout")
    p.add_argument("--pred-dir", default=None, help="predictions: DIR/<scene_id>/<index>/view<k>.exr")
    p.add_argument("--device", default=None,
                   help="torch device of the network methods, e.g. cpu, cuda, cuda:1 (default: CUDA when torch "
                        "sees a GPU, else CPU; omnistereo needs CUDA; sgbm always runs on the CPU)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="a method-specific setting passed to the adapter (repeatable), e.g. "
                        "sgbm_block_size=7, rectification=pinhole, finetuned=true, oversample=1.5, "
                        "vggt_points=depth; see docs/baselines.md")


def parse_clamp(text: str | None) -> tuple[float | None, float | None]:
    from omnibench.errors import InputError

    if not text:
        return None, None
    if ":" not in text:
        raise InputError(f"--clamp {text!r}: expected LO:HI in metres, e.g. 0.1:10")
    lo, hi = text.split(":", 1)
    try:
        return (float(lo) if lo.strip() else None), (float(hi) if hi.strip() else None)
    except ValueError:
        raise InputError(f"--clamp {text!r}: LO and HI must be numbers (metres)") from None


def parse_splat_ranges(text: str | None) -> tuple[float, float, float] | None:
    """``--splat-ranges R7,R5,R3`` -> three floats (metres); None when not given."""
    from omnibench.errors import InputError

    if text is None:
        return None
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise InputError(f"--splat-ranges {text!r}: expected three numbers in metres, e.g. 0.5,0.9,1.6") from None
    if len(vals) != 3:
        raise InputError(f"--splat-ranges {text!r}: expected three comma-separated distances (k = 7, 5, 3), "
                         f"got {len(vals)}")
    return vals  # type: ignore[return-value]


def config_from_args(args):
    from omnibench.errors import InputError
    from omnibench.eval.metrics import MetricConfig
    from omnibench.eval.protocol import EvalConfig

    lo, hi = parse_clamp(args.clamp)
    try:
        mc = MetricConfig(eps=args.eps, min_depth=args.min_range, max_depth=args.max_range, clamp_min=lo,
                          clamp_max=hi, area_weighting=args.area_weighting)
    except ValueError as e:
        raise InputError(str(e)) from None
    return EvalConfig(mode=args.mode, fusion=args.fusion, mask=args.mask, align=args.align, average=args.average,
                      split=args.split, limit=args.limit, metrics=mc, splat=getattr(args, "splat", "footprint"),
                      splat_ranges=parse_splat_ranges(getattr(args, "splat_ranges", None)))


def method_options(args) -> dict:
    from omnibench.errors import InputError

    from omnibench.cli._args import key_values
    from omnibench.methods.options import PROTOCOL_SETTINGS

    options = {"checkpoint": args.checkpoint, "weights": args.weights, "repo": args.repo,
               "pred_dir": args.pred_dir, "device": args.device, "threads": args.threads}
    for key, value in key_values(getattr(args, "option", None), "--option").items():
        key = key.replace("-", "_")
        if key in options or key in PROTOCOL_SETTINGS:
            raise InputError(f"--option {key}: use the dedicated --{key.replace('_', '-')} flag")
        options[key] = value
    return options


def register(sub) -> None:
    p = sub.add_parser(
        "eval", help="evaluate methods on a dataset; writes per_group.csv and leaderboard rows",
        description="Score one or more methods on an omnibench dataset under the paper's protocol "
                    "(metrics on the ERP grid under M = GT-valid ∧ method-available). Writes OUT/per_group.csv "
                    "(one row per method, group and view), appends one summary row per method to the "
                    "leaderboard, and resumes an interrupted run without counting anything twice.")
    p.add_argument("--list-methods", action="store_true", help="list the registered methods and exit")
    p.add_argument("--data", help="dataset folder (manifest.json + shards/) (required unless --list-methods)")
    p.add_argument("--out", help="output folder (per_group.csv, eval_config.json, figures/) "
                                 "(required unless --list-methods)")
    p.add_argument("--leaderboard", default=None, metavar="CSV",
                   help="leaderboard CSV to append to (default: OUT/leaderboard.csv; give one shared file to "
                        "gather several runs for 'omnibench tables')")
    p.add_argument("--no-leaderboard", action="store_true", help="do not write leaderboard rows")
    p.add_argument("--save-predictions", default=None, metavar="DIR",
                   help="write each method's predictions as DIR/<scene_id>/<index>/view<k>.exr "
                        "(DIR/<method>/... with several methods), re-scorable with --method predictions")
    p.add_argument("--figures", type=int, default=0, metavar="N", help="PNG panels for the first N groups")
    p.add_argument("--json", action="store_true", help="print the summary rows and run facts as JSON")
    p.add_argument("--export-ply", action="store_true", help="with --figures: fused coloured point clouds")
    p.add_argument("--force", action="store_true",
                   help="recompute instead of stopping when OUT holds rows made with another protocol, dataset "
                        "content, method settings, checkpoint or prediction files")
    p.add_argument("--ply-gt", action="store_true",
                   help="with --export-ply: also view 0's ground-truth cloud (GROUP_gt.ply, same frame and units)")
    add_method_args(p)
    add_protocol_args(p)
    add_output_options(p)
    # --method is required unless --list-methods: checked in run()
    for a in p._actions:
        if a.dest == "method":
            a.required = False
            a.help += " (required unless --list-methods)"
    p.set_defaults(func=run)


def leaderboard_path(args):
    """The leaderboard CSV ``eval`` appends to: --leaderboard, else OUT/leaderboard.csv; None with
    --no-leaderboard."""
    from pathlib import Path

    if args.no_leaderboard:
        return None
    if args.leaderboard is None:
        return Path(args.out) / "leaderboard.csv"
    from omnibench.fs.guard import given_path

    return given_path(args.leaderboard, "--leaderboard")


def run(args) -> int:
    from omnibench.errors import InputError
    from omnibench.methods.registry import available_methods

    if args.list_methods:
        if args.json:
            print_json({name: entry.help for name, entry in available_methods().items()})
            return 0
        for name, entry in available_methods().items():
            print(f"{name:14s} {entry.help}")
        return 0
    if not args.method or not args.data or not args.out:
        raise InputError("eval needs --method NAME, --data DIR and --out DIR")
    from omnibench.eval.runner import run_eval

    config = config_from_args(args)
    leaderboard = leaderboard_path(args)
    with LazyBar(show_progress(args), desc="eval", unit="group") as bar:
        res, rows = run_eval(args.method, args.data, args.out, config, method_options(args),
                             leaderboard=leaderboard,
                             save_predictions=args.save_predictions, figures=args.figures,
                             export_ply=args.export_ply, ply_ground_truth=args.ply_gt, progress=bar.show,
                             force=args.force)
    from omnibench.eval.leaderboard import format_table

    if args.json:
        print_json({"rows": rows, "groups": res.n_groups_selected, "groups_computed": res.n_groups_computed,
                    "groups_reused": res.n_groups_reused, "per_group_csv": res.per_group_csv,
                    "leaderboard": leaderboard, "warnings": res.warnings, "figures": res.figures,
                    "point_clouds": res.point_clouds})
        return 0
    print(format_table(rows))
    info(args, f"\n{res.n_groups_selected} groups ({res.n_groups_computed} computed, {res.n_groups_reused} reused "
         f"from {res.per_group_csv})")
    if leaderboard is not None:
        info(args, f"leaderboard: {leaderboard}")
    if res.warnings:
        import sys

        print(f"{len(res.warnings)} warning(s):", file=sys.stderr)
        for w in res.warnings[:10]:
            print(f"  {w}", file=sys.stderr)
        if len(res.warnings) > 10:
            print(f"  ... and {len(res.warnings) - 10} more", file=sys.stderr)
    if res.figures:
        info(args, f"figures: {res.figures[0].parent} ({len(res.figures)} PNG)")
    if res.point_clouds:
        info(args, f"point clouds: {len(res.point_clouds)} PLY in {res.point_clouds[0].parent}")
    return 0
