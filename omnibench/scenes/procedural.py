"""Built-in procedural indoor scenes (``demo``): closed multi-room floors with furniture, textured.

A scene is a pure function of its integer index: ``generate_demo_scene(i)`` seeds
``numpy.random.default_rng(i)`` and draws everything from it (layout, sizes, furniture, textures),
so the same index gives the same bytes on every machine and run. Nothing is downloaded.

World frame (docs/design.md §3): metres, +Z up, the floor of every room at z = 0.

What a scene contains (all axis-aligned in plan):
* 2-5 rooms of varied size and shape. Room 0 is a hall whose long side is 10.5-16 m, so every
  scene offers ranges beyond 10 m; the others are 2.5-8 m rooms. Rooms are joined by doors
  (openings through a wall of thickness 0.1-0.25 m, with jambs and lintel), corridors (1-1.8 m
  wide, 1.5-5 m long) or wide openings (most of a shared wall, which makes L- and T-shaped
  spaces). Every room and corridor is closed: floor, walls and ceiling.
* Furniture of varied shapes: tables with legs, round tables, chairs, open shelves with books,
  cabinets, sofas, beds, barrels, lamps, plants, floor-to-ceiling pillars, ceiling beams and
  free-standing partitions: occlusions and depth discontinuities at 0.3 m and beyond.
* Procedural, tiling textures (``omnibench.scenes.textures``) on every surface; books carry
  per-vertex colours instead.

``Scene.meta`` (documented in ``omnibench.scenes.base``) carries the rooms, passages, obstacle
boxes and the free-space boxes that rig placement samples from.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from omnibench.errors import InputError
from omnibench.scenes import primitives as P
from omnibench.scenes import textures as T
from omnibench.scenes.base import Scene, SceneMesh

#: Bump when the generator changes what an index produces (recorded in Scene.meta).
DEMO_VERSION = 1
#: Fixed, disjoint splits of the demo scene indices.
DEMO_SPLITS: dict[str, range] = {"train": range(0, 1000), "test": range(1000, 1100)}
DEMO_NUM_SCENES = 1100
TEXTURE_SIZE = 256
_MIN_FREE_HEIGHT = 0.3  # free boxes thinner than this (metres) are not reported
WALL_DECOR_DEPTH = 0.05  # skirting boards and pictures stay this close (metres) to their wall


def demo_split_of(index: int) -> str:
    """The split (``train`` / ``test``) a demo scene index belongs to."""
    for name, r in DEMO_SPLITS.items():
        if index in r:
            return name
    raise InputError(f"demo scene index {index} is out of range: demo scenes are numbered "
                     f"0..{DEMO_NUM_SCENES - 1} (train 0..999, test 1000..1099)")


def demo_scene_id(index: int) -> str:
    return f"demo_{index:04d}"


# ----------------------------------------------------------------------------------------------
# Layout records
# ----------------------------------------------------------------------------------------------

@dataclass
class _Room:
    lo: np.ndarray  # [2] interior min x, y (metres)
    hi: np.ndarray  # [2] interior max x, y
    height: float   # ceiling height above the floor (z = 0)
    # openings per side: side -> list of (a, b, top) with [a, b] in world coordinates along the wall
    openings: dict[str, list[tuple[float, float, float]]] = field(
        default_factory=lambda: {"W": [], "E": [], "S": [], "N": []})

    @property
    def size(self) -> np.ndarray:
        return self.hi - self.lo


@dataclass
class _Passage:
    lo: np.ndarray  # [3] min corner (x, y, z=0)
    hi: np.ndarray  # [3] max corner; hi[2] = opening height
    axis: int       # 0: runs along x, 1: along y
    kind: str       # door | corridor | opening
    rooms: tuple[int, int]


def _uniform(rng: np.random.Generator, a: float, b: float) -> float:
    """uniform(a, b) that tolerates b < a (returns a); callers check the result still fits."""
    return float(rng.uniform(a, max(a, b)))


def _overlap(lo_a, hi_a, lo_b, hi_b, margin: float = 0.0) -> bool:
    return bool(np.all(lo_a < hi_b + margin) and np.all(lo_b < hi_a + margin))


class _Builder:
    """Accumulates triangles per material; builds the SceneMesh list at the end."""

    def __init__(self) -> None:
        self.materials: dict[str, dict] = {}

    def material(self, name: str, texture: np.ndarray | None, tile_m: float,
                 base_color=(180, 180, 180), vertex_colors: bool = False) -> str:
        self.materials[name] = dict(texture=texture, tile=tile_m, base=tuple(int(c) for c in base_color),
                                    vc=vertex_colors, parts=[], colors=[])
        return name

    def add(self, name: str, part: P.Part, color=None) -> None:
        if len(part[0]) == 0:
            return
        m = self.materials[name]
        m["parts"].append(part)
        if m["vc"]:
            col = np.broadcast_to(np.asarray(color, np.uint8), (len(part[0]), 3))  # one or per-vertex
            m["colors"].append(col)

    def build(self) -> list[SceneMesh]:
        meshes = []
        for name, m in self.materials.items():
            if not m["parts"]:
                continue
            V, F, UV = P.concat_parts(m["parts"])
            mesh = SceneMesh(name=name, vertices=V.astype(np.float32), faces=F.astype(np.int32),
                             base_color=m["base"])
            if m["texture"] is not None:
                mesh.uv = (UV / m["tile"]).astype(np.float32)
                mesh.texture = m["texture"]
            if m["vc"]:
                mesh.vertex_colors = np.ascontiguousarray(np.concatenate(m["colors"]), np.uint8)
            meshes.append(mesh)
        return meshes


# ----------------------------------------------------------------------------------------------
# Layout: rooms and passages
# ----------------------------------------------------------------------------------------------

_SIDES = {"E": (0, +1), "W": (0, -1), "N": (1, +1), "S": (1, -1)}  # side -> (axis, direction)


def _plan_layout(rng: np.random.Generator) -> tuple[list[_Room], list[_Passage], float]:
    """Rooms (interior boxes) and the passages joining them; returns (rooms, passages, wall t)."""
    t_wall = float(rng.uniform(0.1, 0.25))
    long_side, short_side = rng.uniform(10.5, 16.0), rng.uniform(4.0, 9.0)
    size0 = np.array([long_side, short_side]) if rng.random() < 0.5 else np.array([short_side, long_side])
    rooms = [_Room(lo=np.zeros(2), hi=size0, height=float(rng.uniform(3.0, 5.0)))]
    passages: list[_Passage] = []
    n_rooms = int(rng.integers(2, 6))
    attempts = 0
    while len(rooms) < n_rooms and attempts < 60:
        attempts += 1
        parent_i = int(rng.integers(len(rooms)))
        parent = rooms[parent_i]
        side = str(rng.choice(list(_SIDES)))
        axis, direction = _SIDES[side]
        other = 1 - axis
        kind = str(rng.choice(["door", "door", "corridor", "opening"]))
        size = rng.uniform(2.5, 8.0, size=2)
        height = float(rng.uniform(2.4, 3.6))
        gap = t_wall if kind != "corridor" else float(rng.uniform(1.5, 5.0))
        margin = 0.3
        if kind == "opening":
            width_min = 1.6
        else:
            width_min = float(rng.uniform(0.9, 1.2)) if kind == "door" else float(rng.uniform(1.0, 1.8))
        # along the other axis the rooms must overlap by width + 2 margins
        need = width_min + 2 * margin
        if parent.size[other] < need or size[other] < need:
            continue
        lo = np.zeros(2)
        lo[other] = rng.uniform(parent.lo[other] - size[other] + need, parent.hi[other] - need)
        lo[axis] = parent.hi[axis] + gap if direction > 0 else parent.lo[axis] - gap - size[axis]
        hi = lo + size
        ov0 = max(lo[other], parent.lo[other])
        ov1 = min(hi[other], parent.hi[other])
        top_max = min(height, parent.height)
        if kind == "opening":
            width = float(rng.uniform(0.6, 1.0)) * (ov1 - ov0 - 2 * 0.1)
            width = max(width, width_min)
            top = float(rng.uniform(0.85, 1.0)) * top_max
        else:
            width = width_min
            top = float(min(rng.uniform(2.0, 2.35), top_max - 0.05))
        c = rng.uniform(ov0 + 0.1 + width / 2, ov1 - 0.1 - width / 2) if kind == "opening" else \
            rng.uniform(ov0 + margin + width / 2, ov1 - margin - width / 2)
        plo, phi = np.zeros(3), np.zeros(3)
        plo[other], phi[other] = c - width / 2, c + width / 2
        if direction > 0:
            plo[axis], phi[axis] = parent.hi[axis], lo[axis]
        else:
            plo[axis], phi[axis] = hi[axis], parent.lo[axis]
        phi[2] = top
        # the new room (grown by a wall) and its passage must not touch anything built so far
        clash = any(_overlap(lo - t_wall, hi + t_wall, r.lo, r.hi, 0.05) for r in rooms)
        clash |= any(_overlap(lo - t_wall, hi + t_wall, p.lo[:2], p.hi[:2], 0.05) for p in passages)
        clash |= any(_overlap(plo[:2], phi[:2], r.lo, r.hi, t_wall) for j, r in enumerate(rooms)
                     if j != parent_i)
        clash |= any(_overlap(plo[:2], phi[:2], p.lo[:2], p.hi[:2], 0.05) for p in passages)
        if clash:
            continue
        room = _Room(lo=lo, hi=hi, height=height)
        rooms.append(room)
        k = len(rooms) - 1
        passages.append(_Passage(lo=plo, hi=phi, axis=axis, kind=kind, rooms=(parent_i, k)))
        opposite = {"E": "W", "W": "E", "N": "S", "S": "N"}[side]
        parent.openings[side].append((c - width / 2, c + width / 2, top))
        room.openings[opposite].append((c - width / 2, c + width / 2, top))
    return rooms, passages, t_wall


def _floor_and_ceiling(room: _Room) -> tuple[P.Part, P.Part]:
    """The floor (faces +z, at z = 0) and ceiling (faces -z, at the room height) of a room."""
    (x0, y0), (x1, y1), h = room.lo, room.hi, room.height
    return (P.quads([x0, y0, 0.0], [x1 - x0, 0, 0], [0, y1 - y0, 0]),
            P.quads([x0, y1, h], [x1 - x0, 0, 0], [0, -(y1 - y0), 0]))


def _walls_of(room: _Room) -> P.Part:
    """The four walls of a room, facing into it, with its openings cut (floor up to their top)."""
    (x0, y0), (x1, y1), h = room.lo, room.hi, room.height
    parts = []
    # (side, origin, du, length, world->s conversion)
    spec = [
        ("W", [x0, y0, 0], [0, 1, 0], y1 - y0, lambda a: a - y0),
        ("E", [x1, y1, 0], [0, -1, 0], y1 - y0, lambda a: y1 - a),
        ("S", [x1, y0, 0], [-1, 0, 0], x1 - x0, lambda a: x1 - a),
        ("N", [x0, y1, 0], [1, 0, 0], x1 - x0, lambda a: a - x0),
    ]
    for side, origin, du, length, to_s in spec:
        ops = []
        for a, b, top in room.openings[side]:
            s0, s1 = sorted((to_s(a), to_s(b)))
            ops.append((s0, s1, top))
        parts.append(P.wall_with_openings(np.array(origin, float), np.array(du, float), length, h, ops))
    return P.concat_parts(parts)


def _passage_geometry(p: _Passage) -> tuple[P.Part, P.Part, P.Part]:
    """Floor, ceiling and side walls of a passage tunnel (its two ends are open)."""
    lo, hi = p.lo, p.hi
    dx, dy, h = hi[0] - lo[0], hi[1] - lo[1], hi[2]
    floor = P.quads([lo[0], lo[1], 0], [dx, 0, 0], [0, dy, 0])
    ceil = P.quads([lo[0], hi[1], h], [dx, 0, 0], [0, -dy, 0])
    if p.axis == 0:  # runs along x; side walls at y = lo (faces +y) and y = hi (faces -y)
        walls = P.quads(np.array([[hi[0], lo[1], 0], [lo[0], hi[1], 0]]),
                        np.array([[-dx, 0, 0], [dx, 0, 0]]), np.array([[0, 0, h], [0, 0, h]]))
    else:            # runs along y; side walls at x = lo (faces +x) and x = hi (faces -x)
        walls = P.quads(np.array([[lo[0], lo[1], 0], [hi[0], hi[1], 0]]),
                        np.array([[0, dy, 0], [0, -dy, 0]]), np.array([[0, 0, h], [0, 0, h]]))
    return floor, ceil, walls


# ----------------------------------------------------------------------------------------------
# Furniture
# ----------------------------------------------------------------------------------------------

@dataclass
class _Item:
    parts: list[tuple[str, P.Part, tuple | None]]  # (material role, part, vertex colour or None)
    lo: np.ndarray  # [3] AABB (world)
    hi: np.ndarray


def _aabb(parts) -> tuple[np.ndarray, np.ndarray]:
    V = np.concatenate([p[1][0] for p in parts])
    return V.min(0), V.max(0)


def _table(rng, room_h) -> list:
    w, d = rng.uniform(0.8, 2.0), rng.uniform(0.6, 1.0)
    h, top_t, leg = rng.uniform(0.68, 0.78), rng.uniform(0.03, 0.06), rng.uniform(0.04, 0.08)
    parts = [("wood", P.boxes([-w / 2, -d / 2, h - top_t], [w / 2, d / 2, h]), None)]
    lx, ly = w / 2 - leg - 0.03, d / 2 - leg - 0.03
    lo = np.array([[sx * lx - leg / 2, sy * ly - leg / 2, 0] for sx in (-1, 1) for sy in (-1, 1)])
    hi = lo + np.array([leg, leg, h - top_t])
    parts.append(("metal" if rng.random() < 0.4 else "wood", P.boxes(lo, hi, skip_bottom=True), None))
    # a few objects on the table top
    for _ in range(int(rng.integers(0, 4))):
        x, y = rng.uniform(-w / 2 + 0.15, w / 2 - 0.15), rng.uniform(-d / 2 + 0.15, d / 2 - 0.15)
        kind = rng.integers(3)
        if kind == 0:
            s = rng.uniform(0.08, 0.3, size=3)
            parts.append(("misc", P.boxes([x - s[0] / 2, y - s[1] / 2, h], [x + s[0] / 2, y + s[1] / 2, h + s[2]],
                                          skip_bottom=True), None))
        elif kind == 1:
            r = rng.uniform(0.03, 0.1)
            parts.append(("misc", P.frustum((x, y), h, h + rng.uniform(0.1, 0.35), r, r * rng.uniform(0.6, 1.0),
                                            segments=16), None))
        else:
            r = rng.uniform(0.05, 0.14)
            parts.append(("stone", P.sphere((x, y, h + r), r, 12, 8), None))
    return parts


def _round_table(rng, room_h) -> list:
    r, h = rng.uniform(0.35, 0.7), rng.uniform(0.68, 0.76)
    return [("wood", P.frustum((0, 0), h - 0.04, h, r, r, segments=32), None),
            ("metal", P.frustum((0, 0), 0.03, h - 0.04, 0.04, 0.04, segments=12, caps=False), None),
            ("metal", P.frustum((0, 0), 0.0, 0.03, r * 0.5, r * 0.5, segments=24), None)]


def _chair(rng, room_h) -> list:
    s, hs = rng.uniform(0.4, 0.5), rng.uniform(0.42, 0.48)
    leg, back = 0.035, rng.uniform(0.35, 0.5)
    parts = [("fabric", P.boxes([-s / 2, -s / 2, hs - 0.05], [s / 2, s / 2, hs]), None),
             ("wood", P.boxes([-s / 2, s / 2 - 0.04, hs], [s / 2, s / 2, hs + back]), None)]
    lo = np.array([[-s / 2, -s / 2, 0], [s / 2 - leg, -s / 2, 0],
                   [-s / 2, s / 2 - leg, 0], [s / 2 - leg, s / 2 - leg, 0]])
    parts.append(("wood", P.boxes(lo, lo + [leg, leg, hs - 0.05], skip_bottom=True), None))
    return parts


def _shelf(rng, room_h) -> list:
    """Open shelf against a wall (its back at local +y), boards with books."""
    w, d, h = rng.uniform(0.8, 2.0), rng.uniform(0.28, 0.45), min(rng.uniform(1.2, 2.3), room_h - 0.1)
    t = 0.025
    n_boards = int(rng.integers(3, 6))
    parts = [("wood", P.boxes([[-w / 2, -d / 2, 0], [w / 2 - t, -d / 2, 0], [-w / 2, d / 2 - 0.01, 0]],
                              [[-w / 2 + t, d / 2, h], [w / 2, d / 2, h], [w / 2, d / 2, h]]), None)]
    zs = np.linspace(0.02, h - t, n_boards + 1)
    parts.append(("wood", P.boxes(np.column_stack([np.full(len(zs), -w / 2 + t), np.full(len(zs), -d / 2), zs]),
                                  np.column_stack([np.full(len(zs), w / 2 - t), np.full(len(zs), d / 2 - 0.01), zs + t])),
                  None))
    # books: rows of thin boxes of random height and colour on each board (one batched part)
    gap = zs[1] - zs[0]
    blo, bhi, bcol = [], [], []
    for z in zs[:-1]:
        x = -w / 2 + t + rng.uniform(0, 0.15)
        while True:
            bw = rng.uniform(0.02, 0.06)
            if x + bw > w / 2 - t - 0.02:
                break
            if rng.random() < 0.85:
                bh = min(rng.uniform(0.15, 0.32), gap - t - 0.02)
                bd = rng.uniform(0.15, d - 0.04)
                blo.append([x, d / 2 - 0.01 - bd, z + t])
                bhi.append([x + bw, d / 2 - 0.01, z + t + bh])
                bcol.append(T.random_color(rng) * 255)
            x += bw + rng.uniform(0.0, 0.01)
    if blo:
        part = P.boxes(np.array(blo), np.array(bhi), skip_bottom=True)
        colors = np.repeat(np.rint(np.array(bcol)).astype(np.uint8), len(part[0]) // len(blo), axis=0)
        parts.append(("books", part, colors))
    return parts


def _cabinet(rng, room_h) -> list:
    w, d, h = rng.uniform(0.5, 1.6), rng.uniform(0.4, 0.65), rng.uniform(0.6, 2.0)
    parts = [("paint", P.boxes([-w / 2, -d / 2, 0], [w / 2, d / 2, h], skip_bottom=True), None)]
    # door panels / drawer fronts slightly proud of the front face (local -y)
    n = int(rng.integers(1, 4))
    xs = np.linspace(-w / 2 + 0.03, w / 2 - 0.03, n + 1)
    parts.append(("wood", P.boxes(np.column_stack([xs[:-1] + 0.01, np.full(n, -d / 2 - 0.02), np.full(n, 0.08)]),
                                  np.column_stack([xs[1:] - 0.01, np.full(n, -d / 2), np.full(n, h - 0.05)])), None))
    return parts


def _sofa(rng, room_h) -> list:
    w, d = rng.uniform(1.4, 2.4), rng.uniform(0.8, 1.0)
    seat, arm, back_h = rng.uniform(0.38, 0.48), rng.uniform(0.12, 0.25), rng.uniform(0.75, 0.95)
    return [("fabric", P.boxes([[-w / 2 + arm, -d / 2, 0], [-w / 2 + arm, d / 2 - 0.2, 0],
                                [-w / 2, -d / 2, 0], [w / 2 - arm, -d / 2, 0]],
                               [[w / 2 - arm, d / 2 - 0.2, seat], [w / 2 - arm, d / 2, back_h],
                                [-w / 2 + arm, d / 2, seat + 0.2], [w / 2, d / 2, seat + 0.2]],
                               skip_bottom=True), None)]


def _bed(rng, room_h) -> list:
    w, L = rng.choice([0.9, 1.4, 1.8]), rng.uniform(1.9, 2.1)
    frame_h, matt = rng.uniform(0.25, 0.4), rng.uniform(0.15, 0.25)
    return [("wood", P.boxes([[-w / 2, -L / 2, 0], [-w / 2, L / 2 - 0.06, 0]],
                             [[w / 2, L / 2, frame_h], [w / 2, L / 2, frame_h + 0.6]], skip_bottom=True), None),
            ("fabric", P.boxes([-w / 2 + 0.03, -L / 2 + 0.03, frame_h], [w / 2 - 0.03, L / 2 - 0.06, frame_h + matt],
                               skip_bottom=True), None),
            ("misc", P.boxes([-w / 2 + 0.1, L / 2 - 0.5, frame_h + matt], [w / 2 - 0.1, L / 2 - 0.1, frame_h + matt + 0.12],
                             skip_bottom=True), None)]


def _barrel(rng, room_h) -> list:
    r, h = rng.uniform(0.2, 0.45), rng.uniform(0.4, 1.1)
    return [("metal" if rng.random() < 0.5 else "paint", P.frustum((0, 0), 0, h, r, r * rng.uniform(0.8, 1.0)), None)]


def _lamp(rng, room_h) -> list:
    h = rng.uniform(1.2, 1.8)
    r = rng.uniform(0.12, 0.25)
    return [("metal", P.frustum((0, 0), 0, 0.03, 0.18, 0.18, segments=16), None),
            ("metal", P.frustum((0, 0), 0.03, h, 0.015, 0.015, segments=8, caps=False), None),
            ("misc", P.frustum((0, 0), h - 0.1, h + 0.15, r, r * 0.6, segments=20) if rng.random() < 0.5
             else P.sphere((0, 0, h + r * 0.8), r, 14, 9), None)]


def _plant(rng, room_h) -> list:
    r = rng.uniform(0.12, 0.3)
    ph = rng.uniform(0.25, 0.5)
    parts = [("stone", P.frustum((0, 0), 0, ph, r * 0.75, r), None)]
    for _ in range(int(rng.integers(1, 4))):
        c = (rng.uniform(-r / 2, r / 2), rng.uniform(-r / 2, r / 2))
        parts.append(("misc", P.frustum(c, ph, ph + rng.uniform(0.4, 1.2), rng.uniform(0.15, 0.35), 0.0,
                                        segments=12), None))
    return parts


_FREE_ITEMS = (_table, _table, _round_table, _chair, _chair, _barrel, _lamp, _plant, _sofa, _bed)
_WALL_ITEMS = (_shelf, _shelf, _cabinet, _cabinet, _sofa, _bed)


class _FloorPlan:
    """The floor area of one room being furnished: what is placed so far and where nothing may go.

    Frames and units: world frame (Z up, metres); footprints are axis-aligned boxes in x, y.
    """

    def __init__(self, room: _Room):
        self.room = room
        self.items: list[_Item] = []
        self.keep_out = _door_keep_out(room)

    def fits(self, lo: np.ndarray, hi: np.ndarray, margin: float) -> bool:
        """True when the box [lo, hi] is inside the room, below the ceiling, clear of the door
        zones and at least ``margin`` metres (in x, y) from every item placed so far."""
        (x0, y0), (x1, y1) = self.room.lo, self.room.hi
        if lo[0] < x0 + 0.01 or lo[1] < y0 + 0.01 or hi[0] > x1 - 0.01 or hi[1] > y1 - 0.01:
            return False
        if hi[2] > self.room.height - 0.02:
            return False
        if any(_overlap(lo[:2], hi[:2], a, b, 0.0) for a, b in self.keep_out):
            return False
        return not any(_overlap(lo[:2], hi[:2], it.lo[:2], it.hi[:2], margin) for it in self.items)


def _door_keep_out(room: _Room) -> list[tuple[np.ndarray, np.ndarray]]:
    """Floor boxes (x, y lo/hi, metres) in front of each opening, 1.1 m deep, that stay empty so
    every door can be walked through."""
    (x0, y0), (x1, y1) = room.lo, room.hi
    keep_out: list[tuple[np.ndarray, np.ndarray]] = []
    for side, ops in room.openings.items():
        for a, b, _ in ops:
            if side == "W":
                keep_out.append((np.array([x0, a - 0.2]), np.array([x0 + 1.1, b + 0.2])))
            elif side == "E":
                keep_out.append((np.array([x1 - 1.1, a - 0.2]), np.array([x1, b + 0.2])))
            elif side == "S":
                keep_out.append((np.array([a - 0.2, y0]), np.array([b + 0.2, y0 + 1.1])))
            else:
                keep_out.append((np.array([a - 0.2, y1 - 1.1]), np.array([b + 0.2, y1])))
    return keep_out


def _place_pillars(rng: np.random.Generator, plan: _FloorPlan, area: float) -> None:
    """Floor-to-ceiling pillars (round or square) in large rooms, away from the walls."""
    room = plan.room
    (x0, y0), (x1, y1) = room.lo, room.hi
    h = room.height
    if not (area > 30 and rng.random() < 0.6):
        return
    for _ in range(int(rng.integers(1, 4))):
        x, y = _uniform(rng, x0 + 1.2, x1 - 1.2), _uniform(rng, y0 + 1.2, y1 - 1.2)
        if rng.random() < 0.5:
            r = rng.uniform(0.15, 0.35)
            parts = [("stone", P.frustum((x, y), 0, h, r, r, segments=24, caps=False), None)]
        else:
            s = rng.uniform(0.25, 0.6)
            parts = [("paint", P.boxes([x - s / 2, y - s / 2, 0], [x + s / 2, y + s / 2, h]), None)]
        lo, hi = _aabb(parts)
        hi = np.minimum(hi, [np.inf, np.inf, h - 0.03])
        if plan.fits(lo, hi, 0.6):
            plan.items.append(_Item(parts, lo, np.array([hi[0], hi[1], h])))


def _place_partition(rng: np.random.Generator, plan: _FloorPlan, area: float) -> None:
    """A free-standing partition wall (a long thin box) in large rooms, away from the walls."""
    room = plan.room
    (x0, y0), (x1, y1) = room.lo, room.hi
    if not (area > 25 and rng.random() < 0.4):
        return
    along = int(rng.integers(2))
    L = _uniform(rng, 1.5, 0.5 * room.size[along])
    th = rng.uniform(0.08, 0.15)
    ph = _uniform(rng, 1.5, min(2.4, room.height - 0.1))
    c = [_uniform(rng, x0 + 1.0 + (L / 2 if along == 0 else 0), x1 - 1.0 - (L / 2 if along == 0 else 0)),
         _uniform(rng, y0 + 1.0 + (L / 2 if along == 1 else 0), y1 - 1.0 - (L / 2 if along == 1 else 0))]
    half = np.array([L / 2, th / 2]) if along == 0 else np.array([th / 2, L / 2])
    lo = np.array([c[0] - half[0], c[1] - half[1], 0.0])
    hi = np.array([c[0] + half[0], c[1] + half[1], ph])
    if np.all(hi[:2] > lo[:2]) and plan.fits(lo, hi, 0.8):
        plan.items.append(_Item([("partition", P.boxes(lo, hi, skip_bottom=True), None)], lo, hi))


def _ceiling_beams(rng: np.random.Generator, room: _Room) -> list[_Item]:
    """One or two wooden beams under a high ceiling, spanning the room along x or y."""
    (x0, y0), (x1, y1) = room.lo, room.hi
    h = room.height
    beams: list[_Item] = []
    if not (h > 3.0 and rng.random() < 0.5):
        return beams
    along = int(rng.integers(2))
    for _ in range(int(rng.integers(1, 3))):
        bw, bd = rng.uniform(0.15, 0.35), rng.uniform(0.2, 0.45)
        if along == 0:
            yc = rng.uniform(y0 + 0.5, y1 - 0.5)
            lo, hi = np.array([x0, yc - bw / 2, h - bd]), np.array([x1, yc + bw / 2, h])
        else:
            xc = rng.uniform(x0 + 0.5, x1 - 0.5)
            lo, hi = np.array([xc - bw / 2, y0, h - bd]), np.array([xc + bw / 2, y1, h])
        beams.append(_Item([("wood", P.boxes(lo, hi), None)], lo, hi))
    return beams


def _against_wall(rng: np.random.Generator, room: _Room, local: list) -> list:
    """``local`` (an item in its own frame, back at local +y) turned and moved so its back touches
    a random wall of ``room`` (world frame, metres)."""
    (x0, y0), (x1, y1) = room.lo, room.hi
    side = str(rng.choice(["W", "E", "S", "N"]))
    yaw = {"N": 0.0, "S": np.pi, "W": np.pi / 2, "E": -np.pi / 2}[side]
    rotated = [(m, P.transform(p, yaw), c) for m, p, c in local]
    rlo, rhi = _aabb(rotated)
    gap = 0.01
    if side == "N":
        ty = y1 - gap - rhi[1]
        tx = _uniform(rng, x0 - rlo[0] + 0.02, x1 - rhi[0] - 0.02)
    elif side == "S":
        ty = y0 + gap - rlo[1]
        tx = _uniform(rng, x0 - rlo[0] + 0.02, x1 - rhi[0] - 0.02)
    elif side == "W":
        tx = x0 + gap - rlo[0]
        ty = _uniform(rng, y0 - rlo[1] + 0.02, y1 - rhi[1] - 0.02)
    else:
        tx = x1 - gap - rhi[0]
        ty = _uniform(rng, y0 - rlo[1] + 0.02, y1 - rhi[1] - 0.02)
    return [(m, P.transform(p, 0.0, (tx, ty, 0.0)), c) for m, p, c in rotated]


def _free_standing(rng: np.random.Generator, room: _Room, local: list) -> list | None:
    """``local`` turned by a random (often axis-aligned) yaw and moved to a random spot of the
    floor of ``room`` (world frame, metres); None when the item is wider than the room."""
    (x0, y0), (x1, y1) = room.lo, room.hi
    yaw = float(rng.uniform(0, 2 * np.pi)) if rng.random() < 0.6 else float(rng.integers(4)) * np.pi / 2
    rotated = [(m, P.transform(p, yaw), c) for m, p, c in local]
    rlo, rhi = _aabb(rotated)
    tx = rng.uniform(x0 + 0.05 - rlo[0], x1 - 0.05 - rhi[0]) if x1 - x0 > rhi[0] - rlo[0] + 0.1 else np.nan
    ty = rng.uniform(y0 + 0.05 - rlo[1], y1 - 0.05 - rhi[1]) if y1 - y0 > rhi[1] - rlo[1] + 0.1 else np.nan
    if not (np.isfinite(tx) and np.isfinite(ty)):
        return None
    return [(m, P.transform(p, 0.0, (tx, ty, 0.0)), c) for m, p, c in rotated]


def _furnish(rng: np.random.Generator, room: _Room, t_wall: float) -> list[_Item]:
    """Place furniture in a room without overlaps and keeping the space in front of doors clear:
    structural elements first (pillars, a partition, ceiling beams), then up to a target count of
    items against the walls or free-standing, until 35 % of the floor is covered or 40 tries."""
    area = float(np.prod(room.size))
    plan = _FloorPlan(room)
    n_target = int(rng.integers(2, 5) + area / 12.0)
    budget = 0.35 * area
    _place_pillars(rng, plan, area)
    _place_partition(rng, plan, area)
    beams = _ceiling_beams(rng, room)
    used = 0.0
    tries = 0
    while len(plan.items) < n_target and tries < 40 and used < budget:
        tries += 1
        against_wall = rng.random() < 0.5
        maker = _WALL_ITEMS[rng.integers(len(_WALL_ITEMS))] if against_wall else \
            _FREE_ITEMS[rng.integers(len(_FREE_ITEMS))]
        local = maker(rng, room.height)
        if against_wall:
            placed, margin = _against_wall(rng, room, local), 0.05
        else:
            placed, margin = _free_standing(rng, room, local), 0.35
            if placed is None:
                continue
        lo, hi = _aabb(placed)
        if not plan.fits(lo, hi, margin):
            continue
        # beams cut through the upper space; keep tall items below them
        if any(_overlap(lo, hi, b.lo, b.hi, 0.02) for b in beams):
            continue
        plan.items.append(_Item(placed, lo, hi))
        used += float(np.prod(hi[:2] - lo[:2]))
    return plan.items + beams


def _solid_intervals(length: float, openings: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Parts of [0, length] not covered by the (s0, s1) openings."""
    out, cur = [], 0.0
    for s0, s1 in sorted(openings):
        if s0 > cur + 1e-6:
            out.append((cur, s0))
        cur = max(cur, s1)
    if length > cur + 1e-6:
        out.append((cur, length))
    return out


