"""``omnibench inspect`` (summary, contact sheet, dump) and ``omnibench verify`` on a real tiny render."""

import json
import shutil

import numpy as np
import OpenEXR
import pandas as pd
import pytest
from PIL import Image

from omnibench.cli import main as cli
from omnibench.data import codecs, open_dataset
from omnibench.data.inspect import summarize_dataset
from omnibench.data.manifest import load_manifest
from omnibench.data.verify import verify_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("iv") / "d"
    assert cli(["render", "--scenes", "demo:2,demo:3", "--groups-per-scene", "2", "--height", "32", "--seed", "9",
                "--groups-per-shard", "1", "--out", str(out), "--no-progress"]) == 0
    return out


def test_summary_matches_an_independent_pandas_count(dataset):
    s = summarize_dataset(dataset, sample=0)
    df = pd.read_parquet(dataset / "shards")
    fovs = np.concatenate(df["fov_deg"].to_numpy())
    assert s["scenes"] == df["scene_id"].nunique() == 2
    assert s["groups"] == len(df) == 4 and s["views"] == int(df["num_views"].sum()) == 16
    assert sum(c for _, c in s["fov_histogram"]) == len(fovs)
    assert s["fov_min"] == pytest.approx(fovs.min()) and s["fov_max"] == pytest.approx(fovs.max())
    depths = np.concatenate([codecs.decode_exr(c).ravel() for cells in df["depth"] for c in cells])
    assert s["depth_min"] == pytest.approx(depths[depths > 0].min())
    assert s["depth_max"] == pytest.approx(depths.max())
    files = sum(p.stat().st_size for p in (dataset / "shards").iterdir())
    assert s["bytes_per_group"] == pytest.approx(files / 4)
    assert 0 < s["rgb_bytes_per_group"] + s["depth_bytes_per_group"] < s["bytes_per_group"]


def test_inspect_cli_sheet_and_dump(dataset, tmp_path, capsys):
    from omnibench.geometry.erp import fov_mask

    sheet = tmp_path / "sheet.png"
    dump = tmp_path / "dump"
    assert cli(["inspect", "--data", str(dataset), "--sheet", str(sheet), "--groups", "2", "--dump", str(dump),
                "--group", "demo_0003/1"]) == 0
    text = capsys.readouterr().out
    assert "2 scenes, 4 groups, 16 views" in text and "histogram" in text and "KB/group" in text
    img = np.asarray(Image.open(sheet))
    # a colour bar, then 2 groups x 4 views rows of 160 px (+ 4 px separators); 3 tiles of 320 px per row
    from omnibench.data.inspect import shared_depth_scale
    from omnibench.viz import colour_bar

    lo, hi = shared_depth_scale([open_dataset(dataset)[i] for i in (0, 3)])
    bar = colour_bar(3 * 320, lo, hi, log=True, label="range (m, log)")
    assert img.shape == (bar.shape[0] + 2 * 4 * 160 + 4, 3 * 320, 3)
    np.testing.assert_array_equal(img[:bar.shape[0]], bar)
    g = open_dataset(dataset).get("demo_0003/1")
    folder = dump / "demo_0003_1"
    meta = json.loads((folder / "group.json").read_text())
    assert meta["group_id"] == "demo_0003/1" and meta["fov_deg"] == g.fov_deg
    np.testing.assert_array_equal(np.asarray(meta["T_world_cam"]), g.T_world_cam)
    for k, v in enumerate(g.views):
        exr = OpenEXR.File(str(folder / f"view{k}_depth.exr"), separate_channels=True).channels()["Z"].pixels
        np.testing.assert_array_equal(exr.astype(np.float32), v.depth)
        np.testing.assert_array_equal(np.asarray(Image.open(folder / f"view{k}_rgb.png").convert("RGB")), v.rgb)
        mask_png = Image.open(folder / f"view{k}_fov_mask.png")
        assert mask_png.mode == "L"  # single channel
        mask = np.asarray(mask_png) > 127
        np.testing.assert_array_equal(mask, fov_mask(32, v.fov_deg))
        valid = np.asarray(Image.open(folder / f"view{k}_valid_mask.png"))
        assert valid.ndim == 2 and set(np.unique(valid)) <= {0, 255}
        np.testing.assert_array_equal(valid == 255, v.valid)
    assert meta["depth_vis"]["scale"] == "log" and meta["depth_vis"]["range_m"][0] > 0
    assert (dump / "contact_sheet.png").exists()


def test_verify_ok_then_names_corrupt_and_missing_shards(dataset, tmp_path, capsys):
    assert cli(["verify", "--data", str(dataset)]) == 0
    assert "OK" in capsys.readouterr().out
    r = verify_dataset(dataset)
    assert r.ok and r.shards_checked == 4 and r.groups_checked == 4 and r.cells_checked == 32

    ds = tmp_path / "ds"
    shutil.copytree(dataset, ds)
    names = sorted(load_manifest(ds)["shards"])
    flipped = ds / "shards" / names[0]
    data = bytearray(flipped.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte inside a cell: same size, different hash
    flipped.write_bytes(bytes(data))
    (ds / "shards" / names[2]).unlink()
    (ds / "shards" / ".x.parquet.omnibench-1-0123abcd.tmp").write_bytes(b"partial")
    assert cli(["verify", "--data", str(ds)]) == 1
    captured = capsys.readouterr()
    assert f"CORRUPT {names[0]}: " in captured.out and "sha256" in captured.out
    assert f"MISSING {names[2]}" in captured.out and f"CORRUPT {names[2]}" not in captured.out
    assert "FAILED: 1 corrupt, 1 missing shard(s)" in captured.out
    assert cli(["verify", "--data", str(ds), "--json", "--no-progress"]) == 1
    report = json.loads(capsys.readouterr().out)
    assert not report["ok"] and report["missing"] == [names[2]] and [c["shard"] for c in report["corrupt"]] == [names[0]]
    assert names[1] not in captured.out and names[3] not in captured.out
    assert "stale temp file" in captured.err
    # render repairs exactly what verify found
    assert cli(["render", "--scenes", "demo:2,demo:3", "--groups-per-scene", "2", "--height", "32", "--seed", "9",
                "--groups-per-shard", "1", "--out", str(ds), "--no-progress"]) == 0
    assert cli(["verify", "--data", str(ds)]) == 0
    assert load_manifest(ds)["shards"] == load_manifest(dataset)["shards"]


def test_verify_refuses_a_folder_without_manifest(tmp_path, capsys):
    assert cli(["verify", "--data", str(tmp_path)]) == 2
    assert "not an omnibench dataset" in capsys.readouterr().err
