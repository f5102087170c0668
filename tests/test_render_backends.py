"""Mitsuba and pyrender agree on the same scenes; make_renderer / check_llvm error paths."""

from __future__ import annotations

import os

import numpy as np
import pytest

from omnibench.errors import DependencyError, InputError
from omnibench.geometry import poses
from omnibench.render import RenderConfig, check_llvm, make_renderer
from omnibench.render.llvm import find_libllvm, version_from_name
from omnibench.scenes.base import Scene, SceneMesh


def away_from_edges(depth: np.ndarray, valid: np.ndarray, rel: float = 0.1) -> np.ndarray:
    """Pixels whose 8 neighbours (columns wrap) are valid and within ``rel`` of their range: no
    occlusion edge next to them (at H = 64 a pixel spans 2.8 deg, so grazing walls change ~5%/pixel)."""
    ok = valid.copy()
    pad = np.pad(depth, ((1, 1), (0, 0)), mode="edge")
    vpad = np.pad(valid, ((1, 1), (0, 0)), mode="edge")
    H = depth.shape[0]
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            n = np.roll(pad[1 + dv:1 + dv + H], du, axis=1)
            nv = np.roll(vpad[1 + dv:1 + dv + H], du, axis=1)
            ok &= nv & (np.abs(n - depth) <= rel * np.maximum(depth, 1e-6))
    return ok


def compare(scene: Scene, Ts, H: int = 64):
    a = make_renderer("mitsuba", scene).render(Ts, RenderConfig(height=H))
    pr = make_renderer("pyrender", scene)
    b = pr.render(Ts, RenderConfig(height=H))
    pr.close()
    out = []
    for va, vb in zip(a, b):
        m = away_from_edges(va.depth, va.valid) & vb.valid
        rel = np.abs(va.depth[m] - vb.depth[m]) / va.depth[m]
        out.append((m.mean(), float(np.median(rel)), va, vb, m))
    return out


def built_scene() -> Scene:
    """A room with a box, a pillar and a sphere (vertex colours), built here."""
    import trimesh

    room = trimesh.creation.box(extents=[7, 5, 3])
    room.apply_translation([0.5, 0, 1.5])
    box = trimesh.creation.box(extents=[1, 0.8, 0.9])
    box.apply_translation([2.0, 1.0, 0.45])
    pillar = trimesh.creation.cylinder(radius=0.15, height=3, sections=24)
    pillar.apply_translation([-1.5, -1.2, 1.5])
    ball = trimesh.creation.icosphere(3, radius=0.4)
    ball.apply_translation([1.0, -1.5, 1.0])
    vc = (np.random.default_rng(0).random((len(ball.vertices), 3)) * 255).astype(np.uint8)
    mk = lambda n, m, **kw: SceneMesh(n, m.vertices.astype(np.float32), m.faces.astype(np.int32), **kw)
    return Scene("built", "test", "all", [mk("room", room, base_color=(180, 170, 160)), mk("box", box),
                                          mk("pillar", pillar, base_color=(40, 40, 200)),
                                          mk("ball", ball, vertex_colors=vc)])


def test_backends_agree_on_built_scene():
    Ts = [poses.se3(poses.camera_rotation(0.4 + 1.6 * k, 0.3 * (k - 1), 0.2 * k), [0.2 * k - 0.3, 0.1, 1.2])
          for k in range(3)]
    for frac, med, va, vb, m in compare(built_scene(), Ts):
        assert frac > 0.6 and med < 0.005, (frac, med)
        # base colours agree where both see flat-coloured surfaces
        assert np.median(np.abs(va.rgb[m].astype(int) - vb.rgb[m].astype(int))) <= 2


def _demo_scene() -> Scene:
    try:
        from omnibench.scenes.spec import load_scene, parse_scene_spec
    except ImportError:  # the scene-spec parser is another module; the generator itself suffices
        from omnibench.scenes.procedural import generate_demo_scene

        return generate_demo_scene(0)
    return load_scene(parse_scene_spec("demo:0")[0])


def test_backends_agree_on_demo_scene():
    from omnibench.rigs import load_rig, sample_group_poses

    scene = _demo_scene()
    g = sample_group_poses(scene, load_rig("random"), seed=11)
    for frac, med, va, vb, m in compare(scene, list(g.T_world_cam), H=64):
        assert frac > 0.5 and med < 0.005, (frac, med)
        # textured surfaces: colours match on most interior pixels (nearest vs bilinear sampling)
        assert np.median(np.abs(va.rgb[m].astype(int) - vb.rgb[m].astype(int)).max(axis=1)) < 24


