"""Looking at a dataset: a summary, a contact sheet, and loose files (``omnibench inspect``).

* :func:`summarize_dataset` — scenes, groups, views, splits, FOV histogram, depth range, bytes per
  group (cell sizes from the Parquet footers, depth range from a sample of decoded groups).
* :func:`contact_sheet` — one PNG: for each of a few groups, per view the colour, the colour-mapped
  depth (one log range scale for the whole sheet, shown as a colour bar in metres; invalid black) and
  the FOV mask.
* :func:`dump_groups` — per group a folder with ``view<k>_rgb.png``, ``view<k>_depth.exr`` (the cell
  itself), ``view<k>_depth_vis.png`` (the dump's shared scale), single-channel ``view<k>_fov_mask.png``
  and ``view<k>_valid_mask.png``, and ``group.json`` (poses, FOVs, rig, the colour scale); for a
  dataset with native views (``render --native``) also ``view<k>_native_rgb.png``,
  ``view<k>_native_depth.exr`` (the cell), ``view<k>_native_depth_vis.png`` (the same shared scale),
  ``view<k>_native_valid_mask.png`` and ``view<k>_native_camera.json`` (the ``native_camera`` cell:
  Kalibr camchain keys).
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from omnibench.fs.atomic import atomic_write_bytes, atomic_write_text
from omnibench.data.reader import DatasetReader
from omnibench.errors import InputError
from omnibench.geometry.erp import fov_mask
from omnibench.records import Group

FOV_BINS = (0, 160, 180, 200, 220, 240, 260, 280, 300, 320, 340, 360.001)


def _column_bytes(reader: DatasetReader) -> dict[str, int]:
    """Compressed bytes of each top-level column over all shards (from footers; no data read)."""
    out: dict[str, int] = {}
    for name in reader.manifest.get("shards", {}):
        md = pq.ParquetFile(reader.root / "shards" / name).metadata
        for rg in range(md.num_row_groups):
            g = md.row_group(rg)
            for c in range(g.num_columns):
                col = g.column(c)
                top = col.path_in_schema.split(".")[0]
                out[top] = out.get(top, 0) + col.total_compressed_size
    return out


def camera_label(entry: dict) -> str:
    """A camchain camera's model as Kalibr names the pair: ``camera_model``, then ``-distortion_model``
    unless that is ``none`` (``ds``, ``pinhole-equidistant``, ``omni-radtan``)."""
    model, dist = str(entry.get("camera_model", "?")), str(entry.get("distortion_model", "none"))
    return model if dist == "none" else f"{model}-{dist}"


def _native_cameras(reader: DatasetReader) -> list[dict] | None:
    """The native cameras over all shards: one entry per (model, resolution [W, H]) with its view
    count, from the small ``native_camera`` column only; None when no shard has native views. A cell
    that is not a JSON object counts as model ``?`` (``verify`` names it)."""
    counts: dict[tuple[str, int, int], int] = {}
    seen = False
    for name in reader.manifest.get("shards", {}):
        pf = pq.ParquetFile(reader.root / "shards" / name)
        if "native_camera" not in pf.schema_arrow.names:
            continue
        seen = True
        for cells in pf.read(columns=["native_camera"]).column("native_camera").to_pylist():
            for cell in cells or ():
                try:
                    entry = json.loads(cell)
                    res = [int(x) for x in entry.get("resolution", (0, 0))][:2]
                    key = (camera_label(entry), res[0], res[1])
                except (TypeError, ValueError, AttributeError):
                    key = ("?", 0, 0)
                counts[key] = counts.get(key, 0) + 1
    if not seen:
        return None
    return [{"model": m, "resolution": [w, h], "views": c} for (m, w, h), c in sorted(counts.items())]


def _native_summary(reader: DatasetReader, valid: int, total: int, col_bytes: dict[str, int],
                    n: int) -> dict | None:
    """The ``native`` part of :func:`summarize_dataset`: cameras (model, resolution [W, H], views),
    the valid fraction of the sampled groups' native pixels (``valid`` of ``total``) and the native
    columns' bytes per group."""
    cameras = _native_cameras(reader)
    if cameras is None:
        return None
    native_bytes = sum(b for k, b in col_bytes.items() if k.startswith("native_"))
    return {"views": sum(c["views"] for c in cameras), "cameras": cameras,
            "valid_fraction": valid / total if total else None,
            "bytes_per_group": native_bytes / n if n else 0}


