"""``omnibench bench``: time a method (batch 1, warm-up, synchronised clocks) into the timings table,
or import trtexec results from a Jetson.

Two forms, one command:

    omnibench bench [run] --method fastvidar --model-size base --variant aha --device cpu --backend torch ...
    omnibench bench import-trtexec --log trtexec.log [--times times.json] --device "Jetson Orin NX 16GB" \\
        --power-mode MAXN --nvpmodel "$(nvpmodel -q)" --method fastvidar

``bench`` with no action means ``run``. See docs/deploy.md.
"""

from __future__ import annotations

import argparse

from omnibench.cli._args import seed
from omnibench.cli._style import add_output_options, info, show_progress

ORDER = 60

_ACTIONS = ("run", "import-trtexec")


def _add_run_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("what to time")
    g.add_argument("--method", default="fastvidar",
                   help="registered method (fastvidar, sgbm, vggt, lightstereo, ...)")
    g.add_argument("--model-size", default="tiny", choices=("tiny", "small", "base"), help="FastViDAR size")
    g.add_argument("--variant", default="aha", choices=("aha", "no-global", "window", "full"), help="FastViDAR variant")
    g.add_argument("--checkpoint", default=None,
                   help="checkpoint file or run directory; without it the architecture is timed with random "
                        "weights (labelled weights=random)")
    g.add_argument("--repo", default=None, help="checkout of a baseline (VGGT clone, OpenStereo v2) for its architecture")
    g.add_argument("--frames", type=int, default=None, help="views per group S (default: the method's protocol, 4)")
    g.add_argument("--height", type=int, default=None,
                   help="image height (default: the method's protocol size: 320 for FastViDAR/SGBM/OmniStereo "
                        "ERP 640x320, 518 for VGGT, 512 for LightStereo)")
    g.add_argument("--width", type=int, default=None, help="image width (default 2*height for ERP methods)")
    h = p.add_argument_group("how")
    h.add_argument("--device", default="cpu", help="cpu or cuda[:N]")
    h.add_argument("--precision", default="fp32", choices=("fp32", "fp16", "bf16"), help="compute precision")
    h.add_argument("--backend", default="torch", choices=("torch", "onnxruntime", "tensorrt"),
                   help="torch, onnxruntime (fresh ONNX export + parity check), tensorrt (engine "
                        "built from that export; needs TensorRT and CUDA)")
    h.add_argument("--threads", type=int, default=None, help="CPU threads for torch / onnxruntime (default: torch's)")
    h.add_argument("--warmup", type=int, default=None, help="warm-up calls (default: 10 or 2 s, first of)")
    h.add_argument("--iters", type=int, default=None,
                   help="timed calls, exactly (wins over --min-runs/--min-seconds)")
    h.add_argument("--min-runs", type=int, default=100,
                   help="stopping rule without --iters: at least this many calls and --min-seconds")
    h.add_argument("--min-seconds", type=float, default=10.0, help="... and at least this many seconds")
    h.add_argument("--end-to-end", action="store_true",
                   help="also time end-to-end: host uint8 images -> network -> ERP fusion -> host")
    h.add_argument("--fusion", default="mean", choices=("mean", "nearest", "weighted"),
                   help="fusion strategy for --end-to-end (mean is the paper's)")
    h.add_argument("--workdir", default=None, help="keep the ONNX/engine files here (default: a temporary folder)")
    h.add_argument("--seed", type=seed, default=0, help="seed of the random weights and inputs")
    _add_table_options(p)


def _add_table_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--timings", default=None, metavar="CSV",
                   help="timings table to append the row to (default: none, the row is printed only), "
                        "e.g. leaderboard/timings.csv of a checkout")
    p.add_argument("--no-write", action="store_true", help="print the row only, even with --timings")
    add_output_options(p)


