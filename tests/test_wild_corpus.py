"""The corpus of real files in tests/fixtures/wild/ (sources and licences in its LICENSES file):
each loads to the triangle count an independent loader (trimesh) reports, or is refused with its
specific reason; a few are rendered and their depth checked against trimesh's ray cast of the file
as trimesh loads it (a second loader and a second ray caster)."""

import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh

from omnibench.errors import InputError
from omnibench.geometry import erp, poses
from omnibench.geometry.poses import R_ZUP_FROM_YUP
from omnibench.render import RenderConfig, make_renderer
from omnibench.scenes.mesh_loader import MeshWarning, load_mesh_file
from omnibench.scenes.base import Scene

WILD = Path(__file__).parent / "fixtures" / "wild"

#: file -> (triangles, textured materials, what it exercises); counts agree with trimesh 4.x/5.x
LOADS = {
    "trimesh/fuze.obj": (1000, 1, "tab-separated newmtl with trailing tabs; map_Kd name with a space"),
    "trimesh/rabbit.obj": (1252, 0, "Wings 3D export, Kd only"),
    "trimesh/box.obj": (12, 0, "Blender export, two materials, trailing spaces in the MTL"),
    "trimesh/cube.OBJ": (12, 0, "upper-case suffix"),
    "trimesh/cube_compressed.obj": (12, 0, "compact face syntax"),
    "trimesh/negative_indices.obj": (12, 0, "relative (negative) indices"),
    "trimesh/groups.obj": (2308, 0, "many g groups"),
    "trimesh/textured_tetrahedron.obj": (4, 0, "v/vt/vn faces without a material"),
    "trimesh/fuze.ply": (1000, 1, "binary PLY, TextureFile comment"),
    "trimesh/fuze_ascii.ply": (1000, 1, "ascii PLY, TextureFile comment"),
    "trimesh/suzanne.ply": (968, 1, "Blender ascii PLY with normals and s/t"),
    "trimesh/BoxTextured.ply": (12, 1, "PLY texture"),
    "trimesh/cube_blender_uv.ply": (12, 1, "Blender PLY uv"),
    "trimesh/plane.ply": (2, 1, "PLY quad"),
    "trimesh/tet.ply": (4, 0, "plain PLY"),
    "trimesh/mirror.ply": (286, 0, "PLY"),
    "trimesh/BoxTextured.glb": (12, 1, "GLB, embedded PNG"),
    "trimesh/BoxInterleaved.glb": (12, 0, "interleaved vertex buffer (byteStride)"),
    "trimesh/cubevc.glb": (48, 0, "COLOR_0"),
    "trimesh/nested.glb": (36, 0, "node hierarchy"),
    "trimesh/monkey.glb": (968, 0, "Blender GLB"),
    "trimesh/simple_pole.glb": (580, 0, "several materials"),
    "trimesh/no_indices_3storybuilding.glb": (72, 0, "primitives without indices"),
    "trimesh/TestScene.gltf": (1096, 0, "glTF + external .bin, many nodes"),
    "trimesh/rgb_cube_with_primitives.gltf": (12, 0, "several primitives per mesh"),
    "trimesh/Mesh_PrimitiveMode_04.gltf": (2, 0, "explicit triangle mode"),
    "khronos/SimpleSparseAccessor.gltf": (12, 0, "sparse accessor"),
    "khronos/SimpleMeshes.gltf": (2, 0, "one mesh instanced by two nodes"),
    "khronos/BoxVertexColors.gltf": (12, 0, "float COLOR_0, embedded buffer"),
}
#: file -> (triangles with --missing-textures grey, the error without it)
GREY = {
    "trimesh/notenoughindices.obj": (1, "surface.mtl not found"),
    "trimesh/polygonfaces.obj": (3, "surface.mtl not found"),
    "trimesh/quadknot.obj": (2880, "quadknot.obj.mtl not found"),
    "trimesh/wallhole.obj": (66, "00.mtl not found"),   # also backslash line continuations
}
REFUSED = {
    "trimesh/points_ascii.ply": "a point cloud is not a mesh",
    "khronos/Corset-Draco.gltf": "Draco compressed .*KHR_draco_mesh_compression",
}