def summarize_dataset(path: str | os.PathLike, sample: int = 32) -> dict:
    """Summary dict of the dataset folder ``path``; depth statistics from ``sample`` evenly spaced
    groups (0 = all). Depth is range in metres; FOVs in degrees. ``native`` is None, or for a dataset
    with native views (``render --native``) their cameras (Kalibr model, resolution [W, H], views),
    valid fraction (sampled groups) and bytes per group."""
    reader = DatasetReader(path)
    m = reader.manifest
    n = len(reader)
    fovs: list[float] = []
    views = 0
    sizes = set()
    for name in m.get("shards", {}):
        t = pq.read_table(reader.root / "shards" / name, columns=["fov_deg", "num_views", "height", "width"])
        for f in t.column("fov_deg").to_pylist():
            fovs.extend(f)
        views += sum(t.column("num_views").to_pylist())
        sizes.update(zip(t.column("height").to_pylist(), t.column("width").to_pylist()))
    hist, edges = np.histogram(np.asarray(fovs, dtype=np.float64), bins=np.asarray(FOV_BINS))
    col_bytes = _column_bytes(reader)
    file_bytes = sum(s["bytes"] for s in m.get("shards", {}).values())
    idx = range(n) if sample <= 0 or n <= sample else np.linspace(0, n - 1, sample).round().astype(int)
    dmin, dmax, valid_px, total_px, dsum = np.inf, 0.0, 0, 0, 0.0
    native_valid = native_total = 0
    for i in idx:
        for v in reader[int(i)].views:
            if v.native is not None:
                native_valid += int(v.native.valid.sum())
                native_total += v.native.depth.size
            d = v.depth[v.valid]
            total_px += v.depth.size
            if d.size:
                valid_px += d.size
                dmin, dmax, dsum = min(dmin, float(d.min())), max(dmax, float(d.max())), dsum + float(d.sum())
    cfg = m.get("config", {})
    return {
        "path": str(reader.root),
        "scenes": len(reader.scene_ids),
        "scenes_failed": [f["scene_id"] for f in m.get("failed_scenes", [])],
        "groups": n,
        "groups_by_split": {s: reader.group_splits.count(s) for s in reader.splits},
        "views": views,
        "views_per_group": views / n if n else 0,
        "sizes": sorted(sizes),
        "renderer": cfg.get("renderer"), "rig": cfg.get("rig"), "depth_dtype": cfg.get("depth_dtype"),
        "complete": bool(m.get("complete")),
        "fov_histogram": [(f"{edges[i]:.0f}-{min(edges[i + 1], 360):.0f}", int(hist[i]))
                          for i in range(len(hist)) if hist[i]],
        "fov_min": float(min(fovs)) if fovs else None, "fov_max": float(max(fovs)) if fovs else None,
        "depth_min": None if not np.isfinite(dmin) else dmin, "depth_max": dmax if valid_px else None,
        "depth_mean": dsum / valid_px if valid_px else None,
        "valid_fraction": valid_px / total_px if total_px else None,
        "depth_sampled_groups": len(idx),
        "bytes": file_bytes,
        "bytes_per_group": file_bytes / n if n else 0,
        "rgb_bytes_per_group": col_bytes.get("rgb", 0) / n if n else 0,
        "depth_bytes_per_group": col_bytes.get("depth", 0) / n if n else 0,
        "native": _native_summary(reader, native_valid, native_total, col_bytes, n),
    }


