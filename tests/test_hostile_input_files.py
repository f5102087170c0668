"""Hostile and mistaken input files: the ``Inputs`` cases of docs/robustness.md.

A changed rig, corrupt shard rows met by ``eval``, partial saved predictions, prediction files that
are FIFOs or devices, absurd group counts, decompression bombs, malformed calibrations, absurd sizes,
unknown devices, huge seeds, deeply nested JSON/YAML and an OBJ naming an MTL outside its folder:
each ends in one error line and a non-zero exit (or the correct result), never a traceback or a hang.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from omnibench.cli import main as cli
from omnibench.data.manifest import load_manifest, save_manifest
from omnibench.data.schema import rows_to_table
from omnibench.data.verify import verify_dataset
from omnibench.data.writer import sha256_bytes, table_to_parquet_bytes
from cli_helpers import one_error_line, run_cli, tree

RENDER = ["render", "--scenes", "demo:0", "--groups-per-scene", "2", "--height", "16", "--seed", "4",
          "--groups-per-shard", "1", "--no-progress"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("inputs") / "ds"
    assert cli([*RENDER, "--out", str(out)]) == 0
    return out


@pytest.fixture
def ds(dataset, tmp_path):
    """A private copy of the dataset to damage."""
    copy = tmp_path / "ds"
    shutil.copytree(dataset, copy)
    return copy


def rewrite_shard(ds: Path, name: str, mutate_rows) -> None:
    """Rewrite shard ``name`` with ``mutate_rows(rows)`` applied, manifest sha256/bytes updated to match."""
    m = load_manifest(ds)
    rows = pq.read_table(ds / "shards" / name).to_pylist()
    mutate_rows(rows)
    data = table_to_parquet_bytes(rows_to_table(rows), m["config_sha256"], name)
    (ds / "shards" / name).write_bytes(data)
    m["shards"][name].update(sha256=sha256_bytes(data), bytes=len(data))
    save_manifest(ds, m)


def _ring(fov: float, pitch: str = "0") -> str:
    return f"type: ring\nnum_cameras: 2\nfov_deg: {fov}\nradius: 0.05\npitch_deg: {pitch}\n"


def test_render_resume_notices_a_changed_rig_yaml(tmp_path, capsys):
    rig = tmp_path / "myrig.yaml"
    rig.write_text(_ring(190))
    base = ["render", "--scenes", "demo:0", "--groups-per-scene", "2", "--groups-per-shard", "1",
            "--height", "16", "--no-progress", "--rig", rig]
    out = tmp_path / "ds"
    assert run_cli(capsys, *base, "--out", out)[0] == 0
    assert list(load_manifest(out)["rig_inputs"]) == [str(rig)]
    assert run_cli(capsys, *base, "--out", out)[0] == 0  # unchanged: a plain resume
    (out / "shards" / "demo_0000-00001.parquet").unlink()
    rig.write_text(_ring(250))
    before = tree(out)
    rc, _, err = run_cli(capsys, *base, "--out", out)
    line = one_error_line(err)
    assert rc == 2 and str(rig) in line and "changed" in line and "--force" in line
    assert tree(out) == before  # no shard of the 250° rig beside those of the 190° one
    assert not verify_dataset(out).ok  # the deleted shard is still missing; verify reports it as before
    rc, stdout, _ = run_cli(capsys, *base, "--out", out, "--force")
    assert rc == 0 and "changed rig" in stdout
    fresh = tmp_path / "fresh"
    assert run_cli(capsys, *base, "--out", fresh)[0] == 0
    a, b = load_manifest(out)["shards"], load_manifest(fresh)["shards"]
    assert {n: r["sha256"] for n, r in a.items()} == {n: r["sha256"] for n, r in b.items()}
    assert verify_dataset(out).ok


def _nan_pose(rows):
    rows[0]["T_world_cam"][3] = float("nan")


def _lying_size(rows):
    rows[0]["height"] *= 2
    rows[0]["width"] *= 2


def _odd_width(rows):
    rows[0]["width"] += 1


@pytest.mark.parametrize("mutate", [_nan_pose, _lying_size, _odd_width])
def test_eval_refuses_rows_that_verify_calls_corrupt(ds, tmp_path, capsys, mutate):
    name = sorted(load_manifest(ds)["shards"])[0]
    rewrite_shard(ds, name, mutate)
    report = verify_dataset(ds)
    assert [p.shard for p in report.corrupt] == [name]
    first_problem = report.corrupt[0].problem.split("; ")[0]
    rc, _, err = run_cli(capsys, "eval", "--method", "sgbm", "--data", ds, "--out", tmp_path / "ev",
                         "--no-leaderboard")
    line = one_error_line(err)
    assert rc == 2 and name in line and first_problem in line and "omnibench verify" in line


def test_eval_saves_again_a_group_whose_saved_predictions_are_partial(dataset, tmp_path, capsys):
    from omnibench.methods.predictions import read_depth_exr

    pred = tmp_path / "pred"
    argv = ["eval", "--method", "sgbm", "--data", dataset, "--out", tmp_path / "ev", "--no-leaderboard",
            "--save-predictions", pred]
    assert run_cli(capsys, *argv)[0] == 0
    group = sorted(p.parent for p in pred.rglob("view0.exr"))[0]
    views = sorted(group.glob("view?.exr"))
    assert len(views) >= 3
    kept = read_depth_exr(views[-1])
    # what a disk that filled after the first views of an already-scored run leaves (each file is atomic)
    for p in views[2:]:
        p.unlink()
    rc, out, _ = run_cli(capsys, *argv)
    assert rc == 0
    assert all(p.is_file() for p in views)
    assert (read_depth_exr(views[-1]) == kept).all()


@pytest.mark.parametrize("kind", ["fifo", "dev_zero", "huge"])
def test_prediction_file_that_is_a_fifo_a_device_or_too_large_is_refused(dataset, tmp_path, capsys, kind):
    import os
    import subprocess
    import sys

    pred = tmp_path / "pred"
    assert run_cli(capsys, "eval", "--method", "sgbm", "--data", dataset, "--out", tmp_path / "ev",
                   "--no-leaderboard", "--save-predictions", pred)[0] == 0
    victim = sorted(pred.rglob("view0.exr"))[0]
    victim.unlink()
    if kind == "fifo":
        os.mkfifo(victim)
    elif kind == "dev_zero":
        victim.symlink_to("/dev/zero")
    else:  # a sparse regular file far larger than any EXR of the dataset's 16 x 32 views
        with open(victim, "wb") as f:
            f.truncate(1 << 32)
    # a separate process with a deadline: reading a FIFO with no writer would block forever
    cmd = [sys.executable, "-m", "omnibench", "eval", "--method", "predictions", "--pred-dir", str(pred),
           "--data", str(dataset), "--out", str(tmp_path / "ev2"), "--no-leaderboard"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env={**os.environ, "PYTHONPATH": os.getcwd()})
    line = one_error_line(r.stderr)
    assert r.returncode == 2 and "Traceback" not in r.stderr and str(victim) in line
    assert ("not a regular file" if kind != "huge" else "refusing to read it") in line


def _plan_peak_bytes(tmp_path, groups: int) -> tuple[int, object]:
    import tracemalloc

    from omnibench.generate.dryrun import dry_run
    from omnibench.generate.job import RenderJob
    from omnibench.generate.plan import plan_render

    job = RenderJob.from_options(out=str(tmp_path / "x"), scenes="demo:0,demo:1", groups_per_scene=groups,
                                 groups_per_shard=1, height=16)
    tracemalloc.start()
    try:
        plan = plan_render(job)
        dry_run(plan)
        return tracemalloc.get_traced_memory()[1], plan
    finally:
        tracemalloc.stop()


def test_planning_memory_does_not_grow_with_the_group_count(tmp_path, capsys):
    _plan_peak_bytes(tmp_path, 2)  # imports and caches out of the way
    small, _ = _plan_peak_bytes(tmp_path, 2)
    big, _ = _plan_peak_bytes(tmp_path, 10**6)  # a million shards: ~300 MB if each were a record
    assert big < small + (1 << 20), (small, big)
    _, plan = _plan_peak_bytes(tmp_path, 10**12)
    last = plan.shards[-1]
    assert len(plan.shards) == 2 * 10**12 and last.scene_id == "demo_0001" and last.first == 10**12 - 1
    assert last.name in plan.scenes[1].shards and last.name not in plan.scenes[0].shards
    assert list(plan.shards[:3]) == [plan.shards[0], plan.shards[1], plan.shards[2]]
    argv = ["render", "--scenes", "demo:0", "--groups-per-scene", 10**12, "--out", tmp_path / "big"]
    rc, out, _ = run_cli(capsys, *argv, "--dry-run")
    assert rc == 0 and "15625000000 shards" in out and "refused above" in out
    rc, _, err = run_cli(capsys, *argv)
    assert rc == 2 and "shards fit a manifest" in one_error_line(err) and not (tmp_path / "big").exists()


def _bomb_obj(folder: Path) -> Path:
    """An OBJ whose MTL names a 30000 x 30000 PNG (a header only: PIL refuses it as a decompression bomb)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    folder.mkdir(parents=True, exist_ok=True)
    (folder / "big.png").write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 30000, 30000, 8, 2, 0, 0, 0))
                                     + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b""))
    (folder / "room.mtl").write_text("newmtl wall\nKd 0.5 0.5 0.5\nmap_Kd big.png\n")
    obj = folder / "room.obj"
    obj.write_text("mtllib room.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvt 0 0\nvt 1 0\nvt 0 1\n"
                   "usemtl wall\nf 1/1 2/2 3/3\nf 1/1 2/2 4/3\n")
    return obj


