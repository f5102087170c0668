"""Training loop for FastViDAR (the library behind ``omnibench train``).

* Data: ``omnibench.data.OmniDataset`` items (``images`` [S,3,H,W] FOV-masked, ``depth`` [S,H,W]
  range in metres over the whole sphere, ``valid``, ``fov_mask``); the loss is
  ``omnibench.model.loss.erp_depth_loss`` on every view's whole-sphere ground truth.
* Optimiser: AdamW; OneCycleLR (``warmup_pct`` = 10 % warm-up, cosine annealing) over
  ``epochs * steps_per_epoch`` steps; gradient clipping; AMP (bf16, or fp16 + GradScaler) on CUDA.
* Order: every epoch a permutation of the training groups drawn from ``seed + epoch``; incomplete
  last global batches are dropped. Under ``torchrun`` (WORLD_SIZE > 1) each rank takes every
  world-th index of each global batch (DistributedSampler's layout), gradients are averaged by
  DistributedDataParallel (NCCL on GPUs, gloo on CPU) and BatchNorm statistics span the ranks, so
  the loss curve equals one process at the same global batch.
* Loss space: ``loss_space="metric"`` (the paper's loss on range in metres) or ``"log"`` (the same
  ERP-weighted Huber + gradient loss on log range, i.e. on relative errors; ``huber_delta`` is then
  a log ratio). The demo recipe uses ``"log"``.
* Augmentation (training batches only, never validation; ``augment``, default ``("mirror", "color")``,
  ``()`` turns it off), drawn per group from ``(seed, step)`` so ``resume`` replays it exactly:
  ``mirror`` flips every view of a group about its centre column with probability 1/2 — the world
  mirrored through each camera's y-z plane (x -> -x), applied to images, depth, valid and FOV masks,
  with ``T_ref_cam`` conjugated by diag(-1, 1, 1, 1) so the group stays a consistent rig
  (:func:`mirror_group`); ``color`` scales each group's brightness by U[0.8, 1.2] and each channel
  by U[0.9, 1.1] (clipped to [0, 1], still zero outside the FOV) (:func:`jitter_colors`).
* Validation: ``val_data``; else, only when asked, a held-out share of the training *scenes*
  (``val_fraction`` > 0, by scene id, seeded); else (``val_fraction = 0``, the default, or one
  scene only) skipped: nothing is held out silently. The log says which.
  Metrics per view on the whole-sphere GT (``omnibench.eval.metrics.compute_metrics``), averaged
  over views.
* Files (rank 0) at the top of ``out``: ``last.safetensors`` (every epoch and on a time-limit stop),
  ``best.safetensors`` (lowest validation AbsRel), ``config.json``, ``log.csv`` (one row per epoch),
  ``train_state.pt`` (optimiser, scheduler, RNG, position) for ``resume``.
* ``resume=True`` continues the exact schedule (same step count, LR and data order) from the last
  saved position; the schedule length (epochs, batch size, dataset size) must match.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import random
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from omnibench.errors import InputError
from omnibench.fs.atomic import atomic_open, atomic_path, atomic_write_text

LOG_FIELDS = ["epoch", "step", "lr", "train_loss", "train_data", "train_grad", "val_abs_rel", "val_rmse",
              "val_delta1", "val_groups", "seconds"]


@dataclass
class TrainConfig:
    """Everything that defines a training run (saved to ``config.json``)."""

    data: str
    out: str
    val_data: str | None = None
    preset: str = "tiny"
    variant: str = "aha"
    epochs: int = 20
    batch_size: int = 20
    lr: float = 1e-4
    weight_decay: float = 0.05
    warmup_pct: float = 0.1
    grad_clip: float = 1.0
    grad_weight: float = 0.5       # lambda_grad of the loss
    grad_scales: int = 4           # R of the multi-scale gradient term
    huber_delta: float = 1.0
    loss_space: str = "metric"     # "metric": the loss on range (m); "log": on log range (relative errors)
    confidence_loss: bool = True   # weight the loss by the predicted confidence (+ -alpha log C)
    conf_alpha: float = 0.2
    height: int | None = None      # resize groups to this ERP height (None: as stored)
    val_fraction: float = 0.0      # held-out share of training scenes when val_data is None (0: none)
    val_max_groups: int | None = None
    resume: bool = False
    seed: int = 0
    max_minutes: float | None = None
    max_steps: int | None = None   # stop (resumably) after this many steps in total
    num_workers: int = 0
    num_threads: int | None = None  # torch intra-op threads (1 is fastest on a contended CPU)
    device: str = "auto"
    amp: bool = True
    model_overrides: dict = field(default_factory=dict)
    augment: tuple[str, ...] = ("mirror", "color")  # training-batch augmentations (see AUGMENTATIONS)


def check_train_config(cfg: TrainConfig) -> None:
    """Refuse settings that would train nothing or nonsense (``max_steps=0``, ``val_fraction=1.5``), an
    ``out`` that is a file or lies on the training data, and model overrides of the wrong type."""
    from omnibench.data.manifest import dataset_inputs
    from omnibench.fs.guard import output_folder, refuse_overlap
    from omnibench.model.presets import resolve_config

    def positive(name, v, kind=int, allow_none=True, zero=False):
        if v is None and allow_none:
            return
        ok = isinstance(v, kind) and not isinstance(v, bool) if kind is int else isinstance(v, (int, float))
        if not ok or not (v >= 0 if zero else v > 0) or (kind is float and not math.isfinite(v)):
            raise InputError(f"train: {name} must be a {'non-negative' if zero else 'positive'} "
                             f"{'integer' if kind is int else 'number'}, got {v!r}")

    positive("max_steps (--max-steps)", cfg.max_steps)
    positive("max_minutes (--max-minutes)", cfg.max_minutes, float)
    positive("height (--height)", cfg.height)
    positive("num_workers (--workers)", cfg.num_workers, zero=True)
    positive("num_threads (--threads)", cfg.num_threads)
    positive("weight_decay (--weight-decay)", cfg.weight_decay, float, zero=True)
    positive("grad_weight (--grad-weight)", cfg.grad_weight, float, zero=True)
    positive("huber_delta (--huber-delta)", cfg.huber_delta, float)
    if not isinstance(cfg.val_fraction, (int, float)) or not 0.0 <= cfg.val_fraction < 1.0:
        raise InputError(f"train: val_fraction (--val-fraction) must be in [0, 1), got {cfg.val_fraction!r}")
    resolve_config(cfg.preset, cfg.variant, **cfg.model_overrides)  # type-checks --override values
    inputs = dict(dataset_inputs(cfg.data))
    if cfg.val_data:
        inputs.update({f"validation {k}": v for k, v in dataset_inputs(cfg.val_data).items()})
    refuse_overlap({"--out": cfg.out}, inputs)
    output_folder(cfg.out, "--out", create=False)


@dataclass
class TrainResult:
    run_dir: Path
    epochs_done: int
    steps: int
    total_steps: int
    history: list[dict]
    best_abs_rel: float | None
    validation: str
    stopped_early: bool
    last_checkpoint: Path | None
    best_checkpoint: Path | None
    model: object = None  # the trained network (unwrapped), in eval mode
    #: which limit ended the run before ``total_steps`` ("max_minutes" or "max_steps"; None: it finished)
    stopped_by: str | None = None


#: augmentations ``TrainConfig.augment`` may name
AUGMENTATIONS = ("mirror", "color")

#: diag(-1, 1, 1, 1): the reflection x -> -x of an OpenCV camera frame (the ERP column flip)
_MIRROR = (-1.0, 1.0, 1.0, 1.0)


# ----------------------------------------------------------------------------------------------
def mirror_group(batch: dict, which=None) -> dict:
    """Mirror whole groups: every view's ERP flipped about its centre column.

    Frames: each view's OpenCV camera frame is reflected by D = diag(-1, 1, 1) (x -> -x); ERP
    column j <-> W - 1 - j is exactly longitude -> -longitude under docs/design.md §3's +0.5 centres, so
    ``images`` [B,S,3,H,W], ``depth`` (range, metres; a reflection keeps distances), ``valid`` and
    ``fov_mask`` [B,S,H,W] flip along W, and ``T_ref_cam`` [B,S,4,4] (view -> view 0) becomes
    D T D — the mirrored rig of the mirrored world, so fusing the mirrored views gives the mirrored
    fusion. ``which`` [B] bool selects the groups (None: all). Returns a new dict (inputs untouched)."""
    import torch

    out = dict(batch)
    B = batch["depth"].shape[0]
    sel = torch.ones(B, dtype=torch.bool) if which is None else torch.as_tensor(which, dtype=torch.bool)
    sel = sel.to(batch["depth"].device)
    for key in ("images", "depth", "valid", "fov_mask"):
        if key in batch:
            x = batch[key]
            shape = (B,) + (1,) * (x.ndim - 1)
            out[key] = torch.where(sel.view(shape), x.flip(-1), x)
    if "T_ref_cam" in batch:
        T = batch["T_ref_cam"]
        d = torch.tensor(_MIRROR, dtype=T.dtype, device=T.device)
        DTD = d[:, None] * T * d[None, :]  # D @ T @ D for a diagonal D
        out["T_ref_cam"] = torch.where(sel.view(B, 1, 1, 1), DTD, T)
    return out


def jitter_colors(images, fov_mask, gain, chan):
    """Photometric jitter per group: images x ``gain`` [B] (brightness) x ``chan`` [B, 3] (per
    channel), clipped to [0, 1]; pixels outside the FOV stay 0. ``images`` [B,S,3,H,W] in [0, 1];
    ``fov_mask`` [B,S,H,W]."""
    scale = (gain[:, None, None, None, None] * chan[:, None, :, None, None]).to(images.device, images.dtype)
    return (images * scale).clamp_(0.0, 1.0) * fov_mask[:, :, None].to(images.dtype)


def augment_batch(batch: dict, augment, seed: int, step: int, rank: int = 0, world: int = 1) -> dict:
    """Apply ``augment`` (names in :data:`AUGMENTATIONS`) to this rank's part of a training batch.

    The draws (mirror with p = 1/2, brightness U[0.8, 1.2], channel gains U[0.9, 1.1]) are made for
    the whole global batch from (seed, step) only and rank r takes positions r, r + world, ... (the
    data layout of :func:`epoch_indices`): a resumed run, and any number of processes, draw the
    same augmentation for the same group."""
    import torch

    if not augment:
        return batch
    g = torch.Generator().manual_seed(int(seed) * 1_000_003 + int(step) + 17)
    B = batch["depth"].shape[0]
    n = B * world
    flips = (torch.rand(n, generator=g) < 0.5)[rank::world]
    gain = (0.8 + 0.4 * torch.rand(n, generator=g))[rank::world]
    chan = (0.9 + 0.2 * torch.rand(n, 3, generator=g))[rank::world]
    if "mirror" in augment:
        batch = mirror_group(batch, flips)
    if "color" in augment:
        batch = dict(batch)
        batch["images"] = jitter_colors(batch["images"], batch["fov_mask"], gain, chan)
    return batch


def _dist_info():
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    return world, rank, local


def _seed_everything(seed: int) -> None:
    import torch

    random.seed(seed)
    np.random.seed(seed % (2 ** 32))
    torch.manual_seed(seed)


def epoch_indices(n: int, global_batch: int, seed: int, epoch: int, rank: int = 0, world: int = 1,
                  start_step: int = 0) -> list[int]:
    """This rank's dataset indices for one epoch, from step ``start_step`` on.

    A permutation of range(n) drawn from (seed, epoch), cut into ``n // global_batch`` global
    batches; rank r takes positions r, r + world, ... of each (DistributedSampler's interleaving)."""
    import torch

    g = torch.Generator().manual_seed(int(seed) * 1_000_003 + int(epoch))
    perm = torch.randperm(n, generator=g).tolist()
    steps = n // global_batch
    out: list[int] = []
    for b in range(start_step, steps):  # loop over batches (a few hundred), not pixels
        chunk = perm[b * global_batch:(b + 1) * global_batch]
        out.extend(chunk[rank::world])
    return out


class _ListSampler:
    def __init__(self, indices):
        self.indices = list(indices)

    def __iter__(self):
        return iter(self.indices)

    def __len__(self):
        return len(self.indices)


def _split_by_scene(reader, fraction: float, seed: int):
    """(train indices, val indices, description) holding out whole scenes of ``reader``."""
    scenes = sorted(set(reader.group_scenes))
    if fraction <= 0:
        return list(range(len(reader))), [], "skipped (val_fraction = 0)"
    if len(scenes) < 2:
        return list(range(len(reader))), [], f"skipped (training data has {len(scenes)} scene; no --val-data)"
    k = min(len(scenes) - 1, max(1, int(round(fraction * len(scenes)))))
    rng = np.random.default_rng(seed)
    held = set(rng.choice(scenes, size=k, replace=False).tolist())
    tr = [i for i, s in enumerate(reader.group_scenes) if s not in held]
    va = [i for i, s in enumerate(reader.group_scenes) if s in held]
    return tr, va, f"held-out training scenes ({k} of {len(scenes)}): {sorted(held)}"


def _to_device(batch, device):
    return {k: (v.to(device, non_blocking=True) if hasattr(v, "to") else v) for k, v in batch.items()}


def _compute_loss(model_out, batch, cfg: TrainConfig):
    from omnibench.model.loss import erp_depth_loss

    import torch

    conf = model_out["confidence"] if cfg.confidence_loss else None
    pred, target = model_out["depth"], batch["depth"]
    if cfg.loss_space == "log":
        # the same ERP-weighted loss on log range: residuals become log ratios, so near and far
        # pixels count by their relative error (what AbsRel measures) instead of metres
        pred = torch.log(pred.float().clamp_min(1e-6))
        target = torch.where(batch["valid"], torch.log(target.clamp_min(1e-6)), torch.zeros_like(target))
    return erp_depth_loss(pred, target, batch["valid"], conf, grad_weight=cfg.grad_weight,
                          scales=cfg.grad_scales, delta=cfg.huber_delta, alpha=cfg.conf_alpha)


def evaluate_views(model, loader, device, amp_ctx=None, max_groups: int | None = None) -> dict:
    """Per-view metrics (AbsRel, RMSE, delta1; whole-sphere GT, views averaged) of ``model`` on ``loader``."""
    import contextlib

    import torch

    from omnibench.eval.metrics import compute_metrics

    model.eval()
    vals = {"abs_rel": [], "rmse": [], "delta1": []}
    groups = 0
    with torch.no_grad():
        for batch in loader:
            batch = _to_device(batch, device)
            with amp_ctx() if amp_ctx else contextlib.nullcontext():
                out = model(batch["images"], batch["fov_mask"])
            m = compute_metrics(out["depth"].float(), batch["depth"], mask=batch["valid"], per_item=True)
            for k in vals:
                v = m[k].reshape(-1)
                vals[k].append(v[torch.isfinite(v)].double().cpu())
            groups += batch["depth"].shape[0]
            if max_groups is not None and groups >= max_groups:
                break
    res = {k: float(torch.cat(v).mean()) if v and torch.cat(v).numel() else float("nan") for k, v in vals.items()}
    res["groups"] = groups
    return res


def _manifest_hash(path) -> str | None:
    from omnibench.data.reader import DatasetReader

    try:
        return DatasetReader(path).manifest_sha256
    except Exception:
        return None


def _check_config(cfg: TrainConfig) -> None:
    if cfg.epochs < 1 or cfg.batch_size < 1 or cfg.lr <= 0:
        raise InputError(f"train: epochs ({cfg.epochs}), batch size ({cfg.batch_size}) and lr ({cfg.lr}) "
                         "must be positive")
    if cfg.loss_space not in ("metric", "log"):
        raise InputError(f"train: loss_space must be 'metric' or 'log', got {cfg.loss_space!r}")
    if not 0.0 <= cfg.val_fraction < 1.0:
        raise InputError(f"train: val_fraction must lie in [0, 1), got {cfg.val_fraction}")
    unknown_aug = [a for a in (cfg.augment or ()) if a not in AUGMENTATIONS]
    if unknown_aug:
        raise InputError(f"train: unknown augmentation(s) {unknown_aug}; choose from {list(AUGMENTATIONS)}")


@dataclass
class _Processes:
    """Where this process trains: device, torchrun world / rank, and whether it owns the process group."""

    device: object
    world: int
    rank: int
    per_rank: int
    own_process_group: bool

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def _setup_processes(cfg: TrainConfig) -> _Processes:
    import torch
    import torch.distributed as dist

    world, rank, local_rank = _dist_info()
    if cfg.num_threads:
        torch.set_num_threads(int(cfg.num_threads))
    if cfg.batch_size % world:
        raise InputError(f"train: global batch size {cfg.batch_size} is not divisible by the {world} processes")
    if cfg.device == "auto":
        device = torch.device(f"cuda:{local_rank}" if torch.cuda.is_available() else "cpu")
    else:
        device = torch.device(cfg.device)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    own = False
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        own = True
    return _Processes(device, world, rank, cfg.batch_size // world, own)


def _datasets(cfg: TrainConfig, datasets):
    """(train set, val set | None, what validation is, training manifest hash | None)."""
    import torch

    if datasets is not None:
        train_set, val_set = datasets
        return (train_set, val_set, "given dataset" if val_set is not None else
                "skipped (no validation dataset given)", None)
    from omnibench.data import OmniDataset

    full = OmniDataset(cfg.data, resize=cfg.height)
    if cfg.val_data:
        return full, OmniDataset(cfg.val_data, resize=cfg.height), f"--val-data {cfg.val_data}", \
            full.reader.manifest_sha256
    tr, va, validation = _split_by_scene(full.reader, cfg.val_fraction, cfg.seed)
    return (torch.utils.data.Subset(full, tr), torch.utils.data.Subset(full, va) if va else None, validation,
            full.reader.manifest_sha256)


@dataclass
class _Optimisation:
    """Optimiser, schedule, gradient scaler and autocast of a run."""

    opt: object
    sched: object
    scaler: object
    use_amp: bool
    amp_dtype: object

    def autocast(self):
        import torch

        return torch.autocast("cuda", dtype=self.amp_dtype, enabled=self.use_amp)


def _optimisation(cfg: TrainConfig, model, total_steps: int, device) -> _Optimisation:
    import torch

    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=total_steps,
                                                pct_start=cfg.warmup_pct, anneal_strategy="cos")
    use_amp = cfg.amp and device.type == "cuda"
    amp_dtype = torch.bfloat16 if (use_amp and torch.cuda.is_bf16_supported()) else torch.float16
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp and amp_dtype == torch.float16)
    return _Optimisation(opt, sched, scaler, use_amp, amp_dtype)


