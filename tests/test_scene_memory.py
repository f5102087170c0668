"""What keeps a geometry-heavy scene's memory bounded, checked without timing or RSS: the OBJ reader's
compact arrays and the equality of its fast and bounded parse paths with the line-by-line one, the
face tables written entry for entry into the renderer's own buffers, a renderer that keeps no
reference to the scene's mesh arrays (its normal table checked against a mesh-by-mesh numpy reference), a
worker's scene cache that frees them once the renderer is built (same groups as with them kept), and
placement of an OBJ scene casting in the renderer's scene (no second Mitsuba scene is built), and
render processes fixing glibc's mmap threshold (``generate.heap``) unless the user set one."""

from __future__ import annotations

import gc
import weakref

import numpy as np
import pytest
from scene_fixtures import write_image, write_two_material_obj

from omnibench.scenes import obj as obj_reader
from omnibench.scenes.spec import parse_scene_spec


def _box_obj(folder, size=(4.0, 3.0, 2.5)):
    """A closed textured box room (Z up, metres; every triangle faces the inside), one ``f v/vt/vn``
    material, and a 4x4 texture: an OBJ that renders and places like a scanned room."""
    folder.mkdir(parents=True, exist_ok=True)
    write_image(folder / "wall.png", (np.arange(48).reshape(4, 4, 3) * 5).astype(np.uint8))
    (folder / "box.mtl").write_text("newmtl wall\nKd 1 1 1\nmap_Kd wall.png\n")
    sx, sy, sz = size
    corners = np.array([[x, y, z] for x in (0, sx) for y in (0, sy) for z in (0, sz)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    centre = corners.mean(0)
    lines = ["mtllib box.mtl", *(f"v {x} {y} {z}" for x, y, z in corners),
             "vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1", "vn 0 0 1", "usemtl wall"]
    for q in quads:
        for tri in ((q[0], q[1], q[2]), (q[0], q[2], q[3])):
            a, b, c = corners[list(tri)]
            if np.dot(np.cross(b - a, c - a), centre - a) < 0:   # turn it to face the inside
                tri = (tri[0], tri[2], tri[1])
            lines.append("f " + " ".join(f"{i + 1}/{k + 1}/1" for k, i in enumerate(tri)))
    path = folder / "box.obj"
    path.write_text("\n".join(lines) + "\n")
    return path


def _arrays(meshes):
    keys = ("vertices", "faces", "uv", "vertex_normals", "vertex_colors")
    return [(m.name, {k: getattr(m, k) for k in keys}) for m in meshes]


def _assert_same(a, b):
    assert [n for n, _ in a] == [n for n, _ in b]
    for (_, x), (_, y) in zip(a, b):
        for k in x:
            assert (x[k] is None) == (y[k] is None), k
            if x[k] is not None:
                assert x[k].dtype == y[k].dtype and np.array_equal(x[k], y[k]), k


def test_obj_arrays_are_compact_and_every_parse_path_agrees(tmp_path, monkeypatch):
    fx = write_two_material_obj(tmp_path / "two")
    paths = [fx["obj"], _box_obj(tmp_path / "box")]
    quirky = tmp_path / "quirky.obj"   # tabs, a polygon, negative indices, vertex colours, a comment
    quirky.write_text("v 0 0 0 1 0 0\nv\t1 0 0 0 1 0\nv 1 1 0 0 0 1   # c\nv 0 1 0 1 1 1\n"
                      "f 1 2 3 4\nf -4 -2 -1\n")
    paths.append(quirky)
    for path in paths:
        fast = obj_reader.load_obj(path)
        for m in fast:
            assert m.vertices.dtype == np.float32 and m.faces.dtype == np.int32
            assert m.uv is None or m.uv.dtype == np.float32
            assert m.vertex_normals is None or m.vertex_normals.dtype == np.float32
        with monkeypatch.context() as mp:
            mp.setattr(obj_reader, "_RUN_LINES", 2)           # every run parsed in pieces of 2 lines
            _assert_same(_arrays(obj_reader.load_obj(path)), _arrays(fast))
        with monkeypatch.context() as mp:
            mp.setattr(obj_reader, "_table", lambda *a: None)  # line by line only
            _assert_same(_arrays(obj_reader.load_obj(path)), _arrays(fast))


def test_colour_tables_are_written_entry_for_entry(tmp_path):
    from omnibench.render.texture_atlas import colour_tables

    meshes = parse_scene_spec(f"mesh:{write_two_material_obj(tmp_path / 'two')['obj']}")[0].load().meshes
    filled = []
    for junk in (0x00, 0xAB):   # tables handed out full of junk must come back the same
        def alloc(shape, dtype, junk=junk):
            out = np.empty(shape, dtype)
            out.view(np.uint8)[...] = junk
            return out
        filled.append(colour_tables(meshes, "two", alloc)[:5])
    for a, b in zip(*filled):
        assert np.array_equal(a, b)


def _corner_normals(meshes) -> np.ndarray:
    """Reference: [M, 9] float32 corner normals of every face of ``meshes`` in concatenation order
    (world frame, unit), mesh by mesh: the vertex normals where a mesh has them, else the face's
    geometric normal (counter-clockwise winding) three times."""
    out = []
    for m in meshes:
        V = np.asarray(m.vertices, np.float64)
        F = np.asarray(m.faces, np.int64)
        vn = getattr(m, "vertex_normals", None)
        if vn is not None:
            n = np.asarray(vn, np.float64)
            n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
            out.append(n[F].reshape(-1, 9).astype(np.float32))
            continue
        g = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-30)
        out.append(np.tile(g, (1, 3)).astype(np.float32))
    return np.concatenate(out) if out else np.zeros((0, 9), np.float32)


def test_renderer_keeps_no_mesh_arrays_and_its_normals_match(tmp_path):
    from omnibench.render.mitsuba_backend import MitsubaRenderer

    scene = parse_scene_spec(f"mesh:{_box_obj(tmp_path / 'box')}")[0].load()
    fx = write_two_material_obj(tmp_path / "two")
    scene.meshes += parse_scene_spec(f"mesh:{fx['obj']}")[0].load().meshes   # with and without vn
    assert any(m.vertex_normals is not None for m in scene.meshes)
    assert any(m.vertex_normals is None for m in scene.meshes)
    expected = _corner_normals(scene.meshes)
    renderer = MitsubaRenderer(scene)
    _, _, _, V, F = renderer.intersection_scene()
    assert np.array_equal(renderer._shading_normals.table(V, F), expected)
    refs = [weakref.ref(getattr(m, k)) for m in scene.meshes for k in ("vertices", "faces", "uv")
            if getattr(m, k) is not None]
    del scene
    gc.collect()
    assert all(r() is None for r in refs)   # the renderer holds Dr.Jit's copies only
    assert renderer.num_triangles == len(expected)


def test_obj_placement_builds_no_second_scene(tmp_path, monkeypatch, capsys):
    from cli_helpers import run_cli

    from omnibench.rigs import raycast

    def refuse(*_a, **_k):
        raise AssertionError("placement built its own Mitsuba scene")

    monkeypatch.setattr(raycast.MitsubaCaster, "__init__", refuse)
    lent = []
    real = raycast.caster_for_renderer
    monkeypatch.setattr(raycast, "caster_for_renderer", lambda r: lent.append(r) or real(r))
    rc, _, err = run_cli(capsys, "render", "--scenes", f"mesh:{_box_obj(tmp_path / 'box')}", "--groups-per-scene",
                         "2", "--height", "16", "--workers", "1", "--out", tmp_path / "out", "--no-progress")
    assert rc == 0, err
    assert lent and all(type(r).__name__ == "MitsubaRenderer" for r in lent)


def test_worker_cache_drops_the_scene_arrays_once_the_renderer_is_built(tmp_path, monkeypatch):
    """The worker's scene cache keeps, of a scene whose renderer lends its scene to placement, only
    the bounds, flags and meta: every mesh array is freed after the build, nothing later reads them
    (placement and renders give the same groups as with the arrays kept), and the pyrender-like
    case (no lent scene) keeps them for placement's own caster."""
    from omnibench.generate import shard_builder
    from omnibench.generate.job import RenderJob
    from omnibench.generate.plan import plan_render
    from omnibench.scenes.base import Scene

    plan = plan_render(RenderJob.from_options(out=str(tmp_path / "out"), scenes=f"mesh:{_box_obj(tmp_path / 'box')}",
                                              groups_per_scene=2, height=16))
    task = plan.shards[0]
    refs, kinds, real = [], [], Scene.release_mesh_arrays

    def release(scene):
        for m in scene.meshes:
            for k in ("vertices", "faces", "uv", "texture"):
                if getattr(m, k) is not None:
                    refs.append(weakref.ref(getattr(m, k)))
                    kinds.append(k)
        bounds = scene.bounds()
        real(scene)
        assert np.array_equal(scene.bounds(), bounds) and scene.bounds().dtype == bounds.dtype

    from omnibench.render import mitsuba_backend

    gone_at_atlas, atlas = [], mitsuba_backend.TexelAtlas

    def atlas_after_release(*a, **k):
        gc.collect()
        geometry = [r for r, k in zip(refs, kinds) if k != "texture"]   # the atlas still needs the texture
        gone_at_atlas.append(bool(geometry) and all(r() is None for r in geometry))
        return atlas(*a, **k)

    monkeypatch.setattr(Scene, "release_mesh_arrays", release)
    monkeypatch.setattr(mitsuba_backend, "TexelAtlas", atlas_after_release)
    cache = shard_builder.SceneCache(shard_builder.WorkerSettings.for_plan(plan))
    scene, renderer = cache.scene_and_renderer(task)
    gc.collect()
    assert scene.meshes == [] and scene.num_triangles == renderer.num_triangles == 12
    assert len(refs) >= 3 and all(r() is None for r in refs)   # nothing holds the scene's arrays
    assert gone_at_atlas == [True]   # dropped by the renderer's build, before its BVH and atlas
    groups = [shard_builder.render_group(cache, task, i) for i in task.group_indices]
    facts = shard_builder.scene_facts(cache, task)
    cache.close()

    monkeypatch.setattr(shard_builder, "release_for_lender", lambda *_a: False)   # arrays kept
    monkeypatch.setattr(Scene, "geometry_disposable", property(lambda _s: False, lambda _s, _v: None))
    kept = shard_builder.SceneCache(shard_builder.WorkerSettings.for_plan(plan))
    assert kept.scene_and_renderer(task)[0].meshes
    for g, i in zip(groups, task.group_indices):
        h = shard_builder.render_group(kept, task, i)
        for a, b in zip(g.views, h.views):
            assert np.array_equal(a.T_world_cam, b.T_world_cam)
            assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)
    assert shard_builder.scene_facts(kept, task) == facts
    kept.close()