def test_decompression_bomb_texture_is_one_line(tmp_path, capsys):
    obj = _bomb_obj(tmp_path / "bomb")
    for argv in (["scenes", "list", "--scenes", f"mesh:{obj}", "--triangles"],
                 ["scenes", "export", f"mesh:{obj}", "--out", tmp_path / "o.ply"],
                 ["render", "--scenes", f"mesh:{obj}", "--groups-per-scene", 1, "--dry-run", "--out", tmp_path / "ds"]):
        rc, out, err = run_cli(capsys, *argv)
        text = out + err
        assert rc != 0 and "big.png" in text and "too large to decode" in text, argv
    assert not (tmp_path / "o.ply").exists() and not (tmp_path / "ds").exists()


@pytest.mark.parametrize("rig_text, key", [
    ("type: kalibr\ncamchain: chain.yaml\nT_rig_cam0: [1, 2, 3]\n", "T_rig_cam0"),
    ("type: kalibr\ncamchain: chain.yaml\nT_rig_cam0: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, .nan], [0, 0, 0, 1]]\n",
     "T_rig_cam0"),
    (_ring(190, ".nan"), "pitch_deg"),
    (_ring(190, "abc"), "pitch_deg"),
    ("type: ring\nnum_cameras: abc\nfov_deg: 190\n", "num_cameras"),
    ("type: random\nnum_cameras: 4\nfov_deg: [160, 360]\nradius: .inf\n", "radius"),
    ("type: fixed\ncameras:\n  - {fov_deg: 190, position: [0, .nan, 0]}\n", "position"),
    ("type: fixed\ncameras:\n  - {fov_deg: 190, yaw_deg: .nan}\n", "yaw_deg"),
    ("[" * 20000, "nested too deeply"),
])
def test_bad_rig_values_are_refused_at_rig_load(tmp_path, capsys, rig_text, key):
    import yaml

    (tmp_path / "chain.yaml").write_text(yaml.safe_dump({"cam0": {
        "camera_model": "pinhole", "intrinsics": [40.0, 40.0, 47.5, 35.5], "distortion_model": "none",
        "distortion_coeffs": [], "resolution": [96, 72]}}))
    rig = tmp_path / "rig.yaml"
    rig.write_text(rig_text)
    rc, _, err = run_cli(capsys, "render", "--scenes", "demo:0", "--groups-per-scene", 1, "--rig", rig, "--dry-run",
                         "--out", tmp_path / "ds")
    line = one_error_line(err)
    assert rc == 2 and str(rig) in line and key in line


