"""Scene source ``boxroom:LxWxH``: an empty axis-aligned room, L x W x H metres, floor at z = 0.

The room's walls and ceiling are one grey material and its floor a brown one, with normals pointing
into the room (seen from inside). ``boxroom:4x3x2.5,boxroom:6x6x3`` lists two rooms. The ray from a
point inside the room hits the wall where the first coordinate reaches its bound, so every range
of a render can be checked by hand (tests/test_plugins.py does).
"""

from __future__ import annotations

import re

import numpy as np

from omnibench.errors import InputError
from omnibench.scenes import Scene, SceneMesh, SceneRef, SpecContext, register_scene_source
from omnibench.scenes.primitives import boxes

_SIZE = re.compile(r"^\s*(\d+(?:\.\d+)?)x(\d+(?:\.\d+)?)x(\d+(?:\.\d+)?)\s*$")
WALL_COLOR = (200, 200, 200)
FLOOR_COLOR = (120, 80, 50)


def room_size(ref: SceneRef) -> np.ndarray:
    return np.asarray(ref.meta["size"], dtype=np.float64)


@register_scene_source("boxroom", syntax="boxroom:LxWxH", help="empty box rooms of the given size (metres)")
class BoxRoomSource:
    """``resolve`` parses the size (cheap); ``load`` builds the two meshes."""

    def resolve(self, args: str, ctx: SpecContext) -> list[SceneRef]:
        m = _SIZE.match(args)
        if not m:
            raise InputError(f"scene spec item {ctx.item!r}: expected boxroom:LxWxH in metres, e.g. boxroom:4x3x2.5")
        size = [float(v) for v in m.groups()]
        if min(size) < 1.0:
            raise InputError(f"scene spec item {ctx.item!r}: every side must be at least 1 m, got {size}")
        sid = "boxroom_" + "x".join(f"{v:g}" for v in size)
        return [SceneRef("boxroom", sid, "test", f"boxroom:{args.strip()}", "z", {"size": size})]

    def load(self, ref: SceneRef) -> Scene:
        L, W, H = room_size(ref)
        V, F, _ = boxes(np.array([0.0, 0.0, 0.0]), np.array([L, W, H]), inward=True)
        V = V.astype(np.float32)
        normals = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        floor = normals[:, 2] > 0.5 * np.abs(normals).max(axis=1)  # the face looking up
        meshes = [SceneMesh("walls", V, F[~floor], base_color=WALL_COLOR),
                  SceneMesh("floor", V, F[floor], base_color=FLOOR_COLOR)]
        inner = {"min": [0.3, 0.3, 0.0], "max": [L - 0.3, W - 0.3, H - 0.3]}
        return Scene(scene_id=ref.scene_id, dataset="boxroom", split=ref.split, meshes=meshes, indoor=True,
                     source=ref.source, meta={"free_boxes": [inner], "floor_z": 0.0})
