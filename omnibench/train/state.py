"""Run state on disk: the optimiser and schedule, the run folder's marker (``config.json``), the
resume rules, and the one-file commit of a saved position (``train_state.pt``) with the files
derived from it (``last.safetensors``, ``log.csv``).

Commit order of a save: ``train_state.pt`` (weights, optimiser, schedule, RNG, position, the log
rows and the partial epoch's sums, written to a temp file, fsynced, renamed) is the commit; then
``last.safetensors`` and ``log.csv`` are written from the same state. A kill at any point leaves
either the previous commit or the new one, and ``resume`` rewrites the derived files from the
commit, so weights, state and log are never out of step. The state file is read with
``torch.load(weights_only=True)``: it can hold tensors and plain containers, never code.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from omnibench.errors import FileOperationError, InputError
from omnibench.fs.atomic import atomic_open, atomic_path, atomic_write_text, fault_point, is_temp_name
from omnibench.train.config import LOG_FIELDS, TrainConfig
from omnibench.train.processes import Processes

#: ``config.json``'s field that marks a folder as an omnibench training run (written before anything else)
RUN_MARKER = ("format", "omnibench-train-run")
CONFIG_NAME = "config.json"
STATE_NAME = "train_state.pt"
LAST_NAME = "last.safetensors"
BEST_NAME = "best.safetensors"
LOG_NAME = "log.csv"
#: a config.json larger than this is not one omnibench wrote
_CONFIG_MAX_BYTES = 16 * 1024 * 1024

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


#: settings that define the trained model; ``resume`` refuses a change of any unless ``force``
SETTINGS = ("recipe", "preset", "variant", "epochs", "batch_size", "lr", "weight_decay", "warmup_pct", "grad_clip",
            "grad_weight", "grad_scales", "huber_delta", "loss_space", "confidence_loss", "conf_alpha", "height",
            "val_fraction", "val_max_groups", "seed", "model_overrides", "augment")
#: of those, the ones even ``force`` cannot change (the network's shape and the schedule's length/phases)
FIXED = ("preset", "variant", "model_overrides", "epochs", "batch_size", "warmup_pct")


def _content_hash(path) -> str | None:
    from omnibench.data.reader import DatasetReader

    try:
        return DatasetReader(path).content_sha256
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
    """Where the schedule stands: the next epoch and step in it, steps done, logged epochs, best AbsRel,
    and the running loss sums [total, data, grad], step count, seconds and seconds spent waiting for
    data of a partly trained epoch."""

    epoch: int = 0
    step_in_epoch: int = 0
    step: int = 0
    history: list = field(default_factory=list)
    best: float | None = None
    epoch_sums: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    epoch_steps: int = 0
    epoch_seconds: float = 0.0
    epoch_wait_seconds: float = 0.0


@dataclass
class RunInfo:
    """What :func:`claim_run_dir` found in ``--out``: its config.json (None: none yet) and whether a
    position was committed there."""

    config: dict | None
    has_state: bool


# ---------------------------------------------------------------------------------------------- the run folder
def read_run_config(run_dir: Path) -> dict | None:
    """``run_dir``'s config.json when it is an omnibench training run's marker; None when absent or foreign."""
    p = Path(run_dir) / CONFIG_NAME
    try:
        if p.is_symlink() or not p.is_file() or p.stat().st_size > _CONFIG_MAX_BYTES:
            return None
        info = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        return None
    if not isinstance(info, dict) or info.get(RUN_MARKER[0]) != RUN_MARKER[1]:
        return None
    return info


def claim_run_dir(run_dir: Path, resume: bool) -> RunInfo:
    """Check that ``--out`` may hold this run: absent, empty (a lock file and omnibench temps aside) or an
    omnibench training run; anything else (someone's own files, a dataset) is refused untouched."""
    from omnibench.fs.lock import LOCK_NAME

    if str(run_dir).strip() == "":
        raise InputError("train: --out is empty; give the run folder's path")
    if run_dir.exists() and not run_dir.is_dir():
        raise InputError(f"train: --out {run_dir} is a file, not a folder")
    info = read_run_config(run_dir) if run_dir.is_dir() else None
    if info is None:
        try:
            names = sorted(p.name for p in run_dir.iterdir()) if run_dir.is_dir() else []
        except OSError as e:
            raise FileOperationError(run_dir, "list", e) from e
        others = [n for n in names if n != LOCK_NAME and not is_temp_name(n)]
        if others:
            raise InputError(f"train: --out {run_dir} holds files that are not an omnibench training run "
                             f"({', '.join(others[:4])}{', ...' if len(others) > 4 else ''}; no {CONFIG_NAME} "
                             f"with {RUN_MARKER[0]}={RUN_MARKER[1]!r}); choose a new or empty folder")
        if resume:
            raise InputError(f"train --resume: {run_dir} holds no training run to resume; drop --resume to start one")
    return RunInfo(info, (Path(run_dir) / STATE_NAME).is_file())


def _settings_of(args: dict) -> dict:
    out = {}
    for k in SETTINGS:
        v = args.get(k)
        out[k] = list(v) if isinstance(v, tuple) else v
    return out


def resume_changes(saved: dict, cfg: TrainConfig, data_hash: str | None, val_hash: str | None) -> dict:
    """What differs between the run's config.json and this call: setting -> [saved, now], plus the
    training / validation data content fingerprints (``data`` / ``val_data``)."""
    old = _settings_of(saved.get("args") or {})
    new = _settings_of(json.loads(json.dumps(dataclasses.asdict(cfg), default=str)))
    diff = {k: [old[k], new[k]] for k in SETTINGS if old[k] != new[k]}
    for key, now in (("data_content_sha256", data_hash), ("val_content_sha256", val_hash)):
        was = saved.get(key)
        if now is not None and was != now:
            diff["data" if key.startswith("data") else "val_data"] = [was, now]
    return diff


def _refuse_changes(run_dir: Path, diff: dict, force: bool) -> None:
    def show(k):
        old, new = diff[k]
        if k in ("data", "val_data"):
            return f"{k} content {str(old)[:12]} -> {str(new)[:12]}"
        return f"{k} {old!r} -> {new!r}"

    fixed = [k for k in diff if k in FIXED]
    if fixed:
        raise InputError(f"train --resume: {run_dir} was trained with other {', '.join(fixed)} "
                         f"({'; '.join(show(k) for k in fixed)}); these fix the network or the schedule: "
                         f"use a new --out")
    if diff and not force:
        raise InputError(f"train --resume: {run_dir} was trained with other settings or data "
                         f"({'; '.join(show(k) for k in diff)}); pass the run's own settings, or --force to "
                         f"continue with these (recorded in {CONFIG_NAME})")


# ---------------------------------------------------------------------------------------------- the state file
def _state_dict(model, o: Optimisation, pos: Position, total_steps: int, cfg: TrainConfig) -> dict:
    import torch

    from omnibench.model.checkpoint import _unwrap

    net = _unwrap(model)
    return {"model": {k: v.detach().contiguous().cpu() for k, v in net.state_dict().items()},
            "model_config": json.dumps(net.config, sort_keys=True),
            "optimizer": o.opt.state_dict(), "scheduler": o.sched.state_dict(), "scaler": o.scaler.state_dict(),
            "torch_rng": torch.get_rng_state(), "epoch": pos.epoch, "step_in_epoch": pos.step_in_epoch,
            "step": pos.step, "total_steps": total_steps, "batch_size": cfg.batch_size, "seed": cfg.seed,
            "history": pos.history, "best": pos.best, "epoch_sums": list(pos.epoch_sums),
            "epoch_steps": pos.epoch_steps, "epoch_seconds": pos.epoch_seconds,
            "epoch_wait_seconds": pos.epoch_wait_seconds}


_STATE_TYPES = {"model": dict, "model_config": str, "optimizer": dict, "scheduler": dict, "scaler": dict,
                "epoch": int, "step_in_epoch": int, "step": int, "total_steps": int, "batch_size": int,
                "history": list, "epoch_sums": list, "epoch_steps": int, "epoch_seconds": (int, float),
                "epoch_wait_seconds": (int, float)}


def load_state(path: Path) -> dict:
    """The committed state at ``path`` (tensors and plain containers only: ``weights_only=True``, so a
    pickle that would run code is refused); a clear InputError for anything else."""
    import pickle

    import torch

    try:
        st = torch.load(str(path), map_location="cpu", weights_only=True)
    except OSError as e:
        raise FileOperationError(path, "read", e) from e
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, TypeError, AttributeError, KeyError,
            IndexError, ImportError, UnicodeDecodeError, OverflowError, MemoryError) as e:
        first = (str(e).strip().splitlines() or [""])[0][:200]
        raise InputError(f"train --resume: {path} is not a training state omnibench wrote (it is refused "
                         f"unread beyond plain data: {type(e).__name__}: {first})") from None
    if not isinstance(st, dict):
        raise InputError(f"train --resume: {path} holds a {type(st).__name__}, not a training state")
    bad = [k for k, t in _STATE_TYPES.items() if not isinstance(st.get(k), t) or isinstance(st.get(k), bool)]
    if st.get("best") is not None and not isinstance(st.get("best"), float):
        bad.append("best")
    if not all(isinstance(r, dict) for r in st.get("history") or []):
        bad.append("history")
    if bad or not isinstance(st.get("torch_rng"), torch.Tensor):
        raise InputError(f"train --resume: {path} is not a training state omnibench wrote (missing or wrong "
                         f"{', '.join(bad or ['torch_rng'])})")
    return st


