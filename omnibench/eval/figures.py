"""Qualitative figures like the paper's Fig. 2 / Fig. 6, and fused point-cloud export.

One PNG per group: the FOV-masked input ERP of every view, the whole-sphere GT range of every view,
and per method its per-view prediction and error map, then the fused row (view 0's frame: GT, and per
method fused prediction and error). Depth panels share one colour range per group (turbo colour map on
range in metres, 2nd–98th GT percentile; black = invalid / not predicted). Error maps show
|D̂ − D| / D: pixels with δ < 1.25 are pure dark blue (as in the paper's Fig. 6), larger errors run
yellow → red up to AbsRel 1, grey = GT valid but not predicted, black = no GT. Under the title: a
colour bar with ticks in metres for the depth scale and the error-map key; each prediction panel's
label carries its AbsRel and δ1 against the panel's GT (:func:`panel_scores`).
PLY clouds are in view 0's camera frame (OpenCV axes), metres, stated in their header comments.
Colour maps come from OpenCV via :mod:`omnibench.viz` (no plotting library needed); labels are drawn with PIL.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping

import numpy as np

from omnibench.errors import DependencyError
from omnibench.eval.metrics import DELTA_BASE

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
    black where depth is 0 / not finite (:func:`omnibench.viz.colorize_depth`, linear scale)."""
    from omnibench.viz import colorize_depth as _colorize

    return _colorize(depth, vmin, vmax)


def panel_scores(pred: np.ndarray, gt: np.ndarray, metrics_config=None) -> str:
    """``AbsRel a  d1 b`` of one panel (range maps in metres), on the pixels where both are valid
    (:func:`omnibench.eval.metrics.compute_metrics` under the run's metric settings); "no overlap" when
    there are none. ``d1`` is δ<1.25 (the label font has no Greek letters)."""
    from omnibench.eval.metrics import compute_metrics, format_metric, metric_specs

    m = compute_metrics(np.asarray(pred, np.float32), np.asarray(gt, np.float32), config=metrics_config)
    if not m["n_pixels"]:
        return "no overlap"
    label = metric_specs()["abs_rel"].label
    return f"{label} {format_metric('abs_rel', m['abs_rel'])}  d1 {format_metric('delta1', m['delta1'])}"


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
    inlier = both & (np.maximum(ps / gs, gs / ps) < DELTA_BASE)  # the δ1 inliers of the metric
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