def colorize_depth(depth: np.ndarray, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    """Range map [H, W] (metres, 0 = invalid) -> [H, W, 3] uint8 RGB: log scale from ``lo`` to ``hi``
    metres (default: this map's own min and max), turbo, invalid black (:func:`omnibench.viz.colorize_depth`)."""
    from omnibench.viz import colorize_depth as _colorize

    valid = np.isfinite(depth) & (depth > 0)
    if not valid.any():
        return np.zeros(depth.shape + (3,), np.uint8)
    lo = lo if lo else float(depth[valid].min())
    hi = hi if hi else float(depth[valid].max())
    return _colorize(depth, lo, max(hi, lo * (1 + 1e-6)), log=True)


def shared_depth_scale(groups: list[Group]) -> tuple[float, float]:
    """One log colour scale (metres) for every view of ``groups``: the 1st and 99th percentiles of
    their valid range, so a colour means the same distance in every tile."""
    vals = np.concatenate([v.depth[v.valid & (v.depth > 0)].ravel() for g in groups for v in g.views] or
                          [np.zeros(0, np.float32)])
    vals = vals[np.isfinite(vals)]
    if vals.size == 0:
        return 0.1, 10.0
    lo, hi = np.percentile(vals, [1, 99])
    return float(lo), float(max(hi, lo * 1.001))


def _label(img: np.ndarray, text: str) -> np.ndarray:
    import cv2

    img = img.copy()
    scale = max(0.3, img.shape[0] / 320)
    cv2.putText(img, text, (3, int(12 * scale) + 2), cv2.FONT_HERSHEY_SIMPLEX, 0.4 * scale, (255, 255, 255),
                1, cv2.LINE_AA)
    return img


def _tiles(group: Group, tile_h: int, lo: float, hi: float) -> list[np.ndarray]:
    """One row per view: colour | range on the shared log scale [lo, hi] m | colour with the FOV mask
    applied (black outside)."""
    import cv2

    def fit(img, nearest=False):
        if img.shape[0] == tile_h:
            return img
        w = int(round(img.shape[1] * tile_h / img.shape[0]))
        interp = cv2.INTER_NEAREST if nearest or img.shape[0] < tile_h else cv2.INTER_AREA
        return cv2.resize(img, (w, tile_h), interpolation=interp)

    rows = []
    for k, v in enumerate(group.views):
        mask = fov_mask(v.height, v.fov_deg)
        masked = (v.rgb * mask[..., None]).astype(np.uint8)
        tiles = [_label(fit(v.rgb), f"{group.group_id} view {k}"),
                 _label(fit(colorize_depth(v.depth, lo, hi), nearest=True), "range (shared log scale)"),
                 _label(fit(masked), f"FOV mask {v.fov_deg:.0f} deg")]
        rows.append(np.concatenate(tiles, axis=1))
    return rows


def contact_sheet(reader: DatasetReader, out_png: str | os.PathLike, groups: list[int] | None = None,
                  max_groups: int = 4, tile_height: int = 160) -> Path:
    """Write a contact sheet PNG of ``groups`` (indices; default: ``max_groups`` evenly spaced). Every
    depth tile uses one log colour scale (:func:`shared_depth_scale`), drawn as a colour bar in metres
    at the top."""
    from omnibench.data.codecs import PNG_LEVEL_LOOSE, encode_png
    from omnibench.viz import colour_bar

    n = len(reader)
    if n == 0:
        raise InputError(f"{reader.root}: no groups to show")
    if groups is None:
        groups = sorted(set(np.linspace(0, n - 1, min(max_groups, n)).round().astype(int).tolist()))
    shown = [reader[int(i)] for i in groups]
    lo, hi = shared_depth_scale(shown)
    rows = []
    for g in shown:
        rows += _tiles(g, tile_height, lo, hi)
        rows.append(np.full((4, rows[-1].shape[1], 3), 40, np.uint8))
    width = max(r.shape[1] for r in rows)
    bar = colour_bar(width, lo, hi, log=True, label="range (m, log)")
    rows = [bar, *rows[:-1]]
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows]
    sheet = np.concatenate(rows, axis=0)
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out, encode_png(sheet, PNG_LEVEL_LOOSE))
    return out


def encode_mask_png(mask: np.ndarray) -> bytes:
    """A bool / uint8 mask [H, W] as a single-channel 8-bit PNG (255 = inside, 0 = outside)."""
    import cv2

    m = np.asarray(mask)
    if m.ndim != 2:
        raise InputError(f"a mask PNG needs an [H, W] array, got shape {m.shape}")
    img = np.where(m.astype(bool), 255, 0).astype(np.uint8)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise InputError(f"OpenCV failed to encode a {m.shape} mask as PNG")
    return buf.tobytes()


