"""Metric ``sq_rel``: squared relative error E_M[(D̂ - D)² / D] (Eigen et al.), metres."""

from __future__ import annotations

from omnibench.eval.metrics import MetricInputs, register_metric


@register_metric("sq_rel", label="SqRel", lower_is_better=True)
def sq_rel(m: MetricInputs):
    d = m.pred - m.gt
    return m.wmean(d * d / m.gt)
