"""Vertex / face colour conversion shared by the mesh readers (OBJ, glTF, PLY)."""

from __future__ import annotations

import numpy as np


def colors_to_u8(c: np.ndarray) -> np.ndarray:
    """Colours as uint8 [N, 3]: float input in [0, 1] is scaled by 255; alpha is dropped."""
    c = np.asarray(c)
    if c.ndim != 2 or c.shape[1] < 3:
        raise ValueError(f"colours must be [N, 3+], got {c.shape}")
    c = c[:, :3]
    if c.dtype == np.uint16:   # glTF COLOR_0 as normalized unsigned short
        return np.clip(np.rint(c.astype(np.float64) / 257.0), 0, 255).astype(np.uint8)
    if np.issubdtype(c.dtype, np.floating):
        scale = 255.0 if float(np.nanmax(c, initial=0.0)) <= 1.0 else 1.0
        return np.clip(np.rint(c * scale), 0, 255).astype(np.uint8)
    return np.clip(c, 0, 255).astype(np.uint8)
