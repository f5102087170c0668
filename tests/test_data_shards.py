"""Shard schema, writer and reader on synthetic groups, read back with plain pyarrow/pandas/DuckDB."""

import json
import os
import subprocess
import sys

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from omnibench.data import codecs
from omnibench.data.manifest import FORMAT_NAME, save_manifest
from omnibench.generate.plan import shard_name
from omnibench.data.reader import open_dataset
from omnibench.data.schema import SCHEMA, group_to_row, rows_to_table
from omnibench.generate.shard_builder import group_seed
from omnibench.data.writer import (ROW_GROUP_MAX_BYTES, ShardWriter, atomic_write_bytes, clear_stale_temps,
                                   is_temp_name, sha256_bytes, table_to_parquet_bytes, temp_path_for, write_temp)
from omnibench.geometry.poses import camera_rotation, se3
from omnibench.records import Group, View

H, W, S = 8, 16, 3


def make_group(scene: str, i: int, same_pixels: bool = False) -> Group:
    rng = np.random.default_rng(0 if same_pixels else 1000 + i)
    views = []
    for k in range(S):
        T = se3(camera_rotation(0.3 * k + 0.1 * i, 0.05 * k), [i, 0.1 * k, 1.5])
        views.append(View(rgb=rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
                          depth=rng.uniform(0.5, 20, (H, W)).astype(np.float32), valid=None,
                          fov_deg=160.0 + 40 * k, T_world_cam=T))
    return Group(group_id=f"{scene}/{i}", dataset="demo", scene_id=scene, split="train" if i % 2 else "test",
                 views=views, rig={"name": "synthetic", "params": {"k": i}}, seed=100 + i, renderer="synthetic")


def write_dataset(root, shards: dict[str, list[Group]], depth_dtype="float32"):
    (root / "shards").mkdir(parents=True)
    rec = {}
    for name, groups in shards.items():
        data = table_to_parquet_bytes(rows_to_table([group_to_row(g, depth_dtype) for g in groups]), "cfg", name)
        atomic_write_bytes(root / "shards" / name, data)
        rec[name] = {"rows": len(groups), "bytes": len(data), "sha256": sha256_bytes(data),
                     "split": "train", "scene_id": groups[0].scene_id, "first_group": 0}
    save_manifest(root, {"format": FORMAT_NAME, "shards": rec, "config_sha256": "cfg"})
    return root


@pytest.fixture()
def dataset(tmp_path):
    return write_dataset(tmp_path / "ds", {"a-00000.parquet": [make_group("a", i) for i in range(3)],
                                           "b-00000.parquet": [make_group("b", i) for i in range(2)]})


def test_schema_is_design_section_4(dataset):
    t = pq.read_table(dataset / "shards" / "a-00000.parquet")
    assert t.schema.names == ["group_id", "dataset", "scene_id", "split", "num_views", "height", "width",
                              "fov_deg", "T_world_cam", "rgb", "depth", "rig", "seed", "renderer"]
    # an rgb cell is datasets' Image storage {bytes: PNG, path: null}; depth cells are EXR bytes
    assert t.schema.field("rgb").type == pa.list_(pa.struct([("bytes", pa.binary()), ("path", pa.string())]))
    assert b"huggingface" in t.schema.metadata
    assert t.schema.field("depth").type == pa.list_(pa.large_binary())
    assert t.schema.field("T_world_cam").type == pa.list_(pa.float64())
    row = t.slice(1, 1).to_pylist()[0]
    g = make_group("a", 1)
    assert row["group_id"] == "a/1" and row["num_views"] == S and row["height"] == H and row["width"] == W
    # poses are 16*S float64, row-major
    np.testing.assert_array_equal(np.asarray(row["T_world_cam"]).reshape(S, 4, 4), g.T_world_cam)
    assert row["fov_deg"] == [160.0, 200.0, 240.0]
    assert json.loads(row["rig"]) == {"name": "synthetic", "params": {"k": 1}}


def test_blob_columns_have_no_dictionary_even_for_identical_blobs(tmp_path):
    groups = [make_group("same", i, same_pixels=True) for i in range(6)]
    data = table_to_parquet_bytes(rows_to_table([group_to_row(g) for g in groups]), "cfg", "x.parquet")
    md = pq.ParquetFile(pa.BufferReader(data)).metadata
    for rg in range(md.num_row_groups):
        for c in range(md.num_columns):
            col = md.row_group(rg).column(c)
            if col.path_in_schema.split(".")[0] in ("rgb", "depth"):
                assert not any("DICTIONARY" in e for e in col.encodings), col.encodings
    # identical cells are stored once per row, not collapsed: size grows linearly with rows
    one = table_to_parquet_bytes(rows_to_table([group_to_row(groups[0])]), "cfg", "x.parquet")
    cell = len(codecs.encode_exr(groups[0].views[0].depth, "half"))
    assert len(data) - len(one) >= 5 * S * cell


