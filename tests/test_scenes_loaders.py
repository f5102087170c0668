"""Mesh loaders: OBJ+MTL, GLB, PLY, HM3D and 2D-3D-S layouts, broken inputs, PLY export.

Every input is written by the test itself (GLBs byte by byte from the glTF 2.0 spec, not by
trimesh), so orientation and colour checks are independent of the loader under test."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from omnibench.errors import InputError
from omnibench.scenes import load_scene, parse_scene_spec
from omnibench.scenes.textures import sample_texture
from scene_fixtures import (quadrant_texture, unit_quad_glb, write_image, write_two_material_obj,
                            write_vertex_color_ply)

RED, GREEN, BLUE, YELLOW = (255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0)
CYAN, MAGENTA, WHITE, BLACK = (0, 255, 255), (255, 0, 255), (255, 255, 255), (0, 0, 0)


def color_at(mesh, point, tol=1e-5):
    """Texture colour of ``mesh`` at a world point on its surface (barycentric uv, nearest texel)."""
    p = np.asarray(point, float)
    tri = mesh.vertices[mesh.faces].astype(float)
    for k, (a, b, c) in enumerate(tri):
        n = np.cross(b - a, c - a)
        if abs(np.dot(p - a, n)) > tol * np.linalg.norm(n):
            continue
        T = np.column_stack([b - a, c - a])
        w, *_ = np.linalg.lstsq(T, p - a, rcond=None)
        bary = np.array([1 - w.sum(), w[0], w[1]])
        if (bary >= -tol).all():
            uv = bary @ mesh.uv[mesh.faces[k]].astype(float)
            return sample_texture(mesh.texture, uv[None], mode="nearest")[0]
    raise AssertionError(f"{point} is not on mesh {mesh.name}")


def by_name(scene):
    return {m.name: m for m in scene.meshes}


# ----------------------------------------------------------------------------------------------
# OBJ + MTL
# ----------------------------------------------------------------------------------------------

def test_obj_two_textured_materials(tmp_path):
    fx = write_two_material_obj(tmp_path / "obj")
    scene = load_scene(f"mesh:{fx['obj']}")
    assert scene.dataset == "mesh" and scene.split == "unsplit" and scene.scene_id == "two"
    m = by_name(scene)
    assert set(m) == {"mat_a", "mat_b"}
    a, b = m["mat_a"], m["mat_b"]
    assert a.num_triangles == 2 and b.num_triangles == 2  # the quad face is split in two
    np.testing.assert_allclose(sorted(map(tuple, a.vertices)), [(0, 0, 0), (0, 1, 0), (1, 0, 0), (1, 1, 0)])
    np.testing.assert_allclose(sorted(map(tuple, b.vertices)), [(2, 0, 0), (2, 0, 1), (2, 1, 0), (2, 1, 1)])
    np.testing.assert_array_equal(a.texture, fx["img_a"])
    # OBJ uv is v-up: world (0.25, 0.75) on quad A is the texture's top-left quadrant
    np.testing.assert_array_equal(color_at(a, [0.25, 0.75, 0]), RED)
    np.testing.assert_array_equal(color_at(a, [0.75, 0.75, 0]), GREEN)
    np.testing.assert_array_equal(color_at(a, [0.25, 0.25, 0]), BLUE)
    np.testing.assert_array_equal(color_at(a, [0.75, 0.25, 0]), YELLOW)
    np.testing.assert_array_equal(color_at(b, [2, 0.25, 0.75]), CYAN)
    np.testing.assert_array_equal(color_at(b, [2, 0.75, 0.25]), BLACK)
    # the texture shows unchanged: Kd 0.8 does not tint it
    assert a.base_color == (204, 204, 204)


def test_obj_up_y_rotates_to_z_up(tmp_path):
    fx = write_two_material_obj(tmp_path / "obj")
    z = by_name(load_scene(f"mesh:{fx['obj']}"))
    y = by_name(parse_scene_spec(f"mesh:{fx['obj']}", up="y")[0].load())
    # (x, y, z) -> (x, -z, y)
    np.testing.assert_allclose(y["mat_b"].vertices, z["mat_b"].vertices[:, [0, 2, 1]] * [1, -1, 1])
    np.testing.assert_array_equal(y["mat_b"].uv, z["mat_b"].uv)
    # quad B's point (2, 0.25, 0.75) is now at (2, -0.75, 0.25), same colour
    np.testing.assert_array_equal(color_at(y["mat_b"], [2, -0.75, 0.25]), CYAN)


def test_obj_without_mtl_loads_grey(tmp_path):
    p = tmp_path / "plain.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nusemtl whatever\nf 1 2 3\nf 2 4 3\n")
    scene = load_scene(f"mesh:{p}")
    assert len(scene.meshes) == 1
    mesh = scene.meshes[0]
    assert mesh.texture is None and mesh.vertex_colors is None and mesh.base_color == (180, 180, 180)
    assert mesh.num_triangles == 2 and len(mesh.vertices) == 4


def test_obj_polygons_negative_indices_and_vertex_colors(tmp_path):
    p = tmp_path / "poly.obj"
    p.write_text("v 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 1 1 0 0 0 1\nv 0.5 1.5 0 1 1 1\nv 0 1 0 0 0 0\n"
                 "f -5 -4 -3 -2 -1\n")
    mesh = load_scene(f"mesh:{p}").meshes[0]
    assert mesh.num_triangles == 3  # a pentagon, fan-triangulated
    assert mesh.vertex_colors is not None
    order = {tuple(v): i for i, v in enumerate(mesh.vertices.tolist())}
    np.testing.assert_array_equal(mesh.vertex_colors[order[(1.0, 0.0, 0.0)]], GREEN)
    area = 0.5 * np.linalg.norm(np.cross(*(mesh.vertices[mesh.faces][:, 1:] - mesh.vertices[mesh.faces][:, :1])
                                         .transpose(1, 0, 2)), axis=1).sum()
    assert area == pytest.approx(1.25)


# ----------------------------------------------------------------------------------------------
# GLB
# ----------------------------------------------------------------------------------------------

def test_glb_texture_axes_and_colours(tmp_path):
    img = quadrant_texture([RED, GREEN, BLUE, YELLOW])
    path = unit_quad_glb(tmp_path / "quad.glb", img)
    scene = load_scene(f"mesh:{path}")
    assert len(scene.meshes) == 1
    m = scene.meshes[0]
    # glTF (x, y, 0) is Y-up -> world (x, 0, y): the quad stands in the x-z plane, facing -y
    np.testing.assert_allclose(m.vertices[:, 1], 0.0, atol=1e-7)
    np.testing.assert_allclose(sorted(map(tuple, m.vertices[:, [0, 2]])), [(0, 0), (0, 1), (1, 0), (1, 1)])
    n = np.cross(*(m.vertices[m.faces[0]][1:] - m.vertices[m.faces[0]][0]))
    assert n[1] < 0 and abs(n[0]) < 1e-7 and abs(n[2]) < 1e-7
    # seen from -y (x right, z up) the image is upright and un-mirrored
    np.testing.assert_array_equal(color_at(m, [0.25, 0, 0.75]), RED)
    np.testing.assert_array_equal(color_at(m, [0.75, 0, 0.75]), GREEN)
    np.testing.assert_array_equal(color_at(m, [0.25, 0, 0.25]), BLUE)
    np.testing.assert_array_equal(color_at(m, [0.75, 0, 0.25]), YELLOW)


def test_glb_node_transform_and_base_color_factor(tmp_path):
    img = quadrant_texture([RED, GREEN, BLUE, WHITE])
    M = np.eye(4)
    M[:3, 3] = [10, 2, -3]  # glTF translation
    path = unit_quad_glb(tmp_path / "moved.glb", img, node_matrix=M, base_color_factor=(1, 0.5, 1, 1))
    m = load_scene(f"mesh:{path}").meshes[0]
    # glTF point (x+10, y+2, -3) -> world (x+10, 3, y+2)
    np.testing.assert_allclose(m.vertices[:, 1], 3.0, atol=1e-6)
    assert m.vertices[:, 0].min() == pytest.approx(10) and m.vertices[:, 2].min() == pytest.approx(2)
    # the factor is baked into the texture: white -> (255, 128, 255)
    c = color_at(m, [10.75, 3, 2.25])
    np.testing.assert_allclose(c, [255, 128, 255], atol=1)


def test_gltf_with_external_texture(tmp_path):
    img = quadrant_texture([RED, GREEN, BLUE, YELLOW])
    glb = unit_quad_glb(tmp_path / "q.glb", img)
    from omnibench.scenes.gltf import read_gltf_json
    doc, binary = read_gltf_json(glb)
    # turn it into a .gltf with an external .bin and .png
    write_image(tmp_path / "tex" / "albedo.png", img)
    bv = doc["bufferViews"][3]
    doc["images"] = [{"uri": "tex/albedo.png"}]
    (tmp_path / "q.bin").write_bytes(binary)
    doc["buffers"] = [{"byteLength": len(binary), "uri": "q.bin"}]
    assert bv["buffer"] == 0
    (tmp_path / "q.gltf").write_text(json.dumps(doc))
    m = load_scene(f"mesh:{tmp_path / 'q.gltf'}").meshes[0]
    np.testing.assert_array_equal(color_at(m, [0.25, 0, 0.75]), RED)
    # and a missing external texture names the file
    (tmp_path / "tex" / "albedo.png").unlink()
    with pytest.raises(InputError, match="albedo.png"):
        load_scene(f"mesh:{tmp_path / 'q.gltf'}")


# ----------------------------------------------------------------------------------------------
# PLY
# ----------------------------------------------------------------------------------------------

def test_ply_vertex_colors(tmp_path):
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    C = np.array([RED, GREEN, BLUE, (10, 20, 30)], np.uint8)
    path = write_vertex_color_ply(tmp_path / "tet.ply", V, F, C)
    m = load_scene(f"mesh:{path}").meshes[0]
    np.testing.assert_allclose(m.vertices, V)
    np.testing.assert_array_equal(m.faces, F)
    np.testing.assert_array_equal(m.vertex_colors, C)
    my = parse_scene_spec(f"mesh:{path}", up="y")[0].load().meshes[0]
    np.testing.assert_allclose(my.vertices, np.column_stack([V[:, 0], -V[:, 2], V[:, 1]]))
    np.testing.assert_array_equal(my.vertex_colors, C)


# ----------------------------------------------------------------------------------------------
# Broken inputs
# ----------------------------------------------------------------------------------------------

def test_missing_texture_file_names_it(tmp_path):
    fx = write_two_material_obj(tmp_path / "obj", write_textures=False)
    ref = parse_scene_spec(f"mesh:{fx['obj']}")[0]  # parsing stays cheap: no error yet
    with pytest.raises(InputError, match=r"a\.png"):
        ref.load()


def test_empty_mesh(tmp_path):
    p = tmp_path / "empty.obj"
    p.write_text("# nothing but vertices\nv 0 0 0\nv 1 0 0\n")
    with pytest.raises(InputError, match=r"empty\.obj.*empty mesh"):
        load_scene(f"mesh:{p}")
    ply = tmp_path / "cloud.ply"
    ply.write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
                   "property float z\nend_header\n0 0 0\n1 1 1\n")
    with pytest.raises(InputError, match=r"cloud\.ply.*empty mesh"):
        load_scene(f"mesh:{ply}")


def test_nan_vertices(tmp_path):
    p = tmp_path / "nan.obj"
    p.write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(InputError, match=r"nan\.obj.*NaN"):
        load_scene(f"mesh:{p}")
    ply = write_vertex_color_ply(tmp_path / "inf.ply", np.array([[0, 0, 0], [np.inf, 0, 0], [0, 1, 0]]),
                                 np.array([[0, 1, 2]]), np.zeros((3, 3), np.uint8))
    with pytest.raises(InputError, match=r"inf\.ply.*NaN or infinite"):
        load_scene(f"mesh:{ply}")


def test_unknown_format_and_bad_indices(tmp_path):
    p = tmp_path / "scene.xyz"
    p.write_text("1 2 3\n")
    with pytest.raises(InputError, match=r"scene\.xyz.*unknown format"):
        parse_scene_spec(f"mesh:{p}")
    q = tmp_path / "bad.obj"
    q.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n")
    with pytest.raises(InputError, match=r"bad\.obj.*out of range"):
        load_scene(f"mesh:{q}")
    r = tmp_path / "nomtl.obj"
    r.write_text("mtllib missing.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(InputError, match=r"missing\.mtl"):
        load_scene(f"mesh:{r}")
    fx = write_two_material_obj(tmp_path / "undef")
    fx["obj"].write_text(fx["obj"].read_text().replace("usemtl mat_b", "usemtl mat_c"))
    with pytest.raises(InputError, match=r"mat_c"):
        load_scene(f"mesh:{fx['obj']}")


def test_basis_textures_are_rejected(tmp_path):
    img = quadrant_texture([RED, GREEN, BLUE, YELLOW])
    named = unit_quad_glb(tmp_path / "abc.basis.glb", img)
    with pytest.raises(InputError, match="Basis"):
        parse_scene_spec(f"mesh:{named}")
    # a plain-named GLB whose image is KTX2 (KHR_texture_basisu) is caught by content
    ktx = b"\xabKTX 20\xbb\r\n\x1a\n" + bytes(64)
    hidden = unit_quad_glb(tmp_path / "hidden.glb", img, mime="image/ktx2", image_bytes=ktx,
                           extensions_used=["KHR_texture_basisu"])
    with pytest.raises(InputError, match=r"hidden\.glb.*Basis"):
        load_scene(f"mesh:{hidden}")
    undecodable = unit_quad_glb(tmp_path / "junk.glb", img, image_bytes=b"not an image at all!")
    with pytest.raises(InputError, match=r"junk\.glb.*not a PNG"):
        load_scene(f"mesh:{undecodable}")


# ----------------------------------------------------------------------------------------------
# HM3D layout
# ----------------------------------------------------------------------------------------------

VAL_ID, TRAIN_ID = "00800-TEEsavR23oF", "00000-kfPV7w3FaU5"


def make_hm3d_tree(root, with_train=True):
    """ROOT/<split>/<NNNNN-id>/<id>.glb with a textured quad each (as the raw hm3d-*-glb-v0.2)."""
    img_val = quadrant_texture([RED, GREEN, BLUE, YELLOW])
    img_tr = quadrant_texture([CYAN, MAGENTA, WHITE, BLACK])
    unit_quad_glb(root / "val" / VAL_ID / f"{VAL_ID.split('-')[1]}.glb", img_val)
    if with_train:
        unit_quad_glb(root / "train" / TRAIN_ID / f"{TRAIN_ID.split('-')[1]}.glb", img_tr)
    return root


def test_hm3d_layout_loads_z_up_textured(tmp_path, monkeypatch):
    monkeypatch.setenv("OMNIBENCH_SCENE_LISTS", str(tmp_path / "no-lists"))
    root = make_hm3d_tree(tmp_path / "hm3d")
    refs = parse_scene_spec(f"hm3d:{root}:val")
    assert [(r.dataset, r.scene_id, r.split) for r in refs] == [("hm3d", VAL_ID, "val")]
    scene = refs[0].load()
    assert scene.dataset == "hm3d" and scene.split == "val"
    m = scene.meshes[0]
    np.testing.assert_allclose(m.vertices[:, 1], 0.0, atol=1e-7)  # Y-up -> Z-up
    np.testing.assert_array_equal(color_at(m, [0.25, 0, 0.75]), RED)
    # no split: train + val; 'test' reads val (HM3D v0.2's test GLBs are withheld) and says so
    both = parse_scene_spec(f"hm3d:{root}")
    assert [(r.scene_id, r.split) for r in both] == [(TRAIN_ID, "train"), (VAL_ID, "val")]
    test = parse_scene_spec(f"hm3d:{root}:test")
    assert [(r.scene_id, r.split) for r in test] == [(VAL_ID, "test")]
    assert test[0].meta["split_dir"] == "val" and "val" in test[0].meta["note"]
    assert test[0].load().split == "test"
    # ROOT may be the split folder itself
    assert parse_scene_spec(f"hm3d:{root / 'val'}")[0].split == "val"
    tr = parse_scene_spec(f"hm3d:{root}:train")[0].load().meshes[0]
    np.testing.assert_array_equal(color_at(tr, [0.75, 0, 0.25]), BLACK)


def test_hm3d_basis_only_and_missing(tmp_path, monkeypatch):
    monkeypatch.setenv("OMNIBENCH_SCENE_LISTS", str(tmp_path / "no-lists"))
    root = tmp_path / "habitat"
    img = quadrant_texture([RED, GREEN, BLUE, YELLOW])
    unit_quad_glb(root / "val" / VAL_ID / "TEEsavR23oF.basis.glb", img)
    with pytest.raises(InputError, match=r"basis\.glb.*hm3d-val-glb-v0\.2"):
        parse_scene_spec(f"hm3d:{root}:val")
    # a mixed tree: the good scene loads, the basis-only one fails clearly at load
    unit_quad_glb(root / "val" / "00801-HaxA7YrQdEC" / "HaxA7YrQdEC.glb", img)
    refs = {r.scene_id: r for r in parse_scene_spec(f"hm3d:{root}:val")}
    assert refs["00801-HaxA7YrQdEC"].load().num_triangles == 2
    with pytest.raises(InputError, match="Basis"):
        refs[VAL_ID].load()
    with pytest.raises(InputError, match="no train/"):
        parse_scene_spec(f"hm3d:{root}:train")


def test_hm3d_scene_lists_order_validate_and_report(tmp_path, monkeypatch):
    lists = tmp_path / "lists"
    (lists / "hm3d").mkdir(parents=True)
    (lists / "hm3d" / "val.txt").write_text(f"# val\n00801-HaxA7YrQdEC\n{VAL_ID}\n00802-wcojb4TFT35\n")
    (lists / "hm3d" / "train.txt").write_text(f"{TRAIN_ID}\n")
    monkeypatch.setenv("OMNIBENCH_SCENE_LISTS", str(lists))
    root = make_hm3d_tree(tmp_path / "hm3d")
    img = quadrant_texture([RED, GREEN, BLUE, YELLOW])
    unit_quad_glb(root / "val" / "00801-HaxA7YrQdEC" / "HaxA7YrQdEC.glb", img)
    refs = parse_scene_spec(f"hm3d:{root}:val")
    assert [r.scene_id for r in refs] == ["00801-HaxA7YrQdEC", VAL_ID]  # list order
    from omnibench.scenes.hm3d import check_split
    chk = check_split(root, "val")
    assert chk.missing == ["00802-wcojb4TFT35"] and chk.listed == 3
    assert "1 of 3 listed missing" in chk.summary()
    with pytest.raises(InputError, match="00802-wcojb4TFT35"):
        parse_scene_spec(f"hm3d:{root}:val", strict=True)
    # a train scene filed under val would leak into the test set
    shutil.copytree(root / "train" / TRAIN_ID, root / "val" / TRAIN_ID)
    with pytest.raises(InputError, match="train split"):
        parse_scene_spec(f"hm3d:{root}:val")


# ----------------------------------------------------------------------------------------------
# 2D-3D-S layout
# ----------------------------------------------------------------------------------------------

def make_s2d3ds_area(root, area, colors):
    """ROOT/area_N/3d/rgb.obj + rgb.mtl + rgb_textures/*.jpg (two textured materials)."""
    d = root / area / "3d"
    fx = write_two_material_obj(d, name="rgb", tex_dir="rgb_textures", tex_ext=".jpg",
                                tex_a=quadrant_texture(colors, size=64))
    return fx


def test_s2d3ds_layout(tmp_path):
    root = tmp_path / "2d3ds"
    make_s2d3ds_area(root, "area_1", [RED, GREEN, BLUE, YELLOW])
    make_s2d3ds_area(root, "area_5a", [CYAN, MAGENTA, WHITE, BLACK])
    refs = parse_scene_spec(f"s2d3ds:{root}:area_1")
    assert [(r.dataset, r.scene_id, r.split) for r in refs] == [("s2d3ds", "s2d3ds_area_1", "test")]
    scene = refs[0].load()
    a = by_name(scene)["mat_a"]
    # Z-up kept as is; JPEG colours within compression noise
    np.testing.assert_allclose(sorted(map(tuple, a.vertices)), [(0, 0, 0), (0, 1, 0), (1, 0, 0), (1, 1, 0)])
    np.testing.assert_allclose(color_at(a, [0.25, 0.75, 0]), RED, atol=12)
    np.testing.assert_allclose(color_at(a, [0.75, 0.25, 0]), YELLOW, atol=12)
    # all present areas; comma-listed areas; area_5 = 5a + 5b with paper_area recorded
    assert [r.scene_id for r in parse_scene_spec(f"s2d3ds:{root}")] == ["s2d3ds_area_1", "s2d3ds_area_5a"]
    assert [r.scene_id for r in parse_scene_spec(f"s2d3ds:{root}:area_1,5a")] == ["s2d3ds_area_1", "s2d3ds_area_5a"]
    five = parse_scene_spec(f"s2d3ds:{root}:area_5")
    assert [r.meta["area"] for r in five] == ["area_5a", "area_5b"]
    assert {r.meta["paper_area"] for r in five} == {"area_5"}
    assert by_name(five[0].load())["mat_a"].num_triangles == 2
    with pytest.raises(InputError, match=r"area_5b.*rgb\.obj"):
        five[1].load()


# ----------------------------------------------------------------------------------------------
# Export
# ----------------------------------------------------------------------------------------------

def test_export_ply_exact_geometry_and_colours(tmp_path):
    import trimesh
    from omnibench.scenes.export import export_ply, mesh_vertex_colors

    fx = write_two_material_obj(tmp_path / "obj")
    scene = load_scene(f"mesh:{fx['obj']}", up="y")
    out = tmp_path / "out" / "two.ply"
    stats = export_ply(scene, out)
    assert stats["triangles"] == 4 and stats["vertices"] == 8
    assert out.read_bytes()[:60].count(b"binary_little_endian") == 1
    back = trimesh.load(out, process=False)
    V = np.concatenate([m.vertices for m in scene.meshes])
    np.testing.assert_array_equal(np.asarray(back.vertices, np.float32), V)
    F = np.concatenate([scene.meshes[0].faces, scene.meshes[1].faces + len(scene.meshes[0].vertices)])
    np.testing.assert_array_equal(back.faces, F)
    C = np.concatenate([mesh_vertex_colors(m) for m in scene.meshes])
    np.testing.assert_array_equal(back.visual.vertex_colors[:, :3], C)
    # a corner vertex's colour is the bilinear texture value at its uv: uv (0, 1) = top-left texel
    a = by_name(scene)["mat_a"]
    k = int(np.argmin(np.abs(a.uv - [0.0, 1.0]).sum(1)))
    np.testing.assert_allclose(mesh_vertex_colors(a)[k], sample_texture(a.texture, a.uv[k:k + 1])[0], atol=0.5)


def test_cli_scenes_list_and_export(tmp_path, capsys):
    from omnibench.cli import main

    fx = write_two_material_obj(tmp_path / "obj")
    assert main(["scenes", "list", f"mesh:{fx['obj']}", "--json", "--triangles"]) == 0
    row = json.loads(capsys.readouterr().out.strip())
    assert row["scene_id"] == "two" and row["triangles"] == 4 and row["materials"] == 2
    assert row["bounds"] == [[0, 0, 0], [2, 1, 1]]
    assert main(["scenes", "export", f"mesh:{fx['obj']}", "--out", str(tmp_path / "x.ply")]) == 0
    assert (tmp_path / "x.ply").stat().st_size > 0
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\n")
    assert main(["scenes", "list", f"mesh:{bad}", "--triangles"]) == 1  # listed as an error row, not a crash
    assert "empty mesh" in capsys.readouterr().out
    assert main(["scenes", "list", "demo:99999"]) == 2


def test_cli_scenes_list_builds_no_mesh_unless_asked(monkeypatch, capsys):
    """``scenes list`` only resolves the spec; ``--triangles`` builds each scene, and its rows (stdout)
    come after the progress bar (stderr) is closed."""
    from omnibench.cli import main
    from omnibench.scenes import procedural
    from omnibench.scenes.procedural import generate_demo_scene

    expected = generate_demo_scene(0, "train").num_triangles
    built = []

    def counting(index, split):
        built.append(index)
        return generate_demo_scene(index, split)

    monkeypatch.setattr(procedural, "generate_demo_scene", counting)
    assert main(["scenes", "list", "--scenes", "demo:train"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert built == [] and len(out) == 1001 and out[1].split() == ["demo_0000", "demo", "train", "demo:0"]
    import tqdm

    events = []
    real_close = tqdm.tqdm.close
    monkeypatch.setattr(tqdm.tqdm, "close", lambda self: (events.append("closed"), real_close(self))[1])
    monkeypatch.setattr("builtins.print", lambda *a, **k: events.append("row" if k.get("file") is None else "err"))
    assert main(["scenes", "list", "--scenes", "demo:0-1", "--triangles"]) == 0
    assert built == [0, 1]
    assert events.index("closed") < events.index("row")
    monkeypatch.undo()
    assert main(["scenes", "list", "--scenes", "demo:0", "--triangles", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["triangles"] == expected


def test_obj_parser_agrees_with_trimesh_on_a_random_mesh(tmp_path):
    """Independent cross-check: per material, the same set of (position, uv) triangles as trimesh."""
    import trimesh

    rng = np.random.default_rng(5)
    V = rng.random((60, 3))
    VT = rng.random((40, 2))
    lines = ["mtllib r.mtl"] + [f"v {a:.6f} {b:.6f} {c:.6f}" for a, b, c in V]
    lines += [f"vt {a:.6f} {b:.6f}" for a, b in VT]
    for mat in ("m0", "m1", "m0"):
        lines.append(f"usemtl {mat}")
        for _ in range(25):
            i = rng.choice(60, 3, replace=False) + 1
            t = rng.integers(1, 41, 3)
            lines.append("f " + " ".join(f"{a}/{b}" for a, b in zip(i, t)))
    (tmp_path / "r.obj").write_text("\n".join(lines) + "\n")
    write_image(tmp_path / "t.png", quadrant_texture([RED, GREEN, BLUE, YELLOW]))
    (tmp_path / "r.mtl").write_text("newmtl m0\nmap_Kd t.png\nnewmtl m1\nmap_Kd t.png\n")
    ours = by_name(load_scene(f"mesh:{tmp_path / 'r.obj'}"))
    theirs = trimesh.load(tmp_path / "r.obj", process=False)
    geoms = list(theirs.geometry.values()) if hasattr(theirs, "geometry") else [theirs]

    def tri_set(vertices, faces, uv):
        rows = np.concatenate([vertices[faces].reshape(len(faces), 9), uv[faces].reshape(len(faces), 6)], 1)
        return sorted(map(tuple, rows.astype(np.float32).tolist()))  # both sides as float32

    ref = {}
    for g in geoms:
        ref[g.visual.material.name] = tri_set(np.asarray(g.vertices), np.asarray(g.faces), np.asarray(g.visual.uv))
    assert set(ref) == set(ours) == {"m0", "m1"}
    for name, m in ours.items():
        assert m.num_triangles == (50 if name == "m0" else 25)
        assert tri_set(m.vertices.astype(float), m.faces, m.uv.astype(float)) == ref[name]
    # the shared texture is decoded once and shared
    assert ours["m0"].texture is ours["m1"].texture


def test_cli_write_list_for_hm3d(tmp_path, monkeypatch, capsys):
    from omnibench.cli import main

    monkeypatch.setenv("OMNIBENCH_SCENE_LISTS", str(tmp_path / "lists"))
    root = make_hm3d_tree(tmp_path / "hm3d")
    out = tmp_path / "lists" / "hm3d" / "val.txt"
    assert main(["scenes", "list", f"hm3d:{root}:val", "--write-list", str(out)]) == 0
    assert out.read_text() == f"{VAL_ID}\n"
    capsys.readouterr()
    # with the list in place, a scene that disappears is reported
    shutil.rmtree(root / "val" / VAL_ID)
    unit_quad_glb(root / "val" / "00801-HaxA7YrQdEC" / "HaxA7YrQdEC.glb", quadrant_texture([RED] * 4))
    assert main(["scenes", "list", f"hm3d:{root}:val"]) == 0
    err = capsys.readouterr().err
    assert "1 of 1 listed missing" in err and VAL_ID in err


def test_obj_crlf_tabs_indentation_and_relative_quads(tmp_path):
    p = tmp_path / "dos.obj"
    p.write_bytes(b"# windows line ends, tabs, an indented block\r\n"
                  b"v\t0 0 0\r\nv 1 0 0\r\nv 1 1 0\r\nv 0 1 0\r\n"
                  b"  f -4 -3 -2 -1\r\n")
    mesh = load_scene(f"mesh:{p}").meshes[0]
    assert mesh.num_triangles == 2
    np.testing.assert_allclose(sorted(map(tuple, mesh.vertices)), [(0, 0, 0), (0, 1, 0), (1, 0, 0), (1, 1, 0)])
