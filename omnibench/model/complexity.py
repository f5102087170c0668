"""Attention complexity of the FastViDAR variants, counted from the real modules as they run
(``omnibench complexity``), beside the paper's formula AHA/Full = P/(SN) + 1/P^2 (Eq. 9).

Counted per stage-3 block (the paper's "per block", all heads): attention-matrix FLOPs of Q K^T and
A V (2 * L^2 * head_dim each per head and sequence, multiply-add = 2 FLOPs) and attention-matrix
elements (heads * L^2 per sequence). The counter lives in ``omnibench.model.attention.Attention``
itself, so it sees CPU fused SDPA calls that torch's flop counter misses. Stage 3 + stage 4 run on
a 1/32 feature map of the right shape (convolutions and head are not attention and are skipped).

Token counts: N = ceil(H/32) * ceil(W/32) per view (unpadded; the paper's N ~ 200 at 640 x 320)
and the window-padded grid (21 x 14 = 294 at 640 x 320). ``window`` / ``no-global`` / ``aha`` work
on the padded windows; ``full`` attends over the S * N unpadded tokens.
"""

from __future__ import annotations

import torch

from omnibench.errors import InputError
from omnibench.model.attention import count_attention
from omnibench.model.presets import VARIANTS

SWEEP_HEIGHTS = (320, 512, 640, 768, 1024)
SWEEP_FRAMES = (2, 4, 6, 8)


def paper_ratio(frames: int, tokens: int, window_tokens: int) -> float:
    """The paper's Eq. 9: AHA / Full = P / (S N) + 1 / P^2."""
    return window_tokens / (frames * tokens) + 1.0 / window_tokens ** 2


def _build(variant: str, window: int, preset: str):
    from omnibench.model.network import build_model

    return build_model(preset, variant, window=window).eval()


def count_variant(model, height: int, width: int, frames: int, execute: bool = True) -> dict:
    """Run ``model``'s stage 3 + 4 on a [S, D, H/32, W/32] map and count its attention calls.

    Returns per-block (first stage-3 block) and whole-network attention FLOPs / elements, the
    per-kind breakdown of the block, and the token counts."""
    grid = model.token_grid(height, width)
    h, w = grid["grid"]
    dim = 8 * int(model.config["channels"])
    feat = torch.zeros(frames, dim, h, w)
    with torch.no_grad(), count_attention(execute=execute) as c:
        model._stage3_4(feat, 1, frames)
    block = [r for r in c.records if r.name.startswith("stage3.0.")]
    out = {
        "attention_flops": sum(r.flops for r in block),
        "attention_elements": sum(r.elements for r in block),
        "by_kind": {r.kind: {"flops": r.flops, "elements": r.elements, "sequences": r.batch, "length": r.length}
                    for r in block},
        "network_attention_flops": c.total("flops"),
        "network_attention_elements": c.total("elements"),
        "calls": len(c.records),
        **grid,
    }
    if out["attention_flops"] <= 0 or out["attention_elements"] <= 0:
        raise RuntimeError(f"attention counter saw no work for {model.variant} at {height}x{width}, S={frames}")
    return out


def complexity_report(height: int = 320, frames: int = 4, window: int = 7, preset: str = "base",
                      width: int | None = None, execute: bool = True, models: dict | None = None) -> dict:
    """All four variants at one size: counts, measured ratios and the paper's formula."""
    if height < 1 or frames < 1 or window < 1:
        raise InputError(f"complexity: height ({height}), frames ({frames}) and window ({window}) must be >= 1")
    width = 2 * height if width is None else int(width)
    models = models or {v: _build(v, window, preset) for v in VARIANTS}
    res = {v: count_variant(models[v], height, width, frames, execute) for v in VARIANTS}
    aha, full, win = res["aha"], res["full"], res["window"]
    return {
        "height": height, "width": width, "frames": frames, "window": window, "preset": preset,
        "variants": res,
        "tokens": aha["tokens"], "padded_tokens": aha["padded_tokens"], "windows": aha["windows"],
        "paper_ratio": paper_ratio(frames, aha["tokens"], aha["window_tokens"]),
        "measured_ratio_flops": aha["attention_flops"] / full["attention_flops"],
        "measured_ratio_elements": aha["attention_elements"] / full["attention_elements"],
        "aha_over_window_flops": aha["attention_flops"] / win["attention_flops"] - 1.0,
        "aha_over_window_elements": aha["attention_elements"] / win["attention_elements"] - 1.0,
        "aha_over_window_network_flops": aha["network_attention_flops"] / win["network_attention_flops"] - 1.0,
    }


def json_object(report: dict) -> dict:
    """The exact ``--json`` object of the issue."""
    return {"height": report["height"], "width": report["width"], "frames": report["frames"],
            "window": report["window"],
            "variants": {v: {"attention_flops": int(report["variants"][v]["attention_flops"]),
                             "attention_elements": int(report["variants"][v]["attention_elements"])}
                         for v in ("window", "no-global", "aha", "full")},
            "paper_ratio": report["paper_ratio"]}


def sweep(heights=SWEEP_HEIGHTS, frames=SWEEP_FRAMES, window: int = 7, preset: str = "base") -> list[dict]:
    """The report over a grid of heights and view counts (shape-only counting: no kernels run)."""
    models = {v: _build(v, window, preset) for v in VARIANTS}
    return [complexity_report(h, s, window, preset, execute=False, models=models) for h in heights for s in frames]
