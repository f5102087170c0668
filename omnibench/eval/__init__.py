"""omnibench.eval: metrics, protocol, harness, leaderboards, tables, figures, inference and the demo.

Public names are imported lazily so ``import omnibench.eval`` stays light (no torch).

* :func:`compute_metrics` (``metrics``) — AbsRel, RMSE, Log10, δ1-3, coverage, n_pixels (numpy/torch);
* :class:`EvalConfig` (``protocol``) — every protocol choice, recorded with the results;
* :func:`evaluate` / :func:`run_eval` (``harness``) — the evaluation loop (resumable per_group.csv);
* ``leaderboard``, ``tables``, ``figures``, ``inference`` (``infer_rig``), ``demo`` (``run_demo``).
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "compute_metrics": "omnibench.eval.metrics", "MetricConfig": "omnibench.eval.metrics",
    "METRIC_KEYS": "omnibench.eval.metrics",
    "EvalConfig": "omnibench.eval.protocol",
    "evaluate": "omnibench.eval.harness", "run_eval": "omnibench.eval.harness", "EvalResult": "omnibench.eval.harness",
    "PredictionWarning": "omnibench.errors",
    "append_rows": "omnibench.eval.leaderboard", "read_leaderboard": "omnibench.eval.leaderboard",
    "write_tables": "omnibench.eval.tables", "infer_rig": "omnibench.workflows.inference",
    "run_demo": "omnibench.workflows.demo", "DemoConfig": "omnibench.workflows.demo",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'omnibench.eval' has no attribute {name!r}")
    return getattr(importlib.import_module(mod), name)
