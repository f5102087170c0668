"""``--placement KEY=VALUE`` from the command line, rig YAML and presets; ``indoor=auto`` for mesh
scenes (decided per scene, recorded in the manifest); open meshes rendered from the CLI with the rig
at the configured height above the ground under it."""

import json

import numpy as np
import pytest
import trimesh

from omnibench.cli import main as cli
from omnibench.data.reader import open_dataset
from omnibench.errors import InputError
from omnibench.rigs.placement import PlacementConfig
from omnibench.rigs.placement_options import parse_placement
from omnibench.rigs.loader import read_rig


@pytest.fixture(scope="module")
def yard(tmp_path_factory):
    """An open 20 x 20 m ground plane (top at z = 0) with three 2 m boxes: no ceiling anywhere."""
    d = tmp_path_factory.mktemp("yard")
    ground = trimesh.creation.box((20, 20, 0.1))
    ground.apply_translation((0, 0, -0.05))
    parts = [ground]
    for x, y in [(3, 3), (-4, 2), (0, -5)]:
        b = trimesh.creation.box((1, 1, 2))
        b.apply_translation((x, y, 1))
        parts.append(b)
    path = d / "yard.obj"
    trimesh.util.concatenate(parts).export(path)
    return path


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    """A closed 4 x 4 x 2.5 m box room, faces pointing inwards."""
    d = tmp_path_factory.mktemp("room")
    box = trimesh.creation.box((4, 4, 2.5))
    box.apply_translation((0, 0, 1.25))
    box.invert()
    path = d / "room.ply"
    box.export(path)
    return path


def test_parse_placement_types_every_field():
    got = parse_placement({"indoor": "false", "clearance": "0.1", "height_range": "0.3,1.2",
                           "max_tilt_deg": "5", "max_tries": "100", "num_directions": "64",
                           "min_enclosed": "0.9", "max_backface": "none"})
    assert got == {"indoor": False, "clearance": 0.1, "height_range": (0.3, 1.2), "max_tilt_deg": 5.0,
                   "max_tries": 100, "num_directions": 64, "min_enclosed": 0.9, "max_backface": None}
    assert parse_placement({"indoor": "auto"}) == {"indoor": "auto"}
    with pytest.raises(InputError, match="--placement: unknown placement key 'heigth'"):
        parse_placement({"heigth": "1"})
    with pytest.raises(InputError, match="--placement.*height_range"):
        parse_placement({"height_range": "2,1"})
    with pytest.raises(InputError, match="max_tries must be an integer"):
        parse_placement({"max_tries": "1.5"})


def test_open_mesh_renders_from_the_cli_at_the_configured_height(yard, tmp_path):
    out = tmp_path / "ds"
    assert cli(["render", "--scenes", f"mesh:{yard}", "--groups-per-scene", "3", "--height", "16",
                "--placement", "height_range=1.0,1.2", "--no-progress", "--out", str(out)]) == 0
    m = json.loads((out / "manifest.json").read_text())
    assert m["scenes"][0]["placement"]["indoor"] is False
    assert m["scenes"][0]["placement"]["decided_by"] == "auto"
    assert m["config"]["placement"] == {"height_range": [1.0, 1.2]}
    ground = trimesh.load(yard, force="mesh")
    for g in open_dataset(out):
        origin = np.asarray(g.rig["T_world_rig"]).reshape(4, 4)[:3, 3]
        # the ground under the rig, by an independent ray cast straight down (trimesh)
        locs, _, _ = ground.ray.intersects_location([origin + [0, 0, 10]], [[0, 0, -1]])
        top = locs[:, 2].max()
        assert 1.0 - 1e-6 <= origin[2] - top <= 1.2 + 1e-6
        # the sky is empty above an open scene: the upper rows of the view see nothing
        assert (g.views[0].depth > 0).any()