def _decorate(rng: np.random.Generator, room: _Room) -> tuple[list[tuple[str, P.Part]], list[_Item]]:
    """Skirting boards and pictures on the walls (all within WALL_DECOR_DEPTH of a wall), and
    ceiling lights (returned as obstacle items)."""
    (x0, y0), (x1, y1), h = room.lo, room.hi, room.height
    parts: list[tuple[str, P.Part]] = []
    sk_h, sk_d = rng.uniform(0.06, 0.12), rng.uniform(0.012, 0.025)
    # per side: wall line, the axis along it, and the inward direction
    sides = {"W": (x0, 1, +1), "E": (x1, 1, -1), "S": (y0, 0, +1), "N": (y1, 0, -1)}
    lo_l, hi_l, pic_lo, pic_hi = [], [], [], []
    for side, (c, along, inward) in sides.items():
        a0 = room.lo[along]
        length = room.size[along]
        ops = [(a - a0, b - a0) for a, b, _ in room.openings[side]]
        normal_axis = 1 - along
        for s0, s1 in _solid_intervals(length, ops):
            lo, hi = np.zeros(3), np.zeros(3)
            lo[along], hi[along] = a0 + s0, a0 + s1
            lo[normal_axis], hi[normal_axis] = sorted((c, c + inward * sk_d))
            hi[2] = sk_h
            lo_l.append(lo)
            hi_l.append(hi)
            # pictures on long enough solid stretches
            if s1 - s0 > 1.2 and rng.random() < 0.45:
                pw = rng.uniform(0.3, min(1.4, s1 - s0 - 0.6))
                ph = rng.uniform(0.3, 0.9)
                pc = rng.uniform(s0 + 0.3 + pw / 2, s1 - 0.3 - pw / 2)
                zc = rng.uniform(1.2, max(1.2, min(1.9, h - 0.2 - ph / 2)))
                plo, phi = np.zeros(3), np.zeros(3)
                plo[along], phi[along] = a0 + pc - pw / 2, a0 + pc + pw / 2
                plo[normal_axis], phi[normal_axis] = sorted((c, c + inward * rng.uniform(0.02, 0.04)))
                plo[2], phi[2] = zc - ph / 2, zc + ph / 2
                pic_lo.append(plo)
                pic_hi.append(phi)
    if lo_l:
        parts.append(("wood", P.boxes(np.array(lo_l), np.array(hi_l), skip_bottom=True)))
    if pic_lo:
        parts.append(("art", P.boxes(np.array(pic_lo), np.array(pic_hi))))
    lights: list[_Item] = []
    for _ in range(int(rng.integers(0, 3))):
        x, y = rng.uniform(x0 + 0.6, x1 - 0.6), rng.uniform(y0 + 0.6, y1 - 0.6)
        drop = rng.uniform(0.05, 0.35)
        r = rng.uniform(0.1, 0.3)
        if rng.random() < 0.5:
            part = P.frustum((x, y), h - drop, h, r, r, segments=20)
        else:
            part = P.concat_parts([P.frustum((x, y), h - drop + r * 0.6, h, 0.01, 0.01, segments=6, caps=False),
                                   P.sphere((x, y, h - drop), r * 0.6, 14, 9)])
        lo, hi = part[0].min(0), part[0].max(0)
        hi[2] = h
        lights.append(_Item([("misc", part, None)], lo, hi))
    return parts, lights


