"""Qualitative figures like the paper's Fig. 2 / Fig. 6, and fused point-cloud export.

One PNG per group: the FOV-masked input ERP of every view, the whole-sphere GT range of every view,
and per method its per-view prediction and error map, then the fused row (view 0's frame: GT, and per
method fused prediction and error). Depth panels share one colour range per group (turbo colour map on
range in metres, 2nd–98th GT percentile; black = invalid / not predicted). Error maps show
|D̂ − D| / D: pixels with δ < 1.25 are pure dark blue (as in the paper's Fig. 6), larger errors run
yellow → red up to AbsRel 1, grey = GT valid but not predicted, black = no GT.
Colour maps come from OpenCV (no plotting library needed); labels are drawn with PIL.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping

import numpy as np

from omnibench.errors import DependencyError

DARK_BLUE = np.array([0, 0, 139], dtype=np.uint8)  # RGB of δ < 1.25 pixels
NO_PRED_GREY = np.array([96, 96, 96], dtype=np.uint8)
TILE_WIDTH = 256


def depth_range(gt: np.ndarray) -> tuple[float, float]:
    """Colour range (metres) from the valid GT: 2nd and 98th percentiles."""
    v = gt[np.isfinite(gt) & (gt > 0)]
    if v.size == 0:
        return 0.1, 10.0
    lo, hi = np.percentile(v, [2, 98])
    return float(lo), float(max(hi, lo + 1e-3))


def colorize_depth(depth: np.ndarray, vmin: float, vmax: float) -> np.ndarray:
    """[H, W] range (metres) → [H, W, 3] uint8 RGB, turbo colour map (near = blue… far = red),
    black where depth is 0 / not finite."""
    import cv2

    d = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(d) & (d > 0)
    x = np.clip((np.where(valid, d, vmin) - vmin) / max(vmax - vmin, 1e-6), 0, 1)
    bgr = cv2.applyColorMap((x * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    rgb = bgr[..., ::-1].copy()
    rgb[~valid] = 0
    return rgb


def error_map(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """[H, W, 3] uint8 RGB error map: δ<1.25 dark blue, else AbsRel 0.25→1 mapped yellow→red;
    grey = GT valid but not predicted; black = no GT."""
    import cv2

    g = np.asarray(gt, dtype=np.float32)
    p = np.asarray(pred, dtype=np.float32)
    gv = np.isfinite(g) & (g > 0)
    pv = np.isfinite(p) & (p > 0)
    both = gv & pv
    gs = np.where(both, g, 1.0)
    ps = np.where(both, p, 1.0)
    inlier = both & (np.maximum(ps / gs, gs / ps) < 1.25)
    rel = np.clip((np.abs(ps - gs) / gs - 0.25) / 0.75, 0, 1)
    # COLORMAP_AUTUMN runs red→yellow; flip so small errors are yellow and large are red
    bgr = cv2.applyColorMap(((1 - rel) * 255).astype(np.uint8), cv2.COLORMAP_AUTUMN)
    out = bgr[..., ::-1].copy()
    out[inlier] = DARK_BLUE
    out[gv & ~pv] = NO_PRED_GREY
    out[~gv] = 0
    return out


def _tile(img: np.ndarray, width: int = TILE_WIDTH) -> np.ndarray:
    import cv2

    h, w = img.shape[:2]
    nh = max(1, round(h * width / w))
    return cv2.resize(img, (width, nh), interpolation=cv2.INTER_NEAREST)


def _labelled_grid(rows: list[tuple[str, list[tuple[str, np.ndarray]]]], title: str) -> np.ndarray:
    """Compose labelled tiles: ``rows`` = [(row label, [(tile label, RGB image)])]."""
    from PIL import Image, ImageDraw

    label_w, pad, text_h = 150, 4, 14
    ncol = max(len(tiles) for _, tiles in rows)
    th = max(_tile(t[1]).shape[0] for _, tiles in rows for t in tiles)
    W = label_w + ncol * (TILE_WIDTH + pad) + pad
    H = 24 + len(rows) * (th + text_h + pad) + pad
    canvas = Image.new("RGB", (W, H), (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    draw.text((pad, 5), title, fill=(0, 0, 0))
    y = 24
    for label, tiles in rows:
        draw.text((pad, y + text_h + th // 2 - 6), label[:24], fill=(0, 0, 0))
        for j, (tl, img) in enumerate(tiles):
            x = label_w + j * (TILE_WIDTH + pad)
            draw.text((x, y), tl, fill=(0, 0, 0))
            canvas.paste(Image.fromarray(_tile(img)), (x, y + text_h))
        y += th + text_h + pad
    return np.asarray(canvas)


def group_figure(group, gi, outputs: Mapping, fused: Mapping) -> np.ndarray:
    """The panel image (RGB uint8) of one group; see the module docstring. ``outputs``: method name →
    sanitised :class:`~omnibench.methods.base.MethodOutput`; ``fused``: name → fused result or None."""
    S = group.num_views
    gts = [np.where(v.valid, v.depth, 0).astype(np.float32) for v in group.views]
    vmin, vmax = depth_range(np.stack(gts))
    rows = [("input (FOV-masked)", [(f"view {k} ({group.views[k].fov_deg:.0f}°)", gi.rgb[k]) for k in range(S)]),
            ("ground truth", [(f"view {k}", colorize_depth(gts[k], vmin, vmax)) for k in range(S)])]
    for name, o in outputs.items():
        if o.depth is not None:
            rows.append((f"{name}", [(f"view {k} prediction", colorize_depth(o.depth[k], vmin, vmax))
                                     for k in range(S)]))
            rows.append((f"{name} error", [(f"view {k} error (blue: d<1.25)", error_map(o.depth[k], gts[k]))
                                           for k in range(S)]))
    fused_tiles = [("view 0 GT", colorize_depth(gts[0], vmin, vmax))]
    for name, f in fused.items():
        if f is not None:
            fused_tiles.append((f"{name} fused", colorize_depth(f.depth, vmin, vmax)))
            fused_tiles.append((f"{name} fused error", error_map(f.depth, gts[0])))
    if len(fused_tiles) > 1:
        rows.append(("fused (view 0 frame)", fused_tiles))
    title = f"{group.group_id}  range {vmin:.2f}-{vmax:.2f} m (turbo: near blue, far red)"
    return _labelled_grid(rows, title)


def save_group_figure(path: str | os.PathLike, group, gi, outputs: Mapping, fused: Mapping) -> Path:
    """Write :func:`group_figure` as PNG (atomic)."""
    from omnibench.data.codecs import encode_png

    img = group_figure(group, gi, outputs, fused)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(encode_png(np.ascontiguousarray(img[..., :3])))
    os.replace(tmp, path)
    return path


def export_fused_ply(path: str | os.PathLike, fused, gi) -> Path:
    """Write the fused coloured point cloud (view 0's camera frame, OpenCV, metres) as binary PLY through
    ``omnibench.model.fusion.fused_points``/``write_ply``; colours are the fused
    colours, else view 0's FOV-masked input."""
    try:
        from omnibench.model.fusion import fused_points, write_ply
    except ImportError as e:
        raise DependencyError(f"--export-ply needs omnibench.model.fusion.write_ply: {e}") from e
    rgb = fused.rgb if fused.rgb is not None else gi.rgb[0]
    pts, cols = fused_points(fused.depth, rgb)
    write_ply(Path(path), pts, cols)
    return Path(path)
