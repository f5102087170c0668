"""Input normalisations that method networks expect, each defined once (docs/design.md §9).

A :class:`Normalization` maps uint8 RGB to the network's input: ``(rgb / 255 - mean) / std`` per
channel. Method registry entries name theirs (``input_norm``), so latency runs and adapters agree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Normalization:
    """``name``: label recorded with timings; ``mean`` / ``std``: per-channel RGB, on the [0, 1] scale."""

    name: str
    mean: tuple[float, float, float]
    std: tuple[float, float, float]

    def apply(self, rgb: np.ndarray) -> np.ndarray:
        """uint8 RGB [..., 3] -> float32 normalised [..., 3]."""
        x = rgb.astype(np.float32) / 255.0
        return (x - np.asarray(self.mean, np.float32)) / np.asarray(self.std, np.float32)


#: torchvision's ImageNet statistics (LightStereo's and OmniStereo's backbones are trained with them).
IMAGENET = Normalization("imagenet", (0.485, 0.456, 0.406), (0.229, 0.224, 0.225))
#: RGB / 255 in [0, 1] (FastViDAR, VGGT).
UNIT = Normalization("unit", (0.0, 0.0, 0.0), (1.0, 1.0, 1.0))

IMAGENET_MEAN = np.array(IMAGENET.mean, dtype=np.float32)
IMAGENET_STD = np.array(IMAGENET.std, dtype=np.float32)
