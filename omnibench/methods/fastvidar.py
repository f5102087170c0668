"""``fastvidar``: the trained FastViDAR network (``--checkpoint RUN_DIR|FILE``) + ERP fusion.

Input adapter: the group's FOV-masked ERP RGB [S, H, W, 3] uint8 → ``images`` [1, S, 3, H, W] float in
[0, 1] and ``fov_mask`` [1, S, H, W]; the network predicts per-view range (metres, each view's own
camera frame, OpenCV) and confidence. Output adapter: per-view depth + confidence, and — unless
``fusion='none'`` — the fused depth in view 0's frame from ``omnibench.model.fusion.fuse_views``
with the chosen strategy (``mean`` is the paper's), using the known rig poses ``T_ref_cam``.
"""

from __future__ import annotations


import numpy as np

from omnibench.errors import InputError
from omnibench.methods.base import GroupInput, Method, MethodOutput, TimingModel
from omnibench.methods.normalization import UNIT
from omnibench.methods.registry import register_method
from omnibench.provenance import sha256_file


class FastViDARMethod(Method):
    """A loaded FastViDAR checkpoint; ``predict`` runs one group (batch 1) without gradients."""

    name = "fastvidar"

    def __init__(self, checkpoint, device: str = "cpu", fusion: str = "mean", threads: int | None = None,
                 splat: str = "footprint"):
        import torch

        from omnibench.model.checkpoint import load_model, resolve_checkpoint

        if threads:
            torch.set_num_threads(int(threads))
        self.path = resolve_checkpoint(checkpoint)
        self.model, self.config = load_model(self.path, device=device)
        self.device = device
        self.fusion = fusion
        self.splat = splat
        self.sha256 = sha256_file(self.path)

    def predict(self, group: GroupInput) -> MethodOutput:
        import torch

        images = torch.from_numpy(group.rgb).to(self.device).permute(0, 3, 1, 2).float().div_(255.0)[None]
        fov = torch.from_numpy(group.fov_mask).to(self.device)[None]
        with torch.inference_mode():
            out = self.model(images, fov)
        depth = out["depth"][0].float()
        conf = out["confidence"][0].float() if out.get("confidence") is not None else None
        result = MethodOutput(depth=depth.cpu().numpy().astype(np.float32),
                              confidence=None if conf is None else conf.cpu().numpy().astype(np.float32))
        if self.fusion != "none":
            # fuse on the model's device (CUDA when used): the same fuse_views the harness applies to
            # every other method, so saved predictions re-fuse to the same numbers
            from omnibench.model.fusion import fuse_views

            res = fuse_views(depth, torch.from_numpy(group.T_ref_cam).to(self.device), fov[0], confidence=conf,
                             rgb=torch.from_numpy(group.rgb).to(self.device).float(), strategy=self.fusion,
                             splat=self.splat)
            fused = res.depth.float().cpu().numpy()
            result.fused_depth = np.where(np.isfinite(fused) & (fused > 0), fused, 0).astype(np.float32)
            result.fused_confidence = res.confidence.float().cpu().numpy().astype(np.float32)
            if res.rgb is not None:
                result.info["fused_rgb"] = np.clip(np.round(res.rgb.float().cpu().numpy()), 0, 255).astype(np.uint8)
        return result

    def input_files(self) -> dict:
        return {"checkpoint": self.path}

    def describe(self) -> dict:
        cfg = self.config
        notes = f"preset={cfg.get('preset', '')}; checkpoint={self.path.name}"
        cut = training_cut_short(cfg.get("extra") or {})
        if cut:
            notes += f"; {cut}"
        return {"variant": str(cfg.get("variant", "")), "checkpoint_sha256": self.sha256,
                "preset": str(cfg.get("preset", "")), "notes": notes}


def training_cut_short(extra: dict) -> str:
    """``"training cut short at step K of N"`` when a checkpoint's training extras (``omnibench.train``
    writes ``step`` and ``total_steps`` into ``last.safetensors``) say its schedule stopped before
    its end (a time or step cap), else ``""``: the leaderboard note that marks such a model's rows."""
    step, total = extra.get("step"), extra.get("total_steps")
    if isinstance(step, int) and isinstance(total, int) and step < total:
        return f"training cut short at step {step} of {total}"
    return ""


def fastvidar_timing_model(options: dict, *, frames: int, height: int, width: int, seed: int,
                           device: str) -> TimingModel:
    """The FastViDAR network for latency runs: ``options["checkpoint"]`` (a run directory or file)
    or, without one, random weights of ``options["preset"]`` / ``options["variant"]`` seeded by
    ``seed``. The network keeps its own contract (``call`` None), so it is exportable to ONNX."""
    import torch

    checkpoint = options.get("checkpoint")
    if checkpoint:
        from omnibench.model.checkpoint import load_model, resolve_checkpoint

        path = resolve_checkpoint(checkpoint)
        model, conf = load_model(path, device="cpu")
        return TimingModel(model, variant=str(conf.get("variant", "")), preset=str(conf.get("preset", "")),
                           weights=f"checkpoint:{sha256_file(path)[:12]}")
    from omnibench.model import build_model

    preset, variant = options.get("preset") or "tiny", options.get("variant") or "aha"
    torch.manual_seed(seed)
    return TimingModel(build_model(preset, variant), variant=variant, preset=preset, weights="random")


@register_method("fastvidar", help="FastViDAR (AHA + ERP fusion) from --checkpoint RUN_DIR|FILE",
                 label="FastViDAR", protocol_size=(4, 320, 640), input_norm=UNIT,
                 timing_model=fastvidar_timing_model, exportable=True)
def build_fastvidar(checkpoint=None, device=None, fusion="mean", threads=None, splat="footprint",
                    **_options) -> Method:
    """FastViDAR from a checkpoint file or run directory (its best, else last, checkpoint)."""
    if not checkpoint:
        raise InputError("--method fastvidar needs --checkpoint RUN_DIR|FILE (a run directory of "
                         "'omnibench train' or a .safetensors checkpoint)")
    return FastViDARMethod(checkpoint, device=device or "cpu", fusion=fusion or "mean", threads=threads,
                           splat=splat or "footprint")
