"""Method ``constant``: every pixel inside each camera's FOV at one range (``--option range=M``, default 2 m).

The simplest depth predictor there is, and the bar a learned method has to clear: its AbsRel is
E[|c - D| / D] over the scored pixels.
"""

from __future__ import annotations

import numpy as np

from omnibench.errors import InputError
from omnibench.methods import GroupInput, Method, MethodOutput, register_method


class ConstantRange(Method):
    name = "constant"

    def __init__(self, range_m: float):
        self.range_m = range_m

    def predict(self, group: GroupInput) -> MethodOutput:
        depth = np.where(group.fov_mask, np.float32(self.range_m), np.float32(0.0))
        return MethodOutput(depth=depth.astype(np.float32))

    def describe(self) -> dict:
        return {"variant": f"{self.range_m:g} m", "checkpoint_sha256": "", "notes": "constant range inside the FOV"}


@register_method("constant", help="one range everywhere inside each FOV (--option range=M, default 2)",
                 label="Constant", protocol_size=(4, 320, 640))
def build_constant(range=2.0, **_options) -> Method:
    try:
        value = float(range)
    except (TypeError, ValueError):
        raise InputError(f"constant: --option range={range!r} is not a number of metres") from None
    if not value > 0:
        raise InputError(f"constant: --option range must be > 0 m, got {value}")
    return ConstantRange(value)
