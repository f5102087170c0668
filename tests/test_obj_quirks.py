"""OBJ files as exporters write them: every quirk of docs/scenes.md "OBJ as exporters write it" in
one file, loaded to a hand-counted triangle count, with one warning per file."""

import warnings

import numpy as np
import pytest
from PIL import Image

from omnibench.errors import InputError
from omnibench.scenes.mesh_loader import MeshWarning, load_mesh_file


def _write_quirky(tmp_path, texture_name="Tex/Floor.PNG"):
    (tmp_path / "Tex").mkdir()
    img = np.zeros((4, 4, 3), np.uint8)
    img[..., 0] = 200
    Image.fromarray(img).save(tmp_path / texture_name)
    # two MTL files on one mtllib line and a second mtllib line; tabs; a name with spaces;
    # map_Kd options before a Windows path whose case differs from the file on disk
    (tmp_path / "a.mtl").write_bytes(
        b"# exporter header\r\n\r\nnewmtl\tfloor material\t\r\nKd 0.5 0.5 0.5\r\n"
        b"map_Kd -o 0.5 0 -s 2 2 1 -bm 1.0 -clamp on tex\\floor.png\r\n")
    (tmp_path / "b.mtl").write_bytes(b"newmtl red\nKd 1 0 0\n")
    (tmp_path / "c.mtl").write_bytes(b"newmtl blue one\nKd 0 0 1 # trailing comment\n")
    obj = (
        b"# comment line\r\n"
        b"mtllib a.mtl b.mtl\r\n"
        b"\r\n"
        b"mtllib c.mtl\r\n"
        b"o quirks\r\n"
        b"v 0 0 0\r\nv 1 0 0\r\nv 1 1 0\r\nv 0 1 0\r\n"          # 1-4
        b"v\t2\t0\t0\r\n"                                           # 5, tab separated
        b"v 3 0 0 # comment after a vertex\r\n"                    # 6
        b"# a comment between vertices\r\n"
        b"v 3 1 0\r\nv 2 1 0\r\n"                                   # 7-8
        b"vt 0 0\r\nvt 1 0\r\nvt 1 1\r\nvt 0 1\r\n"
        b"vn 0 0 1\r\n"
        b"usemtl floor material\r\n"
        b"f 1/1/1 2/2/1 3/3/1 4/4/1\r\n"                            # quad: 2 triangles
        b"usemtl red\r\n"
        b"f -4 -3 -2\r\n"                                           # negative: 5 6 7 -> 1
        b"f 5 6\r\n"                                                # two corners: skipped
        b"f 5 5 6\r\n"                                              # repeated index: skipped
        b"l 1 2 3\r\n"                                              # polyline: ignored
        b"p 4\r\n"                                                  # point: ignored
        b"\r\n"
        b"usemtl blue one\r\n"
        b"f\t5\t6\t7\t8\t5\r\n"                                     # pentagon with a repeat: 3 tris, 1 degenerate
        b"f 1 2 \\\r\n 3\r\n"                                       # line continuation: 1 triangle
    )
    (tmp_path / "quirks.obj").write_bytes(obj)
    return tmp_path / "quirks.obj"


