"""FastViDAR size presets and the variants built from one code path (docs/design.md §6).

The paper does not give the width C, the depth L of stage 3, the head count or the MLP ratio
(docs/design.md §6); these presets choose them:

* ``tiny``: C = 16 (1/32 width 128), L = 1 AHA block, 4 heads of 32, MLP ratio 2, one conv block per
  stage. About 0.9 M parameters; trains on a 2-core CPU in minutes at 64 x 128 ERP.
* ``small``: C = 32 (width 256), L = 2, 8 heads of 32, MLP ratio 4, conv blocks (1, 2, 2).
* ``base``: the paper's speed class. C = 64 (width 512 at 1/32), L = 4 AHA blocks, 8 heads of 64,
  MLP ratio 4, conv blocks (2, 2, 3), head width 128. Why: the paper builds on FasterViT (whose
  small models use C = 64..96, 64-dim heads and MLP ratio 4) and times 36 ms for 4 x 640 x 320 on an
  RTX 4090, slower than LightStereo-M (33 ms) but far below VGGT (120 ms) - a FasterViT-0/1-sized
  backbone (tens of millions of parameters, most of them in the 8C stages) is that class.
  Head dim 64 is the SDPA sweet spot on GPUs. The window is 7 x 7 and stage 4 has N4 = 2 layers
  in every preset (the paper's defaults).

Variants (``variant=``): ``aha`` (window + frame + global), ``no-global`` (window + frame, the
paper's ablation A), ``window`` (window only), ``full`` (dense attention over all S·N tokens of the
group at 1/32, VGGT-style, same width and depth).
"""

from __future__ import annotations

import copy

from omnibench.errors import InputError

VARIANTS = ("aha", "no-global", "window", "full")

PRESETS: dict[str, dict] = {
    "tiny": dict(channels=16, depth_blocks=(1, 1, 1), aha_blocks=1, heads=4, mlp_ratio=2.0,
                 refine_layers=2, window=(7, 7), head_features=32, max_views=8),
    "small": dict(channels=32, depth_blocks=(1, 2, 2), aha_blocks=2, heads=8, mlp_ratio=4.0,
                  refine_layers=2, window=(7, 7), head_features=64, max_views=8),
    "base": dict(channels=64, depth_blocks=(2, 2, 3), aha_blocks=4, heads=8, mlp_ratio=4.0,
                 refine_layers=2, window=(7, 7), head_features=128, max_views=8),
}

#: Settings every preset shares (overridable through ``build_model(**overrides)``).
COMMON = dict(fov_channel=True, init_depth=2.0, pos_bias="learned", pos_grid=(10, 20))

#: positional-bias kinds (``pos_bias=``; ``omnibench.model.network`` docstring)
POS_BIASES = ("learned", "conv")


def resolve_config(preset: str = "tiny", variant: str = "aha", **overrides) -> dict:
    """The full model config dict for ``preset`` + ``variant`` + ``overrides`` (validated)."""
    if preset not in PRESETS:
        raise InputError(f"unknown FastViDAR preset {preset!r}; choose one of {sorted(PRESETS)}")
    if variant not in VARIANTS:
        raise InputError(f"unknown FastViDAR variant {variant!r}; choose one of {list(VARIANTS)}")
    cfg = copy.deepcopy(PRESETS[preset])
    cfg.update(COMMON)
    unknown = set(overrides) - set(cfg)
    if unknown:
        raise InputError(f"unknown FastViDAR setting(s) {sorted(unknown)}; known: {sorted(cfg)}")
    cfg.update(overrides)
    w = cfg["window"]
    cfg["window"] = (int(w), int(w)) if isinstance(w, (int, float)) else (int(w[0]), int(w[1]))
    cfg["depth_blocks"] = tuple(int(b) for b in cfg["depth_blocks"])
    if cfg["pos_bias"] not in POS_BIASES:
        raise InputError(f"FastViDAR: pos_bias must be one of {list(POS_BIASES)}, got {cfg['pos_bias']!r}")
    g = cfg["pos_grid"]
    cfg["pos_grid"] = (int(g), int(g)) if isinstance(g, (int, float)) else (int(g[0]), int(g[1]))
    if min(cfg["pos_grid"]) < 1:
        raise InputError(f"FastViDAR: pos_grid must be >= 1 token per side, got {cfg['pos_grid']}")
    width = 8 * int(cfg["channels"])
    if width % int(cfg["heads"]):
        raise InputError(f"FastViDAR: width 8*channels = {width} is not divisible by heads = {cfg['heads']}")
    if min(cfg["window"]) < 1 or int(cfg["max_views"]) < 1:
        raise InputError("FastViDAR: window and max_views must be >= 1")
    cfg["preset"] = preset
    cfg["variant"] = variant
    return cfg