def test_make_renderer_errors():
    with pytest.raises(InputError, match="unknown renderer"):
        make_renderer("blender", built_scene())
    with pytest.raises(InputError, match="no triangles"):
        make_renderer("mitsuba", Scene("empty", "test", "all", [SceneMesh("e", np.zeros((0, 3), np.float32),
                                                                            np.zeros((0, 3), np.int32))]))
    r = make_renderer("mitsuba", built_scene())
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(InputError, match="rigid"):
        r.render([bad], RenderConfig(height=8))
    with pytest.raises(InputError, match="height"):
        r.render([np.eye(4)], RenderConfig(height=0))


def test_pyrender_missing_gives_dependency_error(monkeypatch):
    import builtins

    from omnibench.render import pyrender_backend

    real_import = builtins.__import__

    def fake_import(name, *a, **kw):
        if name == "pyrender":
            raise ImportError("No module named 'pyrender'")
        return real_import(name, *a, **kw)

    monkeypatch.setattr(builtins, "__import__", fake_import)
    with pytest.raises(DependencyError, match="pip install pyrender"):
        pyrender_backend.import_pyrender("osmesa")


# -- check_llvm with a fake library directory ------------------------------------------------------

def _fake_libdir(tmp_path, names, links=()):
    d = tmp_path / "lib"
    d.mkdir()
    for n in names:
        (d / n).write_bytes(b"\x7fELF fake")
    for link, target in links:
        os.symlink(target, d / link)
    return d


def test_check_llvm_old_versions_raise(tmp_path):
    d = _fake_libdir(tmp_path, ["libLLVM-14.so.1", "libLLVM-15.so.1"], links=[("libLLVM-15.so", "libLLVM-15.so.1")])
    with pytest.raises(DependencyError) as e:
        check_llvm(env={}, lib_dirs=[], glob_patterns=[str(d / "libLLVM*.so.*")], probe=False)
    msg = str(e.value)
    assert "libLLVM-15.so.1" in msg and "apt-get install libllvm19" in msg and "DRJIT_LIBLLVM_PATH" in msg


def test_check_llvm_picks_highest_and_accepts_19(tmp_path):
    d = _fake_libdir(tmp_path, ["libLLVM-14.so.1", "libLLVM-15.so.1", "libLLVM.so.19.1"],
                     links=[("libLLVM-19.so", "libLLVM.so.19.1")])
    lib = check_llvm(env={}, lib_dirs=[], glob_patterns=[str(d / "libLLVM*.so.*")], probe=False)
    assert lib.path.endswith("libLLVM.so.19.1") and lib.version == (19, 1)


def test_check_llvm_env_var_wins_and_must_exist(tmp_path):
    d = _fake_libdir(tmp_path, ["libLLVM-15.so.1", "libLLVM.so.19.1"])
    env = {"DRJIT_LIBLLVM_PATH": str(d / "libLLVM-15.so.1")}
    with pytest.raises(DependencyError, match="LLVM 15"):
        check_llvm(env=env, lib_dirs=[], glob_patterns=[str(d / "libLLVM*.so.*")], probe=False)
    with pytest.raises(DependencyError, match="does not exist"):
        check_llvm(env={"DRJIT_LIBLLVM_PATH": str(d / "nope.so")}, lib_dirs=[], glob_patterns=[], probe=False)


def test_check_llvm_unversioned_libllvm_so_on_loader_path(tmp_path):
    """``libLLVM.so`` is tried before the glob; a symlink to an old library is refused by its target's name,
    a name without any version cannot be judged without probing."""
    d = _fake_libdir(tmp_path, ["libLLVM-15.so.1", "libLLVM.so.19.1"], links=[("libLLVM.so", "libLLVM-15.so.1")])
    with pytest.raises(DependencyError, match="libLLVM.so"):
        check_llvm(env={}, lib_dirs=[str(d)], glob_patterns=[str(d / "libLLVM*.so.*")], probe=False)
    d2 = tmp_path / "lib2"
    d2.mkdir()
    (d2 / "libLLVM.so").write_bytes(b"not a library")
    with pytest.raises(DependencyError, match="cannot tell the version"):
        check_llvm(env={"LD_LIBRARY_PATH": str(d2)}, lib_dirs=[], glob_patterns=[], probe=True)


def test_check_llvm_nothing_found():
    with pytest.raises(DependencyError, match="no libLLVM found"):
        check_llvm(env={}, lib_dirs=[], glob_patterns=["/nonexistent/libLLVM*.so.*"], probe=False)
    assert find_libllvm(env={}, lib_dirs=[], glob_patterns=[]) is None


def test_version_from_name():
    assert version_from_name("/x/libLLVM-14.0.6.so.1") == (14, 0, 6)
    assert version_from_name("/x/libLLVM.so.19.1") == (19, 1)
    assert version_from_name("/x/libLLVM-17.so") == (17,)


def test_check_llvm_on_this_machine():
    """The real search finds the LLVM this machine's Mitsuba uses (>= 17, which is why it runs)."""
    lib = check_llvm()
    assert lib.version[0] >= 17
