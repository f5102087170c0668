"""Renderers against analytic scenes: range inside a sphere and a box room, per pixel.

The expected range of every ERP pixel is computed here independently (ray-sphere and ray-plane
distances from the docs/design.md §3 ray formula written out below, not from omnibench.geometry.erp), so
these tests pin the ERP convention, the pose convention and the renderer together.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnibench.geometry import poses
from omnibench.render import RenderConfig, make_renderer
from omnibench.scenes.base import Scene, SceneMesh


def design_rays(H: int) -> np.ndarray:
    """[H, 2H, 3] unit rays straight from docs/design.md §3 (independent of omnibench.geometry.erp)."""
    W = 2 * H
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    lam = 2 * math.pi * (u / W - 0.5)
    phi = math.pi * (0.5 - v / H)
    return np.stack([np.sin(lam) * np.cos(phi), -np.sin(phi), np.cos(lam) * np.cos(phi)], axis=-1)


def icosphere(subdiv: int, radius: float):
    """Geodesic sphere built here (icosahedron, midpoint subdivision, projected to the sphere)."""
    t = (1 + 5 ** 0.5) / 2
    V = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    F = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
                  [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5],
                  [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    for _ in range(subdiv):
        edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(edges, axis=0, return_inverse=True)
        mid = V[uniq].mean(axis=1)
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = inv.reshape(3, -1).T + len(V)
        V = np.concatenate([V, mid])
        a, b, c = F.T
        ab, bc, ca = m.T
        F = np.concatenate([np.stack(x, 1) for x in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
    return V * radius, F


def box_room(lo, hi, faces_inward=True) -> SceneMesh:
    """Closed axis-aligned box [lo, hi] of 12 triangles (exact planes: no tessellation error)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    V = lo + c * (hi - lo)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    F = []
    for a, b, cc, d in quads:
        # (a, b, c) winds counter-clockwise seen from outside: reverse it for a room
        F += [(a, cc, b), (a, d, cc)] if faces_inward else [(a, b, cc), (a, cc, d)]
    return SceneMesh("room", V.astype(np.float32), np.array(F, np.int32), base_color=(120, 130, 140))


def sphere_range(o: np.ndarray, d: np.ndarray, r: float) -> np.ndarray:
    """Distance from o (inside) along unit d to the sphere |p| = r."""
    b = d @ o
    return -b + np.sqrt(b * b - (o @ o - r * r))


