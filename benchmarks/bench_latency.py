"""CPU (or GPU) latency of FastViDAR presets x variants with torch and onnxruntime, side by side.

    python benchmarks/bench_latency.py [--presets tiny base] [--variants aha no-global full]
        [--backends torch onnxruntime] [--rounds 5] [--frames 4] [--height 320] [--device cpu]

Model-only, batch 1, random weights (speed needs no trained weights), 4 x 640x320 ERP views by
default. Every model (and its ONNX export) is built first; then the timed calls are interleaved
round-robin — round r times one call of every configuration — so slow drifts of a shared machine's
load hit every configuration alike. Each configuration gets one untimed warm-up call (plus the
export's parity run for onnxruntime); its median over the rounds is reported, with p90 and min.

Printed: a markdown table, the ratios ``full / aha`` and ``no-global / aha`` per preset and
backend (the number to set beside the paper's 3.3x — which is FastViDAR vs VGGT, not vs a
dense-attention FastViDAR), and the attention-matrix FLOPs of each variant counted while the model
runs (``omnibench.model.attention.count_attention``), the "in theory" side of the comparison, beside the whole network's FLOPs (torch's flop counter,
attention run as plain matmuls so it is counted).
"""

from __future__ import annotations

import argparse
import gc
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", nargs="+", default=["tiny", "base"])
    ap.add_argument("--variants", nargs="+", default=["aha", "no-global", "full"])
    ap.add_argument("--backends", nargs="+", default=["torch", "onnxruntime"])
    ap.add_argument("--rounds", type=int, default=5, help="timed calls per configuration (interleaved)")
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--height", type=int, default=320)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--precision", default="fp32", choices=("fp32", "fp16", "bf16"))
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--workdir", default=None,
                    help="keep the ONNX exports here and reuse those already present (default: a temporary folder)")
    args = ap.parse_args(argv)

    import torch

    from torch.utils.flop_counter import FlopCounterMode

    from omnibench.deploy.onnx_export import (FP16_TOLERANCE, FP32_TOLERANCE, decomposed_attention, example_inputs,
                                              export_onnx, parity_check)
    from omnibench.deploy.runners import OnnxRuntimeRunner, TorchRunner
    from omnibench.bench.protocol import percentile_trtexec
    from omnibench.provenance import cpu_threads, device_facts, timing_versions
    from omnibench.model import build_model
    from omnibench.model.attention import count_attention

    if args.threads:
        torch.set_num_threads(args.threads)
    threads = cpu_threads()
    f, h, w = args.frames, args.height, 2 * args.height
    images, mask = example_inputs(f, h, w, seed=0)
    facts = device_facts(args.device)
    vers = timing_versions()
    print(f"# FastViDAR model-only latency, batch 1, {f} x {w}x{h} ERP, random weights, {args.precision}")
    print(f"# device: {facts['device']} {facts['driver']}; threads {threads}; torch {vers.get('torch')}, "
          f"onnxruntime {vers.get('onnxruntime')}; {args.rounds} interleaved rounds", flush=True)

    tmp = tempfile.TemporaryDirectory(prefix="omnibench-latency-")
    workdir = Path(args.workdir) if args.workdir else Path(tmp.name)
    workdir.mkdir(parents=True, exist_ok=True)
    print(f"# load average at start (1/5/15 min): {' '.join(f'{x:.1f}' for x in os.getloadavg())}", flush=True)
    runners: dict[tuple[str, str, str], object] = {}
    attn_flops: dict[tuple[str, str], int] = {}
    total_flops: dict[tuple[str, str], int] = {}
    params: dict[tuple[str, str], float] = {}
    t_build = time.perf_counter()
    for preset in args.presets:
        for variant in args.variants:
            torch.manual_seed(0)
            model = build_model(preset, variant).eval()
            params[(preset, variant)] = sum(p.numel() for p in model.parameters()) / 1e6
            flop_mode = FlopCounterMode(display=False)
            # math attention so the flop counter sees the attention matmuls (fused SDPA it misses)
            with torch.inference_mode(), decomposed_attention(), count_attention() as counter, flop_mode:
                model(images, mask)
            attn_flops[(preset, variant)] = counter.total("flops")
            total_flops[(preset, variant)] = flop_mode.get_total_flops()
            if "onnxruntime" in args.backends:
                path = workdir / f"{preset}-{variant}-{f}x{h}x{w}-{args.precision}.onnx"
                if path.is_file():  # an earlier run's export of the same seed-0 weights: check it again
                    rep = parity_check(path, model, images, mask, *(FP16_TOLERANCE if args.precision == "fp16"
                                                                    else FP32_TOLERANCE), threads=threads)
                    print(f"# reused {path.name}: {rep.summary()}", flush=True)
                    if not rep.ok:
                        raise SystemExit(f"{path}: the cached export no longer matches the model; delete it")
                else:
                    res = export_onnx(model, path, frames=f, height=h, width=w, fp16=args.precision == "fp16",
                                      threads=threads)
                    print(f"# exported {preset}/{variant}: {res.parity.summary()}; "
                          f"{res.trt.summary().splitlines()[0]}", flush=True)
                runners[(preset, variant, "onnxruntime")] = OnnxRuntimeRunner(path, args.device, threads=threads)
            if "torch" in args.backends:
                runners[(preset, variant, "torch")] = TorchRunner(model, args.device, args.precision)
            gc.collect()
    print(f"# built {len(runners)} configurations in {time.perf_counter() - t_build:.0f} s", flush=True)

    sync = torch.cuda.synchronize if args.device.startswith("cuda") else (lambda: None)
    for r in runners.values():
        r.prepare(images, mask)
        r.run_model()  # warm-up
    samples: dict[tuple, list[float]] = {k: [] for k in runners}
    for rnd in range(args.rounds):
        for key, r in runners.items():
            sync()
            t0 = time.perf_counter()
            r.run_model()
            sync()
            samples[key].append((time.perf_counter() - t0) * 1000.0)
        print(f"# round {rnd + 1}/{args.rounds} done", flush=True)

    def med(key):
        return statistics.median(samples[key])

    print()
    print("| preset | variant | params (M) | total GFLOPs | attention-matrix GFLOPs | backend | median ms | p90 ms "
          "| min ms |")
    print("|---|---|---|---|---|---|---|---|---|")
    for (preset, variant, backend), s in samples.items():
        srt = sorted(s)
        print(f"| {preset} | {variant} | {params[(preset, variant)]:.2f} | {total_flops[(preset, variant)] / 1e9:.1f} | "
              f"{attn_flops[(preset, variant)] / 1e9:.3f} | {backend} | {statistics.median(s):.1f} | "
              f"{percentile_trtexec(srt, 90):.1f} | {srt[0]:.1f} |")
    print()
    print("| preset | backend | full / aha (measured median) | full / aha (min) | no-global / aha (measured median) "
          "| full / aha total FLOPs | full / aha attention FLOPs |")
    print("|---|---|---|---|---|---|---|")
    for preset in args.presets:
        for backend in args.backends:
            a = (preset, "aha", backend)
            if a not in samples:
                continue
            full = f"{med((preset, 'full', backend)) / med(a):.2f}x" if (preset, "full", backend) in samples else "-"
            ng = (f"{med((preset, 'no-global', backend)) / med(a):.2f}x"
                  if (preset, "no-global", backend) in samples else "-")
            fl = (f"{attn_flops[(preset, 'full')] / attn_flops[(preset, 'aha')]:.2f}x"
                  if (preset, "full") in attn_flops and attn_flops[(preset, "aha")] else "-")
            tf = (f"{total_flops[(preset, 'full')] / total_flops[(preset, 'aha')]:.2f}x"
                  if (preset, "full") in total_flops else "-")
            fmin = (f"{min(samples[(preset, 'full', backend)]) / min(samples[a]):.2f}x"
                    if (preset, "full", backend) in samples else "-")
            print(f"| {preset} | {backend} | {full} | {fmin} | {ng} | {tf} | {fl} |")
    for preset in args.presets:
        if "torch" in args.backends and "onnxruntime" in args.backends:
            for variant in args.variants:
                t, o = (preset, variant, "torch"), (preset, variant, "onnxruntime")
                print(f"# {preset}/{variant}: onnxruntime / torch = {med(o) / med(t):.2f}x")
    print(f"# load average at end (1/5/15 min): {' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
