"""The evaluation protocol (docs/design.md §7): every choice in one record, masks, frames, alignment, averaging.

Frames: in ``fused`` mode a method's predictions are carried into **view 0's camera frame** (OpenCV,
metres) and scored on view 0's ERP grid against view 0's whole-sphere range GT; in ``per-view`` mode
each view's prediction is scored in its own camera frame against its own GT. Depth is range (docs/design.md §3).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from typing import Any, Iterable

import numpy as np

from omnibench.errors import InputError
from omnibench.eval.metrics import MetricConfig, mean_metrics, metric_keys
from omnibench.methods.base import GroupInput, NativeInput

MODES = ("fused", "per-view")
MASK_POLICIES = ("per-method", "common")
ALIGNMENTS = ("none", "median")
AVERAGING = ("scene", "group")
FUSIONS = ("mean", "nearest", "weighted", "none")
#: splatting rules of ERP fusion (``omnibench.geometry.splat.SPLAT_RULES``)
SPLATS = ("footprint", "paper")


@dataclass(frozen=True)
class EvalConfig:
    """Every protocol choice of an evaluation run; all of it is recorded with the results.

    mode: ``fused`` (paper tables) or ``per-view``. fusion: how per-view predictions become view 0's
    fused depth (``none`` = no fusion: each view's own prediction is scored in its own frame — the
    paper's "No-fusion (per-frame)" row — so it implies per-view scoring). mask: ``per-method`` or
    ``common`` (one mask across the compared methods per group). align: ``none`` (metric) or
    ``median`` (per-item median scale, for scale-free methods). average: ``scene`` (mean over each
    scene's groups, then over scenes) or ``group``. split: only groups of this split (None = all).
    limit: at most this many groups (after the split filter; None = all). metrics: the metric settings.
    splat: the splatting rule of the ERP fusion omnibench applies (``footprint`` or the paper's
    ``paper``; docs/design.md §6); methods that fuse themselves ignore it. splat_ranges: the ``paper``
    rule's three distance thresholds (metres at 320 ERP rows: k = 7 / 5 / 3 nearer than each, else 1;
    None = :data:`omnibench.geometry.splat.PAPER_RANGES_M`); only with ``splat="paper"``.
    """

    mode: str = "fused"
    fusion: str = "mean"
    mask: str = "per-method"
    align: str = "none"
    average: str = "scene"
    split: str | None = None
    limit: int | None = None
    metrics: MetricConfig = field(default_factory=MetricConfig)
    splat: str = "footprint"
    splat_ranges: tuple[float, float, float] | None = None

    def __post_init__(self):
        for name, allowed in (("mode", MODES), ("fusion", FUSIONS), ("mask", MASK_POLICIES), ("splat", SPLATS),
                              ("align", ALIGNMENTS), ("average", AVERAGING)):
            if getattr(self, name) not in allowed:
                raise InputError(f"evaluation setting {name}={getattr(self, name)!r} is not one of {', '.join(allowed)}")
        if self.limit is not None and self.limit <= 0:
            raise InputError(f"evaluation setting limit must be positive, got {self.limit}")
        if self.splat_ranges is not None:
            if self.splat != "paper":
                raise InputError("evaluation setting splat_ranges applies to the paper splatting rule only "
                                 f"(--splat paper), not --splat {self.splat}")
            r = tuple(float(x) for x in self.splat_ranges)
            if len(r) != 3 or not (0 < r[0] < r[1] < r[2]) or not all(map(np.isfinite, r)):
                raise InputError("evaluation setting splat_ranges must be three increasing positive distances "
                                 f"in metres (k = 7, 5, 3 nearer than each), got {self.splat_ranges!r}")
            object.__setattr__(self, "splat_ranges", r)

    @property
    def paper_ranges_m(self) -> tuple[float, float, float]:
        """The thresholds the ``paper`` splatting rule uses: :attr:`splat_ranges` or the default."""
        from omnibench.geometry.splat import PAPER_RANGES_M

        return self.splat_ranges if self.splat_ranges is not None else tuple(PAPER_RANGES_M)

    @property
    def scoring(self) -> str:
        """The scoring actually done: ``fused`` or ``per-view`` (``fusion=none`` scores per view)."""
        return "per-view" if (self.mode == "per-view" or self.fusion == "none") else "fused"

    @property
    def fusion_used(self) -> str:
        return "none" if self.scoring == "per-view" else self.fusion

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["metrics"] = self.metrics.to_dict()
        d["scoring"] = self.scoring
        if self.splat_ranges is not None:
            d["splat_ranges"] = list(self.splat_ranges)  # as JSON reads it back, so records compare equal
        return d

    def scoring_key(self) -> str:
        """Hash of the settings that change per-group rows (not split/limit/average: those only select
        or aggregate rows), so a resumed run can check it continues the same protocol."""
        d = self.to_dict()
        for k in ("split", "limit", "average"):
            d.pop(k)
        if d.get("splat") == "footprint":
            d.pop("splat")  # the default rule keeps the key of results that do not record a rule
        if d.get("splat_ranges") is None:
            d.pop("splat_ranges")  # so do the default thresholds
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


#: The ``omnibench eval`` flag of each setting in :meth:`EvalConfig.scoring_key` (``metrics.*`` flattened).
SETTING_FLAGS = {"mode": "--mode", "fusion": "--fusion", "mask": "--mask", "align": "--align", "splat": "--splat",
                 "splat_ranges": "--splat-ranges", "metrics.eps": "--eps", "metrics.min_depth": "--min-range", "metrics.max_depth": "--max-range",
                 "metrics.clamp_min": "--clamp LO", "metrics.clamp_max": "--clamp HI",
                 "metrics.area_weighting": "--area-weighting"}


def _keyed_settings(config: dict) -> dict[str, Any]:
    """The settings of a recorded ``EvalConfig.to_dict()`` that enter the scoring key, ``metrics.*``
    flattened; a record without ``splat`` used the default rule, one without ``splat_ranges`` its default
    thresholds."""
    flat: dict[str, Any] = {"splat": "footprint", "splat_ranges": None}
    for k, v in config.items():
        if k in ("split", "limit", "average", "scoring"):
            continue  # scoring follows from mode and fusion
        if k == "metrics" and isinstance(v, dict):
            flat.update({f"metrics.{mk}": mv for mk, mv in v.items()})
        else:
            flat[k] = v
    return flat


def protocol_differences(recorded: dict, requested: dict) -> list[str]:
    """What differs between two ``EvalConfig.to_dict()`` records, one phrase per setting:
    ``"--mask: common on disk, per-method requested"`` (the flag, the recorded value, the requested one)."""
    old, new = _keyed_settings(recorded), _keyed_settings(requested)

    def show(v) -> str:
        return "unset" if v is None else str(v)

    out = []
    for key in sorted(set(old) | set(new), key=lambda k: (k not in SETTING_FLAGS, k)):
        if old.get(key) != new.get(key):
            out.append(f"{SETTING_FLAGS.get(key, key)}: {show(old.get(key))} on disk, {show(new.get(key))} requested")
    return out


# --------------------------------------------------------------------------- inputs and ground truth

def group_fov_masks(group) -> np.ndarray:
    """[S, H, W] bool FOV masks of a :class:`omnibench.records.Group` (from each view's ``fov_deg``)."""
    from omnibench.geometry.erp import fov_mask

    return np.stack([fov_mask(v.height, float(v.fov_deg), v.width) for v in group.views])


def make_group_input(group, dataset: str | None = None) -> GroupInput:
    """What a method sees of a group: FOV-masked ERP RGB [S,H,W,3] uint8 (0 outside each FOV), the FOV
    masks, ``fov_deg`` and the known rig poses ``T_ref_cam`` [S,4,4] (view 0's camera frame, metres).
    Never the ground truth. ``dataset``: what the methods' messages call the data (default: the
    group's dataset name)."""
    fov = group_fov_masks(group)
    rgb = np.stack([v.rgb for v in group.views]).astype(np.uint8, copy=True)
    rgb[~fov] = 0
    native = None
    if group.views and all(v.native is not None for v in group.views):
        native = [native_input(v.native.rgb, v.native.camera, float(v.fov_deg)) for v in group.views]
    return GroupInput(group_id=group.group_id, scene_id=group.scene_id, rgb=rgb, fov_mask=fov,
                      fov_deg=group.fov_deg, T_ref_cam=group.T_ref_cam, dataset=dataset or group.dataset,
                      native=native)


def native_input(rgb: np.ndarray, camera, fov_deg: float) -> NativeInput:
    """A camera's own image [h, w, 3] uint8 as a method sees it: 0 outside the pixels whose centre
    unprojects through ``camera`` (OpenCV pixel convention, rays in the camera frame) to a ray
    within the FOV cone of full angle ``fov_deg`` degrees about +z. The mask comes from the model
    and the FOV, never from the native depth (which would tell where the scene has surfaces)."""
    from omnibench.render.native import native_rays

    rays = native_rays(camera, fov_deg)   # the renderer's own valid pixels, cached per camera
    ok = np.zeros(rays.height * rays.width, dtype=bool)
    ok[rays.index] = True
    ok = ok.reshape(rays.height, rays.width)
    img = np.asarray(rgb, dtype=np.uint8).copy()
    img[~ok] = 0
    return NativeInput(rgb=img, valid=ok, camera=camera)


def ground_truth(group, scoring: str) -> tuple[list[str], np.ndarray]:
    """(view labels, GT range [K, H, W] float32) for a scoring mode: ``fused`` → (["fused"], view 0's
    whole-sphere GT in view 0's frame); ``per-view`` → (["0", "1", ...], each view's GT in its frame).
    Pixels the GT marks invalid (``valid`` False) are 0."""
    if scoring == "fused":
        v = group.views[0]
        return ["fused"], np.where(v.valid, v.depth, 0).astype(np.float32)[None]
    return ([str(k) for k in range(group.num_views)],
            np.stack([np.where(v.valid, v.depth, 0).astype(np.float32) for v in group.views]))


# --------------------------------------------------------------------------- alignment

def available(pred: np.ndarray) -> np.ndarray:
    """Method-available mask: finite and > 0 (0/NaN/negative = not predicted)."""
    return np.isfinite(pred) & (pred > 0)


def median_align(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Scale ``pred`` by median(gt)/median(pred) over GT-valid ∧ available (∧ ``mask``); returns
    (aligned prediction, scale). The scale is NaN and the prediction unchanged when no pixel overlaps.
    Range in metres in whatever frame both share."""
    m = available(pred) & np.isfinite(gt) & (gt > 0)
    if mask is not None:
        m &= mask
    if not m.any():
        return pred, float("nan")
    s = float(np.median(gt[m]) / np.median(pred[m]))
    return np.where(available(pred), pred * s, pred).astype(np.float32), s


# --------------------------------------------------------------------------- averaging

def averaging_scene(scene_id: str) -> str:
    """The scene a group counts towards under ``average="scene"``: its own scene id, except that the
    2D-3D-S meshes ``s2d3ds_area_5a`` and ``s2d3ds_area_5b`` are one scene, ``s2d3ds_area_5`` (the
    paper's "6 large scenes": area 5 ships as two meshes)."""
    from omnibench.scenes.s2d3ds import paper_area

    prefix = "s2d3ds_"
    if scene_id.startswith(prefix):
        return prefix + paper_area(scene_id[len(prefix):])
    return scene_id


def summarize(rows: Iterable[dict[str, Any]], average: str) -> dict[str, Any]:
    """Aggregate per-group rows of ONE method into the summary metrics.

    Views of a group are averaged first (per-view mode has one row per view), then ``average``:
    ``group`` = mean over groups, ``scene`` = mean over each scene's groups then over scenes, where
    2D-3D-S areas 5a and 5b pool into one scene (:func:`averaging_scene`). NaN metrics
    (no scored pixel) are skipped; ``n_groups`` counts the groups with at least one scored pixel,
    ``n_scenes`` the scenes among them, ``n_pixels`` sums every scored pixel.
    """
    if average not in AVERAGING:
        raise InputError(f"averaging {average!r} is not one of {', '.join(AVERAGING)}")
    by_group: dict[str, list[dict]] = {}
    scene_of: dict[str, str] = {}
    for r in rows:
        by_group.setdefault(r["group_id"], []).append(r)
        scene_of[r["group_id"]] = averaging_scene(str(r["scene_id"]))
    group_means = {g: mean_metrics(rs) for g, rs in by_group.items()}
    scored = {g: m for g, m in group_means.items() if m["n_pixels"] > 0}
    if average == "group":
        summary = mean_metrics(list(scored.values()))
    else:
        by_scene: dict[str, list[dict]] = {}
        for g, m in scored.items():
            by_scene.setdefault(scene_of[g], []).append(m)
        summary = mean_metrics([mean_metrics(ms) for ms in by_scene.values()])
    summary["n_pixels"] = int(sum(m["n_pixels"] for m in group_means.values()))
    summary["n_groups"] = len(scored)
    summary["n_groups_total"] = len(group_means)
    summary["n_scenes"] = len({scene_of[g] for g in scored})
    return {k: summary[k] for k in (*metric_keys(), "n_groups", "n_groups_total", "n_scenes")}