def _safe(gid: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", gid)


_NATIVE_NOTE = ("view<k>_native_rgb.png / _native_depth.exr (range in metres along each pixel's ray, 0 = invalid; "
                "EXR channel Z) / _native_depth_vis.png (the same scale as depth_vis) / _native_valid_mask.png: "
                "the camera's own image in its own model and resolution; view<k>_native_camera.json: that model "
                "in Kalibr camchain keys (pixels in the OpenCV convention)")


def _dump_native(d: Path, k: int, native, row: dict, lo: float, hi: float) -> None:
    """View ``k``'s native files in ``d``: colour, the depth cell as stored, its visualisation on the
    dump's log scale [lo, hi] m, the valid mask, and the ``native_camera`` cell (pretty-printed)."""
    from omnibench.data.codecs import PNG_LEVEL_LOOSE, encode_png

    atomic_write_bytes(d / f"view{k}_native_rgb.png", encode_png(native.rgb, PNG_LEVEL_LOOSE))
    atomic_write_bytes(d / f"view{k}_native_depth.exr", row["native_depth"][k])
    atomic_write_bytes(d / f"view{k}_native_depth_vis.png",
                       encode_png(colorize_depth(native.depth, lo, hi), PNG_LEVEL_LOOSE))
    atomic_write_bytes(d / f"view{k}_native_valid_mask.png", encode_mask_png(native.valid))
    atomic_write_text(d / f"view{k}_native_camera.json",
                      json.dumps(json.loads(row["native_camera"][k]), indent=1, sort_keys=True) + "\n")


def dump_groups(reader: DatasetReader, out_dir: str | os.PathLike, group_ids: list[str] | None = None,
                max_groups: int = 4) -> list[Path]:
    """Write loose files for ``group_ids`` (default: the first ``max_groups``) under ``out_dir``,
    plus ``contact_sheet.png``. Returns the group folders. Poses: ``T_world_cam`` / ``T_ref_cam``
    4x4 (OpenCV camera -> world Z-up / -> view 0's camera frame), metres."""
    from omnibench.data.codecs import PNG_LEVEL_LOOSE, encode_png

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    indices = [reader.index_of(g) for g in group_ids] if group_ids else list(range(min(max_groups, len(reader))))
    folders = []
    lo, hi = shared_depth_scale([reader[i] for i in indices])
    for i in indices:
        row = reader.row(i)
        g = reader[i]
        d = out / _safe(g.group_id)
        d.mkdir(parents=True, exist_ok=True)
        for k, v in enumerate(g.views):
            atomic_write_bytes(d / f"view{k}_rgb.png", encode_png(v.rgb, PNG_LEVEL_LOOSE))
            atomic_write_bytes(d / f"view{k}_depth.exr", row["depth"][k])
            atomic_write_bytes(d / f"view{k}_depth_vis.png", encode_png(colorize_depth(v.depth, lo, hi), PNG_LEVEL_LOOSE))
            atomic_write_bytes(d / f"view{k}_fov_mask.png", encode_mask_png(fov_mask(v.height, v.fov_deg)))
            atomic_write_bytes(d / f"view{k}_valid_mask.png", encode_mask_png(v.valid))
            if v.native is not None:
                _dump_native(d, k, v.native, row, lo, hi)
        meta = {"group_id": g.group_id, "dataset": g.dataset, "scene_id": g.scene_id, "split": g.split,
                "height": g.height, "width": g.width, "num_views": g.num_views, "fov_deg": g.fov_deg,
                "T_world_cam": g.T_world_cam.tolist(), "T_ref_cam": g.T_ref_cam.tolist(), "rig": g.rig,
                "seed": g.seed, "renderer": g.renderer,
                "depth": "range in metres along each ERP ray, 0 = invalid; EXR channel Z",
                "depth_vis": {"scale": "log", "range_m": [lo, hi], "shared_by": "every view of this dump"},
                "masks": "view<k>_fov_mask.png: camera FOV, view<k>_valid_mask.png: GT valid; 8-bit grey, 255 = in",
                "frames": "OpenCV camera (+x right, +y down, +z forward), world Z-up, T_a_b maps b -> a",
                **({"native": _NATIVE_NOTE} if any(v.native is not None for v in g.views) else {})}
        atomic_write_text(d / "group.json", json.dumps(meta, indent=1) + "\n")
        folders.append(d)
    contact_sheet(reader, out / "contact_sheet.png", groups=indices[:max(max_groups, 1)])
    return folders
