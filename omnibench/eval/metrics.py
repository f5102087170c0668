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
from typing import Any, Callable

import numpy as np

from omnibench.registry import Entry, Registry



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

    Returns a dict with every registered metric (:func:`metric_keys`): Python floats (``n_pixels`` an int) pooled over every pixel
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
    inputs = MetricInputs(ps, gs, cfg, ops, w, w_all, M, dims)
    specs = metric_specs()
    result = {key: spec.builder(inputs) for key, spec in specs.items()}
    if per_item:
        return result
    return {k: (int(v) if specs[k].integer else float(v)) for k, v in result.items()}


def mean_metrics(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Unweighted mean of metric dicts, skipping NaN (items with no scored pixel); counts (``aggregate="sum"``,
    e.g. ``n_pixels``) summed.

    This is the averaging step of the protocol (views of a group, groups of a scene, scenes of a split);
    each item counts once whatever its pixel count, as in the paper's per-scene mean.
    """
    out: dict[str, float] = {}
    for k, spec in metric_specs().items():
        vals = np.array([float(r[k]) for r in rows], dtype=np.float64) if rows else np.zeros(0)
        if spec.aggregate == "sum":
            out[k] = (int(vals.sum()) if spec.integer else float(vals.sum())) if len(vals) else 0
        else:
            finite = vals[np.isfinite(vals)]
            out[k] = float(finite.mean()) if len(finite) else float("nan")
    return out


# ----------------------------------------------------------------------------------------------
# The metric registry: every metric's definition and metadata, in one place
# ----------------------------------------------------------------------------------------------

class MetricInputs:
    """What a metric builder sees for one ``compute_metrics`` call (numpy or torch, float64).

    pred / gt: scored range values in metres with the shape of the inputs; pixels outside the scored
        mask M are 1 (so no NaN, inf or log 0 leaks into sums), predictions already clamped.
    mask: M (GT-valid ∧ predicted ∧ the domain mask). config: the :class:`MetricConfig`.
    xp: the array namespace (``numpy`` or ``torch``) for ``xp.log10``, ``xp.sqrt``, ``xp.maximum``.
    :meth:`wmean` is the protocol's weighted mean over M (NaN where M is empty); results are per item
    (``per_item=True``) or pooled, as the caller asked.
    """

    def __init__(self, pred, gt, config: MetricConfig, ops: _Ops, weight, valid_weight, mask, dims):
        self.pred, self.gt, self.config, self.mask = pred, gt, config, mask
        self._ops, self._w, self._w_all, self._dims = ops, weight, valid_weight, dims
        self.xp = ops.t if ops.torch else np
        self._one = ops.asarray(1.0, gt) if ops.torch else 1.0
        self._ratio = None

    def _float(self, t):
        if self._ops.torch:
            return self._ops.f64(t)
        return t.astype(np.float64) if t.dtype == bool else t

    def _safe_div(self, num, den):
        ops, one = self._ops, self._one
        nan = (float("nan") * one) if ops.torch else float("nan")
        return ops.where(den > 0, num / ops.where(den > 0, den, one), nan)

    def sum(self, t):
        """Σ over the reduced dims of ``t`` (bool counts as 0/1)."""
        return self._ops.sum(self._float(t), self._dims)

    def wmean(self, t):
        """E_M[t]: Σ_M w·t / Σ_M w (w: 1, or the cos φ area weights, times the caller's weights)."""
        return self._safe_div(self._ops.sum(self._w * self._float(t), self._dims), self.weight_sum)

    @property
    def weight_sum(self):
        """Σ_M w."""
        return self._ops.sum(self._w, self._dims)

    @property
    def valid_weight_sum(self):
        """Σ w over GT-valid pixels (predicted or not)."""
        return self._ops.sum(self._w_all, self._dims)

    @property
    def ratio(self):
        """max(D̂/D, D/D̂), the δ-threshold ratio (computed once per call)."""
        if self._ratio is None:
            self._ratio = self._ops.maximum(self.pred / self.gt, self.gt / self.pred)
        return self._ratio


#: The δ threshold base: δ_k counts pixels with max(D̂/D, D/D̂) < DELTA_BASE**k (the error maps use k = 1).
DELTA_BASE = 1.25

#: Every metric: ``builder(inputs: MetricInputs) -> value``; built-ins are registered below, in
#: column order; installed packages add theirs through the ``omnibench.metrics`` entry-point group.
METRICS: Registry = Registry(
    "metric", "omnibench.metrics", (), sort=False,
    defaults={"label": "", "lower_is_better": None, "fmt": ".3f", "latex": "", "markdown": "",
              "integer": False, "aggregate": "mean", "paper_table": False})


def register_metric(key: str, *, label: str = "", lower_is_better: bool | None = None, fmt: str = ".3f",
                    latex: str = "", markdown: str = "", integer: bool = False, aggregate: str = "mean",
                    paper_table: bool = False, help: str = "") -> Callable:
    """Decorator registering ``builder(inputs: MetricInputs) -> value`` as metric ``key``.

    key: column name in per_group.csv, summaries and the leaderboard. label: the table header
        (default ``key``); latex / markdown: headers in those renderings (default: label with ↓/↑).
    lower_is_better: True / False ranks the metric in tables (bold best); None = not ranked.
    fmt: ``format()`` spec of a value in tables. integer: values are counts (ints in results).
    aggregate: ``mean`` (the protocol's averaging, NaN skipped) or ``sum`` (counts) over views,
        groups and scenes. paper_table: a column of the paper's accuracy tables (``omnibench tables``).
    """
    if aggregate not in ("mean", "sum"):
        raise ValueError(f"metric {key!r}: aggregate must be 'mean' or 'sum', got {aggregate!r}")
    arrow = "" if lower_is_better is None else ("↓" if lower_is_better else "↑")
    label = label or key
    return METRICS.register(key, help=help, label=label, lower_is_better=lower_is_better, fmt=fmt,
                            latex=latex or (label + (r"$\downarrow$" if lower_is_better else r"$\uparrow$"
                                                     if lower_is_better is False else "")),
                            markdown=markdown or label + arrow, integer=integer, aggregate=aggregate,
                            paper_table=paper_table)


def metric_specs() -> dict[str, Entry]:
    """Every registered metric by key, in column order (built-ins first)."""
    return METRICS.entries()


def metric_keys() -> tuple[str, ...]:
    """The metric columns, in order: abs_rel, rmse, log10, delta1-3, coverage, n_pixels, then plugins'."""
    return tuple(metric_specs())


def paper_metrics() -> tuple[Entry, ...]:
    """The metrics of the paper's accuracy tables, in column order."""
    return tuple(e for e in metric_specs().values() if e.paper_table)


def format_metric(key: str, value) -> str:
    """``value`` of metric ``key`` as tables print it (its ``fmt``); '' stays ''."""
    if value in ("", None):
        return ""
    spec = metric_specs().get(key)
    try:
        return format(float(value), spec.fmt) if spec is not None else str(value)
    except (TypeError, ValueError):
        return str(value)


@register_metric("abs_rel", label="AbsRel", lower_is_better=True, paper_table=True)
def _abs_rel(m: MetricInputs):
    """E_M[|D̂ − D| / (D + ε)]."""
    return m.wmean(abs(m.pred - m.gt) / (m.gt + m.config.eps))


@register_metric("rmse", label="RMSE", lower_is_better=True, paper_table=True)
def _rmse(m: MetricInputs):
    """sqrt(E_M[(D̂ − D)²]), metres."""
    d = m.pred - m.gt
    return m.xp.sqrt(m.wmean(d * d))


@register_metric("log10", label="Log10", lower_is_better=True, paper_table=True)
def _log10(m: MetricInputs):
    """E_M[|log10 D̂ − log10 D|]."""
    return m.wmean(abs(m.xp.log10(m.pred) - m.xp.log10(m.gt)))


@register_metric("delta1", label="δ<1.25", latex=r"$\delta < 1.25$ $\uparrow$", lower_is_better=False,
                 paper_table=True)
def _delta1(m: MetricInputs):
    """E_M[max(D̂/D, D/D̂) < 1.25]."""
    return m.wmean(m.ratio < DELTA_BASE)


@register_metric("delta2", label="δ<1.25²", latex=r"$\delta < 1.25^2$ $\uparrow$", lower_is_better=False)
def _delta2(m: MetricInputs):
    """E_M[max(D̂/D, D/D̂) < 1.25²]."""
    return m.wmean(m.ratio < DELTA_BASE ** 2)


@register_metric("delta3", label="δ<1.25³", latex=r"$\delta < 1.25^3$ $\uparrow$", lower_is_better=False)
def _delta3(m: MetricInputs):
    """E_M[max(D̂/D, D/D̂) < 1.25³]."""
    return m.wmean(m.ratio < DELTA_BASE ** 3)


@register_metric("coverage", label="Coverage", latex=r"Coverage$\uparrow$", markdown="Coverage↑")
def _coverage(m: MetricInputs):
    """Σ_M w / Σ_{GT-valid} w: the share of GT-valid pixels (or area) the method predicts; not ranked."""
    return m._safe_div(m.weight_sum, m.valid_weight_sum)


@register_metric("n_pixels", label="Pixels", fmt="d", integer=True, aggregate="sum")
def _n_pixels(m: MetricInputs):
    """|M|, an unweighted count."""
    n = m.sum(m.mask)
    return n.long() if m._ops.torch else n.astype(np.int64)
