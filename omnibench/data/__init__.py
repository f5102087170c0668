"""omnibench.data: the dataset format (docs/design.md §4), its reader and torch Dataset, and the render pipeline.

Public names are imported lazily so ``import omnibench.data`` stays light (no torch, no renderer).
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "encode_png": "omnibench.data.codecs", "decode_png": "omnibench.data.codecs",
    "encode_exr": "omnibench.data.codecs", "decode_exr": "omnibench.data.codecs",
    "open_dataset": "omnibench.data.reader", "DatasetReader": "omnibench.data.reader",
    "OmniDataset": "omnibench.data.torch_dataset", "group_to_tensors": "omnibench.data.torch_dataset",
    "RenderJob": "omnibench.generate.job", "RenderSummary": "omnibench.generate.pipeline",
    "render_dataset": "omnibench.generate.pipeline", "plan_render": "omnibench.generate.plan",
    "group_seed": "omnibench.generate.shard_builder",
    "PRESETS": "omnibench.generate.presets", "get_preset": "omnibench.generate.presets",
    "verify_dataset": "omnibench.data.verify", "summarize_dataset": "omnibench.data.inspect",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'omnibench.data' has no attribute {name!r}")
    return getattr(importlib.import_module(mod), name)