def _labelled_grid(rows: list[tuple[str, list[tuple[str, np.ndarray]]]], title: str,
                   header: list[np.ndarray] | None = None) -> np.ndarray:
    """Compose labelled tiles: ``rows`` = [(row label, [(tile label, RGB image)])]; ``header``: images
    (colour bars) stacked under the title."""
    from PIL import Image, ImageDraw

    label_w, pad, text_h = 150, 4, 14
    ncol = max(len(tiles) for _, tiles in rows)
    th = max(_tile(t[1]).shape[0] for _, tiles in rows for t in tiles)
    W = label_w + ncol * (TILE_WIDTH + pad) + pad
    header = header or []
    top = 24 + sum(h.shape[0] + pad for h in header)
    H = top + len(rows) * (th + text_h + pad) + pad
    canvas = Image.new("RGB", (W, H), (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    draw.text((pad, 5), title, fill=(0, 0, 0))
    y = 24
    for h in header:
        canvas.paste(Image.fromarray(h[:, :W]), (pad, y))
        y += h.shape[0] + pad
    for label, tiles in rows:
        draw.text((pad, y + text_h + th // 2 - 6), label[:24], fill=(0, 0, 0))
        for j, (tl, img) in enumerate(tiles):
            x = label_w + j * (TILE_WIDTH + pad)
            draw.text((x, y), tl, fill=(0, 0, 0))
            canvas.paste(Image.fromarray(_tile(img)), (x, y + text_h))
        y += th + text_h + pad
    return np.asarray(canvas)


def error_legend(width: int) -> np.ndarray:
    """The error-map key as a strip [h, width, 3]: dark blue = δ<1.25, then AbsRel 0.25 → 1 yellow → red,
    grey = not predicted, black = no ground truth."""
    from PIL import Image, ImageDraw

    h = 14
    canvas = Image.new("RGB", (width, h + 4), (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    draw.text((4, 3), "error", fill=(0, 0, 0))
    x = 48
    swatches = [(tuple(int(c) for c in DARK_BLUE), "d<1.25"), ("ramp", "AbsRel 0.25 -> 1"),
                (tuple(int(c) for c in NO_PRED_GREY), "not predicted"), ((0, 0, 0), "no GT")]
    for colour, text in swatches:
        if colour == "ramp":
            ramp = error_map(np.repeat(np.linspace(1.26, 2.0, 64)[None], h, 0), np.ones((h, 64)))
            canvas.paste(Image.fromarray(ramp), (x, 2))
            x += 64
        else:
            draw.rectangle([x, 2, x + h, 2 + h], fill=colour)
            x += h
        draw.text((x + 4, 3), text, fill=(0, 0, 0))
        x += 16 + 6 * len(text)
    return np.asarray(canvas)


def group_figure(group, gi, outputs: Mapping, fused: Mapping, metrics_config=None) -> np.ndarray:
    """The panel image (RGB uint8) of one group; see the module docstring. ``outputs``: method name →
    sanitised :class:`~omnibench.methods.base.MethodOutput`; ``fused``: name → fused result or None.
    Every prediction panel is labelled with its AbsRel and δ1 (:func:`panel_scores`, ``metrics_config``:
    the run's :class:`~omnibench.eval.metrics.MetricConfig`); a colour bar in metres and the error key
    sit under the title."""
    from omnibench.viz import colour_bar

    S = group.num_views
    gts = [np.where(v.valid, v.depth, 0).astype(np.float32) for v in group.views]
    vmin, vmax = depth_range(np.stack(gts))
    rows = [("input (FOV-masked)", [(f"view {k} ({group.views[k].fov_deg:.0f}°)", gi.rgb[k]) for k in range(S)]),
            ("ground truth", [(f"view {k}", colorize_depth(gts[k], vmin, vmax)) for k in range(S)])]
    for name, o in outputs.items():
        if o.depth is not None:
            scores = [panel_scores(o.depth[k], gts[k], metrics_config) for k in range(S)]
            rows.append((f"{name}", [(f"view {k}  {scores[k]}", colorize_depth(o.depth[k], vmin, vmax))
                                     for k in range(S)]))
            rows.append((f"{name} error", [(f"view {k} error", error_map(o.depth[k], gts[k]))
                                           for k in range(S)]))
    fused_tiles = [("view 0 GT", colorize_depth(gts[0], vmin, vmax))]
    for name, f in fused.items():
        if f is not None:
            fused_tiles.append((f"{name} fused  {panel_scores(f.depth, gts[0], metrics_config)}",
                                colorize_depth(f.depth, vmin, vmax)))
            fused_tiles.append((f"{name} fused error", error_map(f.depth, gts[0])))
    if len(fused_tiles) > 1:
        rows.append(("fused (view 0 frame)", fused_tiles))
    ncol = max(len(t) for _, t in rows)
    width = 150 + ncol * (TILE_WIDTH + 4)
    bar_w = min(width - 8, 150 + 3 * (TILE_WIDTH + 4))
    title = f"{group.group_id}  range colour scale {vmin:.2f}-{vmax:.2f} m (2nd-98th GT percentile, clipped)"
    return _labelled_grid(rows, title, header=[colour_bar(bar_w, vmin, vmax), error_legend(bar_w)])


def save_group_figure(path: str | os.PathLike, group, gi, outputs: Mapping, fused: Mapping,
                      metrics_config=None) -> Path:
    """Write :func:`group_figure` as PNG (atomic)."""
    from omnibench.data.codecs import encode_png

    img = group_figure(group, gi, outputs, fused, metrics_config)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(encode_png(np.ascontiguousarray(img[..., :3])))
    os.replace(tmp, path)
    return path


#: Header comments of every exported cloud: the frame and units of its coordinates.
PLY_FRAME_COMMENTS = ("frame: view 0 camera frame, OpenCV axes (+x right, +y down, +z forward)",
                      "units: metres; points = ERP range x unit ray of view 0's pixel")


def _ply_comments(kind: str, group_id: str, extra: tuple[str, ...] = ()) -> list[str]:
    import omnibench

    return [f"omnibench {omnibench.__version__} {kind}", f"group: {group_id}", *PLY_FRAME_COMMENTS, *extra]


def export_fused_ply(path: str | os.PathLike, fused, gi, method: str = "") -> Path:
    """Write the fused coloured point cloud (view 0's camera frame, OpenCV, metres) as binary PLY through
    ``omnibench.model.fusion.fused_points``/``write_ply``, with header comments naming the frame, units,
    group and method; colours are the fused colours, else view 0's FOV-masked input."""
    try:
        from omnibench.model.fusion import fused_points, write_ply
    except ImportError as e:
        raise DependencyError(f"--export-ply needs omnibench.model.fusion.write_ply: {e}") from e
    rgb = fused.rgb if fused.rgb is not None else gi.rgb[0]
    pts, cols = fused_points(fused.depth, rgb)
    extra = (f"method: {method}",) if method else ()
    write_ply(Path(path), pts, cols, comments=_ply_comments("fused prediction", gi.group_id, extra))
    return Path(path)


def export_ground_truth_ply(path: str | os.PathLike, group) -> Path:
    """Write view 0's ground-truth range (whole sphere, GT-valid pixels) as a PLY in the same frame and
    units as :func:`export_fused_ply`, coloured with view 0's unmasked ERP colour, so the two clouds
    overlay directly in a viewer."""
    from omnibench.model.fusion import fused_points, write_ply

    v = group.views[0]
    pts, cols = fused_points(np.where(v.valid, v.depth, 0).astype(np.float32), v.rgb)
    write_ply(Path(path), pts, cols, comments=_ply_comments("ground truth", group.group_id))
    return Path(path)