# ----------------------------------------------------------------------------------------------
# Free space
# ----------------------------------------------------------------------------------------------

def _free_boxes(room_lo: np.ndarray, room_hi: np.ndarray, obstacles: list[tuple[np.ndarray, np.ndarray]]
                ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Decompose a room box [room_lo, room_hi] (3-D, metres) minus obstacle AABBs into disjoint
    axis-aligned boxes: plan cells cut at every obstacle edge, each cell's free z-intervals,
    merged along x where neighbouring cells have the same intervals."""
    xs = [room_lo[0], room_hi[0]]
    ys = [room_lo[1], room_hi[1]]
    for lo, hi in obstacles:
        xs += [lo[0], hi[0]]
        ys += [lo[1], hi[1]]
    xs = np.unique(np.clip(xs, room_lo[0], room_hi[0]))
    ys = np.unique(np.clip(ys, room_lo[1], room_hi[1]))
    if not obstacles:
        return [(room_lo.copy(), room_hi.copy())]
    olo = np.array([o[0] for o in obstacles])
    ohi = np.array([o[1] for o in obstacles])
    cx = 0.5 * (xs[:-1] + xs[1:])
    cy = 0.5 * (ys[:-1] + ys[1:])
    # cover[i, j, k]: obstacle k covers plan cell (i, j)
    cover = ((olo[None, None, :, 0] < cx[:, None, None]) & (cx[:, None, None] < ohi[None, None, :, 0])
             & (olo[None, None, :, 1] < cy[None, :, None]) & (cy[None, :, None] < ohi[None, None, :, 1]))
    z0, z1 = room_lo[2], room_hi[2]
    out = []
    for j in range(len(cy)):
        run_start, run_key = None, None
        for i in range(len(cx) + 1):
            key = None
            if i < len(cx):
                ks = np.nonzero(cover[i, j])[0]
                intervals = sorted((max(olo[k, 2], z0), min(ohi[k, 2], z1)) for k in ks)
                free, z = [], z0
                for a, b in intervals:
                    if a - z >= _MIN_FREE_HEIGHT:
                        free.append((z, a))
                    z = max(z, b)
                if z1 - z >= _MIN_FREE_HEIGHT:
                    free.append((z, z1))
                key = tuple((round(a, 9), round(b, 9)) for a, b in free)
            if key != run_key:
                if run_key:
                    for a, b in run_key:
                        out.append((np.array([xs[run_start], ys[j], a]), np.array([xs[i], ys[j + 1], b])))
                run_start, run_key = i, key
    return out


# ----------------------------------------------------------------------------------------------
# The scene
# ----------------------------------------------------------------------------------------------

def generate_demo_scene(index: int, split: str | None = None) -> Scene:
    """The demo scene ``index`` (0..1099), deterministic: world frame metres, +Z up, floor z = 0.

    ``split`` defaults to the split the index belongs to (train 0..999, test 1000..1099).
    """
    index = int(index)
    split = split or demo_split_of(index)
    rng = np.random.default_rng(index)
    rooms, passages, t_wall = _plan_layout(rng)
    b = _Builder()

    def tex(role: str) -> np.ndarray:
        fam = T.FAMILIES[role]
        return fam[int(rng.integers(len(fam)))](rng, TEXTURE_SIZE)

    obstacles_meta, free_meta, rooms_meta = [], [], []
    for i, room in enumerate(rooms):
        b.material(f"room{i}_floor", tex("floor"), float(rng.uniform(0.8, 2.0)))
        b.material(f"room{i}_wall", tex("wall"), float(rng.uniform(0.8, 2.5)))
        b.material(f"room{i}_ceiling", tex("ceiling"), float(rng.uniform(1.0, 3.0)))
    b.material("passage_floor", tex("floor"), 1.2)
    b.material("passage_wall", tex("wall"), 1.5)
    b.material("passage_ceiling", tex("ceiling"), 1.5)
    for role in ("wood", "fabric", "metal", "paint", "stone", "misc", "art"):
        b.material(role, tex("furniture"), float(rng.uniform(0.3, 1.0)))
    b.material("books", None, 1.0, vertex_colors=True)

    for i, room in enumerate(rooms):
        floor, ceiling = _floor_and_ceiling(room)
        b.add(f"room{i}_floor", floor)
        b.add(f"room{i}_ceiling", ceiling)
        b.add(f"room{i}_wall", _walls_of(room))
        decor, lights = _decorate(rng, room)
        for mat, part in decor:
            b.add(mat, part)
        for it in _furnish(rng, room, t_wall) + lights:
            for mat, part, col in it.parts:
                # partitions take the room's wall material
                name = f"room{i}_wall" if mat == "partition" else mat
                b.add(name, part, col)
            obstacles_meta.append({"room": i, "min": it.lo.tolist(), "max": it.hi.tolist()})
        rlo = np.array([room.lo[0], room.lo[1], 0.0])
        rhi = np.array([room.hi[0], room.hi[1], room.height])
        rooms_meta.append({"name": f"room{i}", "min": rlo.tolist(), "max": rhi.tolist()})
        room_obs = [(np.array(o["min"]), np.array(o["max"])) for o in obstacles_meta if o["room"] == i]
        # wall decorations are within WALL_DECOR_DEPTH of the walls: keep free boxes off them
        inset = np.array([WALL_DECOR_DEPTH, WALL_DECOR_DEPTH, 0.0])
        for lo, hi in _free_boxes(rlo + inset, rhi - inset, room_obs):
            free_meta.append({"room": i, "min": lo.tolist(), "max": hi.tolist()})
    passages_meta = []
    for k, p in enumerate(passages):
        fl, ce, wa = _passage_geometry(p)
        if p.kind == "corridor":
            b.add("passage_floor", fl)
            b.add("passage_ceiling", ce)
            b.add("passage_wall", wa)
        else:  # door jambs and lintel take the parent room's materials
            r0 = p.rooms[0]
            b.add(f"room{r0}_floor", fl)
            b.add(f"room{r0}_wall", ce)
            b.add(f"room{r0}_wall", wa)
        passages_meta.append({"kind": p.kind, "rooms": list(p.rooms), "min": p.lo.tolist(), "max": p.hi.tolist()})
        if p.kind == "corridor":
            free_meta.append({"room": -1 - k, "min": p.lo.tolist(), "max": p.hi.tolist()})

    meshes = b.build()
    all_lo = np.min([r["min"] for r in rooms_meta], axis=0)
    all_hi = np.max([r["max"] for r in rooms_meta], axis=0)
    meta = {
        "generator": "omnibench.scenes.procedural", "version": DEMO_VERSION, "index": index,
        "wall_thickness": t_wall, "floor_z": 0.0,
        "rooms": rooms_meta, "passages": passages_meta,
        "obstacles": obstacles_meta, "free_boxes": free_meta,
        "interior_bounds": [all_lo.tolist(), all_hi.tolist()],
    }
    return Scene(scene_id=demo_scene_id(index), dataset="demo", split=split, meshes=meshes,
                 indoor=True, source=f"demo:{index}", meta=meta)
