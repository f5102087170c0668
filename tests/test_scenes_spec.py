"""Scene spec grammar: demo splits and indices, mesh/hm3d/s2d3ds items, comma lists, @FILE,
clear errors, cheap parsing (nothing is loaded), SceneRef records."""

from __future__ import annotations

import json
import pickle

import pytest

from omnibench.errors import InputError
from omnibench.scenes import SceneRef, parse_scene_spec
from omnibench.scenes.spec import safe_scene_id
from scene_fixtures import quadrant_texture, unit_quad_glb, write_two_material_obj


def ids(refs):
    return [r.scene_id for r in refs]


def test_demo_forms():
    all_ = parse_scene_spec("demo")
    assert len(all_) == 1100
    train, test = parse_scene_spec("demo:train"), parse_scene_spec("demo:test")
    assert len(train) == 1000 and len(test) == 100
    assert {r.split for r in train} == {"train"} and {r.split for r in test} == {"test"}
    assert not set(ids(train)) & set(ids(test))
    assert ids(all_) == ids(train) + ids(test)
    assert parse_scene_spec("demo:all") == all_
    (three,) = parse_scene_spec("demo:3")
    assert three == SceneRef("demo", "demo_0003", "train", "demo:3", "z")
    assert three.meta == {"index": 3}
    (t,) = parse_scene_spec("demo:1050")
    assert t.split == "test"  # demo:N belongs to the split of N
    rng = parse_scene_spec("demo:998-1001")
    assert ids(rng) == ["demo_0998", "demo_0999", "demo_1000", "demo_1001"]
    assert [r.split for r in rng] == ["train", "train", "test", "test"]


@pytest.mark.parametrize("bad, message", [
    ("demo:1100", "out of range"),
    ("demo:-1", "expected demo"),
    ("demo:5-2", "empty index range"),
    ("demo:val", "expected demo"),
    ("demos", "unknown source"),
    ("foo:bar", "unknown source 'foo'"),
    ("demo,,demo:1", "empty item"),
    ("", "empty"),
    ("mesh:", "missing PATH"),
    ("hm3d:", "missing ROOT"),
    ("s2d3ds:", "missing ROOT"),
    ("@", "missing file name"),
])
def test_bad_specs_say_what_is_wrong(bad, message):
    with pytest.raises(InputError, match=message):
        parse_scene_spec(bad)


def test_bad_up_axis():
    with pytest.raises(InputError, match="--up"):
        parse_scene_spec("demo:1", up="x")


def test_comma_lists_keep_order_and_drop_repeats():
    refs = parse_scene_spec(" demo:5 , demo:2,demo:5,demo:1000")
    assert ids(refs) == ["demo_0005", "demo_0002", "demo_1000"]


def test_mesh_items_are_cheap_and_typed(tmp_path):
    fx = write_two_material_obj(tmp_path / "m", write_textures=False)  # broken: textures missing
    (ref,) = parse_scene_spec(f"mesh:{fx['obj']}")  # parsing does not load, so no error here
    assert (ref.dataset, ref.scene_id, ref.split, ref.up) == ("mesh", "two", "unsplit", "z")
    assert ref.source == str(fx["obj"].absolute())
    with pytest.raises(InputError, match="texture"):
        ref.load()
    # --up applies to OBJ/PLY; glTF is Y-up by its specification
    assert parse_scene_spec(f"mesh:{fx['obj']}", up="y")[0].up == "y"
    glb = unit_quad_glb(tmp_path / "m" / "quad.glb", quadrant_texture([(1, 2, 3)] * 4))
    assert parse_scene_spec(f"mesh:{glb}", up="z")[0].up == "y"
    # a folder: every mesh file in it, sorted; a glob pattern
    assert ids(parse_scene_spec(f"mesh:{tmp_path / 'm'}")) == ["quad", "two"]
    assert ids(parse_scene_spec(f"mesh:{tmp_path / 'm' / '*.glb'}")) == ["quad"]
    with pytest.raises(InputError, match="not found"):
        parse_scene_spec(f"mesh:{tmp_path / 'nope.obj'}")
    with pytest.raises(InputError, match="no file matches"):
        parse_scene_spec(f"mesh:{tmp_path / '*.ply'}")


