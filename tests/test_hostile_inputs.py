"""Hostile and mistaken input: every case of the robustness table in docs/robustness.md.

Each case ends in one clear error line and a non-zero exit (or in the correct result), with nothing
written outside the output, no input destroyed, no stale result reused, no temp file left behind and
no traceback. OS errors (ENOSPC, EROFS, EACCES) are simulated by making ``os.write`` / ``os.fsync`` /
``os.open`` / ``os.mkdir`` / ``open`` fail for paths under one folder (no root needed); ENOTDIR and
EISDIR come from real paths. The fuzz tests mutate manifests and shards with hypothesis (derandomized,
bounded example counts).
"""

from __future__ import annotations

import builtins
import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from omnibench.cli import main as cli
from omnibench.data.manifest import load_manifest, save_manifest
from omnibench.data.reader import open_dataset
from omnibench.data.schema import group_to_row, rows_to_table
from omnibench.data.verify import verify_dataset
from omnibench.data.writer import sha256_bytes, table_to_parquet_bytes
from omnibench.errors import InputError
from omnibench.fs.atomic import atomic_write_bytes, clear_temps, is_temp_name, temp_path_for
from omnibench.fs.lock import folder_lock
from cli_helpers import one_error_line, run_cli, tree

RENDER = ["render", "--scenes", "demo:0,demo:1", "--groups-per-scene", "2", "--height", "32", "--seed", "4",
          "--groups-per-shard", "1", "--no-progress"]


def temps_under(root: Path) -> list[Path]:
    return [p for p in Path(root).rglob("*") if is_temp_name(p.name) or p.name.endswith(".tmp")]


