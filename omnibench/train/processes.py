"""Process setup: the torchrun rank / world size, the device and the DDP process group."""

from __future__ import annotations

import os
from dataclasses import dataclass

from omnibench.errors import InputError
from omnibench.train.config import TrainConfig


def _dist_info():
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    return world, rank, local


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
    return Processes(device, world, rank, cfg.batch_size // world, own)
