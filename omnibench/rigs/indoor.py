"""``indoor=auto``: decide per scene whether a mesh is closed (a ceiling above its floor) or open.

Frames and units: world Z-up, metres. The probe is deterministic (a fixed grid, no random numbers),
so every worker decides the same for a scene. From a 16 x 16 grid of points over the scene's
horizontal bounds, at the middle of its height, a ray is cast straight down and straight up. Among
the points with a surface below, the share that also has one above is the *ceiling share*; the
scene is indoor when it is at least :data:`CEILING_SHARE`. A room or a house scan has a ceiling
over nearly every point of its floor; a ground plane, a courtyard, a stadium or a street has sky
over most of it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: Smallest share of floor points with a surface above them for a scene to count as indoor.
CEILING_SHARE = 0.5
GRID = 16
_META_KEY = "placement_indoor"


def decide_indoor(scene, caster=None) -> dict[str, Any]:
    """``{"indoor": bool, "ceiling_share": float, "probes": int, "decided_by": "auto"}`` for
    ``scene`` (cached in ``scene.meta``). ``caster``: an :mod:`omnibench.rigs.raycast` caster of
    the scene (made when None)."""
    meta = scene.meta if isinstance(scene.meta, dict) else None
    if meta is not None and _META_KEY in meta:
        return dict(meta[_META_KEY])
    if caster is None:
        from omnibench.rigs.raycast import get_caster

        caster = get_caster(scene)
    b = scene.bounds().astype(np.float64)
    span = b[1] - b[0]
    f = (np.arange(GRID) + 0.5) / GRID
    gx, gy = np.meshgrid(b[0, 0] + f * span[0], b[0, 1] + f * span[1], indexing="ij")
    z = b[0, 2] + 0.5 * span[2] if span[2] > 1e-6 else b[0, 2] + 0.5
    p = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)], axis=1)
    up = np.broadcast_to(np.array([0.0, 0.0, 1.0]), p.shape).copy()
    t_dn, _ = caster.cast(p, -up)
    t_up, _ = caster.cast(p, up)
    floor = np.isfinite(t_dn)
    share = float(np.isfinite(t_up)[floor].mean()) if floor.any() else 0.0
    out = {"indoor": bool(share >= CEILING_SHARE), "ceiling_share": round(share, 4),
           "probes": int(floor.sum()), "decided_by": "auto"}
    if meta is not None:
        meta[_META_KEY] = dict(out)
    return out