def save_state(run_dir: Path, model, o: Optimisation, pos: Position, total_steps: int, cfg: TrainConfig) -> None:
    """Commit the position ``pos`` (see the module docstring), then write ``last.safetensors`` and ``log.csv``
    from it. The ``fault_point`` names let the tests kill the process at each write."""
    import torch

    state = _state_dict(model, o, pos, total_steps, cfg)
    with atomic_path(run_dir / STATE_NAME) as tmp:
        torch.save(state, str(tmp))
        fault_point("train-state-written")
    fault_point("train-state-committed")
    _write_derived(run_dir, state, cfg)


def _write_derived(run_dir: Path, st: dict, cfg: TrainConfig) -> None:
    from omnibench.model.checkpoint import save_state_dict

    save_state_dict(run_dir / LAST_NAME, st["model"], json.loads(st["model_config"]),
                    {"epoch": st["epoch"], "step": st["step"], "total_steps": st["total_steps"], "seed": st["seed"]})
    fault_point("train-last-written")
    write_log(run_dir / LOG_NAME, st["history"])
    fault_point("train-log-written")


def _derived_in_step(run_dir: Path, st: dict) -> bool:
    """True when last.safetensors and log.csv are the ones ``st`` makes (a kill after the commit may
    have left them one save behind)."""
    from omnibench.model.checkpoint import read_checkpoint

    try:
        extra = read_checkpoint(run_dir / LAST_NAME)[2]
        with open(run_dir / LOG_NAME, encoding="utf-8", newline="") as f:
            log = f.read()
    except (InputError, OSError, UnicodeDecodeError):
        return False
    return extra.get("step") == st["step"] and extra.get("epoch") == st["epoch"] and log == _log_text(st["history"])