def test_deeply_nested_calibration_and_trtexec_json_are_one_line(tmp_path, capsys):
    deep_yaml, deep_json = tmp_path / "deep.yaml", tmp_path / "deep.json"
    deep_yaml.write_text("[" * 20000)
    deep_json.write_text("[" * 100000 + "]" * 100000)
    photo = tmp_path / "p.png"
    photo.write_bytes(b"")
    rc, _, err = run_cli(capsys, "convert", "--calib", deep_yaml, "--image", photo, "--height", 16,
                         "--out", tmp_path / "o.png")
    assert rc == 2 and "nested too deeply" in one_error_line(err)
    import json

    times = tmp_path / "times.json"
    times.write_text(json.dumps([{"computeMs": 1.0 + i / 10, "latencyMs": 1.5 + i / 10} for i in range(10)]))
    labels = ["--device", "Jetson", "--power-mode", "MAXN", "--precision", "fp16", "--no-write"]
    assert run_cli(capsys, "bench", "import-trtexec", "--times", times, *labels)[0] == 0  # the valid file passes
    for extra in (["--times", deep_json], ["--times", times, "--profile", deep_json]):
        rc, _, err = run_cli(capsys, "bench", "import-trtexec", *extra, *labels)
        line = one_error_line(err)
        assert rc == 2 and str(deep_json) in line and "nested too deeply" in line, line


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    import torch

    from omnibench.model import build_model
    from omnibench.model.checkpoint import save_checkpoint

    torch.manual_seed(0)
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "random.safetensors", build_model("tiny", "aha"))


