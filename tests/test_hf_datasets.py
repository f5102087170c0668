"""A render loads through Hugging Face ``datasets``: shard files with ``load_dataset("parquet", ...)``
decode ``rgb`` as images (the ``huggingface`` schema metadata), the folder's dataset card maps each
split to its shards for ``demo``, ``mesh:`` (split ``unsplit``) and one-split folders, the card's
snippet runs as written, and the decoded pixels equal omnibench's own reader's."""

import io
import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from omnibench.cli import main as cli
from omnibench.data import open_dataset
from omnibench.data.manifest import load_manifest
from omnibench.errors import InputError
from omnibench.scenes.sources import UNSPLIT, check_split_name

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # local files only: nothing is fetched
datasets = pytest.importorskip("datasets")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("hf") / "mixed"
    # demo_0000 is a train scene, demo_1000 a test scene
    assert cli(["render", "--scenes", "demo:0,demo:1000", "--groups-per-scene", "2", "--height", "16",
                "--seed", "1", "--out", str(out), "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    """Demo room 0 exported as a Z-up PLY with vertex colours."""
    path = tmp_path_factory.mktemp("hf_room") / "room.ply"
    assert cli(["scenes", "export", "demo:0", "--out", str(path)]) == 0
    return path


@pytest.fixture(scope="module")
def mesh_dataset(room, tmp_path_factory):
    """A one-group ``mesh:`` render of the exported room."""
    out = tmp_path_factory.mktemp("hf_mesh") / "meshes"
    assert cli(["render", "--scenes", f"mesh:{room}", "--groups-per-scene", "1", "--height", "16",
                "--out", str(out), "--quiet"]) == 0
    return out


def _by_id(ds):
    return {row["group_id"]: row for row in ds}


def _snippet(card: str) -> str:
    """The Python block of the card's Loading section, verbatim."""
    loading = card.split("## Loading", 1)[1]
    m = re.search(r"```python\n(.*?)```", loading, re.S)
    assert m, card
    return m.group(1)


def _run_snippet(card: str, cwd, report) -> dict:
    """Run the card's snippet as written in a fresh interpreter (working directory ``cwd``, a
    throw-away Hugging Face cache), then report what it defined: the row's group and split, rgb0's
    size and mode, depth0's dtype and shape (depth0 itself goes to ``report``)."""
    tail = ("\nimport json, numpy\nnumpy.save(%r, depth0)\n"
            "print(json.dumps({'group_id': row['group_id'], 'split': row['split'], 'size': list(rgb0.size), "
            "'mode': rgb0.mode, 'dtype': depth0.dtype.name, 'shape': list(depth0.shape)}))\n" % str(report))
    env = {**os.environ, "HF_HOME": str(cwd / "hf-home"), "HF_HUB_OFFLINE": "1"}
    env.pop("PYTHONPATH", None)  # the snippet needs datasets, Pillow and OpenEXR, not omnibench
    r = subprocess.run([sys.executable, "-c", _snippet(card) + tail], cwd=cwd, env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_shards_decode_rgb_as_images(dataset, tmp_path):
    files = sorted(str(p) for p in (dataset / "shards").glob("*.parquet"))
    ds = datasets.load_dataset("parquet", data_files=files, cache_dir=str(tmp_path / "cache"))["train"]
    assert isinstance(ds.features["rgb"].feature, datasets.Image)
    ours = {g.group_id: g for g in open_dataset(dataset)}
    rows = _by_id(ds)
    assert set(rows) == set(ours)
    import OpenEXR

    for gid, g in ours.items():
        row = rows[gid]
        assert len(row["rgb"]) == g.num_views
        for k, v in enumerate(g.views):
            np.testing.assert_array_equal(np.asarray(row["rgb"][k]), v.rgb)
            # the one-line depth decode the dataset card documents
            depth = OpenEXR.File(io.BytesIO(row["depth"][k])).channels()["Z"].pixels
            np.testing.assert_array_equal(depth.astype(np.float32), v.depth)
        np.testing.assert_array_equal(np.asarray(row["T_world_cam"]).reshape(-1, 4, 4), g.T_world_cam)


def test_dataset_card_maps_splits_to_shards(dataset, tmp_path):
    card = (dataset / "README.md").read_text()
    assert card.startswith("---\nconfigs:")
    assert "## Conventions" in card and "omnibench render --scenes demo:0,demo:1000" in card
    assert "## Licence of the source scenes" in card and "`demo`" in card
    assert re.search(r"\| train \| 2 \| 1 \|", card) and re.search(r"\| test \| 2 \| 1 \|", card)
    ds = datasets.load_dataset(str(dataset), cache_dir=str(tmp_path / "cache"))
    assert sorted(ds) == ["test", "train"]
    # 'all' is datasets' union of the splits, which is why no group may be labelled 'all'
    assert len(datasets.load_dataset(str(dataset), split="all", cache_dir=str(tmp_path / "cache"))) == 4
    assert {r["split"] for r in ds["test"]} == {"test"} and {r["split"] for r in ds["train"]} == {"train"}
    assert ds["test"][0]["rgb"][0].size == (32, 16)


def test_a_foreign_readme_is_never_overwritten(tmp_path, capsys):
    out = tmp_path / "ds"
    out.mkdir()
    (out / "README.md").write_text("my notes\n")
    assert cli(["render", "--scenes", "demo:0", "--groups-per-scene", "1", "--height", "16", "--out", str(out),
                "--quiet"]) == 0
    assert (out / "README.md").read_text() == "my notes\n"
    assert "was kept" in capsys.readouterr().err
    (out / "README.md").unlink()
    assert cli(["render", "--scenes", "demo:0", "--groups-per-scene", "1", "--height", "16", "--out", str(out),
                "--quiet"]) == 0  # everything reused; the card is written now, and replaced on the next run
    first = (out / "README.md").read_text()
    assert first.startswith("---\nconfigs:")
    assert cli(["render", "--scenes", "demo:0", "--groups-per-scene", "1", "--height", "16", "--out", str(out),
                "--quiet"]) == 0
    assert (out / "README.md").read_text().startswith("---\nconfigs:")


def test_a_mesh_render_loads_as_split_unsplit(mesh_dataset, tmp_path):
    card = (mesh_dataset / "README.md").read_text()
    assert '- split: "unsplit"' in card and re.search(r"\| unsplit \| 1 \| 1 \|", card)
    ds = datasets.load_dataset(str(mesh_dataset), cache_dir=str(tmp_path / "cache"))
    assert list(ds) == [UNSPLIT]
    rows = ds[UNSPLIT]
    assert len(rows) == 1 and rows[0]["split"] == UNSPLIT and rows[0]["dataset"] == "mesh"
    ours = open_dataset(mesh_dataset)
    assert ours.splits == [UNSPLIT]  # the name `omnibench eval --split` selects
    g = ours[0]
    assert rows[0]["rgb"][0].size == (32, 16)
    for k, v in enumerate(g.views):
        np.testing.assert_array_equal(np.asarray(rows[0]["rgb"][k]), v.rgb)


def test_the_card_snippet_runs_as_written(mesh_dataset, dataset, tmp_path):
    """From another working directory, with only the packages the card names; depth comes back as
    float16, the stored half values exactly."""
    for folder, first in ((mesh_dataset, ("room/0", UNSPLIT)), (dataset, ("demo_0000/0", "train"))):
        card = (folder / "README.md").read_text()
        snippet = _snippet(card)
        assert json.dumps(str(folder.resolve())) in snippet and "pip install datasets Pillow OpenEXR" in snippet
        assert "omnibench[hf]" in card and "float16" in card
        work = tmp_path / folder.name
        work.mkdir()
        got = _run_snippet(card, work, work / "depth0.npy")
        assert got == {"group_id": first[0], "split": first[1], "size": [32, 16], "mode": "RGB",
                       "dtype": "float16", "shape": [16, 32]}
        ours = open_dataset(folder).get(first[0]).views[0].depth
        np.testing.assert_array_equal(np.load(work / "depth0.npy").astype(np.float32), ours)


def test_a_one_split_float32_folder_loads_and_its_snippet_says_float32(tmp_path):
    out = tmp_path / "only-test"
    assert cli(["render", "--scenes", "demo:1000", "--groups-per-scene", "1", "--height", "16",
                "--depth-dtype", "float32", "--out", str(out), "--quiet"]) == 0
    ds = datasets.load_dataset(str(out), cache_dir=str(tmp_path / "cache"))
    assert list(ds) == ["test"] and ds["test"][0]["rgb"][0].size == (32, 16)
    card = (out / "README.md").read_text()
    assert "float16" not in _snippet(card)
    got = _run_snippet(card, tmp_path, tmp_path / "depth0.npy")
    assert (got["split"], got["dtype"], got["shape"]) == ("test", "float32", [16, 32])
    np.testing.assert_array_equal(np.load(tmp_path / "depth0.npy"), open_dataset(out)[0].views[0].depth)


@pytest.mark.parametrize("name", ["train", "test", "val", "minival", UNSPLIT, "v1.0", "all", "ALL", "All",
                                  "my split", "a-b", "", ".x", "x.", "train\n"])
def test_split_labels_are_exactly_those_datasets_accepts(name):
    """check_split_name against datasets itself: its split-name pattern, and 'all' reserved."""
    try:
        datasets.NamedSplit(name)
        theirs = name.lower() != "all" and "\n" not in name  # NamedSplit's '$' lets a trailing newline by
    except ValueError:
        theirs = False
    try:
        check_split_name(name, "test")
        ours = True
    except InputError:
        ours = False
    assert ours == theirs


def test_a_resumed_render_refuses_shards_of_another_split(mesh_dataset, tmp_path, capsys):
    """A folder whose manifest says the mesh groups are 'all' is neither reused nor deleted."""
    import shutil

    out = tmp_path / "old"
    shutil.copytree(mesh_dataset, out)
    m = json.loads((out / "manifest.json").read_text())
    for rec in m["shards"].values():
        rec["split"] = "all"
    (out / "manifest.json").write_text(json.dumps(m))
    before = {p.name: p.read_bytes() for p in (out / "shards").iterdir()}
    config = load_manifest(out)["config"]
    capsys.readouterr()
    assert cli(["render", "--scenes", config["scenes"], "--groups-per-scene", "1", "--height", "16",
                "--out", str(out), "--quiet"]) != 0
    err = capsys.readouterr().err
    assert "split 'all'" in err and "split 'unsplit'" in err and "Traceback" not in err
    assert {p.name: p.read_bytes() for p in (out / "shards").iterdir()} == before


def _hm3d_and_s2d3ds_trees(room, root):
    """The room in the HM3D layout (a train and a val scene, Y-up GLB) and the 2D-3D-S layout
    (area_1, Z-up OBJ)."""
    import trimesh

    mesh = trimesh.load(room, process=False)
    area = root / "s2d3ds" / "area_1" / "3d"
    area.mkdir(parents=True)
    mesh.export(area / "rgb.obj")
    y_up = mesh.copy()
    y_up.vertices = mesh.vertices[:, [0, 2, 1]] * [1.0, 1.0, -1.0]  # Z-up (x, y, z) -> Y-up (x, z, -y)
    for split, name in (("train", "00000-kfPV7w3FaU5"), ("val", "00800-TEEsavR23oF")):
        d = root / "hm3d" / split / name
        d.mkdir(parents=True)
        y_up.export(d / f"{name.split('-')[1]}.glb")
    return root / "hm3d", root / "s2d3ds"


@pytest.mark.parametrize("source, splits", [("hm3d", ["train", "val"]), ("s2d3ds", ["test"])])
def test_hm3d_and_s2d3ds_renders_load_with_their_splits(room, tmp_path, monkeypatch, source, splits):
    monkeypatch.setenv("OMNIBENCH_SCENE_LISTS", str(tmp_path / "no-lists"))  # no scene lists of the user
    hm3d, s2d3ds = _hm3d_and_s2d3ds_trees(room, tmp_path / "trees")
    out = tmp_path / source
    spec = f"hm3d:{hm3d}" if source == "hm3d" else f"s2d3ds:{s2d3ds}"
    assert cli(["render", "--scenes", spec, "--groups-per-scene", "1", "--height", "16", "--out", str(out),
                "--quiet"]) == 0
    ds = datasets.load_dataset(str(out), cache_dir=str(tmp_path / "cache"))
    assert sorted(ds) == splits == open_dataset(out).splits
    for split in splits:
        assert [r["split"] for r in ds[split]] == [split] and ds[split][0]["rgb"][0].size == (32, 16)