def _apply_forced_settings(o: Optimisation, old_args: dict, cfg: TrainConfig) -> None:
    """A forced resume with another lr or weight decay takes effect from the next step: the one-cycle
    schedule is proportional to its peak (start = peak/25, end = start/1e4), so scaling every LR the
    schedule holds by new/old peak gives the new peak's schedule at the same position."""
    old_lr = old_args.get("lr")
    ratio = cfg.lr / old_lr if isinstance(old_lr, (int, float)) and old_lr > 0 else 1.0
    for g in o.opt.param_groups:
        for key in ("lr", "initial_lr", "max_lr", "min_lr"):
            if key in g:
                g[key] = g[key] * ratio
        g["weight_decay"] = cfg.weight_decay
    o.sched.base_lrs = [b * ratio for b in o.sched.base_lrs]
    o.sched._last_lr = [b * ratio for b in o.sched.get_last_lr()]


def restore(cfg: TrainConfig, run_dir: Path, run: RunInfo, model, o: Optimisation, total_steps: int,
            data_hash: str | None, val_hash: str | None, is_main: bool) -> tuple[Position, dict]:
    """The committed position of ``run_dir`` for ``resume`` (weights, optimiser, schedule and RNG loaded;
    last.safetensors / log.csv brought in step with it), else the start. Returns it with the settings
    that changed (a forced resume; else empty). Refuses to overwrite a run with a committed position,
    to resume another schedule, and (unless ``force``) other settings or data."""
    import torch

    from omnibench.model.checkpoint import _unwrap

    state_path = run_dir / STATE_NAME
    if not run.has_state:
        # nothing committed (a first save that failed, a kill before it): starting over loses nothing,
        # and a stale checkpoint of that attempt must not be taken for this run's
        if is_main:
            for name in (LAST_NAME, BEST_NAME, LOG_NAME):
                try:
                    (run_dir / name).unlink()
                except FileNotFoundError:
                    pass
                except OSError as e:
                    raise FileOperationError(run_dir / name, "remove", e) from e
        return Position(), {}
    if not cfg.resume:
        raise InputError(f"train: {run_dir} already holds a run ({STATE_NAME}); pass --resume or a new --out")
    diff = resume_changes(run.config or {}, cfg, data_hash, val_hash)
    _refuse_changes(run_dir, diff, cfg.force)
    st = load_state(state_path)
    if st["total_steps"] != total_steps or st["batch_size"] != cfg.batch_size:
        raise InputError(f"train --resume: {run_dir} was a {st['total_steps']}-step schedule at batch "
                         f"{st['batch_size']}; this run asks for {total_steps} steps at batch "
                         f"{cfg.batch_size} (same epochs, batch size and data size needed; use a new --out)")
    net = _unwrap(model)
    try:
        saved_cfg = json.loads(st["model_config"])
        if saved_cfg != json.loads(json.dumps(net.config, sort_keys=True)):
            raise InputError(f"train --resume: {state_path} holds a network of another config; use a new --out")
        net.load_state_dict(st["model"], strict=True)
        o.opt.load_state_dict(st["optimizer"])
        o.sched.load_state_dict(st["scheduler"])
        o.scaler.load_state_dict(st["scaler"])
        torch.set_rng_state(st["torch_rng"])
    except (RuntimeError, ValueError, KeyError, TypeError, IndexError) as e:
        first = (str(e).strip().splitlines() or [""])[0][:200]
        raise InputError(f"train --resume: {state_path} does not fit this run ({type(e).__name__}: {first})") from None
    sums = st["epoch_sums"]
    if len(sums) != 3 or not all(isinstance(s, float) and math.isfinite(s) for s in sums):
        raise InputError(f"train --resume: {state_path} has malformed epoch sums")
    if diff:
        _apply_forced_settings(o, (run.config or {}).get("args") or {}, cfg)
    if is_main and not _derived_in_step(run_dir, st):
        _write_derived(run_dir, st, cfg)
    pos = Position(st["epoch"], st["step_in_epoch"], st["step"], st["history"], st["best"], list(sums),
                   st["epoch_steps"], float(st["epoch_seconds"]), float(st["epoch_wait_seconds"]))
    return pos, diff


