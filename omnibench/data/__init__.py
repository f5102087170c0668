"""omnibench.data: the dataset format (docs/design.md §4) — codecs, schema, manifest, writer, reader,
torch Dataset, verify and inspect. Rendering a dataset is :mod:`omnibench.generate`.

The names below are imported from their submodules when first asked for, so ``import omnibench.data``
stays light (no torch, no pyarrow) for code that needs one submodule; every name is defined in this package.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "encode_png": "omnibench.data.codecs", "decode_png": "omnibench.data.codecs",
    "encode_exr": "omnibench.data.codecs", "decode_exr": "omnibench.data.codecs",
    "open_dataset": "omnibench.data.reader", "DatasetReader": "omnibench.data.reader",
    "OmniDataset": "omnibench.data.torch_dataset", "group_to_tensors": "omnibench.data.torch_dataset",
    "to_device": "omnibench.data.torch_dataset", "collate_groups": "omnibench.data.torch_dataset",
    "verify_dataset": "omnibench.data.verify", "summarize_dataset": "omnibench.data.inspect",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'omnibench.data' has no attribute {name!r}")
    return getattr(importlib.import_module(mod), name)
