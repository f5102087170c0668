"""DPT-style dense head: reassembles the four scales (1/4, 1/8, 1/16, 1/32) top-down with
residual conv units and fusion blocks, then predicts range depth and confidence at full size."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class ResidualConvUnit(nn.Module):
    """GELU-conv3x3-GELU-conv3x3 with identity shortcut (DPT's RCU, BN-free)."""

    def __init__(self, ch: int):
        super().__init__()
        self.conv1, self.conv2 = nn.Conv2d(ch, ch, 3, 1, 1), nn.Conv2d(ch, ch, 3, 1, 1)
        self.act = nn.GELU()

    def forward(self, x):
        return x + self.conv2(self.act(self.conv1(self.act(x))))


class FusionBlock(nn.Module):
    """Upsample the coarser path to the finer feature's size, add its RCU output, refine."""

    def __init__(self, ch: int):
        super().__init__()
        self.skip, self.out = ResidualConvUnit(ch), ResidualConvUnit(ch)

    def forward(self, coarse, fine):
        up = F.interpolate(coarse, size=fine.shape[-2:], mode="bilinear", align_corners=False)
        return self.out(up + self.skip(fine))


class DPTHead(nn.Module):
    """Four scales -> (depth, confidence) at ``out_size`` (predicted at 1/2, bilinearly upsampled).

    depth = exp(clamp(raw + log(init_depth))) metres: positive by construction, starts near
    ``init_depth``; confidence = 1 + exp(raw), >= 1 (the form the -alpha*log C regulariser of the
    loss expects, see ``omnibench.model.loss``).
    """

    def __init__(self, in_channels: tuple[int, int, int, int], features: int, init_depth: float = 2.0):
        super().__init__()
        self.proj = nn.ModuleList([nn.Conv2d(c, features, 1) for c in in_channels])
        self.top = ResidualConvUnit(features)
        self.fuse = nn.ModuleList([FusionBlock(features) for _ in range(3)])
        self.up_conv = nn.Sequential(nn.Conv2d(features, features // 2, 3, 1, 1), nn.GELU())
        self.out = nn.Sequential(nn.Conv2d(features // 2, 16, 3, 1, 1), nn.GELU(), nn.Conv2d(16, 2, 1))
        nn.init.zeros_(self.out[-1].bias)
        self.log_init = math.log(init_depth)

    def forward(self, feats, out_size):
        f1, f2, f3, f4 = (p(f) for p, f in zip(self.proj, feats))
        x = self.top(f4)
        for blk, fine in zip(self.fuse, (f3, f2, f1)):
            x = blk(x, fine)
        x = self.up_conv(x)
        # the last convs run at 1/2 resolution and the 2-channel raw output is upsampled to full size:
        # 4x cheaper than full-resolution convs (the dominant cost of a small model on a CPU)
        half = (out_size[0] // 2, out_size[1] // 2)
        x = F.interpolate(x, size=half, mode="bilinear", align_corners=False)
        raw = self.out(x).float()
        raw = F.interpolate(raw, size=out_size, mode="bilinear", align_corners=False)
        depth = torch.exp((raw[:, 0] + self.log_init).clamp(-8.0, 8.0))
        conf = 1.0 + torch.exp(raw[:, 1].clamp(max=8.0))
        return depth, conf
