"""Every tool that reads or describes a dataset knows native views (``render --native``): ``inspect``
(summary, ``--dump``), ``verify`` (native cells decoded and checked, damage named by group and view),
the dataset card and Hugging Face ``datasets``, ``render --dry-run``, ``convert --camera-out`` and
``open_dataset``. Native data is cross-checked against the shard cells decoded independently
(pyarrow + OpenCV), never against the code under test."""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from omnibench.cli import main as cli
from omnibench.data import open_dataset
from omnibench.data.inspect import dump_groups, summarize_dataset
from omnibench.data.manifest import load_manifest
from omnibench.data.verify import verify_dataset
from omnibench.generate import dryrun
from omnibench.generate.dryrun import dry_run
from omnibench.generate.job import RenderJob
from omnibench.generate.plan import plan_render
from omnibench.geometry.kalibr import camera_from_camchain, load_camchain

#: Two back-to-back Double Sphere cameras 2 cm apart; rendered at --native-scale 0.125 -> 32 x 24.
CAMCHAIN = """cam0:
  camera_model: ds
  intrinsics: [-0.2, 0.59, 70.0, 70.0, 128.0, 96.0]
  distortion_model: none
  distortion_coeffs: []
  resolution: [256, 192]
cam1:
  T_cn_cnm1:
  - [-1.0, 0.0, 0.0, 0.0]
  - [0.0, 1.0, 0.0, 0.0]
  - [0.0, 0.0, -1.0, -0.02]
  - [0.0, 0.0, 0.0, 1.0]
  camera_model: ds
  intrinsics: [-0.2, 0.59, 70.0, 70.0, 128.0, 96.0]
  distortion_model: none
  distortion_coeffs: []
  resolution: [256, 192]
"""


def _render(out: Path, *extra: str) -> Path:
    assert cli(["render", "--scenes", "demo:0", "--height", "16", "--out", str(out), "--quiet", *extra]) == 0
    return out


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """``fov``: random rig, FOV-only cameras as 24 x 24 fisheyes, 2 groups of 4 views; ``kalibr``: the
    camchain above at scale 0.125, 1 group of 2 views; ``plain``: no native views."""
    d = tmp_path_factory.mktemp("native")
    (d / "camchain.yaml").write_text(CAMCHAIN)
    return {"fov": _render(d / "fov", "--rig", "random", "--native", "--native-size", "24",
                           "--groups-per-scene", "2"),
            "kalibr": _render(d / "kalibr", "--rig", str(d / "camchain.yaml"), "--native", "--native-scale",
                              "0.125", "--groups-per-scene", "1"),
            "plain": _render(d / "plain", "--groups-per-scene", "1"),
            "camchain": d / "camchain.yaml"}


def _shard(ds: Path) -> Path:
    (name,) = sorted(load_manifest(ds)["shards"])
    return ds / "shards" / name


def _rows(ds: Path) -> list[dict]:
    return pq.read_table(_shard(ds)).to_pylist()


