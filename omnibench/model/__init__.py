"""FastViDAR: AHA network (``build_model``), ERP fusion, ERP-weighted loss, checkpoints."""

from omnibench.model.network import FastViDAR, build_model
from omnibench.model.presets import PRESETS, VARIANTS

__all__ = ["FastViDAR", "build_model", "PRESETS", "VARIANTS"]
