"""The built-in demo scenes: deterministic, disjoint splits, closed, rich, textured, 0.3 m..10 m+."""

from __future__ import annotations

import json

import numpy as np
import pytest

from omnibench.scenes.procedural import DEMO_SPLITS, generate_demo_scene
from omnibench.scenes.textures import FAMILIES, sample_texture
from scene_fixtures import cast_rays, scene_triangles, sphere_directions

INDICES = (0, 7, 1000)  # two train scenes and one test scene


@pytest.fixture(scope="module")
def scenes():
    return {i: generate_demo_scene(i) for i in INDICES}


def _free_points(scene, n_random: int, seed: int, margin: float = 0.25) -> np.ndarray:
    """Points inside the free boxes (shrunk by margin): near box corners and random."""
    rng = np.random.default_rng(seed)
    boxes = [(np.array(b["min"]), np.array(b["max"])) for b in scene.meta["free_boxes"]]
    boxes = [(lo + margin, hi - margin) for lo, hi in boxes if np.all(hi - lo > 2 * margin + 0.05)]
    vol = np.array([np.prod(hi - lo) for lo, hi in boxes])
    pts = [lo for lo, _ in boxes[:8]]  # a corner of each: right next to walls / furniture
    for k in rng.choice(len(boxes), size=n_random, p=vol / vol.sum()):
        lo, hi = boxes[k]
        pts.append(rng.uniform(lo, hi))
    return np.array(pts)


def test_demo_is_deterministic():
    a, b = generate_demo_scene(7), generate_demo_scene(7)
    assert a.scene_id == b.scene_id == "demo_0007"
    assert len(a.meshes) == len(b.meshes)
    for ma, mb in zip(a.meshes, b.meshes):
        assert ma.name == mb.name
        np.testing.assert_array_equal(ma.vertices, mb.vertices)
        np.testing.assert_array_equal(ma.faces, mb.faces)
        for x, y in ((ma.uv, mb.uv), (ma.texture, mb.texture), (ma.vertex_colors, mb.vertex_colors)):
            assert (x is None) == (y is None)
            if x is not None:
                np.testing.assert_array_equal(x, y)
    assert a.meta == b.meta
    json.dumps(a.meta)  # manifests can store it
    c = generate_demo_scene(8)
    assert c.num_triangles != a.num_triangles or not np.array_equal(c.meshes[0].vertices, a.meshes[0].vertices)


def test_splits_are_fixed_and_disjoint(scenes):
    train, test = set(DEMO_SPLITS["train"]), set(DEMO_SPLITS["test"])
    assert not train & test
    assert len(train) == 1000 and len(test) == 100
    assert scenes[0].split == "train" and scenes[7].split == "train" and scenes[1000].split == "test"


def test_scene_structure_and_sizes(scenes):
    for s in scenes.values():
        assert s.dataset == "demo" and s.indoor
        assert 1000 <= s.num_triangles <= 50000
        assert len(s.meta["rooms"]) >= 2, "several rooms joined by passages"
        assert len(s.meta["passages"]) == len(s.meta["rooms"]) - 1
        assert len(s.meta["obstacles"]) >= 3, "furniture"
        textured = [m for m in s.meshes if m.texture is not None]
        assert len(textured) >= 8
        for m in s.meshes:
            assert m.vertices.dtype == np.float32 and m.faces.dtype == np.int32
            assert m.faces.min() >= 0 and m.faces.max() < len(m.vertices)
            assert np.isfinite(m.vertices).all()
            if m.texture is not None:
                assert m.texture.dtype == np.uint8 and m.texture.ndim == 3 and m.texture.shape[2] == 3
                assert m.uv.shape == (len(m.vertices), 2)
                assert m.texture.std() > 3.0, f"{m.name}: texture carries detail"
        # the room of the hall is long enough for > 10 m ranges
        sizes = [np.array(r["max"]) - np.array(r["min"]) for r in s.meta["rooms"]]
        assert max(sz[:2].max() for sz in sizes) >= 10.5


