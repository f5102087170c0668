"""Training loop for FastViDAR (the library behind ``omnibench train``).

* Data: ``omnibench.data.OmniDataset(image_dtype="uint8")`` items, made float (``images`` [S,3,H,W]
  FOV-masked in [0, 1], ``depth`` [S,H,W] float32 range in metres over the whole sphere, ``valid``,
  ``fov_mask``) on the training device by ``omnibench.data.to_device``, before augmentation; the loss is
  ``omnibench.model.loss.erp_depth_loss`` on every view's whole-sphere ground truth. The loaders batch
  with ``omnibench.data.collate_groups``: a batch the dataset built in one buffer per key (in shared
  memory inside a worker) is handed on without a second copy; any other items are stacked as torch's
  default collate does (the same batch).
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
* Files (rank 0) at the top of ``out``, which must be new, empty or a training run (``config.json``'s
  marker, written first) and is locked for the run: ``train_state.pt`` (the commit of a save: weights,
  optimiser, scheduler, RNG, position, log rows), then ``last.safetensors`` and ``log.csv`` written from
  it (every epoch and on a limit stop; ``log.csv``'s ``data_wait_share`` is the share of the epoch's
  training time spent waiting for the next batch), ``best.safetensors`` (lowest validation AbsRel)
  (:mod:`omnibench.train.state`).
* ``resume=True`` continues the exact schedule (same step count, LR, data order and log rows) from the
  last commit; the schedule length and network must match, and the data content and settings too
  unless ``force``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Callable

from omnibench.errors import InputError
from omnibench.train.augment import augment_batch
from omnibench.train.config import TrainConfig, TrainResult, check_train_config
from omnibench.train.processes import Processes, setup_processes
from omnibench.train.sampling import ListSampler, epoch_indices, open_datasets, seed_everything
from omnibench.train.state import (STATE_NAME, Optimisation, Position, RunInfo, claim_run_dir, dataset_fingerprints,
                                   make_optimisation, read_run_config, record_forced_changes, restore, save_state,
                                   write_run_config)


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

    from omnibench.data import to_device
    from omnibench.eval.metrics import compute_metrics

    model.eval()
    vals = {"abs_rel": [], "rmse": [], "delta1": []}
    groups = 0
    with torch.no_grad():
        for batch in loader:
            batch = to_device(batch, device)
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


def _train_step(ddp, model, batch, cfg: TrainConfig, o: Optimisation, procs: Processes, step: int):
    """One optimiser step on a batch; returns (losses [total, data, grad] averaged over ranks, the LR used)."""
    import torch
    import torch.distributed as dist

    from omnibench.data import to_device

    batch = augment_batch(to_device(batch, procs.device), cfg.augment, cfg.seed, step, procs.rank, procs.world)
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


def _limit_reached(cfg: TrainConfig, step: int, t0: float, procs: Processes) -> str | None:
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


def _run_epoch(epoch: int, first: int, train_set, loader_kw: dict, ddp, model, cfg: TrainConfig, o: Optimisation,
               procs: Processes, pos: Position, n_train: int, steps_per_epoch: int, total_steps: int, t0: float,
               progress) -> tuple[dict, int, str | None]:
    """Train one epoch from its step ``first``: (its log row, the step reached in it, the limit that
    stopped it inside the epoch or None)."""
    import torch

    idx = epoch_indices(n_train, cfg.batch_size, cfg.seed, epoch, procs.rank, procs.world, first)
    loader = torch.utils.data.DataLoader(train_set, batch_size=procs.per_rank, sampler=ListSampler(idx),
                                         drop_last=True, **loader_kw)
    ddp.train()
    # a resumed epoch goes on summing where the saved position left it, so its log row equals an
    # uninterrupted run's
    carried = first > 0
    sums = torch.tensor(pos.epoch_sums if carried else [0.0, 0.0, 0.0], dtype=torch.float64)
    n_steps = pos.epoch_steps if carried else 0
    step_in_epoch = first
    last_lr = o.sched.get_last_lr()[0]
    ep_t = time.monotonic() - (pos.epoch_seconds if carried else 0.0)
    wait = pos.epoch_wait_seconds if carried else 0.0
    stopped = None
    batches = iter(loader)
    while True:
        # the time the step waits for its batch (DataLoader workers behind, or loading in this process)
        t_wait = time.monotonic()
        batch = next(batches, None)
        wait += time.monotonic() - t_wait
        if batch is None:
            break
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
    seconds = time.monotonic() - ep_t
    row = {"epoch": epoch + 1, "step": pos.step, "lr": last_lr,
           "train_loss": float(sums[0] / max(1, n_steps)), "train_data": float(sums[1] / max(1, n_steps)),
           "train_grad": float(sums[2] / max(1, n_steps)), "val_abs_rel": "", "val_rmse": "",
           "val_delta1": "", "val_groups": 0, "seconds": round(seconds, 2),
           "data_wait_share": round(wait / seconds, 4) if seconds > 0 else 0.0}
    if stopped:
        pos.epoch, pos.step_in_epoch = epoch, step_in_epoch
        pos.epoch_sums, pos.epoch_steps, pos.epoch_seconds = sums.tolist(), n_steps, seconds
        pos.epoch_wait_seconds = wait
    else:
        pos.epoch, pos.step_in_epoch = epoch + 1, 0
        pos.epoch_sums, pos.epoch_steps, pos.epoch_seconds = [0.0, 0.0, 0.0], 0, 0.0
        pos.epoch_wait_seconds = 0.0
    return row, step_in_epoch, stopped


def _validate(row: dict, model, val_loader, run_dir: Path, cfg: TrainConfig, o: Optimisation, procs: Processes,
              pos: Position) -> None:
    """Fill ``row``'s validation metrics and save ``best.safetensors`` on a new best AbsRel."""
    from omnibench.fs.atomic import fault_point
    from omnibench.model.checkpoint import save_checkpoint

    vm = evaluate_views(model, val_loader, procs.device, o.autocast if o.use_amp else None, cfg.val_max_groups)
    row.update(val_abs_rel=vm["abs_rel"], val_rmse=vm["rmse"], val_delta1=vm["delta1"], val_groups=vm["groups"])
    if math.isfinite(vm["abs_rel"]) and (pos.best is None or vm["abs_rel"] < pos.best):
        pos.best = vm["abs_rel"]
        save_checkpoint(run_dir / "best.safetensors", model,
                        {"epoch": row["epoch"], "step": pos.step, "val_abs_rel": pos.best, "seed": cfg.seed})
        fault_point("train-best-written")


