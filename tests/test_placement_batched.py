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


def _table_normals(V, F):
    """The per-face table placement used to keep, recomputed here in numpy: float32 edges and cross
    product, float64 norm, 0 for a degenerate face ([M, 3] float64, world frame)."""
    f = np.asarray(F).astype(np.int64)
    a, b, c = V[f[:, 0]], V[f[:, 1]], V[f[:, 2]]
    n = np.cross(b - a, c - a).astype(np.float64)
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(ln > 0, ln, 1.0)


def _random_scene():
    from omnibench.scenes.base import Scene, SceneMesh

    rng = np.random.default_rng(7)
    meshes = []
    for k, (nv, nf) in enumerate(((60, 300), (40, 150))):
        V = rng.uniform(-2.0, 2.0, (nv, 3)).astype(np.float32)
        F = np.argsort(rng.random((nf, nv)), axis=1)[:, :3].astype(np.int32)   # three distinct corners
        F[0] = (3, 3, 5)                                   # a degenerate face: normal 0
        meshes.append(SceneMesh(f"m{k}", V, F))
    return Scene("random", "test", "all", meshes)


@pytest.mark.parametrize("lent", [True, False], ids=["renderer's scene", "own scene"])
def test_hit_face_normals_equal_the_table(lent):
    """Normals computed at the hit faces from the Mitsuba buffers equal, bit for bit, a numpy table
    of every face's normal, and so give the same back-face decisions. Bit for bit on the LLVM backend
    (the CPU renders whose placement is reproducible, docs/design.md §4); a GPU backend's compiler
    may fuse a multiply-add, so there the normals agree within 1e-12 and the decisions away from
    |dot| < 1e-9."""
    scene = _random_scene()
    renderer = make_renderer("mitsuba", scene) if lent else None
    caster = caster_for_renderer(renderer) if lent else MitsubaCaster(scene)
    V = np.concatenate([m.vertices for m in scene.meshes])
    offsets = np.cumsum([0] + [len(m.vertices) for m in scene.meshes[:-1]])
    F = np.concatenate([m.faces + o for m, o in zip(scene.meshes, offsets)])
    table = _table_normals(V, F)
    assert np.all(table[[0, 300]] == 0) and np.all(np.abs(np.linalg.norm(table[1:300], axis=1) - 1) < 1e-12)
    mi, dr = caster._mi, caster._dr
    exact = mi.variant().startswith("llvm")
    faces = np.arange(len(F), dtype=np.uint32)
    active = mi.Bool(faces % 5 != 4)                       # inactive lanes give 0
    n = caster.hit_normals(mi.UInt32(faces), active)
    got = np.stack([c.numpy() for c in n], axis=1)
    on = faces % 5 != 4
    if exact:
        assert np.array_equal(got[on], table[on])
    else:
        np.testing.assert_allclose(got[on], table[on], rtol=0, atol=1e-12)
    assert np.all(got[~on] == 0)

    # casts: the back-face flags equal the dot product with the table's normal of the hit face
    rng = np.random.default_rng(3)
    o = rng.uniform(-1.0, 1.0, (4000, 3))
    d = rng.standard_normal((4000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t, back = caster.cast(o, d)
    ray = mi.Ray3f(mi.Point3f(np.ascontiguousarray(o.T, dtype=np.float32)),
                   mi.Vector3f(np.ascontiguousarray(d.T, dtype=np.float32)))
    face = caster._face_index(caster._scene.ray_intersect_preliminary(ray, coherent=False)).numpy()
    hit = np.isfinite(t)
    assert hit.sum() > 1000
    nt = table[face[hit].astype(np.int64)]
    dh = d[hit]
    dot = dh[:, 0] * nt[:, 0] + dh[:, 1] * nt[:, 1] + dh[:, 2] * nt[:, 2]
    decided = np.ones_like(dot, bool) if exact else np.abs(dot) >= 1e-9
    assert np.array_equal(back[hit][decided], (dot > 0)[decided])
    assert not back[~hit].any() and 0 < back.sum() < hit.sum()

    # distances: the plane of the hit face in float64 numpy, never Embree's ISA-dependent float32 t
    fh = face[hit].astype(np.int64)
    a = V[F[fh, 0]].astype(np.float64)
    oh = o[hit]
    along = dh[:, 0] * nt[:, 0] + dh[:, 1] * nt[:, 1] + dh[:, 2] * nt[:, 2]
    plane = ((a[:, 0] - oh[:, 0]) * nt[:, 0] + (a[:, 1] - oh[:, 1]) * nt[:, 1]
             + (a[:, 2] - oh[:, 2]) * nt[:, 2]) / along
    embree = caster._scene.ray_intersect_preliminary(ray, coherent=False).t.numpy()[hit]
    assert not np.any(along == 0)                          # the degenerate faces are never hit
    if exact:
        assert np.array_equal(t[hit], plane)
    else:
        np.testing.assert_allclose(t[hit], plane, rtol=1e-12, atol=0)
    np.testing.assert_allclose(t[hit], embree, rtol=1e-5, atol=1e-5)   # the same hit, to float32 rays
    assert not np.array_equal(t[hit], embree.astype(np.float64))    # (it is not Embree's t passed through)
    st = caster.clearance_stats(o[:50], np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))
    t_pairs, _ = caster.cast(np.repeat(o[:50], 2, axis=0), np.tile([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], (50, 1)))
    assert np.array_equal(st.nearest, t_pairs.reshape(50, 2).min(axis=1))
    if renderer is not None:
        renderer.close()
