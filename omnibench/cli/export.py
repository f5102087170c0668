"""``omnibench export``: FastViDAR -> ONNX (static batch-1 shapes, attention decomposed, opset 18)
with an onnxruntime parity check, the TensorRT 10.3 operator check and the trtexec command lines.
See docs/deploy.md."""

from __future__ import annotations

from omnibench.cli._args import seed
from omnibench.cli._style import add_output_options, info

ORDER = 65


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "export", help="export FastViDAR to ONNX for onnxruntime / TensorRT (Jetson Orin)",
        description="Export FastViDAR (a checkpoint, or a preset with random weights) to ONNX: batch 1, static "
                    "shapes, attention decomposed into MatMul/Softmax (no fused attention op, so TensorRT 10.3 on "
                    "JetPack 6 imports it), opset 18 by default. Then run the graph in onnxruntime against torch "
                    "(max abs / rel error; fails above tolerance), check its operators against TensorRT 10.3's "
                    "ONNX operator list, and write the trtexec build/timing commands to <OUT>.trtexec.sh.",
        epilog="examples:\n"
               "  omnibench export --checkpoint runs/base --onnx fastvidar.onnx\n"
               "  omnibench export --model-size base --variant aha --onnx fastvidar-base.onnx --frames 4 --height 320\n"
               "  omnibench export --model-size tiny --onnx tiny16.onnx --fp16")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="checkpoint file or run directory (its best, else last); "
                                          "this or --model-size is required")
    src.add_argument("--model-size", choices=("tiny", "small", "base"),
                     help="the architecture of this FastViDAR size with random weights")
    p.add_argument("--variant", default="aha", choices=("aha", "no-global", "window", "full"),
                   help="with --model-size: the attention variant")
    p.add_argument("--onnx", required=True, help="output .onnx file")
    p.add_argument("--frames", type=int, default=4, help="views per group S")
    p.add_argument("--height", type=int, default=320, help="ERP height (width 2*height by default)")
    p.add_argument("--width", type=int, default=None, help="width (default 2*height)")
    p.add_argument("--fp16", action="store_true",
                   help="fp16 graph (float32 I/O, LayerNorm/Resize kept float32); the usual TensorRT path is the "
                        "fp32 graph built with trtexec --fp16")
    p.add_argument("--opset", type=int, default=18, help="ONNX opset, 17..20")
    p.add_argument("--engine-precision", default="fp16", choices=("fp32", "fp16", "bf16", "int8"),
                   help="precision flag in the written trtexec commands (fp16 is the paper's Orin setting)")
    p.add_argument("--atol", type=float, default=None, help="parity tolerance, absolute (default 1e-4; fp16 2e-2)")
    p.add_argument("--rtol", type=float, default=None, help="parity tolerance, relative (default 1e-3; fp16 2e-2)")
    p.add_argument("--no-check", action="store_true", help="skip the onnxruntime parity check")
    p.add_argument("--seed", type=seed, default=0, help="seed of random weights and parity inputs")
    add_output_options(p)
    p.set_defaults(func=run)


def run(args) -> int:
    import torch

    from omnibench.deploy.onnx_export import check_onnx_output, export_onnx

    check_onnx_output(args.onnx)
    if args.checkpoint:
        from omnibench.model.checkpoint import load_model

        model, conf = load_model(args.checkpoint, device="cpu")
        label = f"checkpoint {conf.get('checkpoint')} ({conf.get('preset')}/{conf.get('variant')})"
    else:
        from omnibench.model import build_model

        torch.manual_seed(args.seed)
        model = build_model(args.model_size, args.variant)
        label = f"{args.model_size}/{args.variant} with random weights"
    info(args, f"export: {label} -> {args.onnx} (batch 1, {args.frames} x {args.height}x"
          f"{args.width or 2 * args.height}, opset {args.opset}{', fp16' if args.fp16 else ''}) ...", flush=True)
    res = export_onnx(model, args.onnx, frames=args.frames, height=args.height, width=args.width, fp16=args.fp16,
                      opset=args.opset, check=not args.no_check, atol=args.atol, rtol=args.rtol, seed=args.seed,
                      engine_precision=args.engine_precision)
    print(f"wrote {res.onnx_path} (opset {res.opset}, {res.seconds:.1f} s)")
    if res.parity is not None:
        print(res.parity.summary())
    print(res.trt.summary())
    info(args, f"trtexec commands (written to {res.commands_path}):")
    for c in res.trtexec_commands:
        info(args, f"  {c}")
    return 0 if res.trt.ok else 1
