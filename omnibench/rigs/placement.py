"""Free-space placement of a rig in a scene: bounded rejection sampling checked by ray casts.

Frames and units: world Z-up, metres. The returned ``T_world_rig`` maps the rig frame (Z-up) to the
world; the rig is upright (rig +Z = world +Z) up to an optional small random pitch/roll, with a
uniformly random yaw. Camera poses are ``T_world_rig @ T_rig_cam``.

A candidate is accepted when (all by ray casts from the candidate, see :class:`PlacementConfig`):
* indoor scenes: geometry below (the floor) and above (the ceiling); open scenes need neither;
* the rig origin is ``height_range`` above the first surface below it (or above the scene's lowest
  point in an open scene with nothing below);
* nothing lies within ``extent + clearance`` of the rig origin and within ``clearance`` of any camera
  centre along ``num_directions`` evenly spread rays;
* indoor: at least ``min_enclosed`` of those rays hit something (not outside the building), and at
  most ``max_backface`` of the hits see a triangle's back side (not inside a closed object).
Positions are drawn uniformly in the scene bounds, or in the free-space boxes of
``scene.meta["free_space"]`` / ``scene.meta["free_boxes"]`` (``{"min": [x,y,z], "max": [x,y,z]}``
each, world metres; the procedural ``demo`` scenes provide them) when the scene source has them. Every random number comes from the ``rng`` passed in.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from omnibench.errors import InputError, OmnibenchError
from omnibench.geometry import poses
from omnibench.rigs.raycast import fibonacci_directions, get_caster
from omnibench.rigs.spec import RigSampler, RigSpec
from omnibench.scenes.base import Scene


class PlacementError(OmnibenchError):
    """No free-space placement was found within the configured number of tries."""


@dataclass(frozen=True)
class PlacementConfig:
    """Placement rules (metres, degrees).

    clearance: minimum distance from every camera centre to any geometry (the whole ball of radius
        rig extent + clearance around the rig origin must be free).
    height_range: (min, max) height of the rig origin above the surface below it.
    indoor: require a floor below and a ceiling above and an enclosing mesh (True), or not (False:
        open/outdoor meshes; the rig stands ``height_range`` above the ground under it); ``"auto"``
        decides per scene by probing for a ceiling (``omnibench.rigs.indoor``); None =
        ``scene.indoor`` (``"auto"`` for ``mesh:`` scenes). CLI: ``--placement indoor=false``.
    max_tilt_deg: rig pitch and roll are uniform in ±max_tilt_deg (0 = exactly upright).
    max_tries: candidate positions tried before giving up with PlacementError.
    num_directions: rays per point for the clearance test.
    min_enclosed: indoor: share of the origin's rays that must hit geometry.
    max_backface: indoor: largest share of hits on back faces (None disables the inside-object test).
    """

    clearance: float = 0.2
    height_range: tuple[float, float] = (0.5, 1.8)
    indoor: bool | str | None = None
    max_tilt_deg: float = 0.0
    max_tries: int = 2000
    num_directions: int = 512
    min_enclosed: float = 0.95
    max_backface: float | None = 0.5

    def validate(self) -> None:
        if not (self.clearance >= 0 and math.isfinite(self.clearance)):
            raise InputError(f"placement clearance must be >= 0 metres, got {self.clearance!r}")
        lo, hi = self.height_range
        if not (0 <= lo <= hi):
            raise InputError(f"placement height_range must be 0 <= min <= max metres, got {self.height_range!r}")
        if self.max_tries < 1 or self.num_directions < 6:
            raise InputError("placement max_tries must be >= 1 and num_directions >= 6")
        if not (0 <= self.max_tilt_deg < 90):
            raise InputError(f"placement max_tilt_deg must be in [0, 90), got {self.max_tilt_deg!r}")
        if self.indoor not in (None, True, False, "auto"):
            raise InputError(f"placement indoor must be true, false or auto, got {self.indoor!r}")


@dataclass
class GroupPoses:
    """Poses of one group: ``T_world_cam`` [S, 4, 4] float64 (camera OpenCV -> world Z-up, metres),
    ``fov_deg`` [S] float64, ``rig`` JSON-able (name, params, T_world_rig as 16 floats);
    ``models``: each camera's own model (``RigCamera.model``), None for a FOV-only camera."""

    T_world_cam: np.ndarray
    fov_deg: np.ndarray
    rig: dict[str, Any] = field(default_factory=dict)
    T_world_rig: np.ndarray | None = None
    models: list = field(default_factory=list)


