"""``sgbm``: OpenCV's semi-global block matching on the spherically rectified adjacent pairs.

No weights, CPU only, deterministic: a classical leaderboard row anyone can regenerate. The pair
handling (rectification, disparity -> range, merging into each view's ERP) is
:mod:`omnibench.methods.stereo_common`; this module is only the matcher.

Parameters (chosen for the demo rigs and indoor ranges, see docs/baselines.md):

* ``numDisparities`` is sized per pair from its real baseline: the disparity of a point at
  ``min_range`` (0.3 m) perpendicular to the baseline, atan(B / r) / step, plus a margin, rounded up
  to a multiple of 16 (OpenCV's rule). For the 2D-3D-S ring (B = 20 sqrt 2 mm) at 320 rows that is
  32 at the default 2x oversampling (19.2 px + margin); the search never spends time on disparities no
  indoor point can have. For the demo rigs (random, centres in a 10 cm ball) it follows each pair.
* ``blockSize`` 9 (a sweep on demo-test groups: 3 -> 0.63, 5 -> 0.67, 7 -> 0.70, 9 -> 0.72 delta1), ``P1 = 8 * 3 * 9^2``, ``P2 = 32 * 3 * 9^2`` (OpenCV's recommended smoothness for
  3 channels), ``uniquenessRatio`` 10, speckle filter 100 px / 2 disparity levels,
  ``disp12MaxDiff`` 1, mode ``SGBM_3WAY``.
* The rectified grid is oversampled 2x by default: with small baselines the disparities are a few
  pixels, and a finer angular grid halves the quantisation of SGBM's 1/16-pixel disparity.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from omnibench.errors import InputError
from omnibench.methods.options import OptionType
from omnibench.methods.registry import register_method
from omnibench.methods.stereo_common import STEREO_OPTIONS, StereoConfig, StereoMethod, StereoPairInput


class SGBMMatcher:
    """``cv2.StereoSGBM`` as a stereo matcher: StereoPairInput -> disparity [h, w] (NaN = no match)."""

    def __init__(self, block_size: int = 9, uniqueness: int = 10, speckle_window: int = 100,
                 speckle_range: int = 2, disp12_max_diff: int = 1, margin_px: float = 2.0):
        if block_size < 1 or block_size % 2 == 0:
            raise InputError(f"sgbm: block size must be a positive odd number, got {block_size}")
        self.block_size = int(block_size)
        self.uniqueness = int(uniqueness)
        self.speckle_window = int(speckle_window)
        self.speckle_range = int(speckle_range)
        self.disp12_max_diff = int(disp12_max_diff)
        self.margin_px = float(margin_px)

    def num_disparities(self, max_disparity: float) -> int:
        return int(16 * max(1, math.ceil((max_disparity + self.margin_px) / 16.0)))

    def params(self, max_disparity: float) -> dict[str, Any]:
        bs = self.block_size
        return dict(minDisparity=0, numDisparities=self.num_disparities(max_disparity), blockSize=bs,
                    P1=8 * 3 * bs * bs, P2=32 * 3 * bs * bs, disp12MaxDiff=self.disp12_max_diff,
                    uniquenessRatio=self.uniqueness, speckleWindowSize=self.speckle_window,
                    speckleRange=self.speckle_range)

    def __call__(self, inp: StereoPairInput) -> np.ndarray:
        import cv2

        p = self.params(inp.max_disparity)
        matcher = cv2.StereoSGBM_create(mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY, **p)
        raw = matcher.compute(np.ascontiguousarray(inp.left), np.ascontiguousarray(inp.right))
        disp = raw.astype(np.float32) / 16.0  # fixed point, 4 fractional bits
        disp[raw < 0] = np.nan  # (minDisparity - 1) * 16 marks "no match"
        return disp


def _float(options: dict, key: str, default: float) -> float:
    v = options.get(key)
    return default if v is None else float(v)


@register_method("sgbm", help="OpenCV StereoSGBM on spherically rectified adjacent pairs (CPU, no weights)",
                 label="SGBM", protocol_size=(4, 320, 640),
                 options={**STEREO_OPTIONS,
                          "sgbm_block_size": OptionType("int", "SGBM block size", min=1, max=51,
                                                        check=lambda v: v % 2 == 1, rule="odd"),
                          "alpha_max": OptionType("float", "largest angle from the baseline axis, degrees",
                                                  min=1.0, max=90.0)})
def build_sgbm(**options) -> StereoMethod:
    """Options (all optional): ``sgbm_block_size`` (9), ``rectification`` (spherical|pinhole),
    ``oversample`` (2), ``min_range`` metres (0.3), ``alpha_max`` degrees (80), ``input``
    (resampled|native: pairs from the ERP views or the cameras' own images)."""
    import cv2

    config = StereoConfig(projection=options.get("rectification") or "spherical",
                          oversample=_float(options, "oversample", 2.0),
                          min_range=_float(options, "min_range", 0.3),
                          alpha_max_deg=_float(options, "alpha_max", 80.0),
                          input=options.get("input") or "resampled")
    matcher = SGBMMatcher(block_size=int(options.get("sgbm_block_size") or 9))
    bs = matcher.block_size
    desc = {"variant": f"SGBM-3way bs{bs}", "checkpoint_sha256": "",
            "notes": f"OpenCV {cv2.__version__} StereoSGBM, P1={8 * 3 * bs * bs}, P2={32 * 3 * bs * bs}, "
                     f"numDisparities from each pair's baseline"}
    return StereoMethod(matcher, config, name="sgbm", description=desc)