def _open_run_dir(cfg: TrainConfig, run_dir: Path, procs: Processes, stack) -> RunInfo:
    """Rank 0: check ``--out`` may hold this run, create it, take its lock for the whole run (a second
    ``train`` into it is refused) and clear omnibench's leftover temps; other ranks read what is there."""
    from omnibench.fs.atomic import clear_temps
    from omnibench.fs.guard import output_folder
    from omnibench.fs.lock import folder_lock

    if not procs.is_main:
        return RunInfo(read_run_config(run_dir), (run_dir / STATE_NAME).is_file())
    claim_run_dir(run_dir, cfg.resume)  # before the lock file is made inside a folder that is not ours
    output_folder(run_dir, "--out")
    stack.enter_context(folder_lock(run_dir, "train"))
    run = claim_run_dir(run_dir, cfg.resume)  # again, now that no other run can change it
    clear_temps(run_dir)
    return run


def train(config: TrainConfig, progress: Callable[[dict], None] | None = None, datasets=None) -> TrainResult:
    """Train FastViDAR per ``config`` (see the module docstring). ``progress`` gets a dict per step
    (``step``, ``total_steps``, ``epoch``, ``loss``, ``lr``) and per epoch (``event="epoch"``).
    ``datasets``: optional (train_dataset, val_dataset | None) torch Datasets with OmniDataset items,
    used instead of reading ``config.data`` (programmatic use, synthetic data)."""
    import contextlib

    import torch.distributed as dist

    cfg = config
    check_train_config(cfg)
    procs = setup_processes(cfg)
    run_dir = Path(cfg.out)
    try:
        # the datasets open before --out is made: a wrong --data leaves the disk as it was
        sets = open_datasets(cfg, datasets)
        with contextlib.ExitStack() as stack:
            run = _open_run_dir(cfg, run_dir, procs, stack)
            return _train_locked(cfg, run_dir, run, procs, progress, datasets, sets)
    finally:
        if procs.own_process_group and dist.is_initialized():
            dist.destroy_process_group()


def _train_locked(cfg: TrainConfig, run_dir: Path, run: RunInfo, procs: Processes, progress,
                  datasets, sets) -> TrainResult:
    """The run in the locked ``run_dir``; ``sets``: what :func:`open_datasets` returned."""
    import torch
    import torch.distributed as dist

    from omnibench.model.network import build_model

    train_set, val_set, validation, data_hash = sets
    content = dataset_fingerprints(cfg, datasets)
    n_train = len(train_set)
    steps_per_epoch = n_train // cfg.batch_size
    if steps_per_epoch < 1:
        raise InputError(f"train: {n_train} training groups are fewer than the batch size {cfg.batch_size}")
    total_steps = steps_per_epoch * cfg.epochs

    seed_everything(cfg.seed)
    model = build_model(cfg.preset, cfg.variant, **cfg.model_overrides).to(procs.device)
    o = make_optimisation(cfg, model, total_steps, procs.device)
    pos, changed = restore(cfg, run_dir, run, model, o, total_steps, content[0], content[1], procs.is_main)
    ddp = model if procs.world == 1 else torch.nn.parallel.DistributedDataParallel(
        model, device_ids=[procs.device.index] if procs.device.type == "cuda" else None)
    if procs.is_main:
        if not run.has_state:
            write_run_config(run_dir, cfg, model, procs, o, validation, data_hash, n_train, steps_per_epoch,
                             total_steps, content)
        elif changed:
            record_forced_changes(run_dir, run.config or {}, cfg, changed, pos.step, content)
    from omnibench.data import collate_groups

    loader_kw = dict(num_workers=cfg.num_workers, pin_memory=procs.device.type == "cuda",
                     persistent_workers=False, collate_fn=collate_groups)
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
                save_state(run_dir, model, o, pos, total_steps, cfg)
            break
        if procs.is_main:
            if val_loader is not None:
                _validate(row, model, val_loader, run_dir, cfg, o, procs, pos)
            pos.history.append(row)
            save_state(run_dir, model, o, pos, total_steps, cfg)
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
