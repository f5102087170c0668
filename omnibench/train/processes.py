"""Process setup: the torchrun rank / world size, the device and the DDP process group."""

from __future__ import annotations

import os
from dataclasses import dataclass

from omnibench.errors import InputError
from omnibench.train.config import TrainConfig


def dist_info() -> tuple[int, int, int]:
    """(world size, rank, local rank) from torchrun's environment; a value that is not a whole number in
    range (``RANK=x``, ``WORLD_SIZE=abc``, a rank beyond the world) is a clear error."""
    vals = {}
    for name, default in (("WORLD_SIZE", "1"), ("RANK", "0"), ("LOCAL_RANK", "0")):
        text = os.environ.get(name, default).strip()
        try:
            vals[name] = int(text)
        except ValueError:
            raise InputError(f"train: environment variable {name}={text[:40]!r} is not a whole number "
                             f"(torchrun sets it; unset it to train in one process)") from None
    world, rank, local = vals["WORLD_SIZE"], vals["RANK"], vals["LOCAL_RANK"]
    if world < 1 or not 0 <= rank < world or local < 0:
        raise InputError(f"train: environment WORLD_SIZE={world}, RANK={rank}, LOCAL_RANK={local} is not a "
                         f"valid process layout (need WORLD_SIZE >= 1 and 0 <= RANK < WORLD_SIZE)")
    return world, rank, local


def train_device(name: str, local_rank: int = 0):
    """The torch device ``--device`` names (auto | cpu | cuda | cuda:N); a clear error for a name torch
    does not know and for CUDA where none is available."""
    import torch

    if name == "auto":
        return torch.device(f"cuda:{local_rank}" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError, ValueError):
        raise InputError(f"train: --device {name!r} is not a device; use auto, cpu, cuda or cuda:N") from None
    if device.type not in ("cpu", "cuda"):
        raise InputError(f"train: --device {name!r}: training runs on cpu or cuda")
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise InputError(f"train: --device {name}: CUDA is not available here (torch "
                             f"{torch.__version__}); use --device cpu or auto")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise InputError(f"train: --device {name}: only {torch.cuda.device_count()} CUDA device(s) here")
    return device


@dataclass
class Processes:
    """Where this process trains: device, torchrun world / rank, and whether it owns the process group."""

    device: object
    world: int
    rank: int
    per_rank: int
    own_process_group: bool

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def setup_processes(cfg: TrainConfig) -> Processes:
    import torch
    import torch.distributed as dist

    world, rank, local_rank = dist_info()
    if cfg.num_threads:
        torch.set_num_threads(int(cfg.num_threads))
    if cfg.batch_size % world:
        raise InputError(f"train: global batch size {cfg.batch_size} is not divisible by the {world} processes")
    device = train_device(cfg.device, local_rank)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    own = False
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        own = True
    return Processes(device, world, rank, cfg.batch_size // world, own)
