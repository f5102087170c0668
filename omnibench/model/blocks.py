"""Convolutional stages of FastViDAR (stem, stage 1, stage 2 and the 1/32 downsampling):
repeated conv2d-BN-GELU blocks with a strided conv at every stage boundary (paper §III-B)."""

from __future__ import annotations

import torch
from torch import nn


class BatchNorm2d(nn.BatchNorm2d):
    """BatchNorm2d whose training statistics span all data-parallel processes.

    Single process (or eval mode): exactly ``nn.BatchNorm2d``. Under ``torch.distributed`` with
    several processes, the per-channel sum, sum of squares and count are all-reduced (autograd-aware)
    so the normalisation - and so the loss - equals one process running the whole global batch.
    (``nn.SyncBatchNorm`` would do this but refuses CPU tensors, and the gloo/CPU path is tested.)
    """

    def forward(self, x):
        import torch.distributed as dist

        if not (self.training and dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1):
            return super().forward(x)
        from torch.distributed.nn.functional import all_reduce

        xf = x.float()
        n_local = torch.tensor([float(x.shape[0] * x.shape[2] * x.shape[3])], device=x.device)
        stats = torch.cat([xf.sum((0, 2, 3)), (xf * xf).sum((0, 2, 3)), n_local])
        stats = all_reduce(stats)
        c = x.shape[1]
        n = stats[-1]
        mean = stats[:c] / n
        var = (stats[c:2 * c] / n - mean * mean).clamp_min(0)
        with torch.no_grad():
            m = self.momentum if self.momentum is not None else 0.1
            self.running_mean.mul_(1 - m).add_(m * mean.detach())
            self.running_var.mul_(1 - m).add_(m * var.detach() * n / (n - 1).clamp_min(1))
            self.num_batches_tracked.add_(1)
        y = (xf - mean[None, :, None, None]) * torch.rsqrt(var[None, :, None, None] + self.eps)
        if self.affine:
            y = y * self.weight[None, :, None, None] + self.bias[None, :, None, None]
        return y.to(x.dtype)


class ConvBNGELU(nn.Sequential):
    """conv2d (k x k, stride) -> BatchNorm -> GELU."""

    def __init__(self, cin: int, cout: int, stride: int = 1, kernel: int = 3):
        super().__init__(nn.Conv2d(cin, cout, kernel, stride, kernel // 2, bias=False),
                         BatchNorm2d(cout), nn.GELU())


class ResidualConvBlock(nn.Module):
    """Two conv2d-BN(-GELU) layers with an identity shortcut, channel count kept."""

    def __init__(self, channels: int):
        super().__init__()
        self.conv1 = ConvBNGELU(channels, channels)
        self.conv2 = nn.Sequential(nn.Conv2d(channels, channels, 3, 1, 1, bias=False), BatchNorm2d(channels))
        self.act = nn.GELU()

    def forward(self, x):
        return self.act(x + self.conv2(self.conv1(x)))


def conv_stage(cin: int, cout: int, blocks: int, stem: bool = False) -> nn.Sequential:
    """Downsample (x2, or x4 for the stem: two strided convs) to ``cout`` then ``blocks`` residual blocks."""
    layers: list[nn.Module] = []
    if stem:
        layers += [ConvBNGELU(cin, cout // 2, stride=2), ConvBNGELU(cout // 2, cout, stride=2)]
    else:
        layers += [ConvBNGELU(cin, cout, stride=2)]
    layers += [ResidualConvBlock(cout) for _ in range(blocks)]
    return nn.Sequential(*layers)
