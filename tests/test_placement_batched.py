"""Batched free-space tests: the per-point reductions equal the per-ray casts, and placing with the
renderer's scene (no second BVH) gives exactly the poses of a caster built for the scene alone."""

from __future__ import annotations

import numpy as np
import pytest

from omnibench.render import make_renderer
from omnibench.rigs import PlacementConfig, load_rig, sample_group_poses
from omnibench.rigs.raycast import MitsubaCaster, caster_for_renderer, fibonacci_directions
from omnibench.scenes.procedural import generate_demo_scene

from test_placement import room_scene


def _per_ray_stats(caster, points, dirs):
    """Reference: every (point, direction) ray through ``cast`` and reduced in numpy."""
    o = np.repeat(points, len(dirs), axis=0)
    d = np.tile(dirs, (len(points), 1))
    t, back = caster.cast(o, d)
    t, back = t.reshape(len(points), -1), back.reshape(len(points), -1)
    hit = np.isfinite(t)
    return t.min(axis=1), hit.sum(axis=1), (back & hit).sum(axis=1)


@pytest.mark.parametrize("lent", [True, False], ids=["renderer's scene", "own scene"])
def test_clearance_stats_equal_per_ray_casts(lent):
    scene = room_scene()
    # the renderer's lent scene (what the pipeline casts in) and the caster for renderers lending none
    caster = caster_for_renderer(make_renderer("mitsuba", scene)) if lent else MitsubaCaster(scene)
    rng = np.random.default_rng(0)
    # inside the room, inside the cabinet (back faces), outside the room (misses)
    points = np.concatenate([rng.uniform([0.1, 0.1, 0.1], [5.9, 3.9, 2.5], (20, 3)),
                             [[4.0, 0.5, 1.0], [-3.0, 2.0, 1.0], [3.0, 2.0, 9.0]]])
    dirs = fibonacci_directions(97)
    st = caster.clearance_stats(points, dirs)
    nearest, hits, backs = _per_ray_stats(caster, points, dirs)
    assert np.array_equal(st.nearest, nearest)
    assert np.array_equal(st.hits, hits) and np.array_equal(st.back_hits, backs)
    assert st.back_hits[20] > st.hits[20] // 2 > 0        # inside the cabinet: mostly back faces
    assert st.hits[21] < len(dirs) and st.hits[22] < len(dirs)   # outside: some rays escape
    assert np.all(st.hits[:20] == len(dirs))             # inside the closed room: every ray hits
    empty = caster.clearance_stats(np.zeros((0, 3)), dirs)
    assert empty.nearest.shape == empty.hits.shape == (0,)


def test_renderer_scene_gives_the_same_poses():
    scene = generate_demo_scene(3)
    renderer = make_renderer("mitsuba", scene)
    lent = caster_for_renderer(renderer)
    assert lent is caster_for_renderer(renderer)        # built once per renderer
    assert caster_for_renderer(object()) is None        # a renderer lending no scene
    for rig, cfg in (("random", None), ("random", PlacementConfig(max_tilt_deg=8.0)),
                     ("s2d3ds-ring", PlacementConfig(height_range=(1.0, 1.5)))):
        sampler = load_rig(rig)
        for seed in range(6):
            a = sample_group_poses(scene, sampler, seed, cfg)
            b = sample_group_poses(scene, sampler, seed, cfg, caster=lent)
            assert np.array_equal(a.T_world_cam, b.T_world_cam)
    renderer.close()