def test_row_groups_stay_below_their_byte_target():
    rows = [group_to_row(make_group("r", i), "float32") for i in range(7)]
    cells = sum(len(c["bytes"]) for c in rows[0]["rgb"]) + sum(len(c) for c in rows[0]["depth"])
    w = ShardWriter("cfg", "r-00000.parquet", row_group_bytes=int(2.5 * cells))
    for row in rows:
        w.add_row(row)
    md = pq.ParquetFile(pa.BufferReader(w.finish())).metadata
    assert [md.row_group(i).num_rows for i in range(md.num_row_groups)] == [3, 3, 1]
    assert ShardWriter("c", "n", row_group_bytes=10 ** 12).row_group_bytes == ROW_GROUP_MAX_BYTES


def test_pandas_and_duckdb_read_shards(dataset):
    import duckdb
    import pandas as pd

    df = pd.read_parquet(dataset / "shards")
    assert len(df) == 5 and set(df["scene_id"]) == {"a", "b"}
    cell = df.set_index("group_id").loc["b/1", "depth"][2]
    np.testing.assert_array_equal(codecs.decode_exr(cell), make_group("b", 1).views[2].depth)
    rows = duckdb.sql(f"SELECT group_id, len(rgb) AS n, rgb[1].bytes AS png FROM "
                      f"read_parquet('{dataset}/shards/*.parquet') ORDER BY group_id").fetchall()
    assert [r[0] for r in rows] == ["a/0", "a/1", "a/2", "b/0", "b/1"] and all(r[1] == S for r in rows)
    np.testing.assert_array_equal(codecs.decode_png(rows[3][2]), make_group("b", 0).views[0].rgb)


def test_reader_random_access_across_shards(dataset):
    r = open_dataset(dataset)
    assert len(r) == 5 and r.group_ids == ["a/0", "a/1", "a/2", "b/0", "b/1"]
    for idx in (4, 0, 3, 1):  # out of order, across shards
        got, want = r[idx], make_group(*r.group_ids[idx].split("/")[:1], int(r.group_ids[idx].split("/")[1]))
        assert got.group_id == want.group_id and got.split == want.split and got.seed == want.seed
        for gv, wv in zip(got.views, want.views):
            np.testing.assert_array_equal(gv.rgb, wv.rgb)
            np.testing.assert_array_equal(gv.depth, wv.depth)
            np.testing.assert_array_equal(gv.T_world_cam, wv.T_world_cam)
            assert gv.valid.dtype == bool and gv.valid.all()
    assert [g.group_id for g in r.iter_groups(split="test")] == ["a/0", "a/2", "b/0"]
    assert r.splits == ["test", "train"]
    assert open_dataset(dataset, split="train").group_ids == ["a/1", "b/1"]
    assert r.get("b/1").group_id == "b/1"


def test_temp_files_never_look_like_shards(tmp_path):
    final = tmp_path / "scene-00000.parquet"
    tmp = temp_path_for(final)
    assert not tmp.name.endswith(".parquet") and is_temp_name(tmp.name) and tmp.parent == tmp_path
    written = write_temp(final, b"abc")
    assert written.read_bytes() == b"abc" and not final.exists()
    (tmp_path / "keep.parquet").write_bytes(b"x")
    assert clear_stale_temps(tmp_path) == [written.name]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.parquet"]


def test_group_seed_is_stable_across_processes_and_distinct():
    code = ("from omnibench.generate.shard_builder import group_seed;"
            "print(group_seed(7, 'demo_0003', 5), group_seed(0, 'hm3d/00800-TEEsavR23oF', 0))")
    outs = set()
    for hashseed in ("1", "2"):  # Python's hash() differs between these; ours must not
        env = dict(os.environ, PYTHONHASHSEED=hashseed)
        outs.add(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                check=True).stdout.strip())
    assert outs == {f"{group_seed(7, 'demo_0003', 5)} {group_seed(0, 'hm3d/00800-TEEsavR23oF', 0)}"}
    seeds = {group_seed(s, sc, i) for s in (0, 1) for sc in ("a", "b") for i in range(50)}
    assert len(seeds) == 200 and all(0 <= x < 2 ** 63 for x in seeds)


def test_shard_names_are_deterministic_and_safe():
    assert shard_name("demo_0003", 2) == "demo_0003-00002.parquet"
    a, b = shard_name("hm3d/val/00800 x", 0), shard_name("hm3d/val/00800_x", 0)
    assert "/" not in a and " " not in a and a != b and a == shard_name("hm3d/val/00800 x", 0)


def test_reader_handles_many_row_groups(tmp_path):
    groups = [make_group("m", i) for i in range(5)]
    rows = [group_to_row(g) for g in groups]
    w = ShardWriter("cfg", "m-00000.parquet", row_group_bytes=1)  # one row group per row
    for row in rows:
        w.add_row(row)
    data = w.finish()
    root = tmp_path / "rg"
    (root / "shards").mkdir(parents=True)
    atomic_write_bytes(root / "shards" / "m-00000.parquet", data)
    save_manifest(root, {"format": FORMAT_NAME, "shards": {"m-00000.parquet": {
        "rows": 5, "bytes": len(data), "sha256": sha256_bytes(data), "split": "train"}}})
    assert pq.ParquetFile(root / "shards" / "m-00000.parquet").metadata.num_row_groups == 5
    r = open_dataset(root)
    for i in (3, 0, 4, 1, 2):
        np.testing.assert_array_equal(r[i].views[1].rgb, groups[i].views[1].rgb)
        np.testing.assert_array_equal(r[i].T_world_cam, groups[i].T_world_cam)