def box_range(o: np.ndarray, d: np.ndarray, lo, hi) -> np.ndarray:
    """Distance from o (inside) along unit d to the walls of the box [lo, hi] (nearest exit plane)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t_lo = (np.asarray(lo) - o) / d
        t_hi = (np.asarray(hi) - o) / d
    t = np.where(d > 0, t_hi, np.where(d < 0, t_lo, np.inf))
    return t.min(axis=-1)


POSES = {
    "centred": poses.se3(poses.camera_rotation(0.0), [0.0, 0.0, 0.0]),
    "off_centre": poses.se3(poses.camera_rotation(0.0), [0.37, -0.52, 0.21]),
    "rotated": poses.se3(poses.camera_rotation(0.9, 0.4, -0.7), [-0.3, 0.25, -0.4]),
}


@pytest.fixture(scope="module")
def sphere_scene():
    V, F = icosphere(7, 2.0)
    return Scene("sphere", "test", "all", [SceneMesh("sphere", V.astype(np.float32), F.astype(np.int32))]), V, F


def test_sphere_range_everywhere(sphere_scene):
    """Camera inside a sphere of radius r: range = analytic ray-sphere distance to 1e-4 relative.

    The polyhedron lies between its in-sphere (radius r_in = smallest face-plane distance) and r,
    so the true mesh range lies between the ray distances to those two spheres; the icosphere is
    fine enough (checked) that this band is under 1e-4 relative.
    """
    scene, V, F = sphere_scene
    r = 2.0
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    r_in = np.min(np.abs(np.einsum("ij,ij->i", n / np.linalg.norm(n, axis=1, keepdims=True), V[F[:, 0]])))
    assert 1 - r_in / r < 5e-5  # tessellation error budget
    renderer = make_renderer("mitsuba", scene)
    H = 96
    Ts = list(POSES.values())
    views = renderer.render(Ts, RenderConfig(height=H))
    rays = design_rays(H)
    for T, view in zip(Ts, views):
        assert view.depth.shape == (H, 2 * H) and view.depth.dtype == np.float32
        assert view.rgb.shape == (H, 2 * H, 3) and view.rgb.dtype == np.uint8
        assert view.valid.all(), "closed sphere: every ray must hit (edge misses are re-cast)"
        d_world = rays @ T[:3, :3].T
        dw = d_world.reshape(-1, 3)
        outer = sphere_range(T[:3, 3], dw, r).reshape(H, 2 * H)
        inner = sphere_range(T[:3, 3], dw, r_in).reshape(H, 2 * H)
        tol = 2e-6 * outer  # float32 rounding
        assert np.all(view.depth >= inner - tol) and np.all(view.depth <= outer + tol)
        assert np.max(np.abs(view.depth - outer) / outer) < 1e-4


def test_box_room_range_per_pixel():
    """Inside an axis-aligned box: range = analytic ray-plane distance per pixel, several poses in one batch."""
    lo, hi = (-2.0, -1.5, -1.2), (3.0, 2.5, 1.8)
    scene = Scene("box", "test", "all", [box_room(lo, hi)])
    renderer = make_renderer("mitsuba", scene)
    H = 80
    Ts = list(POSES.values())
    views = renderer.render(Ts, RenderConfig(height=H))
    rays = design_rays(H)
    for (name, T), view in zip(POSES.items(), views):
        expect = box_range(T[:3, 3], rays @ T[:3, :3].T, lo, hi)
        assert view.valid.all(), name
        rel = np.abs(view.depth - expect) / expect
        assert rel.max() < 1e-5, f"{name}: max relative range error {rel.max():.2e}"


def test_box_room_pins_camera_axes():
    """A level camera looking along +X sees the +X wall at the centre pixel, the floor at the bottom row,
    the -Y wall (its right) at column 3W/4: hand-computed distances."""
    lo, hi = (-2.0, -1.5, -1.2), (3.0, 2.5, 1.8)
    scene = Scene("box", "test", "all", [box_room(lo, hi)])
    o = np.array([0.5, 0.25, 0.3])
    T = poses.se3(poses.camera_rotation(0.0), o)
    H = 64
    view = make_renderer("mitsuba", scene).render([T], RenderConfig(height=H))[0]
    W = 2 * H
    # centre pixel (u = W/2, v = H/2) is half a pixel off +z; the +X wall is 2.5 m away
    lam, phi = 2 * math.pi * ((W // 2 + 0.5) / W - 0.5), math.pi * (0.5 - (H // 2 + 0.5) / H)
    assert view.depth[H // 2, W // 2] == pytest.approx(2.5 / (math.cos(lam) * math.cos(phi)), rel=1e-5)
    # bottom row looks down: floor at z = -1.2, 1.5 m below the camera
    assert view.depth[-1, W // 2] == pytest.approx(1.5 / math.sin(math.pi / 2 - math.pi * 0.5 / H), rel=1e-5)
    # column 3W/4 looks along camera +x = world -Y: the wall at y = -1.5 is 1.75 m away
    lam = 2 * math.pi * ((3 * W // 4 + 0.5) / W - 0.5)
    phi = math.pi * (0.5 - (H // 2 + 0.5) / H)
    assert view.depth[H // 2, 3 * W // 4] == pytest.approx(1.75 / (math.sin(lam) * math.cos(phi)), rel=1e-5)


def test_range_cap_and_noise():
    lo, hi = (-10.0, -1.0, -1.0), (10.0, 1.0, 1.0)
    scene = Scene("corridor", "test", "all", [box_room(lo, hi)])
    T = poses.se3(poses.camera_rotation(0.0), [0.0, 0.0, 0.0])
    renderer = make_renderer("mitsuba", scene)
    H = 48
    exact = renderer.render([T], RenderConfig(height=H, max_range=100.0))[0]
    capped = renderer.render([T], RenderConfig(height=H, max_range=5.0))[0]
    far = exact.depth > 5.0
    assert far.any() and (~far).any()
    assert not capped.valid[far].any() and np.all(capped.depth[far] == 0)
    assert np.array_equal(capped.depth[~far], exact.depth[~far])
    noisy_a = renderer.render([T], RenderConfig(height=H, depth_noise=0.01), seed=3)[0]
    noisy_b = renderer.render([T], RenderConfig(height=H, depth_noise=0.01), seed=3)[0]
    noisy_c = renderer.render([T], RenderConfig(height=H, depth_noise=0.01), seed=4)[0]
    assert np.array_equal(noisy_a.depth, noisy_b.depth)
    assert not np.array_equal(noisy_a.depth, noisy_c.depth)
    rel = noisy_a.depth[exact.valid] / exact.depth[exact.valid] - 1
    assert 0.008 < rel.std() < 0.012 and abs(rel.mean()) < 1e-3


def test_misses_are_invalid_and_black():
    """An open scene (a single wall): rays that hit nothing have depth 0, valid False, black colour."""
    wall = SceneMesh("wall", np.array([[2, -1, -1], [2, 1, -1], [2, 1, 1], [2, -1, 1]], np.float32),
                     np.array([[0, 1, 2], [0, 2, 3]], np.int32), base_color=(200, 50, 25))
    view = make_renderer("mitsuba", Scene("wall", "test", "all", [wall], indoor=False)).render(
        [poses.se3(poses.camera_rotation(0.0))], RenderConfig(height=32))[0]
    assert view.valid[16, 32] and tuple(view.rgb[16, 32]) == (200, 50, 25)
    assert 0.0 < view.valid.mean() < 0.5
    assert np.all(view.depth[~view.valid] == 0) and np.all(view.rgb[~view.valid] == 0)


def test_edge_miss_recast_restores_isolated_holes():
    """Embree's rare edge misses (single pixels whose 4 neighbours hit) are re-cast: punch such holes
    into a rendered box room and check the re-cast puts back the analytic range and the colour."""
    from omnibench.render.postprocess import isolated_misses

    lo, hi = (-2.0, -1.5, -1.2), (3.0, 2.5, 1.8)
    renderer = make_renderer("mitsuba", Scene("box", "test", "all", [box_room(lo, hi)]))
    H = 40
    T = np.stack([POSES["rotated"], POSES["off_centre"]])
    views = renderer.render(list(T), RenderConfig(height=H))
    depth = np.stack([v.depth for v in views])
    rgb = np.stack([v.rgb for v in views])
    holes = [(0, 10, 5), (0, 20, 0), (1, 33, 79), (1, 1, 40)]   # includes both wrap-around columns
    hit = np.ones_like(depth, dtype=bool)
    d2, c2 = depth.copy(), rgb.copy()
    for s, v, u in holes:
        hit[s, v, u] = False
        d2[s, v, u] = 0
        c2[s, v, u] = 0
    hit[0, 0, 7] = False          # a miss in the top row is not "isolated": it has no row above
    assert sorted(zip(*[a.tolist() for a in isolated_misses(hit)])) == sorted(holes)
    renderer._recast(T, H, isolated_misses(hit), d2, c2, 100.0)
    rays = design_rays(H)
    for s, v, u in holes:
        expect = box_range(T[s, :3, 3], rays[v, u] @ T[s, :3, :3].T, lo, hi)
        assert d2[s, v, u] == pytest.approx(expect, rel=1e-4)
        assert tuple(c2[s, v, u]) == (120, 130, 140)
