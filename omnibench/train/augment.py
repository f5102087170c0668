"""Training-batch augmentation: group mirroring and colour jitter, drawn per group from (seed, step)."""

from __future__ import annotations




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