def _free_boxes(scene: Scene, bounds: np.ndarray) -> np.ndarray:
    """[K, 2, 3] boxes to sample positions in: ``scene.meta["free_space"]`` if given, else the bounds."""
    meta = scene.meta if isinstance(scene.meta, dict) else {}
    hint = meta.get("free_space") or meta.get("free_boxes")
    if hint:
        try:
            boxes = np.asarray([[b["min"], b["max"]] if isinstance(b, dict) else b for b in hint], dtype=np.float64)
        except (TypeError, ValueError, KeyError):
            raise InputError(f"scene {scene.scene_id!r}: meta['free_space'/'free_boxes'] must be a list of "
                             "{'min': [x, y, z], 'max': [x, y, z]} or [[xmin, ymin, zmin], [xmax, ymax, zmax]] "
                             "boxes") from None
        if boxes.ndim != 3 or boxes.shape[1:] != (2, 3) or np.any(boxes[:, 1] < boxes[:, 0]):
            raise InputError(f"scene {scene.scene_id!r}: meta free-space boxes malformed: {hint!r}")
        return boxes
    return bounds[None]


def _sample_in_boxes(rng: np.random.Generator, boxes: np.ndarray, n: int) -> np.ndarray:
    vol = np.prod(np.maximum(boxes[:, 1] - boxes[:, 0], 1e-9), axis=1)
    k = rng.choice(len(boxes), size=n, p=vol / vol.sum())
    return boxes[k, 0] + rng.random((n, 3)) * (boxes[k, 1] - boxes[k, 0])