def write_camchain(path: Path, n: int, width: int = 96, height: int = 72) -> Path:
    """A Kalibr camchain of ``n`` identical pinhole cameras (identity extrinsics)."""
    import yaml

    cams = {}
    for i in range(n):
        cams[f"cam{i}"] = {"camera_model": "pinhole", "intrinsics": [40.0, 40.0, width / 2 - 0.5, height / 2 - 0.5],
                           "distortion_model": "none", "distortion_coeffs": [], "resolution": [width, height]}
        if i:
            cams[f"cam{i}"]["T_cn_cnm1"] = np.eye(4).tolist()
    path.write_text(yaml.safe_dump(cams))
    return path


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("hostile") / "ds"
    assert cli([*RENDER, "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def predictions(dataset, tmp_path_factory):
    """SGBM predictions of the dataset saved as files (the layout --method predictions reads)."""
    root = tmp_path_factory.mktemp("preds")
    pred = root / "pred"
    assert cli(["eval", "--method", "sgbm", "--data", str(dataset), "--out", str(root / "ev"), "--no-leaderboard",
                "--save-predictions", str(pred)]) == 0
    return pred


@pytest.fixture
def ds(dataset, tmp_path):
    """A private copy of the dataset to damage."""
    copy = tmp_path / "ds"
    shutil.copytree(dataset, copy)
    return copy


def rewrite_shard(ds: Path, name: str, mutate_rows) -> None:
    """Rewrite shard ``name`` with ``mutate_rows(rows)`` applied, manifest sha256/bytes updated to match
    (what an attacker who edits both does)."""
    m = load_manifest(ds)
    table = pq.read_table(ds / "shards" / name)
    rows = table.to_pylist()
    mutate_rows(rows)
    data = table_to_parquet_bytes(rows_to_table(rows), m["config_sha256"], name)
    (ds / "shards" / name).write_bytes(data)
    m["shards"][name].update(sha256=sha256_bytes(data), bytes=len(data))
    save_manifest(ds, m)


# ------------------------------------------------------------------------------ confinement

@pytest.mark.parametrize("evil", ["/{tmp}/abs/0", "../../../escape/1"])
def test_crafted_group_ids_are_refused_and_nothing_is_written_outside(ds, tmp_path, capsys, evil):
    evil = evil.format(tmp=str(tmp_path).strip("/"))
    name = sorted(load_manifest(ds)["shards"])[0]

    def mutate(rows):
        rows[0]["group_id"] = evil

    rewrite_shard(ds, name, mutate)
    before = {p for p in tmp_path.rglob("*")}
    rc, _, err = run_cli(capsys, "eval", "--method", "sgbm", "--data", ds, "--out", tmp_path / "ev",
                         "--no-leaderboard", "--save-predictions", tmp_path / "pred")
    line = one_error_line(err)
    assert rc == 2 and name in line and repr(evil) in line
    assert not (tmp_path / "abs").exists() and not (tmp_path.parent.parent / "escape").exists()
    assert {p for p in tmp_path.rglob("*")} - before <= {tmp_path / "ev", tmp_path / "pred"}
    assert cli(["verify", "--data", str(ds)]) == 1  # verify flags it too


def test_predictions_method_refuses_group_ids_that_leave_its_folder(tmp_path):
    from omnibench.methods.predictions import view_path

    with pytest.raises(InputError, match="not of the form"):
        view_path(tmp_path, "../outside/0", 0)
    with pytest.raises(InputError, match="not of the form"):
        view_path(tmp_path, "/etc/0", 0)
    assert view_path(tmp_path, "demo_0000/3", 1) == tmp_path / "demo_0000" / "3" / "view1.exr"


@pytest.mark.parametrize("shard", ["/dev/zero", "../../x.parquet", "../manifest.json", ".hidden.parquet"])
def test_manifest_listing_a_path_outside_the_dataset_is_refused(ds, capsys, shard):
    m = load_manifest(ds)
    m["shards"][shard] = dict(next(iter(m["shards"].values())))
    (ds / "manifest.json").write_text(json.dumps(m))
    for argv in (["verify", "--data", ds], ["inspect", "--data", ds],
                 ["eval", "--method", "sgbm", "--data", ds, "--out", ds.parent / "ev", "--no-leaderboard"]):
        t0 = time.monotonic()
        rc, _, err = run_cli(capsys, *argv)
        line = one_error_line(err)
        assert rc == 2 and "manifest.json" in line and repr(shard) in line
        assert time.monotonic() - t0 < 30  # no endless read of /dev/zero


def test_shard_that_is_a_device_or_fifo_is_not_read(ds, capsys):
    name = sorted(load_manifest(ds)["shards"])[0]
    (ds / "shards" / name).unlink()
    (ds / "shards" / name).symlink_to("/dev/zero")
    rc, out, _ = run_cli(capsys, "verify", "--data", ds)
    assert rc == 1 and f"CORRUPT {name}: not a regular file" in out
    with pytest.raises(InputError, match="not a regular file"):
        open_dataset(ds)
    (ds / "shards" / name).unlink()
    os.mkfifo(ds / "shards" / name)
    rc, out, _ = run_cli(capsys, "verify", "--data", ds)
    assert rc == 1 and f"CORRUPT {name}: not a regular file" in out


def test_manifest_that_is_a_device_is_refused(tmp_path, capsys):
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "manifest.json").symlink_to("/dev/zero")
    rc, _, err = run_cli(capsys, "verify", "--data", tmp_path / "d")
    assert rc == 2 and "not a regular file" in one_error_line(err)


# ------------------------------------------------------------------------------ never destroy an input

def test_convert_out_onto_the_photo_is_refused(tmp_path, capsys):
    import cv2

    calib = write_camchain(tmp_path / "camchain.yaml", 1)
    photo = tmp_path / "b.png"
    cv2.imwrite(str(photo), np.full((72, 96, 3), 120, np.uint8))
    before = photo.read_bytes()
    rc, _, err = run_cli(capsys, "convert", "--calib", calib, "--image", photo, "--height", 16, "--out", photo)
    assert rc == 2 and "destroy" in one_error_line(err) and photo.read_bytes() == before
    rc, _, err = run_cli(capsys, "convert", "--calib", calib, "--image", photo, "--height", 16,
                         "--out", tmp_path / "e.png", "--mask-out", photo)
    assert rc == 2 and photo.read_bytes() == before and not (tmp_path / "e.png").exists()
    for bad in ("x.xyz", "noext"):
        rc, _, err = run_cli(capsys, "convert", "--calib", calib, "--image", photo, "--height", 16,
                             "--out", tmp_path / bad)
        assert rc == 2 and "extension" in one_error_line(err)
    # several photos and --out an existing file
    calib2 = write_camchain(tmp_path / "two.yaml", 2)
    (tmp_path / "afile").write_text("keep")
    rc, _, err = run_cli(capsys, "convert", "--calib", calib2, "--image", photo, "--image", photo,
                         "--height", 16, "--out", tmp_path / "afile")
    assert rc == 2 and "must be a folder" in one_error_line(err) and (tmp_path / "afile").read_text() == "keep"


@pytest.mark.parametrize("target", ["manifest.json", "shards/{shard}", "shards/new.png"])
def test_inspect_sheet_onto_the_dataset_is_refused(ds, capsys, target):
    target = target.format(shard=sorted(load_manifest(ds)["shards"])[0])
    before = tree(ds)
    rc, _, err = run_cli(capsys, "inspect", "--data", ds, "--sheet", ds / target)
    assert rc == 2 and "destroy" in one_error_line(err)
    assert tree(ds) == before and verify_dataset(ds).ok


def test_read_only_commands_leave_the_dataset_folder_alone(ds, tmp_path, capsys):
    before = tree(ds)
    assert run_cli(capsys, "inspect", "--data", ds)[0] == 0
    assert run_cli(capsys, "inspect", "--data", ds, "--json")[0] == 0
    assert run_cli(capsys, "verify", "--data", ds)[0] == 0
    assert run_cli(capsys, "eval", "--method", "sgbm", "--data", ds, "--out", tmp_path / "ev", "--limit", 1,
                   "--no-leaderboard")[0] == 0
    assert tree(ds) == before
    assert not (ds / "contact_sheet.png").exists()


@pytest.mark.parametrize("flag", ["--out", "--save-predictions", "--leaderboard"])
def test_eval_outputs_onto_the_dataset_are_refused(ds, capsys, flag):
    before = tree(ds)
    target = {"--out": ds / "shards", "--save-predictions": ds / "shards",
              "--leaderboard": ds / "manifest.json"}[flag]
    argv = ["eval", "--method", "sgbm", "--data", ds, "--out", ds.parent / "ev", "--no-leaderboard"]
    if flag == "--out":
        argv[argv.index("--out") + 1] = target
    elif flag == "--leaderboard":
        argv.remove("--no-leaderboard")
        argv += [flag, target]
    else:
        argv += [flag, target]
    rc, _, err = run_cli(capsys, *argv)
    assert rc == 2 and "destroy" in one_error_line(err) and tree(ds) == before


def test_figures_out_into_the_shards_is_refused(ds, capsys):
    before = tree(ds)
    rc, _, err = run_cli(capsys, "figures", "--method", "sgbm", "--data", ds, "--out", ds / "shards")
    assert rc == 2 and "destroy" in one_error_line(err) and tree(ds) == before


def test_save_predictions_onto_the_prediction_files_is_refused(dataset, predictions, tmp_path, capsys):
    rc, _, err = run_cli(capsys, "eval", "--method", "predictions", "--pred-dir", predictions, "--data", dataset,
                         "--out", tmp_path / "ev", "--no-leaderboard", "--save-predictions", predictions)
    assert rc == 2 and "--pred-dir" in one_error_line(err)


def test_scenes_export_onto_its_own_mesh_is_refused(tmp_path, capsys):
    room = tmp_path / "room.ply"
    assert cli(["scenes", "export", "demo:0", "--out", str(room)]) == 0
    before = room.read_bytes()
    rc, _, err = run_cli(capsys, "scenes", "export", f"mesh:{room}", "--out", room)
    assert rc == 2 and "destroy" in one_error_line(err) and room.read_bytes() == before


def test_render_without_manifest_keeps_the_users_temp_files(tmp_path, capsys):
    out = tmp_path / "fresh"
    (out / "shards").mkdir(parents=True)
    mine = [out / "shards" / "notes.tmp", out / "shards" / ".draft.tmp", out / "shards" / ".a.parquet.1-ab.tmp"]
    for p in mine:
        p.write_text("user data")
    assert run_cli(capsys, *RENDER, "--out", out)[0] == 0
    assert all(p.read_text() == "user data" for p in mine)


def test_clean_up_deletes_only_omnibench_temp_names(tmp_path):
    ours = temp_path_for(tmp_path / "x.parquet")
    ours.write_bytes(b"partial")
    theirs = [tmp_path / n for n in (".x.tmp", "x.tmp", ".x.parquet.tmp", ".x.parquet.12-zz.tmp")]
    for p in theirs:
        p.write_bytes(b"keep")
    assert clear_temps(tmp_path) == [ours.name]
    assert all(p.exists() for p in theirs)


# ------------------------------------------------------------------------------ resume keyed on content

def test_render_resume_notices_a_changed_mesh(tmp_path, capsys):
    room = tmp_path / "room.ply"
    assert cli(["scenes", "export", "demo:0", "--out", str(room)]) == 0
    base = ["render", "--scenes", f"mesh:{room}", "--groups-per-scene", "2", "--groups-per-shard", "1",
            "--height", "16", "--no-progress"]
    out = tmp_path / "ds"
    assert run_cli(capsys, *base, "--out", out)[0] == 0
    fp = load_manifest(out)["scene_inputs"]["room"]
    assert list(fp) == [str(room)] and fp[str(room)]["bytes"] == room.stat().st_size
    os.utime(room)  # touched, same bytes: not a change, the hash is recomputed and matches
    assert run_cli(capsys, *base, "--out", out)[0] == 0
    assert cli(["scenes", "export", "demo:1", "--out", str(room)]) == 0  # another room behind the same name
    (out / "shards" / "room-00001.parquet").unlink()
    before = tree(out)
    rc, _, err = run_cli(capsys, *base, "--out", out)
    line = one_error_line(err)
    assert rc == 2 and str(room) in line and "changed" in line and "--force" in line
    assert tree(out) == before  # nothing mixed in
    rc, stdout, _ = run_cli(capsys, *base, "--out", out, "--force")
    assert rc == 0 and "input files changed" in stdout
    fresh = tmp_path / "fresh"
    assert run_cli(capsys, *base, "--out", fresh)[0] == 0
    a, b = load_manifest(out)["shards"], load_manifest(fresh)["shards"]
    assert {n: r["sha256"] for n, r in a.items()} == {n: r["sha256"] for n, r in b.items()}
    assert verify_dataset(out).ok


def test_render_refuses_to_force_a_scene_whose_files_are_gone(tmp_path, capsys, monkeypatch):
    from omnibench.scenes.mesh_source import MeshSource

    room, texture = tmp_path / "room.ply", tmp_path / "wall.png"
    assert cli(["scenes", "export", "demo:0", "--out", str(room)]) == 0
    texture.write_bytes(b"texture")
    real = MeshSource.input_files
    monkeypatch.setattr(MeshSource, "input_files", lambda self, ref: real(self, ref) + ([texture] if texture.exists() else []))
    base = ["render", "--scenes", f"mesh:{room}", "--groups-per-scene", "2", "--height", "16", "--no-progress",
            "--out", tmp_path / "ds"]
    assert run_cli(capsys, *base)[0] == 0
    texture.unlink()  # a missing input is never "forced": the finished shards stay
    before = tree(tmp_path / "ds")
    rc, _, err = run_cli(capsys, *base, "--force")
    line = one_error_line(err)
    assert rc == 2 and "no longer there" in line and "wall.png" in line and tree(tmp_path / "ds") == before


def test_render_fingerprint_reuses_the_hash_while_size_and_mtime_match(tmp_path, monkeypatch):
    from omnibench.fs import fingerprint

    f = tmp_path / "mesh.ply"
    f.write_bytes(b"ply\n" * 100)
    first = fingerprint.fingerprint_file(f)
    calls = []
    monkeypatch.setattr(fingerprint, "sha256_file", lambda p: calls.append(p) or "x")
    assert fingerprint.fingerprint_file(f, first) == first and calls == []
    os.utime(f, ns=(first["mtime_ns"] + 10**9, first["mtime_ns"] + 10**9))
    assert fingerprint.fingerprint_file(f, first)["sha256"] == "x" and calls == [f]


def test_scene_input_files_of_obj_mtl_textures_and_gltf(tmp_path):
    from omnibench.scenes.sources import scene_source
    from omnibench.scenes.spec import parse_scene_spec
    from scene_fixtures import quadrant_texture, unit_quad_glb, write_two_material_obj

    def input_files(spec):
        ref, = parse_scene_spec(spec)
        return scene_source(ref.dataset).input_files(ref)

    fx = write_two_material_obj(tmp_path / "obj")
    files = {p.name for p in input_files(f"mesh:{fx['obj']}")}
    assert fx["obj"].name in files and any(n.endswith(".mtl") for n in files)
    assert len([n for n in files if n.endswith((".png", ".jpg"))]) >= 2
    glb = unit_quad_glb(tmp_path / "q.glb", quadrant_texture([(255, 0, 0), (0, 255, 0), (0, 0, 255), (9, 9, 9)]))
    assert input_files(f"mesh:{glb}") == [glb.absolute()]
    assert input_files("demo:3") == []


def test_eval_resume_notices_replaced_predictions(dataset, predictions, tmp_path, capsys):
    pred = tmp_path / "pred"
    shutil.copytree(predictions, pred)
    out = tmp_path / "ev"
    argv = ["eval", "--method", "predictions", "--pred-dir", pred, "--data", dataset, "--out", out,
            "--no-leaderboard"]
    rc, first, _ = run_cli(capsys, *argv)
    assert rc == 0
    rc, again, _ = run_cli(capsys, *argv)
    assert rc == 0 and "0 computed" in again  # unchanged files: everything reused
    from omnibench.methods.predictions import read_depth_exr, write_depth_exr

    for p in sorted(pred.rglob("view*.exr")):
        write_depth_exr(p, read_depth_exr(p) * 2.0)
    rc, _, err = run_cli(capsys, *argv)
    line = one_error_line(err)
    assert rc == 2 and "predictions" in line and "changed" in line and "--force" in line
    rc, forced, _ = run_cli(capsys, *argv, "--force")
    assert rc == 0 and "4 computed, 0 reused" in forced
    old_rows = [r for r in first.splitlines() if r.startswith("predictions")]
    new_rows = [r for r in forced.splitlines() if r.startswith("predictions")]
    assert old_rows and new_rows and old_rows != new_rows  # the score changed with the files


def test_eval_resume_notices_another_checkpoint(tmp_path):
    from omnibench.eval.harness import evaluate
    from omnibench.eval.protocol import EvalConfig
    from omnibench.methods.base import Method, MethodOutput

    ck = tmp_path / "model.safetensors"
    ck.write_bytes(b"weights-1")

    class FromFile(Method):
        name = "m"

        def predict(self, gi):
            return MethodOutput(depth=np.full((gi.num_views, gi.height, gi.width), 2.0, np.float32))

        def input_files(self):
            return {"checkpoint": ck}

    from test_eval_harness import make_group

    groups = [make_group("x", 0), make_group("x", 1, offset=(0.2, 0, 0))]
    evaluate({"m": FromFile()}, iter(groups), EvalConfig(), tmp_path / "o")
    ck.write_bytes(b"weights-2")
    with pytest.raises(InputError, match="checkpoint changed"):
        evaluate({"m": FromFile()}, iter(groups), EvalConfig(), tmp_path / "o")
    res = evaluate({"m": FromFile()}, iter(groups), EvalConfig(), tmp_path / "o", force=True)
    assert res.n_groups_computed == 2


def test_eval_resume_notices_another_dataset_content(ds, tmp_path, capsys):
    out = tmp_path / "ev"
    argv = ["eval", "--method", "sgbm", "--data", ds, "--out", out, "--no-leaderboard", "--limit", 1]
    assert run_cli(capsys, *argv)[0] == 0
    name = sorted(load_manifest(ds)["shards"])[0]

    def mutate(rows):
        rows[0]["seed"] = rows[0]["seed"] + 1  # the same group id, other content

    rewrite_shard(ds, name, mutate)
    rc, _, err = run_cli(capsys, *argv)
    assert rc == 2 and "dataset content" in one_error_line(err)
    assert run_cli(capsys, *argv, "--force")[0] == 0


# ------------------------------------------------------------------------------ messages, not tracebacks

@pytest.fixture
def a_file(tmp_path):
    p = tmp_path / "afile"
    p.write_text("not a folder")
    return p


def test_out_that_is_a_file(dataset, a_file, tmp_path, capsys):
    cases = [
        [*RENDER, "--out", a_file],
        ["eval", "--method", "sgbm", "--data", dataset, "--out", a_file, "--no-leaderboard"],
        ["train", "--data", dataset, "--out", a_file, "--epochs", "1", "--batch-size", "1"],
        [*RENDER, "--out", a_file / "sub"],  # ENOTDIR: a parent is a file
        ["infer", "--checkpoint", tmp_path / "none.safetensors", "--calib", write_camchain(tmp_path / "c.yaml", 1),
         "--image", f"cam0={tmp_path / 'photo.png'}", "--out", a_file],
    ]
    for argv in cases:
        rc, _, err = run_cli(capsys, *argv)
        line = one_error_line(err)
        assert rc == 2 and str(a_file) in line and "is a file" in line, argv
    assert a_file.read_text() == "not a folder"


def test_eval_leaderboard_that_is_a_folder(dataset, tmp_path, capsys):
    (tmp_path / "lb").mkdir()
    rc, _, err = run_cli(capsys, "eval", "--method", "sgbm", "--data", dataset, "--out", tmp_path / "ev",
                         "--leaderboard", tmp_path / "lb")
    assert rc == 2 and "is a folder" in one_error_line(err)
    assert not (tmp_path / "ev" / "per_group.csv").exists()  # refused before any work


@pytest.mark.parametrize("option, expected", [
    ("sgbm_block_size=abc", "not an integer"),
    ("sgbm_block_size=4", "odd"),
    ("oversample=fast", "not a number"),
    ("rectification=fisheye", "spherical|pinhole"),
    ("sgbm_blocksize=7", "no such setting"),
])
def test_eval_option_types_and_unknown_keys(dataset, tmp_path, capsys, option, expected):
    rc, _, err = run_cli(capsys, "eval", "--method", "sgbm", "--data", dataset, "--out", tmp_path / "ev",
                         "--no-leaderboard", "--option", option)
    line = one_error_line(err)
    assert rc == 2 and expected in line and option.split("=")[0] in line
    if "no such setting" in expected:
        assert "sgbm_block_size" in line and "alpha_max" in line  # the valid keys are listed


def test_method_options_are_converted_to_their_types():
    from omnibench.methods.registry import check_method_options

    got = check_method_options("sgbm", {"sgbm_block_size": "7", "oversample": "1.5", "device": None})
    assert got == {"sgbm_block_size": 7, "oversample": 1.5, "device": None}
    # a key of another method of the same run is left out for this one, not refused
    assert check_method_options("sgbm", {"vggt_size": "518"}, ["sgbm", "vggt"]) == {}
    with pytest.raises(InputError, match="finetuned"):
        check_method_options("lightstereo", {"finetuned": "maybe"})


@pytest.mark.parametrize("extra, expected", [
    (["--override", "channels=abc"], "positive integer"),
    (["--override", "channels=-4"], "positive integer"),
    (["--override", "window=[7]"], "list of 2"),
    (["--override", "nonsense=1"], "unknown FastViDAR setting"),
    (["--max-steps", "0"], "max_steps"),
    (["--val-fraction", "1.5"], "val_fraction"),
])
def test_train_bad_settings(dataset, tmp_path, capsys, extra, expected):
    rc, _, err = run_cli(capsys, "train", "--data", dataset, "--out", tmp_path / "run", "--epochs", "1",
                         "--batch-size", "1", *extra)
    assert rc == 2 and expected in one_error_line(err)
    assert not (tmp_path / "run").exists()


def test_inspect_groups_zero(dataset, capsys):
    rc, _, err = run_cli(capsys, "inspect", "--data", dataset, "--groups", "0")
    assert rc == 2 and "--groups" in one_error_line(err)


def test_infer_with_fewer_photos_than_cameras(tmp_path):
    from omnibench.workflows.inference import photos_to_group_input

    calib = write_camchain(tmp_path / "rig.yaml", 3)
    with pytest.raises(InputError, match="cam1, cam2"):
        photos_to_group_input(calib, {"cam0": tmp_path / "a.png"}, 16)


def _corrupt_rgb_page(path: Path) -> None:
    """Flip bytes in the middle of the zstd-compressed rgb column chunk of row group 0 (same size)."""
    md = pq.ParquetFile(path).metadata
    rgb = [i for i in range(md.num_columns) if md.schema.column(i).path.startswith("rgb.")]
    col = max((md.row_group(0).column(i) for i in rgb), key=lambda c: c.total_compressed_size)
    start = col.data_page_offset
    mid = start + col.total_compressed_size // 2
    data = bytearray(path.read_bytes())
    for i in range(mid, mid + 64):
        data[i] ^= 0x5A
    path.write_bytes(bytes(data))


def test_corrupt_shard_page_names_shard_and_row(ds, tmp_path, capsys):
    name = sorted(load_manifest(ds)["shards"])[1]
    _corrupt_rgb_page(ds / "shards" / name)
    for argv in (["inspect", "--data", ds, "--sample", "0"],
                 ["eval", "--method", "sgbm", "--data", ds, "--out", tmp_path / "ev", "--no-leaderboard"],
                 ["train", "--data", ds, "--out", tmp_path / "run", "--epochs", "1", "--batch-size", "1",
                  "--val-fraction", "0", "--threads", "1"]):
        rc, _, err = run_cli(capsys, *argv)
        line = one_error_line(err)
        assert rc == 2 and name in line and "row" in line and "omnibench verify" in line, argv
    rc, out, _ = run_cli(capsys, "verify", "--data", ds)
    assert rc == 1 and f"CORRUPT {name}" in out


# ------------------------------------------------------------------------------ OS errors

def _under(path: str, folder: Path) -> bool:
    return os.path.abspath(path).startswith(str(folder))


@pytest.fixture
def fail_under(monkeypatch):
    """``fail_under(folder, code)``: writes under ``folder`` fail with OSError(code). ENOSPC: ``os.write``
    writes half the bytes, then fails, and ``os.fsync`` fails (a partial temp file really exists);
    EROFS/EACCES: creating files or folders there fails."""
    real_write, real_fsync, real_open, real_mkdir, real_bopen = os.write, os.fsync, os.open, os.mkdir, builtins.open

    def fd_under(fd, folder):
        try:
            return _under(os.readlink(f"/proc/self/fd/{fd}"), folder)
        except OSError:
            return False

    def install(folder: Path, code: int):
        folder = Path(folder).absolute()

        def err(path=None):
            return OSError(code, os.strerror(code), path)

        if code == errno.ENOSPC:
            def write(fd, data):
                if fd_under(fd, folder):
                    real_write(fd, bytes(memoryview(data)[: max(1, len(data) // 2)]))
                    raise err()
                return real_write(fd, data)

            def fsync(fd):
                if fd_under(fd, folder) and not os.path.isdir(os.readlink(f"/proc/self/fd/{fd}")):
                    raise err()
                return real_fsync(fd)

            monkeypatch.setattr(os, "write", write)
            monkeypatch.setattr(os, "fsync", fsync)
        else:
            def open_(path, flags, *a, **k):
                if flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT) and _under(os.fspath(path), folder):
                    raise err(os.fspath(path))
                return real_open(path, flags, *a, **k)

            def mkdir(path, *a, **k):
                if _under(os.fspath(path), folder):
                    raise err(os.fspath(path))
                return real_mkdir(path, *a, **k)

            def bopen(file, mode="r", *a, **k):
                if isinstance(file, (str, os.PathLike)) and any(c in mode for c in "wax+") \
                        and _under(os.fspath(file), folder):
                    raise err(os.fspath(file))
                return real_bopen(file, mode, *a, **k)

            monkeypatch.setattr(os, "open", open_)
            monkeypatch.setattr(os, "mkdir", mkdir)
            monkeypatch.setattr(builtins, "open", bopen)

    return install


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS, errno.EACCES])
def test_render_os_errors_are_one_line_and_leave_no_temp(tmp_path, capsys, fail_under, code):
    out = tmp_path / "ds"
    if code == errno.ENOSPC:  # a resume: the manifest exists, one shard is to be rendered again
        assert cli([*RENDER, "--out", str(out)]) == 0
        (out / "shards" / sorted(load_manifest(out)["shards"])[-1]).unlink()
    fail_under(out, code)
    rc, _, err = run_cli(capsys, *RENDER, "--out", out)
    line = one_error_line(err)
    assert rc == 1 and str(out) in line and errno.errorcode[code] in line and "cannot" in line
    assert temps_under(tmp_path) == []


def test_render_disk_full_while_writing_a_shard_leaves_no_partial_temp(tmp_path, capsys, fail_under):
    out = tmp_path / "ds"
    assert cli([*RENDER, "--out", str(out)]) == 0
    victim = sorted(load_manifest(out)["shards"])[-1]
    (out / "shards" / victim).unlink()
    fail_under(out / "shards", errno.ENOSPC)  # the manifest can be written, the shard cannot
    rc, _, err = run_cli(capsys, *RENDER, "--out", out)
    line = one_error_line(err)
    assert rc == 1 and victim in line and "ENOSPC" in line
    assert temps_under(tmp_path) == [] and victim not in load_manifest(out)["shards"]


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS])
def test_inspect_os_errors_leave_no_sheet(dataset, tmp_path, capsys, fail_under, code):
    sheets = tmp_path / "sheets"
    sheets.mkdir()
    fail_under(sheets, code)
    rc, _, err = run_cli(capsys, "inspect", "--data", dataset, "--sheet", sheets / "s.png")
    line = one_error_line(err)
    assert rc == 1 and "s.png" in line and errno.errorcode[code] in line
    assert list(sheets.iterdir()) == []  # neither a 0-byte sheet nor a temp


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EACCES])
def test_eval_os_errors_leave_no_temp(dataset, tmp_path, capsys, fail_under, code):
    out = tmp_path / "ev"
    out.mkdir()
    fail_under(out, code)
    rc, _, err = run_cli(capsys, "eval", "--method", "sgbm", "--data", dataset, "--out", out, "--no-leaderboard")
    line = one_error_line(err)
    assert rc == 1 and str(out) in line and errno.errorcode[code] in line
    assert temps_under(out) == []