def test_absurd_height_device_and_seed_are_refused_up_front(dataset, checkpoint, tmp_path, capsys):
    import torch

    calib, photo = tmp_path / "chain.yaml", tmp_path / "p.png"
    calib.write_text("cam0: {camera_model: pinhole}\n")
    photo.write_bytes(b"")
    rc, _, err = run_cli(capsys, "convert", "--calib", calib, "--image", photo, "--height", 1000000,
                         "--out", tmp_path / "o.png")
    assert rc == 2 and "--height must be an integer in 1..8192" in one_error_line(err)
    infer = ["infer", "--checkpoint", checkpoint, "--calib", calib, "--image", f"cam0={photo}", "--out", tmp_path / "inf"]
    rc, _, err = run_cli(capsys, *infer, "--height", 1000000)
    assert rc == 2 and "--height must be an integer in 1..8192" in one_error_line(err)
    for dry in ([], ["--dry-run"]):   # render too, before any planning or writing
        rc, _, err = run_cli(capsys, "render", "--scenes", "demo:0", "--groups-per-scene", 1, "--height", 1000000,
                             *dry, "--out", tmp_path / "big")
        assert rc == 2 and "--height must be at most 8192" in one_error_line(err)
    assert not (tmp_path / "big").exists()
    evaluate = ["eval", "--method", "fastvidar", "--checkpoint", checkpoint, "--data", dataset,
                "--out", tmp_path / "ev", "--no-leaderboard"]
    devices = ["bogus", "cuda:x"] + ([] if torch.cuda.is_available() else ["cuda"])
    for dev in devices:
        for argv in (infer, evaluate):
            rc, _, err = run_cli(capsys, *argv, "--device", dev)
            line = one_error_line(err)
            assert rc != 0 and f"--device {dev}" in line.replace("'", ""), line
    assert not (tmp_path / "inf").exists() and not (tmp_path / "ev" / "per_group.csv").exists()
    for argv in (["bench", "--method", "sgbm", "--frames", 2, "--height", 16],
                 ["export", "--model-size", "tiny", "--onnx", tmp_path / "m.onnx"]):
        capsys.readouterr()
        with pytest.raises(SystemExit) as stop:  # an argument error: argparse's usage and one error line
            cli([str(a) for a in [*argv, "--seed", 2**70]])
        err = capsys.readouterr().err
        assert stop.value.code == 2 and "Traceback" not in err and "2**63-1" in one_error_line(err)
    assert not (tmp_path / "m.onnx").exists()


@pytest.mark.parametrize("form", ["absolute", "climbing"])
def test_mtllib_outside_the_obj_folder_is_not_read_nor_listed(tmp_path, capsys, form):
    import warnings

    from omnibench.scenes.obj import load_obj
    from omnibench.scenes.sources import scene_source
    from omnibench.scenes.spec import parse_scene_spec

    secret = tmp_path / "outside" / "secret.mtl"
    secret.parent.mkdir()
    secret.write_text("newmtl wall\nKd 1 0 0\n")
    obj = _bomb_obj(tmp_path / "mesh")
    (tmp_path / "mesh" / "big.png").unlink()
    name = str(secret) if form == "absolute" else "../outside/secret.mtl"
    obj.write_text(obj.read_text().replace("mtllib room.mtl", f"mtllib {name}"))
    ref, = parse_scene_spec(f"mesh:{obj}")
    assert secret not in scene_source(ref.dataset).input_files(ref) and \
        secret.absolute() not in scene_source(ref.dataset).input_files(ref)
    rc, _, err = run_cli(capsys, "render", "--scenes", f"mesh:{obj}", "--groups-per-scene", 1, "--dry-run",
                         "--out", tmp_path / "ds")
    line = one_error_line(err)
    assert rc == 2 and "outside the OBJ's folder" in line and name in line
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        meshes = load_obj(obj, missing_textures="grey")
    assert any("outside the OBJ's folder" in str(w.message) for w in caught)
    assert meshes and all(tuple(m.base_color) != (255, 0, 0) for m in meshes)  # the secret red Kd is unread


def test_rig_files_are_the_yaml_and_the_camchain_it_names(tmp_path):
    import yaml

    from omnibench.rigs.loader import read_rig

    chain = tmp_path / "chain.yaml"
    chain.write_text(yaml.safe_dump({"cam0": {
        "camera_model": "pinhole", "intrinsics": [40.0, 40.0, 47.5, 35.5], "distortion_model": "none",
        "distortion_coeffs": [], "resolution": [96, 72]}}))
    rig = tmp_path / "rig.yaml"
    rig.write_text("type: kalibr\ncamchain: chain.yaml\n")
    assert read_rig(str(rig)).files == (rig, chain)
    assert read_rig(str(chain)).files == (chain,)
    preset = read_rig("random").files
    assert len(preset) == 1 and preset[0].name == "random.yaml" and preset[0].is_file()