def _rotations_z(angles: np.ndarray) -> np.ndarray:
    """[n, 3, 3] stack of ``poses.rot_z`` (same entries: ``math`` cos/sin of each angle)."""
    c = np.array([math.cos(a) for a in angles])
    s = np.array([math.sin(a) for a in angles])
    R = np.zeros((len(angles), 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


def _rig_rotation(rng: np.random.Generator, n: int, max_tilt_deg: float) -> np.ndarray:
    """[n, 3, 3] ``rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)`` (rig -> world), built as whole stacks."""
    yaw = rng.uniform(0.0, 2.0 * math.pi, n)
    tilt = math.radians(max_tilt_deg)
    pitch = rng.uniform(-tilt, tilt, n) if tilt > 0 else np.zeros(n)
    roll = rng.uniform(-tilt, tilt, n) if tilt > 0 else np.zeros(n)
    Rz = _rotations_z(yaw)
    if tilt == 0:
        return Rz   # rot_y(0) and rot_x(0) are identities: the product is Rz, bit for bit
    Ry = np.stack([poses.rot_y(a) for a in pitch])
    Rx = np.stack([poses.rot_x(a) for a in roll])
    return poses.matmul(poses.matmul(Rz, Ry), Rx)


_BOUNDS: dict[int, tuple[weakref.ref, tuple, np.ndarray]] = {}


def _scene_bounds(scene: Scene) -> np.ndarray:
    """``scene.bounds()`` as float64, cached while the scene and its vertex arrays are the same
    objects (concatenating a million-vertex scene per group would cost more than the placement)."""
    key = id(scene)
    stamp = tuple((id(m.vertices), np.shape(m.vertices)) for m in scene.meshes)
    entry = _BOUNDS.get(key)
    if entry is not None and entry[0]() is scene and entry[1] == stamp:
        return entry[2]
    bounds = scene.bounds().astype(np.float64)
    try:
        ref = weakref.ref(scene, lambda _r, k=key: _BOUNDS.pop(k, None))
    except TypeError:
        return bounds
    _BOUNDS[key] = (ref, stamp, bounds)
    return bounds


#: Candidates whose clearance rays go into one batch, in order: a first candidate passes most of the
#: time in a furnished room, so the first batch is small and later ones grow (the decision is the
#: first passing candidate in draw order whatever the batching, see :func:`place_rig`).
_CLEARANCE_BATCHES = (2, 6, 24)


def _clearance_chunks(m: int):
    """Consecutive [start, stop) ranges covering ``range(m)``, sized by ``_CLEARANCE_BATCHES``
    (the last size repeats)."""
    start, k = 0, 0
    while start < m:
        size = _CLEARANCE_BATCHES[min(k, len(_CLEARANCE_BATCHES) - 1)]
        yield start, min(m, start + size)
        start += size
        k += 1


def place_rig(scene: Scene, rig_spec: RigSpec, rng: np.random.Generator,
              placement: PlacementConfig | None = None, caster=None) -> np.ndarray:
    """Find ``T_world_rig`` (4x4 float64, rig Z-up -> world Z-up, metres) in free space.

    ``caster``: the ray caster to use (``omnibench.rigs.raycast.caster_for_renderer`` lends the
    renderer's loaded scene); default: one built for ``scene`` and cached.

    Candidates are drawn 64 at a time (positions, heights, rotations, in that order, from ``rng``)
    and the first one in draw order that passes every test is returned; the tests run in batches of
    a few candidates (all their clearance rays in one cast) and stop at the first batch holding a
    passing candidate, so the result does not depend on the batching.
    Raises PlacementError naming the scene and the reasons candidates failed when none of
    ``placement.max_tries`` candidates passes (rules in the module docstring).
    """
    cfg = placement or PlacementConfig()
    cfg.validate()
    caster = caster if caster is not None else get_caster(scene)
    indoor = resolve_indoor(scene, cfg, caster)["indoor"]
    bounds, boxes = _sampling_boxes(scene, cfg, indoor)
    extent, c_rig = rig_spec.extent, rig_spec.centres
    dirs = fibonacci_directions(cfg.num_directions)
    reasons = {"no floor below": 0, "no ceiling above": 0, "too close to geometry": 0,
               "not enclosed (outside the scene)": 0, "inside an object (back faces)": 0,
               "no room between floor and ceiling": 0}
    tried = 0
    batch = 64
    while tried < cfg.max_tries:
        n = min(batch, cfg.max_tries - tried)
        tried += n
        p = _sample_in_boxes(rng, boxes, n)
        heights = rng.uniform(cfg.height_range[0], cfg.height_range[1], n)
        R = _rig_rotation(rng, n, cfg.max_tilt_deg)
        q, ok = _vertical_test(caster, p, heights, boxes, bounds, indoor, extent, cfg, reasons)
        if not ok.any():
            continue
        T = _clearance_test(caster, q, R, np.nonzero(ok)[0], c_rig, extent, dirs, indoor, cfg, reasons)
        if T is not None:
            return T
    raise _no_free_space(scene, rig_spec, extent, cfg, indoor, tried, reasons)


def _sampling_boxes(scene: Scene, cfg: PlacementConfig, indoor: bool) -> tuple[np.ndarray, np.ndarray]:
    """(scene bounds [2, 3], the boxes [K, 2, 3] positions are drawn in); world Z-up, metres. An
    open (or flat) scene drawn in its bounds is probed from up to the top of the height range above
    the geometry too."""
    bounds = _scene_bounds(scene)
    boxes = _free_boxes(scene, bounds)
    if boxes is not None and boxes.shape[0] == 1 and np.array_equal(boxes[0], bounds) and (
            not indoor or bounds[1, 2] - bounds[0, 2] < 1e-6):
        boxes = boxes.copy()
        boxes[0, 1, 2] += cfg.height_range[1]
    return bounds, boxes


def _vertical_test(caster, p: np.ndarray, heights: np.ndarray, boxes, bounds: np.ndarray, indoor: bool,
                   extent: float, cfg: PlacementConfig, reasons: dict[str, int]) -> tuple[np.ndarray, np.ndarray]:
    """Stage 1: floor / ceiling along the vertical through each sampled point ``p`` [n, 3] (world
    Z-up, metres; one cast, down then up). Returns (rig origins q [n, 3]: ``heights`` above the
    floor, or above the scene's lowest point with nothing below; ok [n] bool), counting rejections
    in ``reasons``. ``p`` is modified (open scenes cast from above the geometry)."""
    n = len(p)
    up = np.array([0.0, 0.0, 1.0])
    if not indoor:  # open scenes: the ground under a point is the first surface seen from above
        p[:, 2] = boxes[:, 1, 2].max() + 1.0
    vertical = np.concatenate([np.broadcast_to(-up, p.shape), np.broadcast_to(up, p.shape)])
    t_vert, _ = caster.cast(np.concatenate([p, p]), vertical)
    t_dn, t_up = t_vert[:n], t_vert[n:]
    has_floor, has_ceil = np.isfinite(t_dn), np.isfinite(t_up)
    floor_z = np.where(has_floor, p[:, 2] - np.where(has_floor, t_dn, 0.0), bounds[0, 2])
    q = p.copy()
    q[:, 2] = floor_z + heights
    ok = np.ones(n, dtype=bool)
    if indoor:
        reasons["no floor below"] += int((~has_floor).sum())
        reasons["no ceiling above"] += int((has_floor & ~has_ceil).sum())
        ok &= has_floor & has_ceil
        ceil_z = p[:, 2] + np.where(has_ceil, t_up, np.inf)
        room = q[:, 2] + extent + cfg.clearance < ceil_z
        reasons["no room between floor and ceiling"] += int((ok & ~room).sum())
        ok &= room
    return q, ok


def _clearance_test(caster, q: np.ndarray, R: np.ndarray, survivors: np.ndarray, c_rig: np.ndarray, extent: float,
                    dirs: np.ndarray, indoor: bool, cfg: PlacementConfig,
                    reasons: dict[str, int]) -> np.ndarray | None:
    """Stage 2: clearance from the rig origin ``q[i]`` and every camera centre (``c_rig`` [S, 3] in
    the rig frame, rotated by ``R[i]``; world Z-up, metres) along the unit rays ``dirs``, and indoors the enclosure and
    back-face tests, for the ``survivors`` of stage 1 a few at a time in draw order. Returns
    ``T_world_rig`` of the first that passes, or None; counts rejections in ``reasons``."""
    need = np.full(1 + len(c_rig), cfg.clearance)
    need[0] = extent + cfg.clearance
    for a, b in _clearance_chunks(len(survivors)):
        idx = survivors[a:b]
        centres = q[idx, None, :] + poses.matvec(R[idx, None], c_rig[None])        # [m, S, 3]
        pts = np.concatenate([q[idx, None, :], centres], axis=1)                     # [m, 1+S, 3]
        m, P = pts.shape[:2]
        st = caster.clearance_stats(pts.reshape(-1, 3), dirs)
        nearest = st.nearest.reshape(m, P)
        clear = np.all(nearest >= need[None, :], axis=1)
        reasons["too close to geometry"] += int((~clear).sum())
        good = clear
        if indoor:
            hits0 = st.hits.reshape(m, P)[:, 0]
            enclosed = hits0 / len(dirs) >= cfg.min_enclosed
            reasons["not enclosed (outside the scene)"] += int((good & ~enclosed).sum())
            good &= enclosed
            if cfg.max_backface is not None:
                frac_back = st.back_hits.reshape(m, P)[:, 0] / np.maximum(hits0, 1)
                outside_obj = frac_back <= cfg.max_backface
                reasons["inside an object (back faces)"] += int((good & ~outside_obj).sum())
                good &= outside_obj
        if good.any():
            j = idx[int(np.argmax(good))]
            return poses.se3(R[j], q[j])
    return None


def _no_free_space(scene: Scene, rig_spec: RigSpec, extent: float, cfg: PlacementConfig, indoor: bool, tried: int,
                   reasons: dict[str, int]) -> PlacementError:
    """The error of a placement whose ``tried`` candidates all failed, naming the reasons."""
    why = ", ".join(f"{k}: {v}" for k, v in reasons.items() if v)
    return PlacementError(
        f"scene {scene.scene_id!r} ({scene.source or scene.dataset}): no free space for rig "
        f"{rig_spec.name!r} (extent {extent:.3f} m) after {tried} candidates with clearance "
        f"{cfg.clearance} m, height {cfg.height_range[0]}-{cfg.height_range[1]} m, "
        f"{'indoor (floor+ceiling)' if indoor else 'open mesh'}; rejected because {why or 'n/a'}. "
        + _placement_hint(indoor, reasons))


def _placement_hint(indoor: bool, reasons: dict[str, int]) -> str:
    """The exact options that address the most common rejection."""
    if indoor and (reasons.get("no ceiling above") or reasons.get("not enclosed (outside the scene)")):
        return ("For an open or outdoor mesh pass --placement indoor=false (Python: "
                "placement={'indoor': False}); or lower --placement clearance=... / height_range=MIN,MAX.")
    return ("Pass a smaller --placement clearance=... or height_range=MIN,MAX (metres), or more "
            "--placement max_tries=...; for an open mesh --placement indoor=false.")


def resolve_indoor(scene: Scene, cfg: PlacementConfig, caster=None) -> dict[str, Any]:
    """Whether placement treats ``scene`` as indoor, and how that was decided:
    ``{"indoor": bool, "decided_by": "placement" | "scene" | "auto", ...}`` (the auto probe adds
    its ceiling share, see ``omnibench.rigs.indoor``)."""
    if cfg.indoor is not None and cfg.indoor != "auto":
        return {"indoor": bool(cfg.indoor), "decided_by": "placement"}
    if cfg.indoor is None and scene.indoor != "auto":
        return {"indoor": bool(scene.indoor), "decided_by": "scene"}
    from omnibench.rigs.indoor import decide_indoor

    return decide_indoor(scene, caster)


def sample_group_poses(scene: Scene, rig_sampler: RigSampler, seed: int,
                       placement: PlacementConfig | None = None, caster=None) -> GroupPoses:
    """Draw a rig from ``rig_sampler`` and place it in ``scene``, all from ``np.random.default_rng(seed)``.

    ``caster``: see :func:`place_rig` (pass ``caster_for_renderer(renderer)`` to reuse the
    renderer's loaded scene; the poses are the same either way).

    Returns world poses of every camera (``T_world_cam = T_world_rig @ T_rig_cam``; OpenCV camera
    frame, Z-up world, metres), their FOVs (degrees) and the rig description for the manifest.
    """
    rng = np.random.default_rng(seed)
    spec = rig_sampler.sample(rng)
    T_world_rig = place_rig(scene, spec, rng, placement, caster)
    T_world_cam = poses.matmul(T_world_rig[None], spec.T_rig_cam)
    rig = {"name": rig_sampler.name, "params": rig_sampler.params, "T_world_rig": poses.to_flat16(T_world_rig)}
    return GroupPoses(T_world_cam=T_world_cam, fov_deg=spec.fov_deg, rig=rig, T_world_rig=T_world_rig,
                      models=spec.models)
