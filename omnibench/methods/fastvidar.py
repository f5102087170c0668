"""``fastvidar``: the trained FastViDAR network (``--checkpoint RUN_DIR|FILE``).

Input adapter: the group's FOV-masked ERP RGB [S, H, W, 3] uint8 → ``images`` [1, S, 3, H, W] float in
[0, 1] and ``fov_mask`` [1, S, H, W]; the network predicts per-view range (metres, each view's own
camera frame, OpenCV) and confidence. Output adapter: per-view depth + confidence. The paper's ERP
fusion into view 0's frame (``omnibench.model.fusion.fuse_views``; ``mean``, or the
confidence-``weighted`` mean over these confidences) is the harness's, under ``EvalConfig.fusion``
and ``splat``, as for every per-view method.
"""

from __future__ import annotations


from pathlib import Path

import numpy as np

from omnibench.errors import InputError
from omnibench.methods.base import GroupInput, Method, MethodOutput, TimingModel
from omnibench.methods.normalization import UNIT
from omnibench.methods.registry import register_method
from omnibench.fs.fingerprint import sha256_file


class FastViDARMethod(Method):
    """A loaded FastViDAR checkpoint; ``predict`` runs one group (batch 1) without gradients."""

    name = "fastvidar"

    def __init__(self, checkpoint, device: str = "cpu", threads: int | None = None):
        import torch

        from omnibench.model.checkpoint import load_model, resolve_checkpoint

        if threads:
            torch.set_num_threads(int(threads))
        self.path = resolve_checkpoint(checkpoint)
        self.model, self.config = load_model(self.path, device=device)
        self.device = device
        self.sha256 = sha256_file(self.path)

    def predict(self, group: GroupInput) -> MethodOutput:
        """Per-view range [S, H, W] (metres, each view's own camera frame) and confidence [S, H, W]."""
        import torch

        images = torch.from_numpy(group.rgb).to(self.device).permute(0, 3, 1, 2).float().div_(255.0)[None]
        fov = torch.from_numpy(group.fov_mask).to(self.device)[None]
        with torch.inference_mode():
            out = self.model(images, fov)
        depth = out["depth"][0].float().cpu().numpy().astype(np.float32)
        conf = out.get("confidence")
        conf = None if conf is None else conf[0].float().cpu().numpy().astype(np.float32)
        return MethodOutput(depth=depth, confidence=conf)

    def input_files(self) -> dict:
        return {"checkpoint": self.path}

    def training_data(self) -> dict | None:
        return run_training_data(self.path)

    def describe(self) -> dict:
        cfg = self.config
        notes = f"preset={cfg.get('preset', '')}; checkpoint={self.path.name}"
        cut = training_cut_short(cfg.get("extra") or {})
        if cut:
            notes += f"; {cut}"
        return {"variant": str(cfg.get("variant", "")), "checkpoint_sha256": self.sha256,
                "preset": str(cfg.get("preset", "")), "notes": notes}


def run_training_data(checkpoint: Path) -> dict | None:
    """The training data of the run a checkpoint belongs to, from ``config.json`` beside it
    (``omnibench train`` records the training manifest's hash and its scenes); None for a checkpoint
    without that record."""
    import json

    path = Path(checkpoint).parent / "config.json"
    try:
        info = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    scenes = info.get("data_scenes") if isinstance(info, dict) else None
    if not isinstance(scenes, list) or not all(isinstance(s, dict) for s in scenes):
        return None
    return {"manifest_sha256": str(info.get("data_manifest_sha256") or ""),
            "scenes": sorted(str(s.get("scene_id", "")) for s in scenes),
            "sets": sorted({f"{s.get('dataset', '')}:{s.get('split', '')}" for s in scenes})}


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


@register_method("fastvidar", help="FastViDAR (AHA) from --checkpoint RUN_DIR|FILE",
                 label="FastViDAR", protocol_size=(4, 320, 640), input_norm=UNIT,
                 timing_model=fastvidar_timing_model, exportable=True, options={})
def build_fastvidar(checkpoint=None, device=None, threads=None, **_options) -> Method:
    """FastViDAR from a checkpoint file or run directory (its best, else last, checkpoint), on ``device``
    (default: CUDA when torch sees a GPU, else CPU)."""
    if not checkpoint:
        raise InputError("--method fastvidar needs --checkpoint RUN_DIR|FILE (a run directory of "
                         "'omnibench train' or a .safetensors checkpoint)")
    from omnibench.methods.stereo_common import torch_device

    return FastViDARMethod(checkpoint, device=torch_device(device, "fastvidar"), threads=threads)
