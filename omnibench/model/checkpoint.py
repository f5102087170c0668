"""FastViDAR checkpoints: safetensors weights with the model config (and training extras) in the
file's metadata, so a checkpoint alone rebuilds its network.

``--checkpoint`` everywhere accepts a run directory (its ``best.safetensors``, else
``last.safetensors``) or a checkpoint file.
"""

from __future__ import annotations

import json
from pathlib import Path

from omnibench.errors import InputError
from omnibench.fs.atomic import atomic_path

CONFIG_KEY = "omnibench.model_config"
EXTRA_KEY = "omnibench.extra"


def _unwrap(model):
    return model.module if hasattr(model, "module") else model


def save_checkpoint(path, model, extra: dict | None = None) -> Path:
    """Write ``model``'s weights + config (+ JSON-able ``extra``) to ``path`` atomically."""
    net = _unwrap(model)
    return save_state_dict(path, {k: v.detach().contiguous().cpu() for k, v in net.state_dict().items()},
                           net.config, extra)


def save_state_dict(path, state: dict, config: dict, extra: dict | None = None) -> Path:
    """Write a FastViDAR ``state`` dict (CPU tensors) with its model ``config`` (+ ``extra``) to ``path`` atomically."""
    from safetensors.torch import save_file

    path = Path(path)
    meta = {CONFIG_KEY: json.dumps(config, sort_keys=True), EXTRA_KEY: json.dumps(extra or {}, sort_keys=True)}
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        save_file(state, str(tmp), metadata=meta)
    return path


def resolve_checkpoint(path_or_run_dir) -> Path:
    """A run directory -> its best.safetensors, else last.safetensors; a file -> itself."""
    p = Path(path_or_run_dir)
    if p.is_dir():
        for name in ("best.safetensors", "last.safetensors"):
            if (p / name).is_file():
                return p / name
        raise InputError(f"checkpoint: run directory {p} has neither best.safetensors nor last.safetensors")
    if not p.is_file():
        raise InputError(f"checkpoint: {p} does not exist")
    return p


def checkpoint_input(path_or_run_dir) -> Path | None:
    """The checkpoint file no output may overwrite (for :func:`omnibench.fs.guard.refuse_overlap`):
    the file itself, or a run directory's best/last checkpoint (writing elsewhere in a run directory
    is fine); None when no path is given or the run directory holds no checkpoint."""
    if not path_or_run_dir:
        return None
    p = Path(path_or_run_dir)
    if not p.is_dir():
        return p
    try:
        return resolve_checkpoint(p)
    except InputError:
        return None


def read_checkpoint(path_or_run_dir):
    """-> (state_dict, config, extra, file path). Clear InputError on unreadable / foreign files."""
    from safetensors import safe_open
    from safetensors.torch import load_file

    p = resolve_checkpoint(path_or_run_dir)
    try:
        with safe_open(str(p), framework="pt") as f:
            meta = f.metadata() or {}
        state = load_file(str(p))
    except Exception as e:  # safetensors raises several types for truncated/corrupt files
        raise InputError(f"checkpoint {p} is corrupt or not a safetensors file ({type(e).__name__}: {e})") from e
    if CONFIG_KEY not in meta:
        raise InputError(f"checkpoint {p} has no FastViDAR config in its metadata (not an omnibench checkpoint)")
    try:
        config = json.loads(meta[CONFIG_KEY])
        extra = json.loads(meta.get(EXTRA_KEY, "{}"))
    except (json.JSONDecodeError, RecursionError) as e:
        raise InputError(f"checkpoint {p}: metadata is not valid JSON ({e})") from e
    if not isinstance(config, dict) or not isinstance(extra, dict):
        raise InputError(f"checkpoint {p}: its model config and extras must be JSON objects, got "
                         f"{type(config).__name__} and {type(extra).__name__}")
    return state, config, extra, p


def _build_fitting(p: Path, state: dict, preset: str, variant: str, cfg: dict):
    """The network ``cfg`` describes, built only once its parameter shapes (computed on the meta
    device, no memory) equal the file's tensors: a config that lies (``channels=10**7`` beside tiny
    weights) is refused before anything is allocated."""
    import torch

    from omnibench.model.network import build_model

    try:
        with torch.device("meta"):
            shape_only = build_model(preset, variant, **cfg)
    except InputError as e:
        raise InputError(f"checkpoint {p}: its model config is invalid ({e})") from None
    except (TypeError, ValueError, RuntimeError, OverflowError) as e:
        raise InputError(f"checkpoint {p}: its model config cannot build a network ({type(e).__name__}: "
                         f"{str(e)[:200]})") from None
    want = {k: tuple(v.shape) for k, v in shape_only.state_dict().items()}
    have = {k: tuple(v.shape) for k, v in state.items()}
    if want != have:
        diff = sorted(k for k in set(want) | set(have) if want.get(k) != have.get(k))
        raise InputError(f"checkpoint {p} does not match its config (preset {preset!r}, variant {variant!r}): "
                         f"{len(diff)} tensors missing, unexpected or mis-shaped, e.g. {diff[:3]}")
    return build_model(preset, variant, **cfg)


def load_model(path_or_run_dir, device="cpu", preset: str | None = None, variant: str | None = None):
    """Load a FastViDAR checkpoint -> (model in eval mode on ``device``, config dict).

    ``preset`` / ``variant``, when given, must match the checkpoint's (clear error otherwise); the
    weights must match the config exactly (missing / unexpected / mis-shaped tensors are an error).
    """
    state, config, extra, p = read_checkpoint(path_or_run_dir)
    if preset is not None and config.get("preset") != preset:
        raise InputError(f"checkpoint {p} is preset {config.get('preset')!r}, not the requested {preset!r}")
    if variant is not None and config.get("variant") != variant:
        raise InputError(f"checkpoint {p} is variant {config.get('variant')!r}, not the requested {variant!r}")
    cfg = dict(config)
    # a checkpoint whose config names no positional bias has the depthwise-conv one (such files
    # exist on disk, docs/design.md §4)
    cfg.setdefault("pos_bias", "conv")
    pr, va = cfg.pop("preset", "tiny"), cfg.pop("variant", "aha")
    model = _build_fitting(p, state, pr, va, cfg)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as e:
        first = str(e).strip().splitlines()
        raise InputError(f"checkpoint {p} does not match its config (preset {pr!r}, variant {va!r}): "
                         f"{' '.join(first[:3])}") from e
    model.to(device).eval()
    out = dict(model.config)
    out["checkpoint"] = str(p)
    out["extra"] = extra
    return model, out


def load_weights_into(model, path_or_run_dir) -> dict:
    """Load a checkpoint's weights into an existing model (same config required) -> its extra dict."""
    state, config, extra, p = read_checkpoint(path_or_run_dir)
    net = _unwrap(model)
    mine = {k: v for k, v in net.config.items()}
    norm = json.loads(json.dumps(mine, sort_keys=True))
    if norm != config:
        diff = sorted(k for k in set(norm) | set(config) if norm.get(k) != config.get(k))
        raise InputError(f"checkpoint {p} was made with a different model config (differs in {diff}: "
                         f"{ {k: config.get(k) for k in diff} } vs { {k: norm.get(k) for k in diff} })")
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as e:
        raise InputError(f"checkpoint {p} does not match the model: {str(e).splitlines()[0]}") from e
    return extra