def test_unexpected_os_error_is_still_one_line(dataset, capsys, monkeypatch):
    import omnibench.data.inspect as inspect_mod

    def boom(*a, **k):
        raise OSError(errno.EISDIR, os.strerror(errno.EISDIR), "/some/dir")

    monkeypatch.setattr(inspect_mod, "summarize_dataset", boom)
    rc, _, err = run_cli(capsys, "inspect", "--data", dataset)
    line = one_error_line(err)
    assert rc == 1 and "/some/dir" in line and "EISDIR" in line


def test_interrupted_atomic_write_leaves_old_file_and_no_temp(tmp_path, monkeypatch):
    target = tmp_path / "f.bin"
    target.write_bytes(b"old")

    def interrupted(fd, data):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "write", interrupted)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_bytes(target, b"new")
    monkeypatch.undo()
    assert target.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["f.bin"]


# ------------------------------------------------------------------------------ interruptions, locks

def test_ctrl_c_with_two_workers_leaves_no_temp(tmp_path):
    """Ctrl-C while the pool's workers hold finished temp shards: the main process is parked by the
    fault hook right after its first shard's rename (so the interrupt lands at a known point, with
    the other worker's shard in flight or done as a temp file)."""
    out = tmp_path / "ds"
    marker = tmp_path / "paused"
    env = {**os.environ, "OMNIBENCH_FAULT": "pause:shard-renamed", "OMNIBENCH_FAULT_MARKER": str(marker)}
    cmd = [sys.executable, "-m", "omnibench", *RENDER, "--out", str(out), "--workers", "2",
           "--groups-per-scene", "3"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None and not marker.exists():
            time.sleep(0.05)
        assert marker.exists() and proc.poll() is None, "render never reached the fault point"
        time.sleep(1.0)  # let the other worker finish its shard into a temp file
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(60)
        err = proc.stderr.read().decode()
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stderr.close()
    assert rc == 130 and "interrupted" in err and "Traceback" not in err
    assert temps_under(out) == []
    assert cli([*RENDER, "--out", str(out), "--groups-per-scene", "3"]) == 0 and verify_dataset(out).ok


def test_second_render_into_a_locked_folder_says_it_is_in_use(tmp_path, capsys):
    out = tmp_path / "ds"
    out.mkdir()
    with folder_lock(out):
        rc, _, err = run_cli(capsys, *RENDER, "--out", out)
    line = one_error_line(err)
    assert rc == 2 and "in use" in line and str(os.getpid()) in line
    assert not (out / "manifest.json").exists()
    assert run_cli(capsys, *RENDER, "--out", out)[0] == 0  # released with the holder


@pytest.mark.parametrize("argv", [
    ["train", "--data", "{absent}", "--out", "{tmp}/run"],
    ["eval", "--method", "sgbm", "--data", "{absent}", "--out", "{tmp}/ev"],
    ["figures", "--method", "sgbm", "--data", "{absent}", "--out", "{tmp}/fig"],
    ["verify", "--data", "{absent}"],
    ["infer", "--checkpoint", "{absent}/w.safetensors", "--calib", "{absent}/chain.yaml",
     "--image", "cam0={absent}/a.png", "--out", "{tmp}/inf"],
    ["export", "--checkpoint", "{absent}/w.safetensors", "--onnx", "{tmp}/onnx/m.onnx"],
    ["eval", "--method", "sgbm", "--data", "{absent}", "--out", "{tmp}/ev", "--leaderboard", "{tmp}/lb/x.csv",
     "--save-predictions", "{tmp}/pred"],
], ids=lambda a: " ".join(a[:1] + [x for x in a if x in ("--leaderboard",)]))
def test_an_error_before_any_progress_is_the_whole_output_with_bars_on(tmp_path, capsys, argv):
    # progress bars are on (no -q/--no-progress): a bar drawn before the inputs are checked would
    # leave an empty bar in front of the error line; no output folder is made for a run that fails
    args = [a.format(absent=tmp_path / "absent", tmp=tmp_path) for a in argv]
    rc, out, err = run_cli(capsys, *args)
    assert rc == 2 and not out
    assert err.strip() == one_error_line(err), err
    assert sorted(p.name for p in tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------ fuzz

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

FUZZ = settings(max_examples=40, derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def _mutations():
    flips = st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(1, 255)), min_size=1, max_size=8)
    return st.one_of(st.tuples(st.just("truncate"), st.floats(0, 1, exclude_max=True)),
                     st.tuples(st.just("flip"), flips))


def _mutate(data: bytes, how) -> bytes:
    kind, arg = how
    if kind == "truncate":
        return data[: int(arg * len(data))]
    out = bytearray(data)
    for pos, x in arg:
        out[int(pos * len(out))] ^= x
    return bytes(out)


def _read_everything(root: Path) -> None:
    reader = open_dataset(root)
    for i in range(len(reader)):
        reader[i]


@FUZZ
@given(how=_mutations())
def test_fuzz_manifest_reader(dataset, tmp_path_factory, how):
    root = tmp_path_factory.mktemp("fm")
    shutil.copytree(dataset, root, dirs_exist_ok=True)
    good = (root / "manifest.json").read_bytes()
    (root / "manifest.json").write_bytes(_mutate(good, how))
    try:
        _read_everything(root)
        verify_dataset(root, decode=False)
    except InputError as e:
        assert str(root) in str(e)


@FUZZ
@given(how=_mutations())
def test_fuzz_shard_reader(dataset, tmp_path_factory, how):
    root = tmp_path_factory.mktemp("fs")
    shutil.copytree(dataset, root, dirs_exist_ok=True)
    name = sorted(load_manifest(root)["shards"])[0]
    shard = root / "shards" / name
    shard.write_bytes(_mutate(shard.read_bytes(), how))
    try:
        _read_everything(root)
    except InputError as e:
        assert name in str(e)
    report = verify_dataset(root)  # never raises for damage
    assert report.ok or any(p.shard == name for p in report.corrupt)
