"""Inference on real photos of a calibrated rig (the paper's Fig. 1 use): fisheye → ERP → FastViDAR →
per-view range, fused ERP range in the reference camera's frame, and a coloured point cloud.

Frames and units: each photo is resampled to an ERP (H × 2H) in its **own** camera frame (OpenCV,
centre column = optical axis) by ``omnibench.geometry.resample.camera_to_erp`` using the Kalibr
camchain (``geometry.kalibr.load_camchain``); the FOV mask of a view is the set of ERP pixels the
photo actually sees. Rig poses ``T_ref_cam`` come from the camchain's ``T_cam0_cam`` chain with the
reference = cam0 (or, when cam0 is not among the photos, the first photo's camera). The network
predicts range in metres per view; the evaluation harness's fusion (``eval.harness.fuse_output``, the
one every per-view method's output goes through) carries every view into the reference frame. Outputs (``out_dir``): ``<cam>_erp.png`` (FOV-masked input), ``<cam>_range.exr`` (float32
range, metres, 0 = none), ``<cam>_depth.png`` (turbo colour map), ``fused_range.exr``,
``fused_depth.png`` and ``fused.ply`` (reference frame, metres, coloured), ``info.json``.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from omnibench.errors import InputError


@dataclass
class InferResult:
    out_dir: Path
    reference: str
    files: list[Path] = field(default_factory=list)
    coverage: float = 0.0
    median_range: float = float("nan")


def _read_rgb(path: Path) -> np.ndarray:
    import cv2

    if not Path(path).is_file():
        raise InputError(f"{path}: image not found")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"{path}: not a readable image (OpenCV could not decode it)")
    return np.ascontiguousarray(img[:, :, ::-1])


def _names(chain) -> list[str]:
    names = chain.names
    return list(names() if callable(names) else names)


def photos_to_group_input(calib: str | os.PathLike, images: Mapping[str, str | os.PathLike], height: int):
    """(GroupInput, camera names, reference name) from photos of a calibrated rig (see the module doc)."""
    from omnibench.geometry.kalibr import load_camchain
    from omnibench.geometry.poses import invert
    from omnibench.geometry.resample import camera_to_erp
    from omnibench.methods.base import GroupInput

    if height <= 0 or height % 2:
        raise InputError(f"--height must be a positive even number of ERP rows, got {height}")
    if not images:
        raise InputError("infer needs at least one --image CAM=IMG")
    chain = load_camchain(calib)
    missing = [n for n in _names(chain) if n not in images]
    if missing:
        raise InputError(f"{calib} calibrates {len(chain)} cameras but no photo was given for "
                         f"{', '.join(missing)}: pass one --image CAM=IMG per camera of the rig")
    names = list(images)
    if "cam0" in names:
        names.remove("cam0")
        names.insert(0, "cam0")
    ref = names[0]
    T_cam0_ref = chain[ref].T_cam0_cam
    rgbs, masks, Ts, fovs = [], [], [], []
    for name in names:
        cam = chain[name]  # InputError naming the file and the known cameras
        photo = _read_rgb(Path(images[name]))
        if photo.shape[:2] != (cam.model.height, cam.model.width):
            raise InputError(f"{images[name]}: photo is {photo.shape[1]}x{photo.shape[0]} but {name} in {calib} is "
                             f"calibrated at {cam.model.width}x{cam.model.height}")
        erp_rgb, valid = camera_to_erp(photo, cam.model, height)
        erp_rgb = np.where(valid[..., None], erp_rgb, 0).astype(np.uint8)
        rgbs.append(erp_rgb)
        masks.append(valid)
        Ts.append(invert(T_cam0_ref) @ cam.T_cam0_cam)
        fovs.append(float(cam.fov_deg))
    gi = GroupInput(group_id="infer/0", scene_id="infer", rgb=np.stack(rgbs), fov_mask=np.stack(masks),
                    fov_deg=fovs, T_ref_cam=np.stack(Ts))
    return gi, names, ref


def _depth_png(depth: np.ndarray) -> bytes:
    from omnibench.data.codecs import encode_png
    from omnibench.eval.figures import colorize_depth, depth_range

    lo, hi = depth_range(depth)
    return encode_png(colorize_depth(depth, lo, hi))


def _atomic(path: Path, data: bytes) -> Path:
    from omnibench.fs.atomic import atomic_write_bytes

    return atomic_write_bytes(path, data)


def output_names(cameras) -> list[str]:
    """The file names :func:`infer_rig` writes into its output folder for photos of ``cameras``."""
    per_view = [f"{c}_{kind}" for c in cameras for kind in ("erp.png", "range.exr", "depth.png")]
    return [*per_view, "fused_range.exr", "fused_depth.png", "fused.ply", "info.json"]


def infer_rig(checkpoint, calib, images: Mapping[str, str | os.PathLike], out_dir, *, height: int = 320,
              fusion: str = "mean", device: str = "cpu",
              progress: Callable[[int, int, str], None] | None = None) -> InferResult:
    """Run FastViDAR on photos of a calibrated rig and write the outputs listed in the module docstring.

    ``progress(done, total, stage)``, if given, is called once every input has been checked and read
    (0 of 2, "predict"), after the prediction (1, "write") and when the outputs are written (2, "done")."""
    from omnibench.data.codecs import encode_png
    from omnibench.eval.figures import export_fused_ply
    from omnibench.eval.harness import check_output, fuse_output
    from omnibench.methods.fastvidar import FastViDARMethod
    from omnibench.methods.predictions import write_depth_exr

    from omnibench.fs.guard import output_folder, refuse_overlap
    from omnibench.model.checkpoint import checkpoint_input

    from omnibench.geometry.erp import check_height
    from omnibench.methods.stereo_common import torch_device

    if fusion == "none":
        raise InputError("infer fuses the views: --fusion must be mean, nearest or weighted")
    check_height(height)
    device = torch_device(device, "infer")
    output_folder(out_dir, "--out", create=False)
    inputs = {"--checkpoint": checkpoint_input(checkpoint), "--calib": calib,
              **{f"--image {k}": v for k, v in images.items()}}
    # the output folder may hold the inputs (photos beside their results); its files must not be them
    for target in (out_dir, *(Path(out_dir) / n for n in output_names(images))):
        refuse_overlap({"--out": target}, inputs)
    gi, names, ref = photos_to_group_input(calib, images, height)
    method = FastViDARMethod(checkpoint, device=device)
    step = progress or (lambda done, total, stage: None)
    step(0, 2, "predict")
    out, _ = check_output("fastvidar", method.predict(gi), gi, method)
    fused = fuse_output(out, gi, fusion)
    step(1, 2, "write")
    out_dir = output_folder(out_dir, "--out")
    files = []
    for k, name in enumerate(names):
        files.append(_atomic(out_dir / f"{name}_erp.png", encode_png(gi.rgb[k])))
        write_depth_exr(out_dir / f"{name}_range.exr", out.depth[k])
        files.append(out_dir / f"{name}_range.exr")
        files.append(_atomic(out_dir / f"{name}_depth.png", _depth_png(out.depth[k])))
    write_depth_exr(out_dir / "fused_range.exr", fused.depth)
    files.append(out_dir / "fused_range.exr")
    files.append(_atomic(out_dir / "fused_depth.png", _depth_png(fused.depth)))
    files.append(export_fused_ply(out_dir / "fused.ply", fused, gi))
    valid = fused.depth > 0
    info = {"checkpoint": str(method.path), "checkpoint_sha256": method.sha256, "calib": str(calib),
            "images": {k: str(v) for k, v in images.items()}, "order": names, "reference": ref,
            "erp_height": height, "fusion": fusion, "fov_deg": gi.fov_deg,
            "T_ref_cam": gi.T_ref_cam.tolist(), "fused_coverage": float(valid.mean()),
            "frames": "ERP per camera in its own OpenCV frame; fused in the reference camera's frame; range in metres"}
    files.append(_atomic(out_dir / "info.json", json.dumps(info, indent=2).encode()))
    med = float(np.median(fused.depth[valid])) if valid.any() else float("nan")
    step(2, 2, "done")
    return InferResult(out_dir, ref, files, float(valid.mean()), med)