def _png(cell) -> np.ndarray:
    """A PNG cell decoded by OpenCV, as RGB."""
    return cv2.cvtColor(cv2.imdecode(np.frombuffer(cell["bytes"], np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


# -- inspect ---------------------------------------------------------------------------------------

def test_summary_counts_the_native_cameras_from_the_cells(data, capsys):
    for key, label in (("fov", "pinhole-equidistant"), ("kalibr", "ds")):
        counts: dict = {}
        for row in _rows(data[key]):
            for cell in row["native_camera"]:
                res = tuple(json.loads(cell)["resolution"])
                counts[res] = counts.get(res, 0) + 1
        native = summarize_dataset(data[key])["native"]
        assert native["cameras"] == [{"model": label, "resolution": list(r), "views": c}
                                     for r, c in sorted(counts.items())]
        assert native["views"] == sum(counts.values()) and 0 < native["valid_fraction"] <= 1
    assert summarize_dataset(data["kalibr"])["native"]["cameras"] == [{"model": "ds", "resolution": [32, 24],
                                                                        "views": 2}]
    assert summarize_dataset(data["plain"])["native"] is None
    assert cli(["inspect", "--data", str(data["kalibr"])]) == 0
    assert "native views: 2: ds 32x24 (2 views)" in capsys.readouterr().out
    assert cli(["inspect", "--data", str(data["plain"])]) == 0
    assert "native views" not in capsys.readouterr().out


def test_dump_writes_each_views_native_files(data, tmp_path):
    (folder,) = dump_groups(open_dataset(data["kalibr"]), tmp_path / "dump")
    row = _rows(data["kalibr"])[0]
    for k in range(2):
        rgb = cv2.cvtColor(cv2.imread(str(folder / f"view{k}_native_rgb.png")), cv2.COLOR_BGR2RGB)
        np.testing.assert_array_equal(rgb, _png(row["native_rgb"][k]))
        assert (folder / f"view{k}_native_depth.exr").read_bytes() == row["native_depth"][k]
        assert json.loads((folder / f"view{k}_native_camera.json").read_text()) == \
            json.loads(row["native_camera"][k])
        vis = cv2.imread(str(folder / f"view{k}_native_depth_vis.png"))
        mask = cv2.imread(str(folder / f"view{k}_native_valid_mask.png"), cv2.IMREAD_UNCHANGED)
        assert vis.shape == (24, 32, 3) and mask.shape == (24, 32) and set(np.unique(mask)) <= {0, 255}
    assert "native" in json.loads((folder / "group.json").read_text())
    (plain,) = dump_groups(open_dataset(data["plain"]), tmp_path / "plain")
    assert not list(plain.glob("*native*")) and "native" not in json.loads((plain / "group.json").read_text())


# -- verify ----------------------------------------------------------------------------------------

def test_verify_decodes_the_native_cells(data):
    r = verify_dataset(data["fov"])
    assert r.ok and r.groups_checked == 2 and r.cells_checked == 2 * 4 * (2 + 3)
    assert verify_dataset(data["plain"]).cells_checked == 4 * 2


def _damaged_copy(src: Path, dst: Path, edit) -> Path:
    """A copy of the dataset ``src`` whose one shard has ``edit(rows)`` applied (footer metadata kept)."""
    shutil.copytree(src, dst)
    path = _shard(dst)
    table = pq.read_table(path)
    rows = table.to_pylist()
    schema = edit(rows) or table.schema
    pq.write_table(pa.Table.from_pylist(rows, schema=schema), path)
    return dst


def _exr(depth: np.ndarray) -> bytes:
    from omnibench.data.codecs import encode_exr

    return encode_exr(depth.astype(np.float32), "float32")


def _set(column, k, value):
    def edit(rows):
        rows[0][column][k] = value
    return edit


@pytest.mark.parametrize("name,edit,needle", [
    ("png", _set("native_rgb", 1, {"bytes": b"\x89PNG broken", "path": None}), "view 1: native"),
    ("json", _set("native_camera", 0, "{not json"), "view 0: native_camera is not a JSON object"),
    ("model", _set("native_camera", 1, json.dumps({"camera_model": "ds", "resolution": [32, 24]})),
     "view 1 native_camera: camera has no 'intrinsics'"),
    ("size", _set("native_camera", 0, json.dumps({
        "camera_model": "ds", "intrinsics": [-0.2, 0.59, 8.75, 8.75, 16.0, 12.0], "distortion_model": "none",
        "distortion_coeffs": [], "resolution": [30, 24]})), "native view 0: PNG is (24, 32, 3), expected (24, 30, 3)"),
    ("negative", _set("native_depth", 1, _exr(np.full((24, 32), -1.0))), "native view 1: depth has negative"),
    ("count", lambda rows: rows[0]["native_camera"].pop() and None, "native columns"),
])
def test_verify_names_the_group_and_view_of_a_damaged_native_cell(data, tmp_path, capsys, name, edit, needle):
    ds = _damaged_copy(data["kalibr"], tmp_path / name, edit)
    assert cli(["verify", "--data", str(ds)]) == 1
    out = capsys.readouterr().out
    corrupt = [line for line in out.splitlines() if line.startswith("CORRUPT ")]
    assert len(corrupt) == 1 and "demo_0000/0" in corrupt[0] and needle in corrupt[0], out


def test_verify_checks_the_native_columns_against_the_manifest(data, tmp_path, capsys):
    from omnibench.data.schema import NATIVE_COLUMNS, schema_for

    def drop(rows):
        for r in rows:
            for c in NATIVE_COLUMNS:
                del r[c]
        return schema_for().with_metadata(pq.read_schema(_shard(data["kalibr"])).metadata)

    ds = _damaged_copy(data["kalibr"], tmp_path / "dropped", drop)
    assert cli(["verify", "--data", str(ds)]) == 1
    assert "no native columns, but the manifest's config records native views" in capsys.readouterr().out


# -- card and Hugging Face -------------------------------------------------------------------------

def test_card_describes_the_native_columns(data):
    card = (data["kalibr"] / "README.md").read_text()
    for word in ("native_rgb[k]", "native_depth[k]", "native_camera[k]", "camera_from_camchain",
                 "--native --native-size 512 --native-scale 0.125"):
        assert word in card, word
    plain = (data["plain"] / "README.md").read_text()
    assert "native_rgb" not in plain and "--native" not in plain and "native view" not in plain


datasets_or_skip = pytest.importorskip  # datasets is an optional dependency ('omnibench[hf]')


def test_hf_decodes_native_rgb_as_images(data):
    datasets = datasets_or_skip("datasets")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    files = [str(_shard(data["fov"]))]
    ds = datasets.load_dataset("parquet", data_files=files, split="train")
    rows = _rows(data["fov"])
    for hf, raw in zip(ds, rows):
        assert hf["native_camera"] == raw["native_camera"] and hf["native_depth"] == raw["native_depth"]
        for img, cell in zip(hf["native_rgb"], raw["native_rgb"]):
            assert img.__class__.__module__.startswith("PIL") and img.mode == "RGB" and img.size == (24, 24)
            np.testing.assert_array_equal(np.asarray(img), _png(cell))


def test_the_cards_snippet_loads_a_native_view(data, tmp_path):
    import subprocess
    import sys

    datasets_or_skip("datasets")
    card = (data["kalibr"] / "README.md").read_text()
    snippet = re.search(r"```python\n(.*?)```", card.split("## Loading", 1)[1], re.S).group(1)
    tail = ("\nprint(json.dumps({'size': list(native0.size), 'res': cam0['resolution'], "
            "'depth': list(ndepth0.shape)}))\n")
    env = {**os.environ, "HF_HOME": str(tmp_path / "hf-home"), "HF_HUB_OFFLINE": "1"}
    env.pop("PYTHONPATH", None)
    r = subprocess.run([sys.executable, "-c", snippet + tail], cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got == {"size": [32, 24], "res": [32, 24], "depth": [24, 32]}


# -- render --dry-run ------------------------------------------------------------------------------

def _estimate(tmp_path, **options):
    job = RenderJob.from_options(out=str(tmp_path / "never"), scenes="demo:0", groups_per_scene=2, height=32,
                                 **options)
    return dry_run(plan_render(job))


def test_dry_run_costs_native_views(data, tmp_path, capsys):
    base = _estimate(tmp_path, rig="random")
    fov = _estimate(tmp_path, rig="random", native=True, native_size=48)
    kalibr = _estimate(tmp_path, rig=str(data["camchain"]), native=True, native_scale=0.125)
    assert not base.native and base.native_sizes == [] and base.native_bytes_per_group == 0
    assert fov.native and fov.native_sizes == [[48, 48]] * 4
    assert kalibr.native_sizes == [[32, 24]] * 2
    assert fov.bytes_per_group == pytest.approx(base.bytes_per_group + fov.native_bytes_per_group)
    # a native pixel costs CPU like an ERP pixel: 2 groups x 4 views x 48^2 more pixels
    assert fov.cpu_seconds - base.cpu_seconds == pytest.approx(2 * 4 * 48 * 48 / 1e6 * dryrun._CPU_S_PER_MEGAPIXEL)
    out = tmp_path / "plan"
    assert cli(["render", "--scenes", "demo:0", "--rig", "random", "--native", "--native-size", "48",
                "--groups-per-scene", "2", "--height", "32", "--out", str(out), "--dry-run", "--json"]) == 0
    plan = json.loads(capsys.readouterr().out)
    assert plan["estimate"]["native"] is True and plan["config"]["native"]["size"] == 48
    assert cli(["render", "--scenes", "demo:0", "--rig", "random", "--native", "--native-size", "48",
                "--groups-per-scene", "2", "--height", "32", "--out", str(out), "--quiet"]) == 0
    written = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    assert abs(fov.bytes - written) / written <= 0.25, (fov.bytes, written)


# -- convert --camera-out --------------------------------------------------------------------------

def test_convert_camera_out_matches_the_datasets_native_camera(data, tmp_path, capsys):
    """A photo at 1/8 of the calibrated size gets the same camera JSON, byte for byte, as the dataset
    rendered from that camchain at --native-scale 0.125 holds: both are the model rescaled to 32 x 24."""
    photo = tmp_path / "cam1.png"
    cv2.imwrite(str(photo), np.full((24, 32, 3), 128, np.uint8))
    out = tmp_path / "cam.json"
    assert cli(["convert", "--calib", str(data["camchain"]), "--image", str(photo), "--cam", "cam1",
                "--height", "16", "--out", str(tmp_path / "erp.png"), "--camera-out", str(out), "--quiet"]) == 0
    row = _rows(data["kalibr"])[0]
    assert out.read_text() == row["native_camera"][1] + "\n"
    model = camera_from_camchain(json.loads(out.read_text()))
    expected = load_camchain(data["camchain"])["cam1"].model.resized(32, 24)
    assert (model.width, model.height) == (32, 24)
    assert model.params == pytest.approx(expected.params)


def test_convert_camera_out_for_several_photos_and_refusals(data, tmp_path, capsys):
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    for p in (a, b):
        cv2.imwrite(str(p), np.full((192, 256, 3), 90, np.uint8))
    calib = str(data["camchain"])
    base = ["convert", "--calib", calib, "--image", str(a), "--image", str(b), "--height", "16",
            "--out", str(tmp_path / "erp"), "--quiet"]
    assert cli(base + ["--camera-out", str(tmp_path / "cams")]) == 0
    for cam in ("cam0", "cam1"):
        entry = json.loads((tmp_path / "cams" / f"{cam}_camera.json").read_text())
        assert entry["camera_model"] == "ds" and entry["resolution"] == [256, 192]
    before = {p: p.read_bytes() for p in (a, data["camchain"])}
    one = ["convert", "--calib", calib, "--image", str(a), "--height", "16", "--out", str(tmp_path / "o.png")]
    for target, needle in ((calib, "is the input --calib"), (str(a), "is the input --image"),
                           (str(tmp_path / "cam.txt"), ".json")):
        capsys.readouterr()
        assert cli(one + ["--camera-out", target]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "--camera-out" in err and needle in err, err
    assert {p: p.read_bytes() for p in before} == before
    assert not (tmp_path / "o.png").exists()


# -- open_dataset ----------------------------------------------------------------------------------

def test_open_dataset_groups_carry_the_native_views(data):
    rows = _rows(data["fov"])
    groups = list(open_dataset(data["fov"]))
    assert len(groups) == len(rows) == 2
    for g, row in zip(groups, rows):
        for k, v in enumerate(g.views):
            n = v.native
            assert n is not None and (n.camera.width, n.camera.height) == (24, 24)
            np.testing.assert_array_equal(n.rgb, _png(row["native_rgb"][k]))
            assert n.depth.shape == (24, 24) and n.depth.dtype == np.float32
            assert 0 < n.valid.mean() < 1   # the fisheye's image circle leaves the corners invalid
    assert all(v.native is None for g in open_dataset(data["plain"]) for v in g.views)


# -- OmniDataset -----------------------------------------------------------------------------------

def _exr_cell(cell: bytes) -> np.ndarray:
    import io

    import OpenEXR

    return np.asarray(OpenEXR.File(io.BytesIO(cell)).channels()["Z"].pixels, dtype=np.float32)


def test_omnidataset_native_items_hold_each_cameras_own_view(data):
    import torch

    from omnibench.data import OmniDataset

    rows = _rows(data["kalibr"])
    ds = OmniDataset(data["kalibr"], native=True, resize=8)
    item = ds[0]
    assert item["images"].shape == (2, 3, 8, 16)       # resize applies to the ERP views only
    for k in range(2):
        rgb = _png(rows[0]["native_rgb"][k])
        depth = _exr_cell(rows[0]["native_depth"][k])
        assert item["native_images"][k].shape == (3, 24, 32) and item["native_images"][k].dtype == torch.float32
        np.testing.assert_array_equal(item["native_images"][k].numpy(), rgb.transpose(2, 0, 1) / np.float32(255))
        np.testing.assert_array_equal(item["native_depth"][k].numpy(), depth)
        np.testing.assert_array_equal(item["native_valid"][k].numpy(), depth > 0)
        entry = json.loads(item["native_camera"][k])
        assert entry == json.loads(rows[0]["native_camera"][k]) and entry["resolution"] == [32, 24]
    assert "native_images" not in OmniDataset(data["kalibr"])[0]


def test_omnidataset_native_uint8_batches_equal_the_float_items_on_device(data):
    import torch

    from omnibench.data import OmniDataset, collate_groups, to_device

    float_items = [OmniDataset(data["fov"], native=True)[i] for i in range(2)]
    loader = torch.utils.data.DataLoader(OmniDataset(data["fov"], native=True, image_dtype="uint8"),
                                         batch_size=2, collate_fn=collate_groups, num_workers=1)
    (batch,) = list(loader)
    assert batch["native_images"][0].dtype == torch.uint8 and batch["native_images"][0].shape == (2, 3, 24, 24)
    assert len(batch["native_camera"]) == 4 and len(batch["native_camera"][0]) == 2
    moved = to_device(batch, "cpu")
    for k in range(4):
        for b in range(2):
            assert torch.equal(moved["native_images"][k][b], float_items[b]["native_images"][k])
            assert torch.equal(moved["native_depth"][k][b], float_items[b]["native_depth"][k])
            assert moved["native_camera"][k][b] == float_items[b]["native_camera"][k]


def test_omnidataset_native_refuses_a_dataset_without_native_views(data):
    from omnibench.data import OmniDataset
    from omnibench.errors import InputError

    with pytest.raises(InputError, match=r"native=True\) needs native views.*--native"):
        OmniDataset(data["plain"], native=True)
