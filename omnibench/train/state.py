"""Run state on disk: the optimiser and schedule, restoring a run, config.json, the checkpoints,
``train_state.pt`` and ``log.csv``."""

from __future__ import annotations

import csv
import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

from omnibench.errors import InputError
from omnibench.fs.atomic import atomic_open, atomic_path, atomic_write_text
from omnibench.train.config import LOG_FIELDS, TrainConfig
from omnibench.train.processes import Processes


def _manifest_scenes(path) -> list[dict] | None:
    """``[{"scene_id", "dataset", "split"}]`` of the training dataset's manifest (the provenance that
    result rows carry), None when it cannot be read."""
    from omnibench.data.manifest import load_manifest

    try:
        m = load_manifest(Path(path))
    except Exception:
        return None
    scenes = (m or {}).get("scenes")
    if not isinstance(scenes, list):
        return None
    return [{k: str(s.get(k, "")) for k in ("scene_id", "dataset", "split")} for s in scenes if isinstance(s, dict)]


def _manifest_hash(path) -> str | None:
    from omnibench.data.reader import DatasetReader

    try:
        return DatasetReader(path).manifest_sha256
    except Exception:
        return None


@dataclass
class Optimisation:
    """Optimiser, schedule, gradient scaler and autocast of a run."""

    opt: object
    sched: object
    scaler: object
    use_amp: bool
    amp_dtype: object

    def autocast(self):
        import torch

        return torch.autocast("cuda", dtype=self.amp_dtype, enabled=self.use_amp)


def make_optimisation(cfg: TrainConfig, model, total_steps: int, device) -> Optimisation:
    import torch

    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=total_steps,
                                                pct_start=cfg.warmup_pct, anneal_strategy="cos")
    use_amp = cfg.amp and device.type == "cuda"
    amp_dtype = torch.bfloat16 if (use_amp and torch.cuda.is_bf16_supported()) else torch.float16
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp and amp_dtype == torch.float16)
    return Optimisation(opt, sched, scaler, use_amp, amp_dtype)


@dataclass
class Position:
    """Where the schedule stands: the next epoch and step in it, steps done, logged epochs, best AbsRel."""

    epoch: int = 0
    step_in_epoch: int = 0
    step: int = 0
    history: list = field(default_factory=list)
    best: float | None = None


def restore(cfg: TrainConfig, run_dir: Path, model, o: Optimisation, total_steps: int) -> Position:
    """The saved position of ``run_dir`` for ``resume`` (weights and optimiser state loaded), else the
    start; refuses to overwrite a finished run or to resume a different schedule."""
    import torch

    from omnibench.model.checkpoint import load_weights_into

    state_path = run_dir / "train_state.pt"
    if not cfg.resume:
        if (run_dir / "last.safetensors").exists():
            raise InputError(f"train: {run_dir} already holds a run (last.safetensors); pass --resume or a new --out")
        return Position()
    if not state_path.is_file() or not (run_dir / "last.safetensors").is_file():
        raise InputError(f"train --resume: {run_dir} has no last.safetensors + train_state.pt to resume from")
    st = torch.load(state_path, map_location="cpu", weights_only=False)
    if st["total_steps"] != total_steps or st["batch_size"] != cfg.batch_size:
        raise InputError(f"train --resume: {run_dir} was a {st['total_steps']}-step schedule at batch "
                         f"{st['batch_size']}; this run asks for {total_steps} steps at batch "
                         f"{cfg.batch_size} (same epochs, batch size and data needed; use a new --out)")
    load_weights_into(model, run_dir / "last.safetensors")
    o.opt.load_state_dict(st["optimizer"])
    o.sched.load_state_dict(st["scheduler"])
    o.scaler.load_state_dict(st["scaler"])
    torch.set_rng_state(st["torch_rng"])
    return Position(st["epoch"], st["step_in_epoch"], st["step"], st["history"], st["best"])


def write_run_config(run_dir: Path, cfg: TrainConfig, model, procs: Processes, o: Optimisation, validation: str,
                      data_hash, n_train: int, steps_per_epoch: int, total_steps: int) -> None:
    from omnibench import provenance

    run_dir.mkdir(parents=True, exist_ok=True)
    info = {"preset": cfg.preset, "variant": cfg.variant, "model": model.config,
            "data": cfg.data, "data_manifest_sha256": data_hash, "data_scenes": _manifest_scenes(cfg.data),
            "val_data": cfg.val_data, "val_manifest_sha256": _manifest_hash(cfg.val_data) if cfg.val_data
            else None, "validation": validation, "train_groups": n_train,
            "steps_per_epoch": steps_per_epoch, "total_steps": total_steps, "world_size": procs.world,
            "args": dataclasses.asdict(cfg), "versions": provenance.dependency_versions(),
            "git_commit": provenance.git_commit(), "date": provenance.utc_now(),
            "device": str(procs.device), "amp": str(o.amp_dtype) if o.use_amp else "off"}
    atomic_write_text(run_dir / "config.json", json.dumps(info, indent=1, sort_keys=True, default=str) + "\n")


def save_state(run_dir: Path, model, o: Optimisation, pos: Position, total_steps: int, cfg: TrainConfig,
                epoch: int, step_in_epoch: int) -> None:
    """``last.safetensors`` + ``train_state.pt`` (written to a temp file, then renamed) at a position."""
    import torch

    from omnibench.model.checkpoint import save_checkpoint

    state_path = run_dir / "train_state.pt"
    save_checkpoint(run_dir / "last.safetensors", model,
                    {"epoch": epoch, "step": pos.step, "total_steps": total_steps, "seed": cfg.seed})
    with atomic_path(state_path) as tmp:
        torch.save({"optimizer": o.opt.state_dict(), "scheduler": o.sched.state_dict(),
                    "scaler": o.scaler.state_dict(), "torch_rng": torch.get_rng_state(),
                    "epoch": epoch, "step_in_epoch": step_in_epoch, "step": pos.step,
                    "total_steps": total_steps, "batch_size": cfg.batch_size,
                    "history": pos.history, "best": pos.best}, str(tmp))


def write_log(path: Path, history: list[dict]) -> None:
    with atomic_open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=LOG_FIELDS)
        w.writeheader()
        for row in history:
            w.writerow({k: row.get(k, "") for k in LOG_FIELDS})