def _add_import_options(p: argparse.ArgumentParser) -> None:
    src = p.add_argument_group("trtexec output (at least --log or --times)")
    src.add_argument("--log", default=None, help="trtexec console log (either summary generation)")
    src.add_argument("--times", default=None, help="trtexec --exportTimes JSON (per-query times)")
    src.add_argument("--profile", default=None, help="trtexec --exportProfile JSON (optional; layer summary)")
    lab = p.add_argument_group("labels")
    lab.add_argument("--device", required=True, help='the machine, e.g. "Jetson Orin NX 16GB"')
    lab.add_argument("--power-mode", required=True, help="nvpmodel mode name, e.g. MAXN, 25W, 15W")
    lab.add_argument("--nvpmodel", default="", help='output of "nvpmodel -q" (recorded)')
    lab.add_argument("--clocks", default="", help='output of "jetson_clocks --show" (recorded)')
    lab.add_argument("--method", default="fastvidar", help="method timed")
    lab.add_argument("--variant", default="", help="variant, e.g. aha")
    lab.add_argument("--model-size", default="", help="FastViDAR size, e.g. base")
    lab.add_argument("--weights", default="", help="random or checkpoint:<sha256 prefix>")
    lab.add_argument("--frames", type=int, default=4, help="views per group")
    lab.add_argument("--height", type=int, default=320, help="ERP height")
    lab.add_argument("--width", type=int, default=None, help="width (default 2*height)")
    lab.add_argument("--precision", default=None, help="override the precision read from the trtexec command")
    lab.add_argument("--driver", default="", help="driver / JetPack / L4T version string")
    lab.add_argument("--iters", type=int, default=None,
                     help="timed query count when the input does not state it (summary pasted alone)")
    _add_table_options(p)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "bench", help="time a method (batch 1) into a timings table, or import trtexec results",
        description="Time a method at batch 1 (warm-up, CUDA events or synchronised clocks, >= 100 runs or "
                    ">= 10 s by default, median/p90/mean/std, FPS, peak memory) and append a row to the timings "
                    "table. 'omnibench bench import-trtexec ...' imports a trtexec log/JSON instead. "
                    "'bench' alone means 'bench run'.",
        epilog="examples:\n"
               "  omnibench bench --method fastvidar --model-size base --variant aha --iters 20 "
               "--timings leaderboard/timings.csv\n"
               "  omnibench bench --method fastvidar --backend onnxruntime --end-to-end\n"
               "  omnibench bench --method sgbm --iters 5\n"
               "  omnibench bench import-trtexec --log model.trtexec.log --times model.times.json \\\n"
               "      --device 'Jetson Orin NX 16GB' --power-mode MAXN --nvpmodel \"$(nvpmodel -q)\"")
    _add_run_options(p)
    sub = p.add_subparsers(dest="bench_action", metavar="ACTION")
    run_p = sub.add_parser("run", help="time a method (the default action)",
                           description="Time a method at batch 1 and append a timings row.")
    _add_run_options(run_p)
    run_p.set_defaults(func=run)
    imp = sub.add_parser("import-trtexec", help="import trtexec results (Jetson Orin NX) into the timings table",
                         description="Parse a trtexec console log (old or new summary format) and/or its "
                                     "--exportTimes JSON: GPU Compute Time fills the model-only columns, Latency "
                                     "the end-to-end ones; the row is labelled with device and power mode.")
    _add_import_options(imp)
    imp.set_defaults(func=run_import)
    p.set_defaults(func=run)


def _fmt(v, unit="ms") -> str:
    return "-" if v is None else f"{v:.2f} {unit}"


def _print_row(row, path) -> None:
    print(f"{row.method} {row.variant} {row.preset} [{row.weights}] {row.backend} {row.precision} on {row.device}: "
          f"{row.frames} x {row.height}x{row.width}, warm-up {row.warmup}, {row.iters} timed runs")
    print(f"  model-only: median {_fmt(row.median_ms)}, p90 {_fmt(row.p90_ms)}, mean {_fmt(row.mean_ms)}, "
          f"std {_fmt(row.std_ms)}, {row.fps:.2f} FPS")
    if row.e2e_median_ms is not None:
        print(f"  end-to-end: median {_fmt(row.e2e_median_ms)}, p90 {_fmt(row.e2e_p90_ms)}, "
              f"mean {_fmt(row.e2e_mean_ms)}")
    if row.peak_mem_mb is not None:
        print(f"  peak memory {row.peak_mem_mb:.1f} MiB, threads {row.threads}")
    print(f"  {'appended to ' + str(path) if path else 'not written (pass --timings CSV to append it)'}")


def run(args) -> int:
    from tqdm import tqdm

    from omnibench.bench.protocol import TimingProtocol
    from omnibench.bench.runner import BenchConfig, run_bench
    from omnibench.bench.timings_table import append_timing

    protocol = TimingProtocol(warmup=args.warmup, iters=args.iters, min_runs=args.min_runs,
                              min_seconds=args.min_seconds)
    opts = {k: v for k, v in (("repo", args.repo),) if v}
    cfg = BenchConfig(method=args.method, preset=args.model_size, variant=args.variant, checkpoint=args.checkpoint,
                      frames=args.frames, height=args.height, width=args.width, device=args.device,
                      precision=args.precision, backend=args.backend, protocol=protocol,
                      end_to_end=args.end_to_end, fusion=args.fusion, threads=args.threads, seed=args.seed,
                      workdir=args.workdir, method_options=opts)
    bars: dict[str, tqdm] = {}

    def progress(phase: str, done: int, total: int | None) -> None:
        if done == 0:
            if not args.quiet:
                tqdm.write(f"bench: {phase} ...")
            return
        bar = bars.get(phase)
        if bar is None:
            bar = bars[phase] = tqdm(total=total, desc=phase, unit="run", leave=False,
                                     disable=not show_progress(args))
        bar.update(done - bar.n)

    try:
        result = run_bench(cfg, progress=progress)
    finally:
        for bar in bars.values():
            bar.close()
    path = None if args.no_write or not args.timings else append_timing(result.row, args.timings)
    _print_row(result.row, path)
    if result.artifact:
        info(args, f"  timed file: {result.artifact}")
    return 0


def run_import(args) -> int:
    from omnibench.bench.timings_table import append_timing
    from omnibench.bench.trtexec import load_trtexec, trtexec_to_row

    parsed = load_trtexec(log=args.log, times=args.times, profile=args.profile)
    row = trtexec_to_row(parsed, method=args.method, device=args.device, power_mode=args.power_mode,
                         variant=args.variant, preset=args.model_size, weights=args.weights, frames=args.frames,
                         height=args.height, width=args.width, precision=args.precision, nvpmodel=args.nvpmodel,
                         clocks=args.clocks, driver=args.driver, iterations=args.iters)
    path = None if args.no_write or not args.timings else append_timing(row, args.timings)
    _print_row(row, path)
    print(f"  source: trtexec {parsed.trt_version or '(version not in input)'}, formats {', '.join(parsed.formats)}; "
          f"power mode {row.power_mode}")
    return 0
