"""Method ``constant``: every pixel inside each camera's FOV at one range (``--option range=M``, default 2 m).

The simplest depth predictor there is, and the bar a learned method has to clear: its AbsRel is
E[|c - D| / D] over the scored pixels.
"""

from __future__ import annotations

import numpy as np

from omnibench.methods import GroupInput, Method, MethodOutput, OptionType, register_method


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
                 label="Constant", protocol_size=(4, 320, 640),
                 options={"range": OptionType("float", "the predicted range in metres", check=lambda v: v > 0,
                                              rule="> 0 m")})
def build_constant(range=2.0, **_options) -> Method:
    # the declared options reach the builder checked and typed (a float > 0)
    return ConstantRange(float(range))