def test_conflicting_scene_ids(tmp_path):
    a = write_two_material_obj(tmp_path / "a", name="room")["obj"]
    b = write_two_material_obj(tmp_path / "b", name="room")["obj"]
    with pytest.raises(InputError, match="'room' is used by two different scenes"):
        parse_scene_spec(f"mesh:{a},mesh:{b}")


def test_at_file_with_comments_relative_paths_and_nesting(tmp_path):
    write_two_material_obj(tmp_path / "meshes", name="lab")
    (tmp_path / "more.txt").write_text("demo:7\n")
    (tmp_path / "list.txt").write_text(
        "# scenes for an experiment\n"
        "demo:1, demo:2   # two demo rooms\n"
        "\n"
        "mesh:meshes/lab.obj\n"
        "@more.txt\n")
    refs = parse_scene_spec(f"@{tmp_path / 'list.txt'},demo:1000")
    assert ids(refs) == ["demo_0001", "demo_0002", "lab", "demo_0007", "demo_1000"]
    assert refs[2].source == str((tmp_path / "meshes" / "lab.obj").absolute())
    (tmp_path / "loop.txt").write_text("@loop.txt\n")
    with pytest.raises(InputError, match="includes itself"):
        parse_scene_spec(f"@{tmp_path / 'loop.txt'}")
    (tmp_path / "bad.txt").write_text("demo:1\ndemo:oops\n")
    with pytest.raises(InputError, match=r"bad\.txt, line 2"):
        parse_scene_spec(f"@{tmp_path / 'bad.txt'}")
    (tmp_path / "empty.txt").write_text("# nothing\n")
    with pytest.raises(InputError, match="no scene specs"):
        parse_scene_spec(f"@{tmp_path / 'empty.txt'}")


def test_s2d3ds_area_lists_inside_comma_lists(tmp_path):
    root = tmp_path / "s"
    for area in ("area_1", "area_3", "area_6"):
        write_two_material_obj(root / area / "3d", name="rgb", tex_dir="rgb_textures")
    refs = parse_scene_spec(f"s2d3ds:{root}:area_1,area_3,6,demo:4")
    assert ids(refs) == ["s2d3ds_area_1", "s2d3ds_area_3", "s2d3ds_area_6", "demo_0004"]
    assert {r.split for r in refs[:3]} == {"test"}
    with pytest.raises(InputError, match="unknown"):
        parse_scene_spec(f"s2d3ds:{root}:area_9")
    with pytest.raises(InputError, match="no area mesh"):
        parse_scene_spec(f"s2d3ds:{tmp_path}")
    with pytest.raises(InputError, match="not found"):
        parse_scene_spec(f"s2d3ds:{tmp_path / 'nowhere'}:area_1")


def test_hm3d_root_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        parse_scene_spec(f"hm3d:{tmp_path / 'nowhere'}:val")
    (tmp_path / "empty" / "val").mkdir(parents=True)
    with pytest.raises(InputError, match="no HM3D scene folders"):
        parse_scene_spec(f"hm3d:{tmp_path / 'empty'}:val")
    with pytest.raises(InputError, match="no train/"):
        parse_scene_spec(f"hm3d:{tmp_path / 'empty'}:train")


def test_scene_ref_is_hashable_picklable_and_json():
    ref = parse_scene_spec("demo:12")[0]
    assert pickle.loads(pickle.dumps(ref)) == ref
    assert len({ref, parse_scene_spec("demo:12")[0]}) == 1
    d = json.loads(json.dumps(ref.to_dict()))
    assert d == {"dataset": "demo", "scene_id": "demo_0012", "split": "train", "source": "demo:12",
                 "up": "z", "meta": {"index": 12}}
    assert ref.load().scene_id == "demo_0012"


def test_safe_scene_ids():
    assert safe_scene_id("my room (v2)") == "my_room_v2"
    assert safe_scene_id("...") == "scene"
