"""Free-space placement: never within the clearance of geometry, upright, at the asked height,
deterministic in the seed, and a clear PlacementError when there is no free space.

The checks are independent of the placement's own Mitsuba ray casts: exact point-to-box distances
for a scene made of boxes, and a brute-force numpy ray-triangle test in random directions.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnibench.rigs import PlacementConfig, PlacementError, load_rig, place_rig, sample_group_poses
from omnibench.scenes.base import Scene, SceneMesh

ROOM = (np.array([0.0, 0.0, 0.0]), np.array([6.0, 4.0, 2.6]))
OBSTACLES = [
    (np.array([1.0, 1.0, 0.0]), np.array([2.5, 2.0, 0.75])),    # table-like block (its top is a floor)
    (np.array([3.5, 0.0, 0.0]), np.array([5.0, 1.5, 2.2])),     # big cabinet: must never contain a camera
    (np.array([4.2, 2.8, 0.0]), np.array([4.25, 2.85, 2.6])),   # 5 cm pillar, floor to ceiling
]


def box_mesh(name, lo, hi, inward=False) -> SceneMesh:
    c = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    V = lo + c * (hi - lo)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    F = []
    for a, b, cc, d in quads:   # these windings face outward (normal (b-a)x(c-a)); flip for a room
        F += [(a, cc, b), (a, d, cc)] if inward else [(a, b, cc), (a, cc, d)]
    return SceneMesh(name, V.astype(np.float32), np.array(F, np.int32))


def room_scene() -> Scene:
    meshes = [box_mesh("room", *ROOM, inward=True)] + [box_mesh(f"obj{i}", lo, hi) for i, (lo, hi) in enumerate(OBSTACLES)]
    return Scene("boxroom", "test", "all", meshes)


def exact_clearance(p: np.ndarray) -> float:
    """Exact distance from point p to the room walls and the obstacle boxes (negative if inside a box)."""
    lo, hi = ROOM
    d = min(np.min(p - lo), np.min(hi - p))
    for blo, bhi in OBSTACLES:
        outside = np.maximum(np.maximum(blo - p, 0), p - bhi)
        if np.all(outside == 0):
            return -1.0
        d = min(d, float(np.linalg.norm(outside)))
    return float(d)


def ray_triangle_min_distance(scene: Scene, points: np.ndarray, n_dirs: int = 1500, seed: int = 0) -> np.ndarray:
    """Nearest hit over random directions from each point: a brute-force Moller-Trumbore ray-triangle
    test written here in numpy (independent of Mitsuba/Embree). Returns [len(points)] metres."""
    V = [np.asarray(m.vertices, np.float64) for m in scene.meshes]
    tri = np.concatenate([v[np.asarray(m.faces)] for v, m in zip(V, scene.meshes)])   # [T, 3, 3]
    a, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    d = np.random.default_rng(seed).standard_normal((n_dirs, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    out = np.full(len(points), np.inf)
    chunk = max(1, 4_000_000 // (len(tri) * n_dirs) or 1)
    for i in range(0, len(points), chunk):
        o = points[i:i + chunk, None, None, :]                 # [P, 1, 1, 3]
        dd = d[None, :, None, :]                               # [1, D, 1, 3]
        p = np.cross(dd, e2)                                   # [1, D, T, 3]
        det = np.einsum("...k,...k->...", p, e1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            s = o - a                                          # [P, 1, T, 3]
            u = np.einsum("...k,...k->...", s, p) * inv
            q = np.cross(s, e1)
            v = np.einsum("...k,...k->...", dd, q) * inv
            t = np.einsum("...k,...k->...", q, e2) * inv
            ok = (np.abs(det) > 1e-12) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
        out[i:i + chunk] = np.where(ok, t, np.inf).min(axis=(1, 2))
    return out


def surface_below(p: np.ndarray) -> float:
    z = 0.0
    for blo, bhi in OBSTACLES:
        if np.all(p[:2] >= blo[:2]) and np.all(p[:2] <= bhi[:2]) and bhi[2] <= p[2]:
            z = max(z, bhi[2])
    return z


@pytest.mark.parametrize("rig_name", ["random", "s2d3ds-ring"])
def test_placement_respects_clearance(rig_name):
    scene = room_scene()
    cfg = PlacementConfig(clearance=0.25, height_range=(0.4, 1.6))
    sampler = load_rig(rig_name)
    centres = []
    for seed in range(25):
        g = sample_group_poses(scene, sampler, seed, cfg)
        T_wr = g.T_world_rig
        assert np.allclose(T_wr[:3, 2], [0, 0, 1], atol=1e-12), "rig must be upright"
        origin = T_wr[:3, 3]
        assert cfg.height_range[0] - 1e-9 <= origin[2] - surface_below(origin) <= cfg.height_range[1] + 1e-9
        spec = sampler.sample(np.random.default_rng(seed))   # the rig is the seed's first draw
        assert np.allclose(g.T_world_cam, T_wr @ spec.T_rig_cam) and np.array_equal(g.fov_deg, spec.fov_deg)
        for T in g.T_world_cam:
            assert exact_clearance(T[:3, 3]) >= cfg.clearance - 1e-6, (seed, T[:3, 3])
        centres.append(g.T_world_cam[:, :3, 3])
    centres = np.concatenate(centres)
    assert ray_triangle_min_distance(scene, centres).min() >= cfg.clearance - 1e-6
    assert np.ptp(centres[:, 0]) > 2.0 and np.ptp(centres[:, 1]) > 1.5   # spread over the room


def test_placement_deterministic_in_seed():
    scene = room_scene()
    sampler = load_rig("random")
    a = sample_group_poses(scene, sampler, 42)
    b = sample_group_poses(scene, sampler, 42)
    c = sample_group_poses(scene, sampler, 43)
    assert np.array_equal(a.T_world_cam, b.T_world_cam) and np.array_equal(a.fov_deg, b.fov_deg)
    assert not np.allclose(a.T_world_cam, c.T_world_cam)
    assert a.rig["name"] == "random" and len(a.rig["T_world_rig"]) == 16


def test_placement_tilt_and_yaw():
    scene = room_scene()
    spec = load_rig("s2d3ds-ring").sample(np.random.default_rng(0))
    rng = np.random.default_rng(7)
    tilts, yaws = [], []
    for _ in range(20):
        T = place_rig(scene, spec, rng, PlacementConfig(max_tilt_deg=10.0))
        tilts.append(math.degrees(math.acos(np.clip(T[2, 2], -1, 1))))
        yaws.append(math.atan2(T[1, 0], T[0, 0]))
    assert max(tilts) <= 10.0 * math.sqrt(2) + 1e-6 and max(tilts) > 1.0
    assert np.ptp(yaws) > math.pi   # yaw spreads over the circle


def test_no_free_space_raises_clear_error():
    tiny = Scene("closet", "test", "all", [box_mesh("closet", np.zeros(3), np.full(3, 0.3), inward=True)])
    with pytest.raises(PlacementError, match=r"closet.*no free space.*200 candidates"):
        sample_group_poses(tiny, load_rig("random"), 0, PlacementConfig(max_tries=200))


def test_open_mesh_option():
    ground = SceneMesh("ground", np.array([[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]], np.float32),
                       np.array([[0, 1, 2], [0, 2, 3]], np.int32))
    scene = Scene("field", "test", "all", [ground], indoor=False)
    g = sample_group_poses(scene, load_rig("s2d3ds-ring"), 3, PlacementConfig(height_range=(1.0, 1.5)))
    assert np.all((g.T_world_cam[:, 2, 3] >= 1.0) & (g.T_world_cam[:, 2, 3] <= 1.5))
    with pytest.raises(PlacementError, match="no ceiling above"):
        sample_group_poses(scene, load_rig("s2d3ds-ring"), 3, PlacementConfig(indoor=True, max_tries=100))


def test_demo_scene_placement_uses_free_space():
    from omnibench.scenes.procedural import generate_demo_scene

    scene = generate_demo_scene(1)
    sampler = load_rig("random")
    cfg = PlacementConfig()
    pts = np.concatenate([sample_group_poses(scene, sampler, s, cfg).T_world_cam[:, :3, 3] for s in range(3)])
    lo, hi = np.array(scene.meta["interior_bounds"][0]), np.array(scene.meta["interior_bounds"][1])
    assert np.all((pts >= lo) & (pts <= hi))
    assert ray_triangle_min_distance(scene, pts, n_dirs=300).min() >= cfg.clearance - 1e-6


def test_box_helper_normals_point_as_named():
    m = box_mesh("b", np.zeros(3), np.ones(3))
    V, F = m.vertices.astype(float), m.faces
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    centre_to_face = V[F].mean(axis=1) - 0.5
    assert np.all(np.einsum("ij,ij->i", n, centre_to_face) > 0)   # solid box: outward
