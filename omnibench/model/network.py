"""FastViDAR: conv stages -> AHA stage 3 at 1/32 -> stage-4 window refinement -> DPT head (docs/design.md §6).

Input ``images`` [B, S, 3, H, W] ERP (FOV-masked, [0, 1]) and optional ``fov_mask`` [B, S, H, W]
(an extra input channel when ``config["fov_channel"]``; all-ones when not given). Any S >= 1 and
any H x W: the image is zero-padded (bottom/right) to a multiple of 32, the 1/32 token grid to a
multiple of the window (padding tokens are masked out of every attention and every summary), and
the outputs are cropped back. Output range depth (metres along each ERP ray of the view's own
camera) [B, S, H, W] > 0 and confidence [B, S, H, W] >= 1.

Positional bias on the stage-3 (1/32) feature map (``config["pos_bias"]``, paper §III-B "learnable
positional bias"): ``"learned"`` (the default, the paper's: a learnable [D, h0, w0] bias on the token grid,
``h0 x w0 = config["pos_grid"]``, default 10 x 20 = the 1/32 grid of the paper's 640 x 320 input,
resized linearly - antialiased when shrinking, by constant separable matrices - to any other grid, so absolute latitude and
longitude are encoded) or ``"conv"`` (a depthwise 3 x 3 convolution of the
features, added to them; resolution-agnostic but relative only, no absolute latitude).

Camera embedding: a learnable table of ``max_views`` rows indexed by view position in the group;
views with index >= max_views share the last row (so any S runs; their identity then comes from
content alone). Every variant uses the same table.
"""

from __future__ import annotations

import functools

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from omnibench.errors import InputError
from omnibench.model.aha import AHABlock, FullBlock, WindowLayer, window_merge, window_partition
from omnibench.model.blocks import conv_stage
from omnibench.model.head import DPTHead
from omnibench.model.presets import resolve_config


@functools.lru_cache(maxsize=64)
def _linear_resize_matrix(n_in: int, n_out: int) -> np.ndarray:
    """[n_out, n_in] float32 weights of a 1-D linear resize with half-pixel centres, antialiased when
    shrinking (triangle filter widened by n_in / n_out, as ``F.interpolate(mode="bilinear",
    antialias=True)``); rows sum to 1."""
    scale = n_in / n_out
    support = max(scale, 1.0)
    centre = (np.arange(n_out) + 0.5) * scale - 0.5
    wts = np.clip(1.0 - np.abs(np.arange(n_in)[None, :] - centre[:, None]) / support, 0.0, None)
    if scale <= 1.0:  # enlarging: plain linear interpolation, edge-clamped
        c = np.clip(centre, 0, n_in - 1)
        lo = np.floor(c).astype(int)
        hi = np.minimum(lo + 1, n_in - 1)
        wts = np.zeros((n_out, n_in))
        wts[np.arange(n_out), lo] += 1.0 - (c - lo)
        wts[np.arange(n_out), hi] += c - lo
    return (wts / wts.sum(1, keepdims=True)).astype(np.float32)