def test_every_corpus_file_is_listed():
    listed = set(LOADS) | set(GREY) | set(REFUSED)
    found = {str(p.relative_to(WILD)) for p in WILD.rglob("*") if p.suffix.lower() in (".obj", ".ply", ".glb", ".gltf")}
    assert found == listed
    assert (WILD / "LICENSES").read_text().count("trimesh/") >= 1
    assert sum(p.stat().st_size for p in WILD.rglob("*") if p.is_file()) < 5 * 2**20


@pytest.mark.parametrize("name", sorted(LOADS))
def test_corpus_file_loads(name):
    tris, textured, _ = LOADS[name]
    with warnings.catch_warnings():
        warnings.simplefilter("error", MeshWarning)   # clean files load without a warning
        meshes = load_mesh_file(WILD / name)
    assert sum(m.num_triangles for m in meshes) == tris
    assert sum(m.texture is not None for m in meshes) == textured
    other = trimesh.load(WILD / name, force="mesh", process=False)
    assert len(other.faces) == tris


@pytest.mark.parametrize("name", sorted(GREY))
def test_corpus_file_with_missing_materials(name):
    tris, reason = GREY[name]
    with pytest.raises(InputError, match=reason):
        load_mesh_file(WILD / name)
    with pytest.warns(MeshWarning, match=reason):
        meshes = load_mesh_file(WILD / name, missing_textures="grey")
    assert sum(m.num_triangles for m in meshes) == tris


@pytest.mark.parametrize("name", sorted(REFUSED))
def test_corpus_file_refused_with_its_reason(name):
    with pytest.raises(InputError, match=REFUSED[name]):
        load_mesh_file(WILD / name)


def _trimesh_world(name: str) -> trimesh.Trimesh:
    """The file as trimesh loads it, in the omnibench world frame (glTF is Y-up, OBJ/PLY Z-up)."""
    m = trimesh.load(WILD / name, force="mesh", process=False)
    if name.endswith((".glb", ".gltf")):
        m.apply_transform(poses.se3(R_ZUP_FROM_YUP, np.zeros(3)))
    return m


@pytest.mark.parametrize("name", ["trimesh/fuze.obj", "trimesh/rabbit.obj", "trimesh/suzanne.ply",
                                  "trimesh/BoxTextured.glb", "trimesh/TestScene.gltf"])
def test_corpus_render_depth_matches_an_independent_ray_cast(name):
    scene = Scene(Path(name).stem, "mesh", "all", load_mesh_file(WILD / name), indoor=False)
    ref = _trimesh_world(name)
    lo, hi = ref.bounds
    size = float(np.linalg.norm(hi - lo))
    centre = (lo + hi) / 2
    r = make_renderer("mitsuba", scene)
    H = 64
    d_cam = erp.ray_grid(H).reshape(-1, 3).astype(np.float64)
    for k, direction in enumerate([(1.0, 0.3, 0.2), (-0.4, -1.0, 0.5)]):
        o = centre + 0.6 * size * np.asarray(direction) / np.linalg.norm(direction)
        T = poses.se3(poses.rot_z(0.7 * k) @ poses.rot_x(0.4), o)
        v = r.render([T], RenderConfig(height=H, max_range=1e4))[0]
        d = d_cam @ T[:3, :3].T
        locs, rays, _ = ref.ray.intersects_location(np.repeat(o[None], len(d), 0), d, multiple_hits=False)
        want = np.zeros(len(d))
        want[rays] = np.linalg.norm(locs - o, axis=1)
        got = v.depth.reshape(-1).astype(np.float64)
        both = (got > 0) & (want > 0)
        assert both.sum() > 150
        assert ((got > 0) == (want > 0)).mean() > 0.99        # silhouettes agree but for grazing rays
        rel = np.abs(got[both] - want[both]) / want[both]
        assert (rel < 0.01).mean() > 0.99 and np.median(rel) < 1e-4
