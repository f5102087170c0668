"""The training settings (``TrainConfig``), their checks, the result record and the log columns."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from omnibench.errors import InputError
from omnibench.train.augment import AUGMENTATIONS


LOG_FIELDS = ["epoch", "step", "lr", "train_loss", "train_data", "train_grad", "val_abs_rel", "val_rmse",
              "val_delta1", "val_groups", "seconds",
              "data_wait_share"]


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
    recipe: str | None = None      # the recipe the settings came from (recorded; resume compares it)
    force: bool = False            # resume even though settings or data changed (recorded in config.json)


#: seeds are drawn into 32-bit generators (numpy) and combined with the epoch for torch's: keep them there
SEED_MAX = 2 ** 32 - 1
#: a network with more parameters than this is refused before it is allocated
MAX_PARAMETERS = 2 ** 31


def check_train_config(cfg: TrainConfig) -> None:
    """Refuse settings that would train nothing or nonsense (``max_steps=0``, ``val_fraction=1.5``), an
    ``out`` that is a file or lies on the training data, and model overrides of the wrong type."""
    if str(cfg.out).strip() == "":
        raise InputError("train: --out is empty; give the run folder's path")
    ints_ok = all(isinstance(v, int) and not isinstance(v, bool) for v in (cfg.epochs, cfg.batch_size))
    lr_ok = isinstance(cfg.lr, (int, float)) and not isinstance(cfg.lr, bool) and math.isfinite(cfg.lr)
    if not ints_ok or not lr_ok or cfg.epochs < 1 or cfg.batch_size < 1 or cfg.lr <= 0:
        raise InputError(f"train: epochs ({cfg.epochs!r}), batch size ({cfg.batch_size!r}) and lr ({cfg.lr!r}) "
                         "must be positive finite numbers (epochs and batch size integers)")
    if not isinstance(cfg.seed, int) or isinstance(cfg.seed, bool) or not 0 <= cfg.seed <= SEED_MAX:
        raise InputError(f"train: --seed must be an integer in [0, {SEED_MAX}], got {cfg.seed!r}")
    if cfg.loss_space not in ("metric", "log"):
        raise InputError(f"train: loss_space must be 'metric' or 'log', got {cfg.loss_space!r}")
    if not 0.0 <= cfg.val_fraction < 1.0:
        raise InputError(f"train: val_fraction must lie in [0, 1), got {cfg.val_fraction}")
    unknown_aug = [a for a in (cfg.augment or ()) if a not in AUGMENTATIONS]
    if unknown_aug:
        raise InputError(f"train: unknown augmentation(s) {unknown_aug}; choose from {list(AUGMENTATIONS)}")
    from omnibench.data.manifest import dataset_inputs
    from omnibench.fs.guard import output_folder, refuse_overlap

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
    _check_network_size(cfg)
    inputs = dict(dataset_inputs(cfg.data))
    if cfg.val_data:
        inputs.update({f"validation {k}": v for k, v in dataset_inputs(cfg.val_data).items()})
    refuse_overlap({"--out": cfg.out}, inputs)
    output_folder(cfg.out, "--out", create=False)


def _check_network_size(cfg: TrainConfig) -> None:
    """Type-check ``--override`` values and refuse a network too large to allocate (counted on the meta
    device, which allocates nothing)."""
    import torch

    from omnibench.model.network import build_model
    from omnibench.model.presets import resolve_config

    resolve_config(cfg.preset, cfg.variant, **cfg.model_overrides)
    try:
        with torch.device("meta"):
            n = sum(p.numel() for p in build_model(cfg.preset, cfg.variant, **cfg.model_overrides).parameters())
    except (TypeError, ValueError, RuntimeError, OverflowError) as e:
        raise InputError(f"train: the model settings cannot build a network ({type(e).__name__}: {str(e)[:200]})") \
            from None
    if n > MAX_PARAMETERS:
        raise InputError(f"train: the model settings give {n:.3g} parameters (limit {MAX_PARAMETERS:.3g}); "
                         f"check --override / --model-size")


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
