"""Depth metrics on the ERP grid (docs/design.md §7, paper §IV-B) — numpy and torch, one implementation.

All depths are **range** in metres (docs/design.md §3) on ERP grids ``[..., H, W]`` (W = 2H when area
weighting is used; the row weights come from :func:`omnibench.geometry.erp.row_weights`).

Masks (the paper's intersection mask ``M = M_gt ∧ M_meth``):

* GT-valid = finite ∧ GT > 0, and, only when set, GT ≥ ``min_depth`` and GT ≤ ``max_depth``
  (the range cap *excludes* pixels; GT is never clamped);
* method-available = finite ∧ prediction > 0 (0 = not predicted; NaN or negative values count as
  not predicted — readers of user files warn about them, see ``omnibench.methods.predictions``);
* an optional ``mask`` restricts the evaluation domain (crops, FOV, a common mask across methods):
  pixels outside it are neither GT-valid nor scored.

Then, with w the per-pixel weight (1, or cos φ when ``area_weighting``, times ``weights`` if given)
and E_M the weighted mean over M normalised by Σ_M w:

* AbsRel = E_M[|D̂ − D| / (D + ε)], RMSE = sqrt(E_M[(D̂ − D)²]) (metres), Log10 = E_M[|log10 D̂ − log10 D|],
* δ_k = E_M[max(D̂/D, D/D̂) < 1.25^k] for k = 1, 2, 3,
* coverage = Σ_M w / Σ_{GT-valid} w (the share of GT-valid pixels — or area, when weighted — that the
  method predicts), n_pixels = |M| (an unweighted count).

Prediction clamping (``clamp=(lo, hi)``) applies to predicted pixels only, before scoring; pixels with
no prediction stay unpredicted. Defaults (docs/design.md §7): ε = 1e-6, no cap, no minimum, no clamping, no
weighting. An empty M gives NaN metrics (never 0) with ``n_pixels = 0``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

METRIC_KEYS = ("abs_rel", "rmse", "log10", "delta1", "delta2", "delta3", "coverage", "n_pixels")
#: Metrics where lower is better (the rest: higher is better); coverage and n_pixels are not ranked.
LOWER_IS_BETTER = {"abs_rel": True, "rmse": True, "log10": True, "delta1": False, "delta2": False,
                   "delta3": False}


@dataclass(frozen=True)
class MetricConfig:
    """Every choice that changes a metric value; recorded with each result (``to_dict``).

    eps: ε in AbsRel's denominator. min_depth / max_depth: GT validity range in metres (None = off).
    clamp_min / clamp_max: prediction clamp in metres (None = off). area_weighting: cos φ row weights.
    """

    eps: float = 1e-6
    min_depth: float | None = None
    max_depth: float | None = None
    clamp_min: float | None = None
    clamp_max: float | None = None
    area_weighting: bool = False

    def __post_init__(self):
        for name in ("min_depth", "max_depth", "clamp_min", "clamp_max"):
            v = getattr(self, name)
            if v is not None and not (v > 0 and math.isfinite(v)):
                raise ValueError(f"MetricConfig.{name} must be a positive finite number or None, got {v!r}")
        if self.min_depth is not None and self.max_depth is not None and self.min_depth >= self.max_depth:
            raise ValueError(f"MetricConfig: min_depth {self.min_depth} must be below max_depth {self.max_depth}")
        if self.clamp_min is not None and self.clamp_max is not None and self.clamp_min > self.clamp_max:
            raise ValueError(f"MetricConfig: clamp_min {self.clamp_min} exceeds clamp_max {self.clamp_max}")
        if not self.eps >= 0:
            raise ValueError(f"MetricConfig.eps must be >= 0, got {self.eps!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _is_torch(a) -> bool:
    return type(a).__module__.startswith("torch")


class _Ops:
    """The handful of array operations the metrics need, for numpy or torch."""

    def __init__(self, like):
        self.torch = _is_torch(like)
        if self.torch:
            import torch

            self.t = torch

    def asarray(self, a, ref=None):
        if self.torch:
            t = self.t
            if not isinstance(a, t.Tensor):
                a = t.as_tensor(np.asarray(a))
            return a.to(device=ref.device) if ref is not None else a
        return np.asarray(a)

    def f64(self, a):
        return a.to(self.t.float64) if self.torch else a.astype(np.float64, copy=False)

    def isfinite(self, a):
        return self.t.isfinite(a) if self.torch else np.isfinite(a)

    def where(self, c, a, b):
        return self.t.where(c, a, b) if self.torch else np.where(c, a, b)

    def clip(self, a, lo, hi):
        if self.torch:
            return self.t.clamp(a, min=lo, max=hi)
        return np.clip(a, lo, hi)

    def log10(self, a):
        return self.t.log10(a) if self.torch else np.log10(a)

    def maximum(self, a, b):
        return self.t.maximum(a, b) if self.torch else np.maximum(a, b)

    def sum(self, a, dims):
        if self.torch:
            return a.sum(dim=dims) if dims else a.sum()
        return a.sum(axis=dims)

    def sqrt(self, a):
        return self.t.sqrt(a) if self.torch else np.sqrt(a)


def _row_weight_array(ops: _Ops, height: int, width: int, ref):
    from omnibench.geometry.erp import row_weights

    if width != 2 * height:
        raise ValueError(f"area weighting needs an ERP grid (W = 2H); got H={height}, W={width}")
    w = row_weights(height)[:, None] * np.ones((1, width))
    return ops.f64(ops.asarray(w, ref))


def compute_metrics(pred, gt, mask=None, weights=None, *, config: MetricConfig | None = None,
                    per_item: bool = False, **overrides) -> dict[str, Any]:
    """Depth metrics of ``pred`` against ``gt`` (both range in metres, same shape ``[..., H, W]``).

    ``mask``: optional bool domain restriction (broadcastable). ``weights``: optional non-negative
    per-pixel weights (broadcastable), multiplied with the cos φ row weights when area weighting is on.
    ``config`` or keyword overrides (``eps``, ``min_depth``, ``max_depth``, ``clamp_min``, ``clamp_max``,
    ``area_weighting``) set the protocol; see the module docstring for the exact definitions.

    Returns a dict with :data:`METRIC_KEYS`: Python floats (``n_pixels`` an int) pooled over every pixel
    given, or, with ``per_item=True``, arrays (numpy or torch, like the input) over the leading dims,
    each item reduced over its last two dims (H, W) — e.g. per view or per batch sample.
    Torch inputs are computed in torch on their device (float64), so training validation reuses this.
    """
    cfg = config or MetricConfig()
    if overrides:
        cfg = MetricConfig(**{**cfg.to_dict(), **overrides})
    ops = _Ops(gt if _is_torch(gt) else pred)
    gt = ops.asarray(gt)
    pred = ops.asarray(pred, gt if ops.torch else None)
    if tuple(pred.shape) != tuple(gt.shape):
        raise ValueError(f"prediction shape {tuple(pred.shape)} differs from ground truth shape {tuple(gt.shape)}")
    if gt.ndim < 2:
        raise ValueError(f"depth maps must be [..., H, W], got shape {tuple(gt.shape)}")
    g = ops.f64(gt)
    p = ops.f64(pred)

    gt_valid = ops.isfinite(g) & (g > 0)
    if cfg.min_depth is not None:
        gt_valid = gt_valid & (g >= cfg.min_depth)
    if cfg.max_depth is not None:
        gt_valid = gt_valid & (g <= cfg.max_depth)
    if mask is not None:
        m = ops.asarray(mask, g if ops.torch else None)
        gt_valid = gt_valid & (m.bool() if ops.torch else m.astype(bool))
    pred_avail = ops.isfinite(p) & (p > 0)
    M = gt_valid & pred_avail

    # scored values: replace out-of-mask pixels by 1 so no NaN/inf/log(0) leaks into the sums
    one = ops.asarray(1.0, g) if ops.torch else 1.0
    gs = ops.where(M, g, one)
    ps = ops.where(M, p, one)
    if cfg.clamp_min is not None or cfg.clamp_max is not None:
        ps = ops.where(M, ops.clip(ps, cfg.clamp_min, cfg.clamp_max), ps)

    w = ops.where(M, one, 0.0 * one) if ops.torch else M.astype(np.float64)
    w_all = ops.f64(gt_valid) if ops.torch else gt_valid.astype(np.float64)
    extra = None
    if cfg.area_weighting:
        extra = _row_weight_array(ops, int(g.shape[-2]), int(g.shape[-1]), g)
    if weights is not None:
        wu = ops.f64(ops.asarray(weights, g if ops.torch else None))
        if bool((wu < 0).any()):
            raise ValueError("metric weights must be non-negative")
        extra = wu if extra is None else extra * wu
    if extra is not None:
        w = w * extra
        w_all = w_all * extra

    dims = tuple(range(g.ndim - 2, g.ndim)) if per_item else tuple(range(g.ndim))
    diff = ps - gs
    abs_diff = diff.abs() if ops.torch else np.abs(diff)
    ratio = ops.maximum(ps / gs, gs / ps)
    log_diff = ops.log10(ps) - ops.log10(gs)
    terms = {
        "abs_rel": abs_diff / (gs + cfg.eps),
        "sq": diff * diff,
        "log10": log_diff.abs() if ops.torch else np.abs(log_diff),
        "delta1": ops.f64(ratio < 1.25) if ops.torch else (ratio < 1.25).astype(np.float64),
        "delta2": ops.f64(ratio < 1.25 ** 2) if ops.torch else (ratio < 1.25 ** 2).astype(np.float64),
        "delta3": ops.f64(ratio < 1.25 ** 3) if ops.torch else (ratio < 1.25 ** 3).astype(np.float64),
    }
    wsum = ops.sum(w, dims)
    wall = ops.sum(w_all, dims)
    n = ops.sum(ops.f64(M) if ops.torch else M.astype(np.float64), dims)
    nan = float("nan")

    def wmean(t):
        s = ops.sum(w * t, dims)
        return ops.where(wsum > 0, s / ops.where(wsum > 0, wsum, one), nan * one if ops.torch else nan)

    out = {k: wmean(v) for k, v in terms.items() if k != "sq"}
    out["rmse"] = ops.sqrt(wmean(terms["sq"]))
    out["coverage"] = ops.where(wall > 0, wsum / ops.where(wall > 0, wall, one), nan * one if ops.torch else nan)
    out["n_pixels"] = n.long() if ops.torch else n.astype(np.int64)
    result = {k: out[k] for k in METRIC_KEYS}
    if per_item:
        return result
    return {k: (int(v) if k == "n_pixels" else float(v)) for k, v in result.items()}


def mean_metrics(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Unweighted mean of metric dicts, skipping NaN (items with no scored pixel); ``n_pixels`` summed.

    This is the averaging step of the protocol (views of a group, groups of a scene, scenes of a split);
    each item counts once whatever its pixel count, as in the paper's per-scene mean.
    """
    out: dict[str, float] = {}
    for k in METRIC_KEYS:
        vals = np.array([float(r[k]) for r in rows], dtype=np.float64) if rows else np.zeros(0)
        if k == "n_pixels":
            out[k] = int(vals.sum()) if len(vals) else 0
        else:
            finite = vals[np.isfinite(vals)]
            out[k] = float(finite.mean()) if len(finite) else float("nan")
    return out