@dataclass
class _Position:
    """Where the schedule stands: the next epoch and step in it, steps done, logged epochs, best AbsRel."""

    epoch: int = 0
    step_in_epoch: int = 0
    step: int = 0
    history: list = field(default_factory=list)
    best: float | None = None


def _restore(cfg: TrainConfig, run_dir: Path, model, o: _Optimisation, total_steps: int) -> _Position:
    """The saved position of ``run_dir`` for ``resume`` (weights and optimiser state loaded), else the
    start; refuses to overwrite a finished run or to resume a different schedule."""
    import torch

    from omnibench.model.checkpoint import load_weights_into

    state_path = run_dir / "train_state.pt"
    if not cfg.resume:
        if (run_dir / "last.safetensors").exists():
            raise InputError(f"train: {run_dir} already holds a run (last.safetensors); pass --resume or a new --out")
        return _Position()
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
    return _Position(st["epoch"], st["step_in_epoch"], st["step"], st["history"], st["best"])


def _write_run_config(run_dir: Path, cfg: TrainConfig, model, procs: _Processes, o: _Optimisation, validation: str,
                      data_hash, n_train: int, steps_per_epoch: int, total_steps: int) -> None:
    from omnibench import provenance

    run_dir.mkdir(parents=True, exist_ok=True)
    info = {"preset": cfg.preset, "variant": cfg.variant, "model": model.config,
            "data": cfg.data, "data_manifest_sha256": data_hash,
            "val_data": cfg.val_data, "val_manifest_sha256": _manifest_hash(cfg.val_data) if cfg.val_data
            else None, "validation": validation, "train_groups": n_train,
            "steps_per_epoch": steps_per_epoch, "total_steps": total_steps, "world_size": procs.world,
            "args": dataclasses.asdict(cfg), "versions": provenance.dependency_versions(),
            "git_commit": provenance.git_commit(), "date": provenance.utc_now(),
            "device": str(procs.device), "amp": str(o.amp_dtype) if o.use_amp else "off"}
    atomic_write_text(run_dir / "config.json", json.dumps(info, indent=1, sort_keys=True, default=str) + "\n")


