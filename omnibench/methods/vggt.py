"""``vggt``: VGGT (Wang et al., CVPR 2025) on the paper's pinhole split of the ERP views.

Protocol (FastViDAR §IV-D: "we split 4 ERP images into 8 directional pinhole views (100° FOV) and
project output point clouds to ERP depth maps"), as three stages:

1. **input adapter** :meth:`VGGTMethod.prepare` — every ERP view s gives two undistorted square
   pinhole views of 100° FOV looking at ERP longitude -50° and +50° (latitude 0), so each pair tiles
   the camera's central 200° without overlap (:func:`omnibench.geometry.resample.erp_to_pinhole`,
   FOV-masked: pixels outside the camera's FOV stay black as in the network input). Views are
   ordered (view 0 left, view 0 right, view 1 left, ...), so VGGT's reference frame (its first image)
   is view 0's left pinhole. The image size follows VGGT's own loader rule
   (``load_and_preprocess_images``, "crop" mode: width 518, height = round(h * 518 / w / 14) * 14,
   centre-cropped to 518; "pad" mode: longest side 518, padded with white to 518 x 518): we *render*
   the pinhole directly at that size, which equals VGGT's resize without a second interpolation.
   Images are [0, 1] RGB; VGGT normalises internally.
2. **forward** — VGGT: ``world_points`` [N, h, w, 3] (its point head) in the OpenCV camera frame of the
   first image, ``depth`` (z-depth), ``pose_enc`` -> extrinsics (camera-from-world, first frame =
   world) and intrinsics (principal point at the image centre). Any callable returning a
   :class:`VGGTPrediction` may stand in (oracle tests).
3. **output adapter** :meth:`VGGTMethod.finish` — the points (point head, or the depth head unprojected
   with the predicted cameras: ``points_from="depth"``) are rotated by the *known* rotation between
   pinhole 0 and view 0's ERP frame (``R_erp_cam`` of the split; the centres coincide) and splatted into
   view 0's ERP (:func:`omnibench.geometry.splat.splat_to_erp`, z-buffer) -> ``fused_depth`` (range).

VGGT's scale is normalised, not metric (its training rescales scenes to unit mean point distance), so
the output is flagged ``info["scale_free"] = True``: ``--align none`` scores it raw (the paper's
numbers), ``--align median`` lets the harness rescale it per group. Only fused depth is produced
(its registry entry declares ``fuses_itself``): the per-pinhole predictions live in VGGT's own scale and frame.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from omnibench.errors import DependencyError, InputError
from omnibench.geometry.cameras import Pinhole
from omnibench.geometry.resample import erp_to_pinhole
from omnibench.methods.base import GroupInput, Method, MethodOutput, TimingModel
from omnibench.methods.normalization import UNIT
from omnibench.methods.options import OptionType
from omnibench.methods.registry import register_method
from omnibench.methods.stereo_common import check_weights, prepend_sys_path, torch_device

PINHOLE_FOV_DEG = 100.0
PINHOLE_YAWS_DEG = (-50.0, 50.0)
VGGT_TARGET_SIZE = 518
VGGT_PATCH = 14


def vggt_loader_size(width: int, height: int, mode: str = "crop") -> tuple[int, int]:
    """Image size (width, height) that VGGT's ``load_and_preprocess_images`` produces from a
    ``width`` x ``height`` image (see the module docstring); both are multiples of 14."""
    t, p = VGGT_TARGET_SIZE, VGGT_PATCH
    if mode == "crop":
        new_h = int(round(height * (t / width) / p)) * p
        return t, min(new_h, t)
    if mode == "pad":
        return t, t  # the resized image is padded (white) to a 518 x 518 square
    raise InputError(f"vggt: preprocessing mode must be 'crop' or 'pad', got {mode!r}")


@dataclass
class VGGTInput:
    """The pinhole split of one group.

    images: [N, 3, h, w] float32 RGB in [0, 1] (black outside the camera's FOV), N = 2 S.
    valid: [N, h, w] bool, the pinhole pixel lies inside its camera's FOV.
    cameras: the N Pinhole models (OpenCV pixel convention).
    R_erp_pin: [N, 3, 3] rotation of each pinhole's camera frame into its ERP view's frame.
    view_of: [N] index of the ERP view each pinhole was cut from.
    """

    images: np.ndarray
    valid: np.ndarray
    cameras: list[Pinhole]
    R_erp_pin: np.ndarray
    view_of: np.ndarray

    @property
    def size_hw(self) -> tuple[int, int]:
        return int(self.images.shape[2]), int(self.images.shape[3])


@dataclass
class VGGTPrediction:
    """VGGT's outputs for the N pinhole images (batch dimension removed).

    world_points: [N, h, w, 3] in the OpenCV camera frame of image 0 (VGGT's scale).
    world_points_conf: [N, h, w] (>= 1 in VGGT) or None: the point head's confidence.
    depth: [N, h, w] z-depth or None; extrinsic: [N, 3, 4] camera-from-world or None;
    intrinsic: [N, 3, 3] (VGGT convention: pixel index coordinates, principal point at (w/2, h/2)) or None.
    depth_conf: [N, h, w] the depth head's confidence (>= 1) or None: the confidence of depth-derived points.
    """

    world_points: np.ndarray | None
    world_points_conf: np.ndarray | None = None
    depth: np.ndarray | None = None
    extrinsic: np.ndarray | None = None
    intrinsic: np.ndarray | None = None
    depth_conf: np.ndarray | None = None


def unproject_depth(depth: np.ndarray, extrinsic: np.ndarray, intrinsic: np.ndarray) -> np.ndarray:
    """z-depth [N, h, w] + camera-from-world [N, 3, 4] + intrinsics [N, 3, 3] -> world points
    [N, h, w, 3] (the first camera's frame in VGGT), pixel (i, j) at coordinate (i, j) as VGGT's
    ``unproject_depth_map_to_point_map`` uses."""
    n, h, w = depth.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    fx, fy = intrinsic[:, 0, 0], intrinsic[:, 1, 1]
    cx, cy = intrinsic[:, 0, 2], intrinsic[:, 1, 2]
    z = depth.astype(np.float64)
    x = (u[None] - cx[:, None, None]) / fx[:, None, None] * z
    y = (v[None] - cy[:, None, None]) / fy[:, None, None] * z
    p_cam = np.stack([x, y, z], axis=-1)
    R = extrinsic[:, :3, :3]
    t = extrinsic[:, :3, 3]
    return np.einsum("nji,nhwj->nhwi", R, p_cam - t[:, None, None, :])  # R^T (p - t)


class VGGTMethod(Method):
    """VGGT on the pinhole split (see the module docstring). ``network(VGGTInput) -> VGGTPrediction``."""

    name = "vggt"
    scale_free = True

    def __init__(self, network: Callable[[VGGTInput], VGGTPrediction], image_size: int = VGGT_TARGET_SIZE,
                 mode: str = "crop", points_from: str = "points", description: dict[str, Any] | None = None):
        if points_from not in ("points", "depth"):
            raise InputError(f"vggt: points_from must be 'points' (point head) or 'depth' (depth head + cameras), "
                             f"got {points_from!r}")
        if image_size % VGGT_PATCH:
            raise InputError(f"vggt: the pinhole size must be a multiple of {VGGT_PATCH}, got {image_size}")
        self.network = network
        self.image_size = int(image_size)
        self.mode = mode
        self.points_from = points_from
        self._description = description or {"variant": "VGGT-1B", "checkpoint_sha256": "", "notes": ""}

    def describe(self) -> dict[str, Any]:
        d = dict(self._description)
        geo = (f"{len(PINHOLE_YAWS_DEG)} pinhole views of {PINHOLE_FOV_DEG:g} deg per ERP view (yaw "
               f"{', '.join(f'{y:+g}' for y in PINHOLE_YAWS_DEG)} deg) at {self.image_size}x{self.image_size}; "
               f"{'point head' if self.points_from == 'points' else 'depth head + predicted cameras'}; "
               f"scale-free (use --align median for scale-aligned rows)")
        d["notes"] = "; ".join(x for x in (d.get("notes", ""), geo) if x)
        return d

    # ------------------------------------------------------------------ input adapter
    def prepare(self, group: GroupInput) -> VGGTInput:
        size = self.image_size
        if self.image_size == VGGT_TARGET_SIZE:
            size = vggt_loader_size(VGGT_TARGET_SIZE, VGGT_TARGET_SIZE, self.mode)[0]
        imgs, valids, cams, Rs, view_of = [], [], [], [], []
        for s in range(group.num_views):
            for yaw in PINHOLE_YAWS_DEG:
                img, ok, cam, R = erp_to_pinhole(group.rgb[s], PINHOLE_FOV_DEG, size, yaw=math.radians(yaw))
                inside, ok2, _, _ = erp_to_pinhole(group.fov_mask[s], PINHOLE_FOV_DEG, size,
                                                   yaw=math.radians(yaw), mode="nearest")
                v = np.asarray(ok, bool) & np.asarray(ok2, bool) & np.asarray(inside, bool)
                img = np.where(v[..., None], img, 0).astype(np.float32) / 255.0
                imgs.append(np.transpose(img, (2, 0, 1)))
                valids.append(v)
                cams.append(cam)
                Rs.append(R)
                view_of.append(s)
        return VGGTInput(np.stack(imgs).astype(np.float32), np.stack(valids), cams, np.stack(Rs),
                         np.asarray(view_of))

    # ------------------------------------------------------------------ output adapter
    def finish(self, group: GroupInput, inp: VGGTInput, pred: VGGTPrediction) -> MethodOutput:
        n, h, w = inp.valid.shape
        if self.points_from == "points":
            if pred.world_points is None:
                raise InputError("vggt: the network gave no world_points (point head disabled?)")
            pts = np.asarray(pred.world_points, dtype=np.float64)
            conf_src = pred.world_points_conf
        else:
            if pred.depth is None or pred.extrinsic is None or pred.intrinsic is None:
                raise InputError("vggt: points_from='depth' needs depth, extrinsic and intrinsic predictions")
            pts = unproject_depth(np.asarray(pred.depth), np.asarray(pred.extrinsic, dtype=np.float64),
                                  np.asarray(pred.intrinsic, dtype=np.float64))
            conf_src = pred.depth_conf  # the depth head's own confidence, not the point head's
        if pts.shape != (n, h, w, 3):
            raise InputError(f"vggt: predicted points have shape {pts.shape}, expected {(n, h, w, 3)}")
        # VGGT's world = pinhole 0's camera frame; pinhole 0 shares view 0's centre, so its known
        # rotation carries the points into view 0's ERP frame (the group's reference frame).
        p_ref = pts.reshape(-1, 3) @ inp.R_erp_pin[0].T
        conf = None if conf_src is None else np.asarray(conf_src, np.float32).reshape(-1)
        keep = inp.valid.reshape(-1) & np.all(np.isfinite(p_ref), axis=-1)
        H = group.height
        from omnibench.geometry.splat import splat_to_erp

        # pinhole pixels are far smaller than ERP pixels at the usual sizes: one ERP pixel per point
        pin_px = math.radians(PINHOLE_FOV_DEG) / w
        erp_px = math.pi / H
        footprint: Any = 1 if pin_px <= erp_px else "auto"
        ref = None
        if footprint == "auto":
            ref = np.linalg.norm(p_ref, axis=-1) * (pin_px / erp_px)
        res = splat_to_erp(p_ref, H, values=conf, valid=keep, footprint=footprint, reference_range=ref)
        fused = np.asarray(res.range, dtype=np.float32)
        fconf = None if res.values is None else np.where(res.hit, res.values[..., 0], 0).astype(np.float32)
        return MethodOutput(fused_depth=fused, fused_confidence=fconf,
                            info={"scale_free": True, "frame": "view0", "pinhole_views": n,
                                  "pinhole_size": [h, w], "points_from": self.points_from})

    def predict(self, group: GroupInput) -> MethodOutput:
        inp = self.prepare(group)
        return self.finish(group, inp, self.network(inp))


# =============================================================================== the real network


class VGGTNetwork:
    """A loaded VGGT model as the forward stage: VGGTInput -> VGGTPrediction."""

    def __init__(self, model, device: str):
        self.model = model
        self.device = device

    def __call__(self, inp: VGGTInput) -> VGGTPrediction:
        import torch
        from vggt.utils.pose_enc import pose_encoding_to_extri_intri

        images = torch.from_numpy(inp.images).to(self.device)
        cuda = self.device.startswith("cuda")
        dtype = torch.bfloat16 if cuda and torch.cuda.get_device_capability()[0] >= 8 else torch.float16
        with torch.no_grad(), torch.autocast(device_type="cuda", dtype=dtype, enabled=cuda):
            pred = self.model(images)
        extr, intr = pose_encoding_to_extri_intri(pred["pose_enc"], images.shape[-2:])

        def np_(x):
            return None if x is None else x.detach().float().cpu().numpy()[0]

        depth = np_(pred.get("depth"))
        return VGGTPrediction(world_points=np_(pred.get("world_points")),
                              world_points_conf=np_(pred.get("world_points_conf")),
                              depth=None if depth is None else depth[..., 0],
                              depth_conf=np_(pred.get("depth_conf")),
                              extrinsic=np_(extr), intrinsic=np_(intr))


def import_vggt(repo: str | None = None):
    """The ``VGGT`` class from an installed ``vggt`` package (or a clone given as ``repo``)."""
    if repo:
        prepend_sys_path(Path(repo).expanduser().resolve())
    try:
        from vggt.models.vggt import VGGT  # noqa: F401
    except ImportError as e:
        raise DependencyError(
            "vggt: the 'vggt' package is not importable "
            f"({e}). Clone https://github.com/facebookresearch/vggt and run 'pip install -e .' in it "
            "(or pass --repo PATH to the clone); see baselines/README.md") from None
    return VGGT


def _resolve_weights_file(weights_path) -> "Path":
    from pathlib import Path

    p = Path(weights_path)
    if p.is_dir():
        cands = sorted(p.glob("*.safetensors")) or sorted(p.glob("*.pt"))
        if not cands:
            raise DependencyError(f"vggt: {p} holds no model.safetensors or model.pt; see baselines/README.md")
        p = cands[0]
    return p


def load_vggt_state(weights_path) -> dict:
    """State dict from ``model.pt`` (torch) or a safetensors file / folder (``model.safetensors``).

    ``model.pt`` is memory-mapped (``torch.load(mmap=True)``): its tensors stay backed by the file, so
    loading them with ``assign=True`` into a model built without parameter storage
    (:func:`parameters_on_meta`) keeps one copy of the weights in memory, not two."""
    p = _resolve_weights_file(weights_path)
    if p.suffix == ".safetensors":
        from safetensors.torch import load_file

        return load_file(str(p))
    import torch

    try:
        state = torch.load(str(p), map_location="cpu", weights_only=True, mmap=True)
    except RuntimeError:  # a legacy (non-zip) torch file cannot be memory-mapped
        state = torch.load(str(p), map_location="cpu", weights_only=True)
    return state.get("model", state) if isinstance(state, dict) else state


@contextlib.contextmanager
def parameters_on_meta():
    """While active, every parameter a module registers is replaced by an empty ``meta`` tensor of the
    same shape (buffers stay real: VGGT's non-persistent ImageNet mean/std are not in its checkpoint).
    Construction then allocates no weight memory and its random initialisation is a no-op; the
    checkpoint's tensors are attached afterwards with ``load_state_dict(assign=True)``."""
    import torch
    import torch.nn as nn

    original = nn.Module.register_parameter

    def register_parameter(module, name, param):
        original(module, name, param)
        p = module._parameters.get(name)
        if p is not None and p.device.type != "meta":
            module._parameters[name] = nn.Parameter(p.to("meta"), requires_grad=p.requires_grad)

    nn.Module.register_parameter = register_parameter
    try:
        with torch.no_grad():
            yield
    finally:
        nn.Module.register_parameter = original


def load_vggt_model(VGGT, weights_path, model_kwargs: dict | None = None):
    """``VGGT(**model_kwargs)`` with the weights of ``weights_path`` and no second copy of them: the
    model is built with meta parameters (:func:`parameters_on_meta`), the state dict is memory-mapped
    (:func:`load_vggt_state`) and attached with ``assign=True``. Returns (model, note)."""
    p = _resolve_weights_file(weights_path)
    with parameters_on_meta():
        model = VGGT(**(model_kwargs or {}))
    state = load_vggt_state(p)
    missing, unexpected = model.load_state_dict(state, strict=False, assign=True)
    still_meta = [n for n, t in list(model.named_parameters()) + list(model.named_buffers()) if t.is_meta]
    if missing or still_meta:
        names = list(missing) or still_meta
        raise InputError(f"vggt: {p} does not fit the VGGT model: {len(names)} missing keys "
                         f"(e.g. {names[:3]}); is it the VGGT-1B checkpoint?")
    note = "memory-mapped, assigned" if p.suffix != ".safetensors" else "safetensors, assigned"
    if unexpected:
        note += f"; {len(unexpected)} unused keys"
    return model, note



def vggt_timing_model(options: dict, *, frames: int, height: int, width: int, seed: int,
                      device: str) -> TimingModel:
    """VGGT's architecture with random weights on random [1, frames, 3, height, width] images on
    ``device`` (latency protocol; sides must be multiples of its 14-pixel patch)."""
    import torch

    g = torch.Generator().manual_seed(seed)
    VGGT = import_vggt(options.get("repo"))
    if height % VGGT_PATCH or width % VGGT_PATCH:
        raise InputError(f"vggt needs image sides that are multiples of {VGGT_PATCH} (its patch), "
                         f"got {height}x{width}")
    torch.manual_seed(seed)
    model = VGGT()
    images = torch.rand(1, frames, 3, height, width, generator=g).to(device)
    return TimingModel(model, variant="VGGT-1B", call=lambda m: m(images),
                       notes={"model_only": f"VGGT forward on [1, {frames}, 3, {height}, {width}]",
                              "variant": "VGGT-1B"})


# timed at 518 x 518: the 512 of the paper's protocol rounded to VGGT's 14-pixel patch
@register_method("vggt", help="VGGT on 8 x 100-degree pinhole views, points splatted to view 0's ERP",
                 label="VGGT", protocol_size=(4, VGGT_TARGET_SIZE, VGGT_TARGET_SIZE), input_norm=UNIT,
                 timing_model=vggt_timing_model, fuses_itself=True,
                 options={"vggt_size": OptionType("int", "VGGT input size in pixels", min=14, max=2048,
                                                  check=lambda v: v % 14 == 0, rule="a multiple of 14"),
                          "vggt_points": OptionType("choice", "point head or depth head",
                                                    choices=("points", "depth"))})
def build_vggt(**options) -> VGGTMethod:
    """Options: ``weights`` (model.pt, a .safetensors file or a folder holding it; required),
    ``repo`` (a VGGT clone, when not pip-installed), ``device`` (auto|cpu|cuda),
    ``vggt_size`` (pinhole size, multiple of 14, default 518), ``vggt_points`` (points|depth)."""
    problems = []
    VGGT = None
    try:
        VGGT = import_vggt(options.get("repo"))
    except DependencyError as e:
        problems.append(str(e))
    try:
        checked = check_weights(options.get("weights"), "vggt", suffixes=(".safetensors", ".pt", ".pth"))
    except DependencyError as e:
        problems.append(str(e))
    if problems:
        raise DependencyError(" | ".join(problems))
    device = torch_device(options.get("device"), "vggt")
    model, load_note = load_vggt_model(VGGT, checked.path)
    model.eval().to(device)
    desc = {"variant": "VGGT-1B", "checkpoint_sha256": checked.sha256, "notes": f"{checked.note()}; {load_note}"}
    return VGGTMethod(VGGTNetwork(model, device), image_size=int(options.get("vggt_size") or VGGT_TARGET_SIZE),
                      points_from=options.get("vggt_points") or "points", description=desc)


__all__ = ["VGGTMethod", "VGGTInput", "VGGTPrediction", "VGGTNetwork", "vggt_loader_size", "unproject_depth",
           "build_vggt", "vggt_timing_model", "PINHOLE_FOV_DEG", "PINHOLE_YAWS_DEG"]
