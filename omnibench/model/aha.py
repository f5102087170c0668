"""Stage 3 and stage 4 token blocks: AHA (window + frame + global attention), its ablations, the
dense ``full`` block and the stage-4 window refinement (paper §III-B, docs/design.md §6).

Token layouts (D channels, P = Ph*Pw tokens per window, M windows per frame):
* windowed local tokens ``x``: [B*S, M, P, D]; ``key_mask``: additive [M, 1, 1, P] (-inf on the
  padding tokens, so padding never changes a valid token's output); ``valid``: [M, P, 1] float.
* summaries: [B*S, M, D] (frame attention), reshaped to [B, S*M, D] for global attention.
"""

from __future__ import annotations

import torch
from torch import nn

from omnibench.model.attention import Attention, Mlp


def window_partition(feat: torch.Tensor, window: tuple[int, int]) -> torch.Tensor:
    """[N, D, Hp, Wp] (Hp, Wp multiples of the window) -> [N, M, P, D], windows row-major."""
    n, d, hp, wp = feat.shape
    ph, pw = window
    x = feat.reshape(n, d, hp // ph, ph, wp // pw, pw)
    return x.permute(0, 2, 4, 3, 5, 1).reshape(n, (hp // ph) * (wp // pw), ph * pw, d)


def window_merge(x: torch.Tensor, window: tuple[int, int], hp: int, wp: int) -> torch.Tensor:
    """Inverse of :func:`window_partition`: [N, M, P, D] -> [N, D, Hp, Wp]."""
    n, _, _, d = x.shape
    ph, pw = window
    x = x.reshape(n, hp // ph, wp // pw, ph, pw, d)
    return x.permute(0, 5, 1, 3, 2, 4).reshape(n, d, hp, wp)


class WindowLayer(nn.Module):
    """Pre-norm window MHSA with relative position bias + MLP (the paper's Eq. 10; also the local
    part of an AHA block)."""

    def __init__(self, dim: int, heads: int, window: tuple[int, int], mlp_ratio: float, kind: str):
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.attn = Attention(dim, heads, kind, window=window)
        self.mlp = Mlp(dim, mlp_ratio)

    def forward(self, x, key_mask):
        x = x + self.attn(self.norm1(x), mask=key_mask)
        return x + self.mlp(self.norm2(x))


class AHABlock(nn.Module):
    """One AHA block. ``mode``: "aha" (window + frame + global), "no-global" (window + frame) or
    "window" (window only).

    After window attention, each window's valid tokens are average-pooled into a summary token; the
    camera embedding e_s is added; frame MHSA runs over the M summaries of each view and (aha) global
    MHSA over the S*M summaries of the group; an MLP follows; the summaries' change is projected and
    broadcast back to every token of its window.
    """

    def __init__(self, dim: int, heads: int, window: tuple[int, int], mlp_ratio: float, mode: str):
        super().__init__()
        self.mode = mode
        self.local = WindowLayer(dim, heads, window, mlp_ratio, kind="window")
        if mode != "window":
            self.norm_f = nn.LayerNorm(dim)
            self.frame_attn = Attention(dim, heads, "frame")
            if mode == "aha":
                self.norm_g = nn.LayerNorm(dim)
                self.global_attn = Attention(dim, heads, "global")
            self.norm_s = nn.LayerNorm(dim)
            self.mlp_s = Mlp(dim, mlp_ratio)
            self.back = nn.Linear(dim, dim)

    def forward(self, x, key_mask, valid, cam_emb, batch: int, views: int):
        """x [B*S, M, P, D]; cam_emb [B*S, 1, D]; returns the same shape."""
        x = self.local(x, key_mask)
        if self.mode == "window":
            return x
        s0 = (x * valid).sum(2) / valid.sum(1)  # [B*S, M, D]: mean over the window's valid tokens
        s = s0 + cam_emb
        s = s + self.frame_attn(self.norm_f(s))
        if self.mode == "aha":
            m, d = s.shape[1], s.shape[2]
            g = s.reshape(batch, views * m, d)
            g = g + self.global_attn(self.norm_g(g))
            s = g.reshape(batch * views, m, d)
        s = s + self.mlp_s(self.norm_s(s))
        return x + self.back(s - s0)[:, :, None, :]


class FullBlock(nn.Module):
    """Dense pre-norm MHSA over all S*N tokens of a group (+ MLP): the VGGT-style comparison."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float):
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.attn = Attention(dim, heads, "full")
        self.mlp = Mlp(dim, mlp_ratio)

    def forward(self, x):
        """x [B, S*N, D]."""
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))
