"""Multi-head self-attention on ``F.scaled_dot_product_attention`` with an optional relative
position bias, plus an opt-in counter of the attention-matrix work done as the modules run.

Shapes: tokens ``x`` are ``[..., L, D]`` (any number of leading batch dims, e.g. ``[B*S, M, P, D]``
for windows); the additive bias is broadcast to ``[..., heads, L, L]``. No Python loops over
windows: windows are a batch dimension.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn


@dataclass
class AttentionRecord:
    """One attention call: ``batch`` independent sequences of ``length`` tokens, ``heads`` heads."""

    name: str
    kind: str
    batch: int
    heads: int
    length: int
    head_dim: int

    @property
    def elements(self) -> int:
        """Attention-matrix entries (all heads): batch * heads * L * L."""
        return self.batch * self.heads * self.length * self.length

    @property
    def flops(self) -> int:
        """FLOPs of Q K^T and A V (multiply-add = 2 FLOPs): 2 * 2 * batch * heads * L^2 * head_dim."""
        return 4 * self.elements * self.head_dim


@dataclass
class AttentionCounter:
    """Collects :class:`AttentionRecord` s from every :class:`Attention` module that runs."""

    records: list[AttentionRecord] = field(default_factory=list)
    execute: bool = True  # False: modules record their calls but skip the SDPA kernel (shape-only)

    def total(self, key: str = "flops", kinds=None, name_prefix: str | None = None) -> int:
        return sum(getattr(r, key) for r in self.records
                   if (kinds is None or r.kind in kinds) and (name_prefix is None or r.name.startswith(name_prefix)))


_ACTIVE: list[AttentionCounter] = []


@contextlib.contextmanager
def count_attention(execute: bool = True):
    """Context manager yielding an :class:`AttentionCounter` filled by the attention calls inside.

    ``execute=False`` makes every attention module record its call from its real input shapes and
    return zeros instead of running the kernel: for counting configurations whose dense attention
    would not fit in memory (e.g. ``full`` at 1024 x 2048 x 8 views)."""
    counter = AttentionCounter(execute=execute)
    _ACTIVE.append(counter)
    try:
        yield counter
    finally:
        _ACTIVE.remove(counter)


class RelativePositionBias(nn.Module):
    """Relative position bias inside a Ph x Pw window. The paper (§III-B, Eqs. 7 and 10) says only
    "relative positional bias inside the window" (B_rel) without its form; omnibench's reading is a
    continuous bias, a small MLP on log-spaced 2D relative offsets (docs/design.md §10). Returns
    ``[heads, P, P]`` with P = Ph * Pw (row-major)."""

    def __init__(self, window: tuple[int, int], heads: int, hidden: int = 64):
        super().__init__()
        ph, pw = window
        self.window = (ph, pw)
        self.mlp = nn.Sequential(nn.Linear(2, hidden), nn.GELU(), nn.Linear(hidden, heads))
        ys, xs = torch.meshgrid(torch.arange(ph), torch.arange(pw), indexing="ij")
        pos = torch.stack([ys.reshape(-1), xs.reshape(-1)], -1).float()  # [P, 2]
        rel = pos[:, None, :] - pos[None, :, :]  # [P, P, 2] offsets in tokens
        scale = math.log1p(max(ph, pw))
        rel = torch.sign(rel) * torch.log1p(rel.abs()) / scale  # log-spaced, in [-1, 1]
        self.register_buffer("rel", rel, persistent=False)

    def forward(self) -> torch.Tensor:
        return self.mlp(self.rel).permute(2, 0, 1)  # [heads, P, P]


class Attention(nn.Module):
    """Pre-projection MHSA: qkv linear -> SDPA (with additive bias) -> output linear.

    ``kind`` ("window", "frame", "global", "full", "refine") labels the calls for the counter;
    ``window`` set adds a :class:`RelativePositionBias` for that window.
    """

    def __init__(self, dim: int, heads: int, kind: str, window: tuple[int, int] | None = None):
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim {dim} not divisible by heads {heads}")
        self.heads, self.head_dim, self.kind = heads, dim // heads, kind
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.rpb = RelativePositionBias(window, heads) if window is not None else None
        self.count_name = kind

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """x [..., L, D]; mask: optional additive float bias broadcastable to [..., heads, L, L]."""
        lead, length = x.shape[:-2], x.shape[-2]
        qkv = self.qkv(x).unflatten(-1, (3, self.heads, self.head_dim))  # [..., L, 3, h, dh]
        q, k, v = (t.transpose(-2, -3) for t in qkv.unbind(-3))  # each [..., h, L, dh]
        bias = None
        if self.rpb is not None:
            bias = self.rpb()
        if mask is not None:
            bias = mask if bias is None else bias + mask
        # SDPA on 4-D tensors [batch, heads, L, dh] (torch.compile's CPU SDPA lowering mis-handles
        # extra leading dims): windows/views are flattened into the batch, the bias expanded to match
        nb = int(math.prod(lead))
        q4, k4, v4 = (t.reshape(nb, self.heads, length, self.head_dim) for t in (q, k, v))
        if bias is not None:
            bias = bias.to(q.dtype)
            if bias.ndim > 3:
                bias = bias.expand(*lead, self.heads, length, length).reshape(nb, self.heads, length, length)
            else:
                bias = bias[None]
        if _ACTIVE and not all(c.execute for c in _ACTIVE):
            out = torch.zeros_like(q)
        else:
            out = F.scaled_dot_product_attention(q4, k4, v4, attn_mask=bias).reshape(q.shape)
        if _ACTIVE:
            rec = AttentionRecord(self.count_name, self.kind, int(math.prod(lead)), self.heads,
                                  int(length), self.head_dim)
            for c in _ACTIVE:
                c.records.append(rec)
        return self.proj(out.transpose(-2, -3).flatten(-2))


class Mlp(nn.Module):
    """Linear - GELU - Linear (the paper's "1-layer MLP")."""

    def __init__(self, dim: int, ratio: float):
        super().__init__()
        hidden = max(1, int(round(dim * ratio)))
        self.fc1, self.act, self.fc2 = nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim)

    def forward(self, x):
        return self.fc2(self.act(self.fc1(x)))