def _save_state(run_dir: Path, model, o: _Optimisation, pos: _Position, total_steps: int, cfg: TrainConfig,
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


def _train_step(ddp, model, batch, cfg: TrainConfig, o: _Optimisation, procs: _Processes, step: int):
    """One optimiser step on a batch; returns (losses [total, data, grad] averaged over ranks, the LR used)."""
    import torch
    import torch.distributed as dist

    batch = augment_batch(batch, cfg.augment, cfg.seed, step, procs.rank, procs.world)
    batch = _to_device(batch, procs.device)
    with o.autocast():
        out = ddp(batch["images"], batch["fov_mask"])
    terms = _compute_loss(out, batch, cfg)
    o.opt.zero_grad(set_to_none=True)
    o.scaler.scale(terms.total).backward()
    o.scaler.unscale_(o.opt)
    torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
    o.scaler.step(o.opt)
    o.scaler.update()
    lr = o.sched.get_last_lr()[0]  # the LR this step used
    o.sched.step()
    vals = torch.stack([terms.total.detach(), terms.data.detach(), terms.grad.detach()]).double().cpu()
    if procs.world > 1:
        dist.all_reduce(vals)
        vals /= procs.world
    return vals, lr


def _limit_reached(cfg: TrainConfig, step: int, t0: float, procs: _Processes) -> str | None:
    """The limit that stops the run now ("max_steps" or "max_minutes"; None: neither), agreed over
    every rank (any rank's clock stops them all; the step cap, the same on every rank, names it)."""
    import torch
    import torch.distributed as dist

    hit = 0
    if cfg.max_steps is not None and step >= cfg.max_steps:
        hit = 2
    elif cfg.max_minutes is not None and (time.monotonic() - t0) / 60.0 >= cfg.max_minutes:
        hit = 1
    if procs.world > 1:
        flag = torch.tensor([float(hit)])
        dist.all_reduce(flag, op=dist.ReduceOp.MAX)
        hit = int(flag.item())
    return (None, "max_minutes", "max_steps")[hit]


def _run_epoch(epoch: int, first: int, train_set, loader_kw: dict, ddp, model, cfg: TrainConfig, o: _Optimisation,
               procs: _Processes, pos: _Position, n_train: int, steps_per_epoch: int, total_steps: int, t0: float,
               progress) -> tuple[dict, int, str | None]:
    """Train one epoch from its step ``first``: (its log row, the step reached in it, the limit that
    stopped it inside the epoch or None)."""
    import torch

    idx = epoch_indices(n_train, cfg.batch_size, cfg.seed, epoch, procs.rank, procs.world, first)
    loader = torch.utils.data.DataLoader(train_set, batch_size=procs.per_rank, sampler=_ListSampler(idx),
                                         drop_last=True, **loader_kw)
    ddp.train()
    sums = torch.zeros(3, dtype=torch.float64)
    n_steps = 0
    step_in_epoch = first
    last_lr = o.sched.get_last_lr()[0]
    ep_t = time.monotonic()
    stopped = None
    for batch in loader:
        vals, last_lr = _train_step(ddp, model, batch, cfg, o, procs, pos.step)
        sums += vals
        n_steps += 1
        pos.step += 1
        step_in_epoch += 1
        if progress and procs.is_main:
            progress({"event": "step", "step": pos.step, "total_steps": total_steps, "epoch": epoch + 1,
                      "loss": float(vals[0]), "lr": last_lr})
        limit = _limit_reached(cfg, pos.step, t0, procs) if step_in_epoch < steps_per_epoch else None
        if limit:
            stopped = limit
            break
    row = {"epoch": epoch + 1, "step": pos.step, "lr": last_lr,
           "train_loss": float(sums[0] / max(1, n_steps)), "train_data": float(sums[1] / max(1, n_steps)),
           "train_grad": float(sums[2] / max(1, n_steps)), "val_abs_rel": "", "val_rmse": "",
           "val_delta1": "", "val_groups": 0, "seconds": round(time.monotonic() - ep_t, 2)}
    return row, step_in_epoch, stopped


def _validate(row: dict, model, val_loader, run_dir: Path, cfg: TrainConfig, o: _Optimisation, procs: _Processes,
              pos: _Position) -> None:
    """Fill ``row``'s validation metrics and save ``best.safetensors`` on a new best AbsRel."""
    from omnibench.model.checkpoint import save_checkpoint

    vm = evaluate_views(model, val_loader, procs.device, o.autocast if o.use_amp else None, cfg.val_max_groups)
    row.update(val_abs_rel=vm["abs_rel"], val_rmse=vm["rmse"], val_delta1=vm["delta1"], val_groups=vm["groups"])
    if math.isfinite(vm["abs_rel"]) and (pos.best is None or vm["abs_rel"] < pos.best):
        pos.best = vm["abs_rel"]
        save_checkpoint(run_dir / "best.safetensors", model,
                        {"epoch": row["epoch"], "step": pos.step, "val_abs_rel": pos.best, "seed": cfg.seed})


def train(config: TrainConfig, progress: Callable[[dict], None] | None = None, datasets=None) -> TrainResult:
    """Train FastViDAR per ``config`` (see the module docstring). ``progress`` gets a dict per step
    (``step``, ``total_steps``, ``epoch``, ``loss``, ``lr``) and per epoch (``event="epoch"``).
    ``datasets``: optional (train_dataset, val_dataset | None) torch Datasets with OmniDataset items,
    used instead of reading ``config.data`` (programmatic use, synthetic data)."""
    import torch
    import torch.distributed as dist

    from omnibench.model.network import build_model

    cfg = config
    _check_config(cfg)
    check_train_config(cfg)
    procs = _setup_processes(cfg)
    run_dir = Path(cfg.out)
    try:
        train_set, val_set, validation, data_hash = _datasets(cfg, datasets)
        n_train = len(train_set)
        steps_per_epoch = n_train // cfg.batch_size
        if steps_per_epoch < 1:
            raise InputError(f"train: {n_train} training groups are fewer than the batch size {cfg.batch_size}")
        total_steps = steps_per_epoch * cfg.epochs

        _seed_everything(cfg.seed)
        model = build_model(cfg.preset, cfg.variant, **cfg.model_overrides).to(procs.device)
        o = _optimisation(cfg, model, total_steps, procs.device)
        pos = _restore(cfg, run_dir, model, o, total_steps)
        ddp = model if procs.world == 1 else torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[procs.device.index] if procs.device.type == "cuda" else None)
        if procs.is_main:
            _write_run_config(run_dir, cfg, model, procs, o, validation, data_hash, n_train, steps_per_epoch,
                              total_steps)
        loader_kw = dict(num_workers=cfg.num_workers, pin_memory=procs.device.type == "cuda",
                         persistent_workers=False)
        val_loader = None
        if val_set is not None and procs.is_main:
            val_loader = torch.utils.data.DataLoader(val_set, batch_size=procs.per_rank, shuffle=False, **loader_kw)

        t0 = time.monotonic()
        # a step cap already reached (a resumed run) trains nothing; the time cap lets every call make
        # at least one step, so a resumed run always progresses
        stopped = "max_steps" if pos.step < total_steps and cfg.max_steps is not None and \
            pos.step >= cfg.max_steps else None
        start_epoch, start_step_in_epoch = pos.epoch, pos.step_in_epoch
        for epoch in range(start_epoch, cfg.epochs if stopped is None else start_epoch):
            first = start_step_in_epoch if epoch == start_epoch else 0
            row, step_in_epoch, stopped = _run_epoch(epoch, first, train_set, loader_kw, ddp, model, cfg, o, procs,
                                                     pos, n_train, steps_per_epoch, total_steps, t0, progress)
            if stopped:
                if procs.is_main:
                    _save_state(run_dir, model, o, pos, total_steps, cfg, epoch, step_in_epoch)
                break
            if procs.is_main:
                if val_loader is not None:
                    _validate(row, model, val_loader, run_dir, cfg, o, procs, pos)
                pos.history.append(row)
                _save_state(run_dir, model, o, pos, total_steps, cfg, epoch + 1, 0)
                _write_log(run_dir / "log.csv", pos.history)
                if progress:
                    progress({"event": "epoch", **row})
            if procs.world > 1:
                dist.barrier()
            if epoch + 1 < cfg.epochs:
                stopped = _limit_reached(cfg, pos.step, t0, procs)
                if stopped:
                    break
        best_path = run_dir / "best.safetensors"
        return TrainResult(run_dir=run_dir, epochs_done=len(pos.history), steps=pos.step, total_steps=total_steps,
                           history=pos.history, best_abs_rel=pos.best, validation=validation,
                           stopped_early=stopped is not None,
                           last_checkpoint=run_dir / "last.safetensors" if procs.is_main else None,
                           best_checkpoint=best_path if procs.is_main and best_path.exists() else None,
                           model=model.eval(), stopped_by=stopped)
    finally:
        if procs.own_process_group and dist.is_initialized():
            dist.destroy_process_group()


def _write_log(path: Path, history: list[dict]) -> None:
    with atomic_open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=LOG_FIELDS)
        w.writeheader()
        for row in history:
            w.writerow({k: row.get(k, "") for k in LOG_FIELDS})
