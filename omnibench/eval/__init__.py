"""omnibench.eval: metrics, protocol, harness, leaderboards, tables and figures.

The names below are imported from their submodules when first asked for, so ``import omnibench.eval``
stays light (no torch); every name is defined in this package.

* :func:`compute_metrics` (``metrics``) — AbsRel, RMSE, Log10, δ1-3, coverage, n_pixels (numpy/torch);
* :class:`EvalConfig` (``protocol``) — every protocol choice, recorded with the results;
* :func:`evaluate` (``harness``) — the evaluation loop (resumable per_group.csv, ``per_group``);
  :func:`run_eval` (``runner``) — a whole run: methods, paths, dataset, leaderboard rows;
* ``leaderboard``, ``tables``, ``figures``.

Inference on a real rig and the demo combine stages above this package: :mod:`omnibench.workflows`.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "compute_metrics": "omnibench.eval.metrics", "MetricConfig": "omnibench.eval.metrics",
    "EvalConfig": "omnibench.eval.protocol",
    "evaluate": "omnibench.eval.harness", "run_eval": "omnibench.eval.runner", "EvalResult": "omnibench.eval.harness",
    "append_rows": "omnibench.eval.leaderboard", "read_leaderboard": "omnibench.eval.leaderboard",
    "write_tables": "omnibench.eval.tables",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'omnibench.eval' has no attribute {name!r}")
    return getattr(importlib.import_module(mod), name)
