"""``omnibench complexity``: attention FLOPs / elements of the FastViDAR variants vs the paper's formula."""

from __future__ import annotations


ORDER = 45


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "complexity", help="attention cost of window / no-global / aha / full, counted from the modules",
        description="Count the attention-matrix FLOPs (QK^T and AV, all heads) and elements per stage-3 block "
                    "of each FastViDAR variant from the real modules as they run, beside the paper's "
                    "AHA/Full = P/(SN) + 1/P^2, the window -> aha overhead (paper: < 10%), and a sweep over "
                    "heights 320..1024 and S = 2..8.")
    p.add_argument("--height", type=int, default=320, help="ERP height (width = 2 x height)")
    p.add_argument("--frames", type=int, default=4, help="views per group S")
    p.add_argument("--window", type=int, default=7, help="window side P_h = P_w in 1/32 tokens")
    p.add_argument("--model-size", default="base", choices=["tiny", "small", "base"],
                   help="FastViDAR size (FLOPs scale with its width; ratios do not)")
    p.add_argument("--sweep-model-size", default="tiny", choices=["tiny", "small", "base"],
                   help="model width for the sweep (ratios and overheads do not depend on it; FLOPs scale "
                        "with the width and the tiny model counts fast)")
    p.add_argument("--json", action="store_true", help="print only the JSON object for --height/--frames")
    p.add_argument("--no-sweep", action="store_true", help="skip the sweep over heights and frames")
    p.set_defaults(func=run)


def _g(x: float) -> str:
    return f"{x / 1e9:.3f}"


def run(args) -> int:
    import json

    from omnibench.model.complexity import complexity_report, json_object, sweep

    rep = complexity_report(args.height, args.frames, args.window, args.model_size)
    if args.json:
        print(json.dumps(json_object(rep)))
        return 0
    P = args.window ** 2
    print(f"FastViDAR-{args.model_size} attention per stage-3 block at {rep['width']}x{rep['height']}, S={args.frames}, "
          f"window {args.window}x{args.window} (P={P})")
    print(f"tokens per view at 1/32: N={rep['tokens']} unpadded, {rep['padded_tokens']} window-padded "
          f"({rep['windows']} windows)")
    print(f"{'variant':<10} {'GFLOPs':>10} {'elements':>14} {'network GFLOPs':>15}   breakdown (kind: sequences x length)")
    for v, r in rep["variants"].items():
        parts = ", ".join(f"{k}: {d['sequences']}x{d['length']}" for k, d in r["by_kind"].items())
        print(f"{v:<10} {_g(r['attention_flops']):>10} {r['attention_elements']:>14,d} "
              f"{_g(r['network_attention_flops']):>15}   {parts}")
    print(f"AHA/Full measured: {rep['measured_ratio_flops']:.4f} (FLOPs), {rep['measured_ratio_elements']:.4f} "
          f"(elements) = {1 / rep['measured_ratio_flops']:.1f}x less; paper formula P/(SN)+1/P^2 = "
          f"{rep['paper_ratio']:.4f} (paper prints 0.0604, '~16x')")
    print(f"window -> aha overhead: {100 * rep['aha_over_window_flops']:.2f}% of block attention FLOPs, "
          f"{100 * rep['aha_over_window_network_flops']:.2f}% of stage 3+4 attention FLOPs (paper: < 10%)")
    if not args.no_sweep:
        print(f"\nsweep, FastViDAR-{args.sweep_model_size} (shape-only counting: modules record their calls, "
              f"kernels skipped):")
        print(f"{'H':>5} {'S':>2} {'N':>5} {'Npad':>5} {'AHA/Full':>9} {'formula':>8} {'speedup':>8} "
              f"{'aha-window':>10} {'full GFLOPs':>12} {'aha GFLOPs':>11}")
        for r in sweep(window=args.window, preset=args.sweep_model_size):
            print(f"{r['height']:>5} {r['frames']:>2} {r['tokens']:>5} {r['padded_tokens']:>5} "
                  f"{r['measured_ratio_flops']:>9.4f} {r['paper_ratio']:>8.4f} {1 / r['measured_ratio_flops']:>7.1f}x "
                  f"{100 * r['aha_over_window_flops']:>9.2f}% {_g(r['variants']['full']['attention_flops']):>12} "
                  f"{_g(r['variants']['aha']['attention_flops']):>11}")
    return 0