def test_rooms_are_closed_and_seen_from_the_front(scenes):
    """From free-space points every ray hits geometry (no leak out of the rooms), and the first
    hit is on the front side of its triangle (walls face into the rooms, objects outward)."""
    dirs = sphere_directions(256, seed=1)
    for i, s in scenes.items():
        tris = scene_triangles(s)
        normals = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
        pts = _free_points(s, n_random=4, seed=i)[4:10]
        for p in pts:
            t, tri = cast_rays(tris, np.broadcast_to(p, dirs.shape).copy(), dirs)
            assert np.isfinite(t).all(), f"demo {i}: a ray from {p} escapes the scene"
            facing = np.einsum("rk,rk->r", normals[tri], dirs)
            assert (facing < 0).mean() > 0.995, f"demo {i}: back faces seen from {p}"


def test_free_boxes_hold_no_geometry(scenes):
    """No triangle vertex lies strictly inside a free box (boxes shrunk by 1 mm)."""
    for s in scenes.values():
        V = np.concatenate([m.vertices for m in s.meshes]).astype(np.float64)
        for b in s.meta["free_boxes"]:
            lo, hi = np.array(b["min"]) + 1e-3, np.array(b["max"]) - 1e-3
            inside = np.all((V > lo) & (V < hi), axis=1)
            assert not inside.any(), f"{s.scene_id}: geometry inside free box {b}"
        # and the free boxes are inside the rooms or corridors
        for b in s.meta["free_boxes"]:
            assert b["min"][2] >= -1e-9


def test_depth_range_spans_near_and_far(scenes):
    """From free-space points the seen ranges go below 0.5 m and beyond 10 m in every scene."""
    dirs = sphere_directions(256, seed=2)
    for i, s in scenes.items():
        tris = scene_triangles(s)
        pts = _free_points(s, n_random=4, seed=10 + i)
        near, far = np.inf, 0.0
        for p in pts:
            t, _ = cast_rays(tris, np.broadcast_to(p, dirs.shape).copy(), dirs)
            near, far = min(near, t.min()), max(far, t.max())
        assert near < 0.5, f"demo {i}: nearest range {near:.2f} m"
        assert far > 10.0, f"demo {i}: farthest range {far:.2f} m"


def test_textures_tile_seamlessly():
    rng = np.random.default_rng(3)
    for fam in FAMILIES.values():
        for fn in fam:
            img = fn(rng, 64).astype(np.float64)
            # the jump across the wrap edge is like a jump between neighbouring texels
            # (no larger than the largest jump between two neighbouring columns / rows inside)
            inner = np.abs(np.diff(img, axis=1)).mean(axis=(0, 2)).max()
            wrap = np.abs(img[:, 0] - img[:, -1]).mean()
            assert wrap <= 1.1 * inner + 2, f"{fn.__name__}: seam across the u edge"
            inner_v = np.abs(np.diff(img, axis=0)).mean(axis=(1, 2)).max()
            wrap_v = np.abs(img[0] - img[-1]).mean()
            assert wrap_v <= 1.1 * inner_v + 2, f"{fn.__name__}: seam across the v edge"


def test_sample_texture_convention():
    """uv (v up) -> texel: (0.25, 0.75) is the top-left quadrant, repeat wrapping."""
    from scene_fixtures import quadrant_texture
    tex = quadrant_texture([(255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0)], size=4)
    uv = np.array([[0.25, 0.75], [0.75, 0.75], [0.25, 0.25], [0.75, 0.25], [1.25, -0.75]])
    got = sample_texture(tex, uv, mode="nearest")
    np.testing.assert_array_equal(got, [[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 0], [0, 0, 255]])
    # bilinear at a texel centre returns that texel exactly; between two centres the mean
    c = sample_texture(tex, np.array([[0.125, 0.875]]))
    np.testing.assert_allclose(c, [[255, 0, 0]])
    mid = sample_texture(tex, np.array([[0.5, 0.875]]))  # between columns 1 and 2 of the top row
    np.testing.assert_allclose(mid, [[127.5, 127.5, 0]])