def test_obj_with_every_quirk_loads_to_the_expected_triangle_count(tmp_path):
    path = _write_quirky(tmp_path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        meshes = load_mesh_file(path)
    by = {m.name: m for m in meshes}
    assert set(by) == {"floor material", "red", "blue one"}
    assert by["floor material"].num_triangles == 2
    assert by["red"].num_triangles == 1
    assert by["blue one"].num_triangles == 3   # pentagon 5 6 7 8 5 -> 2 kept + line-continued triangle
    assert sum(m.num_triangles for m in meshes) == 6
    # negative indices resolved against the vertices before the face: 5 6 7
    np.testing.assert_allclose(np.sort(by["red"].vertices[:, 0]), [2, 3, 3])
    floor = by["floor material"]
    assert floor.texture is not None and np.asarray(floor.texture)[0, 0, 0] == 200
    # -s 2 2 then -o 0.5 0: uv' = uv * 2 + (0.5, 0)
    np.testing.assert_allclose(floor.uv.max(0), [2.5, 2.0])
    assert by["red"].base_color == (255, 0, 0) and by["blue one"].base_color == (0, 0, 255)
    mesh_warnings = [w for w in caught if issubclass(w.category, MeshWarning)]
    assert len(mesh_warnings) == 1, [str(w.message) for w in caught]
    msg = str(mesh_warnings[0].message)
    assert "skipped 1 face(s) with fewer than 3 corners" in msg
    assert "skipped 2 triangle(s) with a repeated corner" in msg
    assert "'tex\\\\floor.png'" in msg or "tex/floor.png" in msg
    assert "Floor.PNG" in msg   # both names of the case-insensitive match


def test_missing_texture_is_an_error_naming_the_file_unless_grey(tmp_path):
    path = _write_quirky(tmp_path)
    (tmp_path / "Tex" / "Floor.PNG").unlink()
    with pytest.raises(InputError, match=r"Floor.png|floor.png.*not found.*--missing-textures grey"):
        load_mesh_file(path)
    with pytest.warns(MeshWarning, match="rendered with the material's Kd"):
        meshes = load_mesh_file(path, missing_textures="grey")
    floor = {m.name: m for m in meshes}["floor material"]
    assert floor.texture is None and floor.base_color == (128, 128, 128)


def test_missing_mtl_is_an_error_unless_grey(tmp_path):
    (tmp_path / "m.obj").write_text("mtllib gone.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl x\nf 1 2 3\n")
    with pytest.raises(InputError, match="gone.mtl not found"):
        load_mesh_file(tmp_path / "m.obj")
    with pytest.warns(MeshWarning, match="gone.mtl not found"):
        meshes = load_mesh_file(tmp_path / "m.obj", missing_textures="grey")
    assert meshes[0].num_triangles == 1 and meshes[0].base_color == (180, 180, 180)


def test_a_clean_obj_loads_without_warning(tmp_path):
    (tmp_path / "c.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert load_mesh_file(tmp_path / "c.obj")[0].num_triangles == 1


def test_render_with_missing_textures_grey_is_recorded_in_the_manifest(tmp_path):
    import json

    from omnibench.cli import main as cli

    folder = tmp_path / "scan"
    folder.mkdir()
    (folder / "scan.mtl").write_text("newmtl floor\nKd 0.2 0.4 0.6\nmap_Kd textures\\gone.jpg\n")
    (folder / "scan.obj").write_text("mtllib scan.mtl\nv -5 -5 0\nv 5 -5 0\nv 5 5 0\nv -5 5 0\n"
                                     "usemtl floor\nf 1 2 3 4\nf 1 2\n")
    out = tmp_path / "ds"
    args = ["render", "--scenes", f"mesh:{folder / 'scan.obj'}", "--groups-per-scene", "1", "--height", "16",
            "--no-progress"]
    assert cli(args + ["--out", str(out)]) == 1
    err = json.loads((out / "manifest.json").read_text())["failed_scenes"][0]["error"]
    assert "gone.jpg not found" in err and "--missing-textures grey" in err
    out2 = tmp_path / "ds2"
    assert cli(args + ["--missing-textures", "grey", "--out", str(out2)]) == 0
    m = json.loads((out2 / "manifest.json").read_text())
    assert m["config"]["missing_textures"] == "grey"
    notes = " ".join(m["scenes"][0]["load_warnings"])
    assert "gone.jpg not found" in notes and "skipped 1 face(s) with fewer than 3 corners" in notes
    from omnibench.data.reader import open_dataset

    rgb = open_dataset(out2)[0].views[0].rgb
    assert (rgb.reshape(-1, 3) == (51, 102, 153)).all(axis=1).any()   # the Kd colour is what shows


def test_obj_vn_become_shading_normals_split_at_hard_edges(tmp_path):
    # two quads sharing an edge (positions 2 and 3) with different per-face normals: a hard edge
    (tmp_path / "n.obj").write_text(
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 1 0 -1\nv 1 1 -1\nvn 0 0 1\nvn 1 0 0\n"
        "f 1//1 2//1 3//1 4//1\nf 2//2 5//2 6//2 3//2\n")
    m = load_mesh_file(tmp_path / "n.obj")[0]
    assert m.num_triangles == 4 and len(m.vertices) == 8      # the shared edge's vertices are split
    for tri in m.faces:
        n = m.vertex_normals[tri]
        assert (n == n[0]).all()
        want = [0, 0, 1] if np.allclose(m.vertices[tri][:, 2], 0) else [1, 0, 0]
        np.testing.assert_allclose(n[0], want)
    # without vn the same faces share vertices and have no shading normals
    (tmp_path / "p.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 1 0 -1\nv 1 1 -1\n"
                                    "f 1 2 3 4\nf 2 5 6 3\n")
    p = load_mesh_file(tmp_path / "p.obj")[0]
    assert len(p.vertices) == 6 and p.vertex_normals is None
