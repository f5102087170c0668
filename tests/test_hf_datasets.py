"""A render loads through Hugging Face ``datasets``: shard files with ``load_dataset("parquet", ...)``
decode ``rgb`` as images (the ``huggingface`` schema metadata), the folder's dataset card maps each
split to its shards, and the decoded pixels equal omnibench's own reader's."""

import io
import os
import re

import numpy as np
import pytest

from omnibench.cli import main as cli
from omnibench.data import open_dataset

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # local files only: nothing is fetched
datasets = pytest.importorskip("datasets")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("hf") / "mixed"
    # demo_0000 is a train scene, demo_1000 a test scene
    assert cli(["render", "--scenes", "demo:0,demo:1000", "--groups-per-scene", "2", "--height", "16",
                "--seed", "1", "--out", str(out), "--quiet"]) == 0
    return out


def _by_id(ds):
    return {row["group_id"]: row for row in ds}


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