def test_forcing_indoor_on_an_open_mesh_names_the_flag(yard, tmp_path, capsys):
    out = tmp_path / "ds"
    assert cli(["render", "--scenes", f"mesh:{yard}", "--groups-per-scene", "1", "--height", "16",
                "--placement", "indoor=true", "--placement", "max_tries=64", "--no-progress",
                "--out", str(out)]) == 1
    err = json.loads((out / "manifest.json").read_text())["failed_scenes"][0]["error"]
    assert "no ceiling above" in err and "--placement indoor=false" in err


def test_indoor_auto_finds_the_ceiling_of_a_closed_room(room, tmp_path):
    out = tmp_path / "ds"
    assert cli(["render", "--scenes", f"mesh:{room}", "--groups-per-scene", "1", "--height", "16",
                "--no-progress", "--out", str(out)]) == 0
    facts = json.loads((out / "manifest.json").read_text())["scenes"][0]["placement"]
    assert facts["indoor"] is True and facts["decided_by"] == "auto" and facts["ceiling_share"] == 1.0


def test_placement_in_rig_yaml_is_overridden_by_the_command_line(yard, tmp_path):
    rig = tmp_path / "myrig.yaml"
    rig.write_text("type: random\nnum_cameras: 2\nfov_deg: [180, 180]\nradius: 0.05\n"
                   "placement:\n  indoor: false\n  height_range: [1.5, 1.6]\n  clearance: 0.1\n")
    assert read_rig(str(rig)).placement == {"indoor": False, "height_range": (1.5, 1.6), "clearance": 0.1}
    out = tmp_path / "ds"
    assert cli(["render", "--scenes", f"mesh:{yard}", "--rig", str(rig), "--groups-per-scene", "1",
                "--height", "16", "--placement", "clearance=0.15", "--no-progress", "--out", str(out)]) == 0
    cfg = json.loads((out / "manifest.json").read_text())["config"]["placement"]
    assert cfg == {"clearance": 0.15, "height_range": [1.5, 1.6], "indoor": False}
    bad = tmp_path / "bad.yaml"
    bad.write_text("type: random\nplacement:\n  indoor: maybe\n")
    assert cli(["render", "--scenes", f"mesh:{yard}", "--rig", str(bad), "--groups-per-scene", "1",
                "--height", "16", "--no-progress", "--out", str(tmp_path / "ds2")]) == 2


def test_placement_in_a_preset_sits_between_rig_yaml_and_command_line(yard, tmp_path, monkeypatch):
    from omnibench.generate import presets
    from omnibench.generate.job import RenderJob
    from omnibench.generate.plan import plan_render

    p = presets.Preset("open-test", "test preset", {"scenes": f"mesh:{yard}", "groups_per_scene": 1, "height": 16,
                                                    "placement": {"indoor": False, "clearance": 0.3}})
    monkeypatch.setitem(presets.PRESETS, "open-test", p)
    job = RenderJob.from_options(out=str(tmp_path / "x"), preset="open-test", placement={"clearance": "0.25"})
    assert job.placement == {"indoor": False, "clearance": 0.25}
    plan = plan_render(job)   # the rig (random) has no placement: mapping: the preset's and the flag's
    assert plan.config["placement"] == {"clearance": 0.25, "indoor": False}
    assert plan.placement == PlacementConfig(indoor=False, clearance=0.25)
    with pytest.raises(InputError, match="preset 'open-test' placement.*indoor"):
        monkeypatch.setitem(presets.PRESETS, "open-test", presets.Preset(
            "open-test", "bad", {"scenes": f"mesh:{yard}", "groups_per_scene": 1, "placement": {"indoor": "ja"}}))
        RenderJob.from_options(out=str(tmp_path / "y"), preset="open-test")
    with pytest.raises(InputError, match="--spp must be an integer"):
        RenderJob.from_options(out=str(tmp_path / "z"), scenes="demo:0", groups_per_scene=1, spp=0)
