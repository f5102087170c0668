"""Depth colour mapping and colour bars, shared by the evaluation figures and the dataset contact sheet.

Depth is range in metres (0 or non-finite = invalid, drawn black). The turbo colour map runs near =
blue ... far = red, on a linear or a log scale between ``vmin`` and ``vmax`` metres; a colour bar is
the same mapping drawn as a strip with tick labels in metres, so every colour in a figure reads back
to a distance. Colour maps come from OpenCV (no plotting library), text from PIL.
"""

from __future__ import annotations

import math

import numpy as np


def _unit(depth: np.ndarray, vmin: float, vmax: float, log: bool) -> tuple[np.ndarray, np.ndarray]:
    d = np.asarray(depth, dtype=np.float64)
    valid = np.isfinite(d) & (d > 0)
    x = np.where(valid, d, vmin)
    if log:
        lo, hi = math.log(max(vmin, 1e-6)), math.log(max(vmax, vmin * (1 + 1e-6), 1e-6))
        t = (np.log(np.maximum(x, 1e-6)) - lo) / max(hi - lo, 1e-9)
    else:
        t = (x - vmin) / max(vmax - vmin, 1e-6)
    return np.clip(t, 0, 1), valid


def colorize_depth(depth: np.ndarray, vmin: float, vmax: float, log: bool = False) -> np.ndarray:
    """[H, W] range (metres) -> [H, W, 3] uint8 RGB, turbo between ``vmin`` and ``vmax`` metres (values
    outside are clipped), linear or ``log`` scale; black where the depth is 0 / not finite."""
    import cv2

    t, valid = _unit(depth, vmin, vmax, log)
    bgr = cv2.applyColorMap((t * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    rgb = bgr[..., ::-1].copy()
    rgb[~valid] = 0
    return rgb


def nice_ticks(vmin: float, vmax: float, log: bool = False, count: int = 5) -> list[float]:
    """Round tick values (metres) inside [vmin, vmax]: 1-2-5 steps (linear) or 1-2-5 decades (log),
    always including the two ends."""
    if vmax <= vmin:
        return [vmin]
    if log and vmin > 0:
        cands = [m * 10.0 ** e for e in range(math.floor(math.log10(vmin)) - 1, math.ceil(math.log10(vmax)) + 1)
                 for m in (1, 2, 5)]
        inner = [c for c in cands if vmin < c < vmax]
        if len(inner) > count:
            inner = inner[:: math.ceil(len(inner) / count)]
    else:
        raw = (vmax - vmin) / max(count - 1, 1)
        mag = 10.0 ** math.floor(math.log10(raw))
        step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
        first = math.ceil(vmin / step) * step
        inner = [first + i * step for i in range(int((vmax - first) / step) + 1)]
        inner = [t for t in inner if vmin + 0.15 * step < t < vmax - 0.15 * step]
    return [vmin, *inner, vmax]


def _fmt_m(v: float) -> str:
    text = f"{v:.1f}" if v >= 10 else f"{v:.2f}"
    return text.rstrip("0").rstrip(".")


def colour_bar(width: int, vmin: float, vmax: float, log: bool = False, label: str = "range (m)",
               bar_height: int = 14) -> np.ndarray:
    """A horizontal colour bar [h, width, 3] uint8 (white background): the :func:`colorize_depth`
    strip from ``vmin`` (left) to ``vmax`` (right) metres, tick marks with labels in metres below it,
    and ``label`` on the left."""
    from PIL import Image, ImageDraw

    label_w = 8 + 7 * len(label)
    strip_w = max(width - label_w - 24, 32)
    t = np.linspace(0, 1, strip_w)
    values = np.exp(np.log(vmin) + t * (np.log(vmax) - np.log(vmin))) if log else vmin + t * (vmax - vmin)
    strip = colorize_depth(np.repeat(values[None], bar_height, 0), vmin, vmax, log)
    h = bar_height + 20
    canvas = Image.new("RGB", (width, h), (255, 255, 255))
    canvas.paste(Image.fromarray(strip), (label_w, 2))
    draw = ImageDraw.Draw(canvas)
    draw.text((4, 2), label, fill=(0, 0, 0))
    for v in nice_ticks(vmin, vmax, log):
        frac = (math.log(v / vmin) / math.log(vmax / vmin)) if log else (v - vmin) / (vmax - vmin)
        x = label_w + int(round(frac * (strip_w - 1)))
        draw.line([(x, 2 + bar_height), (x, 5 + bar_height)], fill=(0, 0, 0))
        text = _fmt_m(v)
        draw.text((max(0, min(x - 3 * len(text), width - 6 * len(text))), 6 + bar_height), text, fill=(0, 0, 0))
    return np.asarray(canvas)


__all__ = ["colorize_depth", "colour_bar", "nice_ticks"]
