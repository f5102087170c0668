"""Decoded content of a dataset, and the comparison the pinned-content tests use.

What a render decides (which groups exist, their scenes, the rig's FOVs and poses) must match a
reference exactly: a different decision moves a camera by millimetres or more, so poses are
compared at 1e-9 (metres / rotation entries), far below any decision and far above float64
rounding. Pixels are measurements that CPU-specific code may round differently
(docs/design.md §4 "What is identical on every CPU"), so they are compared within the
tolerances of :class:`PixelTolerance`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from omnibench.data.reader import open_dataset

POSE_ATOL = 1e-9


@dataclass(frozen=True)
class PixelTolerance:
    """rgb: at most ``rgb_bad_share`` of the colour values may differ by more than ``rgb_levels``
    (0-255 levels), and the mean absolute difference is at most ``rgb_mean_levels``. depth: at most
    ``depth_bad_share`` of the pixels may differ in validity or by more than ``depth_rtol``
    relative (two steps of the half-float depth cells)."""

    rgb_levels: int = 2
    rgb_bad_share: float = 0.005
    rgb_mean_levels: float = 0.25
    depth_rtol: float = 2e-3
    depth_bad_share: float = 0.005


def decoded_content(path: str | Path) -> dict[str, np.ndarray]:
    """Group ids, scene ids, FOVs (degrees), poses T_world_cam [G, S, 4, 4] (world Z-up, metres),
    rgb [G, S, H, W, 3] uint8 and range depth [G, S, H, W] float32 (metres, 0 = invalid), groups
    sorted by id."""
    groups = sorted(open_dataset(path), key=lambda g: g.group_id)
    return {
        "group_id": np.array([g.group_id for g in groups]),
        "scene_id": np.array([g.scene_id for g in groups]),
        "fov_deg": np.stack([np.asarray(g.fov_deg, np.float64) for g in groups]),
        "T_world_cam": np.stack([np.asarray(g.T_world_cam, np.float64) for g in groups]),
        "rgb": np.stack([np.stack([np.asarray(v.rgb, np.uint8) for v in g.views]) for g in groups]),
        "depth": np.stack([np.stack([np.asarray(v.depth, np.float32) for v in g.views]) for g in groups]),
    }


def compare_content(ref: dict, got: dict, tol: PixelTolerance = PixelTolerance()) -> dict[str, list[str]]:
    """``{"decisions": [...], "rgb": [...], "depth": [...]}``: what differs beyond the rules above
    (empty lists when ``got`` matches ``ref``)."""
    out: dict[str, list[str]] = {"decisions": [], "rgb": [], "depth": []}
    for key in ("group_id", "scene_id"):
        if not np.array_equal(ref[key], got[key]):
            out["decisions"].append(f"{key}: {ref[key].tolist()} != {got[key].tolist()}")
    if out["decisions"]:
        return out
    if not np.array_equal(ref["fov_deg"], got["fov_deg"]):
        out["decisions"].append(f"fov_deg differ: max {np.abs(ref['fov_deg'] - got['fov_deg']).max():.3g} deg")
    dT = np.abs(ref["T_world_cam"] - got["T_world_cam"])
    if not dT.max() <= POSE_ATOL:
        g = sorted({int(i) for i in np.nonzero(dT.reshape(len(dT), -1).max(axis=1) > POSE_ATOL)[0]})
        out["decisions"].append(f"poses differ by up to {dT.max():.3g} in groups {[str(ref['group_id'][i]) for i in g]}")
    if ref["rgb"].shape != got["rgb"].shape:
        out["rgb"].append(f"shape {ref['rgb'].shape} != {got['rgb'].shape}")
        return out
    d = np.abs(ref["rgb"].astype(np.int16) - got["rgb"].astype(np.int16))
    bad = float((d > tol.rgb_levels).mean())
    if bad > tol.rgb_bad_share or d.mean() > tol.rgb_mean_levels:
        out["rgb"].append(f"{bad:.2%} of colour values off by > {tol.rgb_levels} levels (allowed "
                          f"{tol.rgb_bad_share:.2%}), mean difference {d.mean():.3f} levels (allowed {tol.rgb_mean_levels})")
    a, b = ref["depth"], got["depth"]
    va, vb = a > 0, b > 0
    rel = np.abs(a - b) / np.maximum(np.maximum(a, b), 1e-12)
    off = (va != vb) | ((va & vb) & (rel > tol.depth_rtol))
    share = float(off.mean())
    if share > tol.depth_bad_share:
        out["depth"].append(f"{share:.2%} of depth pixels differ in validity or by > {tol.depth_rtol:.1%} "
                            f"(allowed {tol.depth_bad_share:.2%})")
    return out


def pixel_agreement(ref: dict, got: dict) -> dict[str, float]:
    """How closely two renders' pixels agree (for reports): share of colour values and depth pixels
    that are bit-identical, and the largest differences."""
    d = np.abs(ref["rgb"].astype(np.int16) - got["rgb"].astype(np.int16))
    a, b = ref["depth"], got["depth"]
    both = (a > 0) & (b > 0)
    rel = np.abs(a - b)[both] / a[both] if both.any() else np.zeros(1)
    return {"rgb_identical": float((d == 0).mean()), "rgb_max_levels": int(d.max()),
            "depth_identical": float((a == b).mean()), "depth_max_rel": float(rel.max()),
            "validity_agree": float(((a > 0) == (b > 0)).mean())}
