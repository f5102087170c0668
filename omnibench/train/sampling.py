"""Data order and datasets: seeding, the per-epoch permutation split across ranks, the scene-wise
validation split, the dataset readers."""

from __future__ import annotations

import random

import numpy as np

from omnibench.train.config import TrainConfig


def seed_everything(seed: int) -> None:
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


class ListSampler:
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


def open_datasets(cfg: TrainConfig, datasets):
    """(train set, val set | None, what validation is, training manifest hash | None)."""
    import torch

    if datasets is not None:
        train_set, val_set = datasets
        return (train_set, val_set, "given dataset" if val_set is not None else
                "skipped (no validation dataset given)", None)
    from omnibench.data import OmniDataset

    # uint8 items (a quarter of the float bytes, no float copy in the readers); the loop's
    # omnibench.data.to_device makes the float batch on the training device
    full = OmniDataset(cfg.data, resize=cfg.height, image_dtype="uint8")
    if cfg.val_data:
        return full, OmniDataset(cfg.val_data, resize=cfg.height, image_dtype="uint8"), \
            f"--val-data {cfg.val_data}", \
            full.reader.manifest_sha256
    tr, va, validation = _split_by_scene(full.reader, cfg.val_fraction, cfg.seed)
    return (torch.utils.data.Subset(full, tr), torch.utils.data.Subset(full, va) if va else None, validation,
            full.reader.manifest_sha256)
