"""``omnibench infer``: real photos of a calibrated rig → FastViDAR depth, fused ERP depth and point cloud."""

from __future__ import annotations

from omnibench.cli._style import LazyBar, add_output_options, show_progress

ORDER = 45

_DESCRIPTION = """\
Run a trained FastViDAR on fisheye photos of a calibrated rig (Kalibr camchain): each photo becomes an
ERP image in its own camera frame, the network predicts range per view, and the views are fused into
cam0's frame. Writes per camera <cam>_erp.png, <cam>_range.exr (float32 metres) and <cam>_depth.png,
and fused_range.exr, fused_depth.png, fused.ply (cam0 frame, metres) and info.json.

  omnibench infer --checkpoint runs/tiny --calib camchain.yaml \\
      --image cam0=front.png --image cam1=right.png --image cam2=back.png --image cam3=left.png --out out/
"""


def register(sub) -> None:
    p = sub.add_parser("infer", help="depth from real fisheye photos of a calibrated rig (FastViDAR)",
                       description=_DESCRIPTION)
    p.add_argument("--checkpoint", required=True, help="run directory or .safetensors checkpoint")
    p.add_argument("--calib", required=True, metavar="CAMCHAIN.yaml", help="Kalibr camchain of the rig")
    p.add_argument("--image", required=True, action="append", metavar="CAM=IMG",
                   help="a photo and its camchain camera, e.g. cam0=front.png (repeat per camera)")
    p.add_argument("--height", type=int, default=320, help="ERP height (width = 2H; 320 is the paper's)")
    p.add_argument("--fusion", choices=("mean", "nearest", "weighted"), default="mean", help="fusion strategy")
    p.add_argument("--device", default="cpu", help="torch device")
    p.add_argument("--out", required=True, help="output folder")
    add_output_options(p)
    p.set_defaults(func=run)


def parse_images(items) -> dict:
    from omnibench.cli._args import key_values

    return key_values(items, "--image", "CAM=IMG, e.g. cam0=front.png")


def run(args) -> int:
    from omnibench.workflows.inference import infer_rig

    with LazyBar(show_progress(args), desc="infer", unit="stage") as bar:
        res = infer_rig(args.checkpoint, args.calib, parse_images(args.image), args.out, height=args.height,
                        fusion=args.fusion, device=args.device, progress=bar.show)
    print(f"reference frame: {res.reference}; fused coverage {res.coverage:.3f}; median fused range "
          f"{res.median_range:.2f} m")
    for f in res.files:
        print(f)
    return 0
