"""``omnibench figures``: qualitative panels (input, GT, prediction, error, fused) for a few groups."""

from __future__ import annotations

from omnibench.cli._style import LazyBar, add_output_options, show_progress

ORDER = 61


def register(sub) -> None:
    from omnibench.cli.eval import add_method_args, add_protocol_args

    p = sub.add_parser(
        "figures", help="error-map figures like the paper's Fig. 2/6 (PNG) and fused point clouds (PLY)",
        description="Run the methods on the first N groups of a dataset and write one PNG per group: the "
                    "FOV-masked input ERP per view, GT, each method's prediction and error map (δ<1.25 pixels "
                    "dark blue) and the fused depth in view 0's frame. Scores are not written (use 'eval').")
    p.add_argument("--data", required=True, help="dataset folder")
    p.add_argument("--out", required=True, help="output folder (PNG/PLY go to OUT/figures/)")
    p.add_argument("--figures", type=int, default=4, metavar="N", help="PNG panels for the first N groups")
    p.add_argument("--export-ply", action="store_true", help="also write the fused coloured point clouds")
    p.add_argument("--ply-gt", action="store_true",
                   help="with --export-ply: also view 0's ground-truth cloud (GROUP_gt.ply, same frame and units)")
    add_method_args(p)
    add_protocol_args(p)
    add_output_options(p)
    p.set_defaults(func=run)


def run(args) -> int:
    import dataclasses
    import tempfile


    from pathlib import Path

    from omnibench.cli.eval import config_from_args, method_options
    from omnibench.eval.runner import run_eval
    from omnibench.fs.atomic import atomic_write_bytes
    from omnibench.data.manifest import dataset_inputs
    from omnibench.fs.guard import output_folder, refuse_overlap

    output_folder(args.out, "--out", create=False)
    refuse_overlap({"--out": args.out}, dataset_inputs(args.data))
    config = dataclasses.replace(config_from_args(args), limit=args.figures)
    bar = LazyBar(show_progress(args), desc="figures", unit="group", total=args.figures)

    # the scores go to a scratch folder; only the figures are kept
    with tempfile.TemporaryDirectory(prefix="omnibench-figures-") as tmp:
        with bar:
            res, _ = run_eval(args.method, args.data, tmp, config, method_options(args), leaderboard=None,
                              figures=args.figures, export_ply=args.export_ply, ply_ground_truth=args.ply_gt,
                              progress=lambda done, total, gid: bar.show(done))
        dst = output_folder(Path(args.out) / "figures", "--out")
        written = []
        for f in [*res.figures, *res.point_clouds]:
            written.append(atomic_write_bytes(dst / f.name, f.read_bytes()))
    for f in written:
        print(f)
    return 0