class FastViDAR(nn.Module):
    """The FastViDAR network; build it with :func:`build_model`. ``self.config`` is its full config."""

    def __init__(self, config: dict):
        super().__init__()
        self.config = dict(config)
        c = int(config["channels"])
        nb = config["depth_blocks"]
        dim = 8 * c
        heads, mlp = int(config["heads"]), float(config["mlp_ratio"])
        self.window = tuple(config["window"])
        self.variant = config["variant"]
        cin = 3 + (1 if config["fov_channel"] else 0)
        self.stem = conv_stage(cin, c, nb[0], stem=True)          # 1/4, C
        self.stage1 = conv_stage(c, 2 * c, nb[1])                 # 1/8, 2C
        self.stage2 = conv_stage(2 * c, 4 * c, nb[2])             # 1/16, 4C
        self.down3 = conv_stage(4 * c, dim, 0)                    # 1/32, 8C
        self.pos_bias = str(config.get("pos_bias", "learned"))
        if self.pos_bias == "learned":
            gh, gw = (int(g) for g in config["pos_grid"])
            self.pos_table = nn.Parameter(torch.zeros(1, dim, gh, gw))
            nn.init.trunc_normal_(self.pos_table, std=0.02)
        else:
            self.pos = nn.Conv2d(dim, dim, 3, 1, 1, groups=dim)
        self.cam_embed = nn.Parameter(torch.zeros(int(config["max_views"]), dim))
        nn.init.trunc_normal_(self.cam_embed, std=0.02)
        L = int(config["aha_blocks"])
        if self.variant == "full":
            self.blocks = nn.ModuleList([FullBlock(dim, heads, mlp) for _ in range(L)])
        else:
            self.blocks = nn.ModuleList([AHABlock(dim, heads, self.window, mlp, self.variant) for _ in range(L)])
        self.refine = nn.ModuleList([WindowLayer(dim, heads, self.window, mlp, kind="refine")
                                     for _ in range(int(config["refine_layers"]))])
        self.norm_out = nn.LayerNorm(dim)
        self.head = DPTHead((c, 2 * c, 4 * c, dim), int(config["head_features"]), float(config["init_depth"]))
        for i, blk in enumerate(self.blocks):
            for name, mod in blk.named_modules():
                if hasattr(mod, "count_name"):
                    mod.count_name = f"stage3.{i}.{mod.kind}"
        for i, blk in enumerate(self.refine):
            blk.attn.count_name = f"stage4.{i}.refine"

    def _camera_embedding(self, batch: int, views: int, device) -> torch.Tensor:
        idx = torch.arange(views, device=device).clamp(max=self.cam_embed.shape[0] - 1)
        return self.cam_embed[idx].repeat(batch, 1)[:, None, :]  # [B*S, 1, D]

    def forward(self, images: torch.Tensor, fov_mask: torch.Tensor | None = None) -> dict:
        if images.ndim != 5 or images.shape[2] != 3:
            raise InputError(f"FastViDAR: images must be [B, S, 3, H, W], got {tuple(images.shape)}")
        b, s, _, h, w = images.shape
        x = images.reshape(b * s, 3, h, w).float()
        x = (x - 0.45) / 0.25
        if self.config["fov_channel"]:
            if fov_mask is None:
                m = torch.ones(b * s, 1, h, w, device=x.device, dtype=x.dtype)
            else:
                if tuple(fov_mask.shape) != (b, s, h, w):
                    raise InputError(f"FastViDAR: fov_mask must be [B, S, H, W] = {(b, s, h, w)}, "
                                     f"got {tuple(fov_mask.shape)}")
                m = fov_mask.reshape(b * s, 1, h, w).to(x.dtype)
            x = torch.cat([x, m], 1)
        hp, wp = -(-h // 32) * 32, -(-w // 32) * 32
        x = F.pad(x, (0, wp - w, 0, hp - h))
        f1 = self.stem(x)
        f2 = self.stage1(f1)
        f3 = self.stage2(f2)
        f4 = self.down3(f3)
        f4 = f4 + self.positional_bias(f4)
        f4 = self._stage3_4(f4, b, s)
        depth, conf = self.head((f1, f2, f3, f4), (hp, wp))
        depth = depth[:, :h, :w].reshape(b, s, h, w)
        conf = conf[:, :h, :w].reshape(b, s, h, w)
        return {"depth": depth, "confidence": conf}

    def positional_bias(self, f4: torch.Tensor) -> torch.Tensor:
        """The bias added to the stage-3 map f4 [N, D, h, w] (see the module docstring), [N or 1, D, h, w]."""
        if self.pos_bias != "learned":
            return self.pos(f4)
        h, w = (int(x) for x in f4.shape[-2:])
        table = self.pos_table
        gh, gw = table.shape[-2:]
        if (gh, gw) != (h, w):
            # separable resize by constant matrices (two MatMuls in an exported graph, no Resize node)
            rows = torch.from_numpy(_linear_resize_matrix(gh, h)).to(table.device, table.dtype)
            cols = torch.from_numpy(_linear_resize_matrix(gw, w)).to(table.device, table.dtype)
            table = torch.einsum("hi,ndij,wj->ndhw", rows, table, cols)
        return table.to(f4.dtype)

    def token_grid(self, height: int, width: int) -> dict:
        """Token counts of the 1/32 grid for an H x W input: unpadded (h, w), padded (Hp, Wp), windows."""
        h, w = -(-height // 32), -(-width // 32)
        ph, pw = self.window
        hp, wp = -(-h // ph) * ph, -(-w // pw) * pw
        return {"grid": (h, w), "padded_grid": (hp, wp), "tokens": h * w, "padded_tokens": hp * wp,
                "windows": (hp // ph) * (wp // pw), "window_tokens": ph * pw}

    def _stage3_4(self, f4: torch.Tensor, b: int, s: int) -> torch.Tensor:
        """Stage 3 (L blocks of the variant) and stage 4 (window refinement) on [B*S, D, h, w]."""
        n, d, h, w = f4.shape
        ph, pw = self.window
        hp, wp = -(-h // ph) * ph, -(-w // pw) * pw
        cam = self._camera_embedding(b, s, f4.device).to(f4.dtype)
        if self.variant == "full":
            t = f4.flatten(2).transpose(1, 2) + cam  # [B*S, N, D]
            t = t.reshape(b, s * h * w, d)
            for blk in self.blocks:
                t = blk(t)
            f4 = t.reshape(b * s, h * w, d).transpose(1, 2).reshape(n, d, h, w)
        valid_grid = torch.zeros(1, 1, hp, wp, device=f4.device, dtype=f4.dtype)
        valid_grid[..., :h, :w] = 1.0
        valid = window_partition(valid_grid, self.window)[0]  # [M, P, 1]
        key_mask = torch.zeros_like(valid).masked_fill(valid == 0, float("-inf"))
        key_mask = key_mask.transpose(1, 2)[:, None]  # [M, 1, 1, P]
        x = window_partition(F.pad(f4, (0, wp - w, 0, hp - h)), self.window)  # [B*S, M, P, D]
        if self.variant != "full":
            for blk in self.blocks:
                x = blk(x, key_mask, valid, cam, b, s)
        for layer in self.refine:
            x = layer(x, key_mask)
        x = self.norm_out(x)
        return window_merge(x, self.window, hp, wp)[..., :h, :w]


def build_model(preset: str = "tiny", variant: str = "aha", **overrides) -> FastViDAR:
    """Build FastViDAR from a preset (``tiny``/``small``/``base``) and variant
    (``aha``/``no-global``/``window``/``full``); ``overrides`` replace preset settings (e.g. window=8)."""
    return FastViDAR(resolve_config(preset, variant, **overrides))