def test_scene_without_a_lent_scene_keeps_its_arrays(tmp_path):
    from omnibench.generate.shard_builder import release_for_lender

    scene = parse_scene_spec(f"mesh:{_box_obj(tmp_path / 'box')}")[0].load()
    assert not release_for_lender(scene, object()) and scene.meshes and scene.released is None


@pytest.fixture(autouse=True)
def _one_thread(monkeypatch):
    monkeypatch.setenv("OMNIBENCH_TEXTURE_THREADS", "1")


def test_render_processes_fix_the_mmap_threshold_unless_the_user_did(monkeypatch):
    import platform

    from omnibench.generate import heap, shard_builder

    monkeypatch.delenv("MALLOC_MMAP_THRESHOLD_", raising=False)
    monkeypatch.setenv("GLIBC_TUNABLES", "glibc.malloc.mmap_threshold=65536")
    assert heap.return_large_blocks() is False            # the user's own setting stays
    monkeypatch.delenv("GLIBC_TUNABLES")
    monkeypatch.setenv("MALLOC_MMAP_THRESHOLD_", "65536")
    assert heap.return_large_blocks() is False
    monkeypatch.delenv("MALLOC_MMAP_THRESHOLD_")
    glibc = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"
    assert heap.return_large_blocks() is glibc
    calls = []
    monkeypatch.setattr(heap, "return_large_blocks", lambda: calls.append(1) or True)
    shard_builder.SceneCache(None)
    assert calls == [1]                                   # every render process's scene cache sets it