def write_run_config(run_dir: Path, cfg: TrainConfig, model, procs: Processes, o: Optimisation, validation: str,
                      data_hash, n_train: int, steps_per_epoch: int, total_steps: int,
                      content: tuple[str | None, str | None] = (None, None)) -> None:
    """config.json, the run folder's marker (written before any other file of the run)."""
    from omnibench import provenance

    run_dir.mkdir(parents=True, exist_ok=True)
    info = {RUN_MARKER[0]: RUN_MARKER[1], "preset": cfg.preset, "variant": cfg.variant, "model": model.config,
            "data": cfg.data, "data_manifest_sha256": data_hash, "data_content_sha256": content[0],
            "data_scenes": _manifest_scenes(cfg.data),
            "val_data": cfg.val_data, "val_content_sha256": content[1], "validation": validation,
            "train_groups": n_train, "steps_per_epoch": steps_per_epoch, "total_steps": total_steps,
            "world_size": procs.world, "args": dataclasses.asdict(cfg), "versions": provenance.dependency_versions(),
            "git_commit": provenance.git_commit(), "date": provenance.utc_now(),
            "device": str(procs.device), "amp": str(o.amp_dtype) if o.use_amp else "off", "forced_changes": []}
    atomic_write_text(run_dir / CONFIG_NAME, json.dumps(info, indent=1, sort_keys=True, default=str) + "\n")
    fault_point("train-config-written")


def record_forced_changes(run_dir: Path, saved: dict, cfg: TrainConfig, diff: dict, step: int,
                          content: tuple[str | None, str | None]) -> None:
    """A forced resume: config.json keeps the run's first settings' history and says what changed at which step."""
    from omnibench import provenance

    info = dict(saved)
    info["args"] = json.loads(json.dumps(dataclasses.asdict(cfg), default=str))
    if content[0] is not None:
        info["data"], info["data_content_sha256"] = cfg.data, content[0]
    if content[1] is not None:
        info["val_data"], info["val_content_sha256"] = cfg.val_data, content[1]
    info["forced_changes"] = list(saved.get("forced_changes") or []) + [
        {"at_step": step, "date": provenance.utc_now(), "changed": diff}]
    atomic_write_text(run_dir / CONFIG_NAME, json.dumps(info, indent=1, sort_keys=True, default=str) + "\n")


def dataset_fingerprints(cfg: TrainConfig, datasets) -> tuple[str | None, str | None]:
    """The content sha256 of the training and validation datasets (None for in-memory datasets)."""
    if datasets is not None:
        return None, None
    return _content_hash(cfg.data), _content_hash(cfg.val_data) if cfg.val_data else None


def _log_text(history: list[dict]) -> str:
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=LOG_FIELDS)
    w.writeheader()
    for row in history:
        w.writerow({k: row.get(k, "") for k in LOG_FIELDS})
    return buf.getvalue()


def write_log(path: Path, history: list[dict]) -> None:
    with atomic_open(path, "w", newline="") as f:
        f.write(_log_text(history))
