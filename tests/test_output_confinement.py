"""Outputs of every writing command stay where they belong: lock files never write through a planted
link, empty output paths are refused, outputs never land on the inputs (photos, camchains, scene
lists), leaderboards keep the columns users add and survive concurrent appends, and a foreign or
unwritable output is found before the work. The "Outputs" rows of docs/robustness.md."""

from __future__ import annotations

import csv
import errno
import multiprocessing
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from omnibench.cli import main as cli
from omnibench.errors import InputError
from omnibench.fs.lock import file_lock, folder_lock, sidecar_lock_path
from cli_helpers import files_under, one_error_line, run_cli

RENDER = ["render", "--scenes", "demo:0", "--groups-per-scene", "1", "--height", "16", "--seed", "2",
          "--no-progress"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("outputs") / "ds"
    assert cli([*RENDER, "--out", str(out)]) == 0
    return out


@pytest.fixture
def ds(dataset, tmp_path):
    copy = tmp_path / "ds"
    shutil.copytree(dataset, copy)
    return copy


EVAL = ["eval", "--method", "sgbm", "--no-progress"]


# ------------------------------------------------------------------------------ lock files

def test_render_resume_never_writes_through_a_lock_file_link(ds, tmp_path, capsys):
    victim = tmp_path / "victim.txt"
    victim.write_text("the user's file\n")
    lock = ds / ".omnibench.lock"
    lock.unlink(missing_ok=True)
    lock.symlink_to(victim)
    rc, _, err = run_cli(capsys, *RENDER, "--out", ds)
    line = one_error_line(err)
    assert rc == 2 and str(lock) in line and "symbolic link" in line
    assert victim.read_text() == "the user's file\n"


def _hard_link(folder: Path, victim: Path) -> None:
    os.link(victim, folder / ".omnibench.lock")


def _user_file(folder: Path, victim: Path) -> None:
    (folder / ".omnibench.lock").write_text("my notes, not a pid\n")


def _fifo(folder: Path, victim: Path) -> None:
    os.mkfifo(folder / ".omnibench.lock")


@pytest.mark.parametrize("plant, expected", [(_hard_link, "hard links"), (_user_file, "other than a process id"),
                                             (_fifo, "not a regular file")])
def test_lock_file_that_is_not_omnibench_s_own_is_refused_untouched(tmp_path, plant, expected):
    folder = tmp_path / "out"
    folder.mkdir()
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    plant(folder, victim)
    before = (folder / ".omnibench.lock").read_text() if expected != "not a regular file" else None
    with pytest.raises(InputError, match=expected):
        with folder_lock(folder):
            pass
    assert victim.read_text() == "keep me"
    if before is not None:
        assert (folder / ".omnibench.lock").read_text() == before


def test_lock_file_of_a_finished_run_is_reused(tmp_path):
    folder = tmp_path / "out"
    folder.mkdir()
    with folder_lock(folder) as path:
        assert path.read_text() == str(os.getpid())
    (folder / ".omnibench.lock").write_text("12345\n")  # a pid left by an earlier run
    with folder_lock(folder) as path:
        assert path.read_text() == str(os.getpid())


# ------------------------------------------------------------------------------ empty output paths

def _empty_cases(dataset: Path, tmp: Path) -> list[list]:
    calib = tmp / "rig.yaml"
    calib.write_text("cam0:\n  camera_model: pinhole\n  intrinsics: [8, 8, 7.5, 7.5]\n  distortion_model: none\n"
                     "  distortion_coeffs: []\n  resolution: [16, 16]\n")
    return [
        ["figures", "--method", "sgbm", "--data", dataset, "--out", "", "--figures", "1", "--no-progress"],
        ["tables", "--out", ""],
        ["infer", "--checkpoint", tmp / "none.safetensors", "--calib", calib, "--image", f"cam0={tmp / 'a.png'}",
         "--out", "", "--no-progress"],
        ["scenes", "export", "--scenes", "demo:0", "--out", ""],
        ["scenes", "list", "--scenes", "demo:0", "--write-list", ""],
        [*EVAL, "--data", dataset, "--out", tmp / "ev", "--save-predictions", ""],
        [*EVAL, "--data", dataset, "--out", tmp / "ev", "--leaderboard", ""],
        ["export", "--model-size", "tiny", "--onnx", ""],
    ]


@pytest.mark.parametrize("case", range(8))
@pytest.mark.parametrize("empty", ["", "  "])
def test_empty_output_path_is_refused_and_nothing_is_written(dataset, tmp_path, capsys, monkeypatch, case, empty):
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    argv = [empty if a == "" else a for a in _empty_cases(dataset, tmp_path)[case]]
    monkeypatch.chdir(cwd)
    rc, _, err = run_cli(capsys, *argv)
    line = one_error_line(err)
    assert rc == 2 and "is empty" in line, argv
    assert list(cwd.iterdir()) == [] and not (tmp_path / "ev" / "per_group.csv").exists()


# ------------------------------------------------------------------------------ infer: outputs onto inputs

@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    torch = pytest.importorskip("torch")
    from omnibench.model import build_model
    from omnibench.model.checkpoint import save_checkpoint

    torch.manual_seed(0)
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.safetensors", build_model("tiny", "aha"))


def _rig(folder: Path, photo_name: str = "photo.png", calib_name: str = "camchain.yaml") -> tuple[Path, Path]:
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    calib = folder / calib_name
    calib.write_text("cam0:\n  camera_model: pinhole\n  intrinsics: [20, 20, 23.5, 15.5]\n  distortion_model: none\n"
                     "  distortion_coeffs: []\n  resolution: [48, 32]\n")
    photo = folder / photo_name
    rng = np.random.default_rng(0)
    assert cv2.imwrite(str(photo), rng.integers(0, 255, (32, 48, 3), dtype=np.uint8))
    return photo, calib


@pytest.mark.parametrize("where", ["photo", "calib", "photo-link"])
def test_infer_outputs_never_overwrite_its_photo_or_camchain(tiny_checkpoint, tmp_path, capsys, where):
    out = tmp_path / "out"
    if where == "photo":
        photo, calib = _rig(out, photo_name="cam0_erp.png")
    elif where == "calib":
        photo, calib = _rig(out, calib_name="info.json")
    else:  # the photo elsewhere, reached through a link whose name infer writes
        photo, calib = _rig(tmp_path / "rig")
        out.mkdir()
        (out / "cam0_depth.png").symlink_to(photo)
        photo = out / "cam0_depth.png"
    before = files_under(tmp_path)
    rc, _, err = run_cli(capsys, "infer", "--checkpoint", tiny_checkpoint, "--calib", calib, "--image",
                         f"cam0={photo}", "--height", "32", "--out", out, "--no-progress")
    line = one_error_line(err)
    assert rc == 2 and "is the input" in line and ("--calib" if where == "calib" else "--image cam0") in line
    assert files_under(tmp_path) == before  # refused before anything is written


def test_infer_beside_its_photos_still_works(tiny_checkpoint, tmp_path, capsys):
    out = tmp_path / "out"
    photo, calib = _rig(out)
    before = photo.read_bytes(), calib.read_bytes()
    rc, _, _ = run_cli(capsys, "infer", "--checkpoint", tiny_checkpoint, "--calib", calib, "--image",
                       f"cam0={photo}", "--height", "32", "--out", out, "--no-progress")
    assert rc == 0 and (out / "cam0_erp.png").is_file() and (out / "info.json").is_file()
    assert (photo.read_bytes(), calib.read_bytes()) == before


# ------------------------------------------------------------------------------ scenes list --write-list

def test_write_list_never_replaces_an_input_list(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "lists").mkdir()
    inner = tmp_path / "lists" / "inner.txt"
    inner.write_text("demo:2  # the third\n")
    outer = tmp_path / "scenes.txt"
    outer.write_text("# my scenes\ndemo:0\ndemo:1\n@lists/inner.txt\n")
    (tmp_path / "link.txt").symlink_to(outer)
    before = files_under(tmp_path)
    for spec, target in (("@scenes.txt", "scenes.txt"), ("@scenes.txt", "lists/../scenes.txt"),
                         ("@link.txt", "scenes.txt"), ("@scenes.txt", "link.txt"),
                         ("demo:5,@scenes.txt", str(inner))):
        rc, _, err = run_cli(capsys, "scenes", "list", "--scenes", spec, "--write-list", target)
        line = one_error_line(err)
        assert rc == 2 and "is the input scene list" in line, (spec, target)
    assert files_under(tmp_path) == before
    rc, _, _ = run_cli(capsys, "scenes", "list", "--scenes", "@link.txt", "--write-list", "ids.txt")
    assert rc == 0 and (tmp_path / "ids.txt").read_text() == "demo_0000\ndemo_0001\ndemo_0002\n"


def test_write_list_never_replaces_a_scene_file(tmp_path, capsys):
    from scene_fixtures import unit_quad_glb

    mesh = unit_quad_glb(tmp_path / "room.glb", np.full((4, 4, 3), 128, np.uint8))
    before = mesh.read_bytes()
    rc, _, err = run_cli(capsys, "scenes", "list", "--scenes", f"mesh:{mesh}", "--write-list", mesh)
    assert rc == 2 and "is the input scene" in one_error_line(err)
    assert mesh.read_bytes() == before


# ------------------------------------------------------------------------------ leaderboards

def test_eval_keeps_the_columns_a_user_added_to_the_leaderboard(dataset, tmp_path, capsys):
    lb = tmp_path / "mylb.csv"
    assert run_cli(capsys, *EVAL, "--data", dataset, "--out", tmp_path / "ev1", "--leaderboard", lb)[0] == 0
    with open(lb, newline="") as f:
        rows = list(csv.DictReader(f))
    header = list(rows[0]) + ["my_notes"]
    rows[0]["my_notes"] = "run on the old disk, see log 7"
    with open(lb, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=header)
        w.writeheader()
        w.writerows(rows)
    assert run_cli(capsys, *EVAL, "--data", dataset, "--out", tmp_path / "ev2", "--leaderboard", lb,
                   "--max-range", "5")[0] == 0
    with open(lb, newline="") as f:
        reader = csv.DictReader(f)
        got = list(reader)
    assert reader.fieldnames[-1] == "my_notes" and len(got) == 2
    assert got[0]["my_notes"] == "run on the old disk, see log 7" and got[1]["my_notes"] == ""
    assert got[0]["run_id"] == rows[0]["run_id"] and got[1]["range_cap"] == "5.0"


def _append_one(lb: str, k: int, barrier) -> None:
    from omnibench.eval.leaderboard import append_rows

    barrier.wait()
    append_rows(lb, [{"method": "sgbm", "abs_rel": str(0.1 + k), "run_id": f"run{k:02d}", "notes": f"process {k}"}])


def test_sixteen_concurrent_appends_all_land(tmp_path):
    lb = tmp_path / "shared.csv"
    ctx = multiprocessing.get_context("fork")
    barrier = ctx.Barrier(16)
    procs = [ctx.Process(target=_append_one, args=(str(lb), k, barrier)) for k in range(16)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
    assert [p.exitcode for p in procs] == [0] * 16
    from omnibench.eval.leaderboard import read_leaderboard

    rows = read_leaderboard(lb)
    assert sorted(r["run_id"] for r in rows) == [f"run{k:02d}" for k in range(16)]
    assert {r["notes"] for r in rows} == {f"process {k}" for k in range(16)}
    assert sorted(p.name for p in tmp_path.iterdir()) == [sidecar_lock_path(lb).name, "shared.csv"]


def test_leaderboard_lock_waits_for_the_holder(tmp_path):
    lb = tmp_path / "lb.csv"
    with file_lock(lb):
        with pytest.raises(InputError, match="locked by another process"):
            with file_lock(lb, timeout_s=0.2):
                pass
    with file_lock(lb, timeout_s=0.2):  # free again
        pass


def _huge_cell(path: Path) -> None:
    path.write_text("method,abs_rel,notes\nsgbm,0.1," + "x" * 200_000 + "\n")


@pytest.mark.parametrize("content, expected", [
    ("name,score\nalice,3\n", "not an omnibench leaderboard"),
    (b"\xff\xfe\x00garbage\x89PNG\r\n", "not a UTF-8 text"),
    (_huge_cell, "field larger than field limit"),
    ("method,abs_rel\nsgbm,0.1,extra\n", "more cells than the header"),
])
def test_eval_refuses_a_foreign_leaderboard_before_evaluating(dataset, tmp_path, capsys, content, expected):
    lb = tmp_path / "lb.csv"
    if callable(content):
        content(lb)
    elif isinstance(content, bytes):
        lb.write_bytes(content)
    else:
        lb.write_text(content)
    before = lb.read_bytes()
    rc, _, err = run_cli(capsys, *EVAL, "--data", dataset, "--out", tmp_path / "ev", "--leaderboard", lb)
    line = one_error_line(err)
    assert rc == 2 and str(lb) in line and expected in line
    assert not (tmp_path / "ev" / "per_group.csv").exists()  # before the evaluation
    assert lb.read_bytes() == before


def test_tables_reads_an_oversized_leaderboard_cell_as_one_line(tmp_path, capsys):
    lb = tmp_path / "lb.csv"
    _huge_cell(lb)
    rc, _, err = run_cli(capsys, "tables", "--leaderboard", lb, "--out", tmp_path / "t")
    line = one_error_line(err)
    assert rc == 2 and f"{lb}, line 2:" in line and "field larger than field limit" in line


def test_eval_resume_with_an_oversized_per_group_cell_is_one_line(dataset, tmp_path, capsys):
    ev = tmp_path / "ev"
    assert run_cli(capsys, *EVAL, "--data", dataset, "--out", ev, "--no-leaderboard")[0] == 0
    per_group = ev / "per_group.csv"
    with open(per_group, "a") as f:
        f.write("sgbm," + "y" * 200_000 + "\n")
    rc, _, err = run_cli(capsys, *EVAL, "--data", dataset, "--out", ev, "--no-leaderboard")
    line = one_error_line(err)
    assert rc == 2 and str(per_group) in line and "field larger than field limit" in line


def _fail_creating_under(monkeypatch, folder: Path, code: int = errno.EACCES) -> None:
    """Creating a file under ``folder`` with ``os.open`` fails with ``code`` (no root-proof chmod needed)."""
    real_open = os.open
    folder = os.path.abspath(folder)

    def open_(path, flags, *a, **k):
        p = os.path.abspath(os.fspath(path))
        if flags & os.O_CREAT and (p == folder or p.startswith(folder + os.sep)):
            raise OSError(code, os.strerror(code), os.fspath(path))
        return real_open(path, flags, *a, **k)

    monkeypatch.setattr(os, "open", open_)


def test_eval_finds_an_unwritable_leaderboard_folder_before_evaluating(dataset, tmp_path, capsys, monkeypatch):
    shared = tmp_path / "shared"
    shared.mkdir()
    _fail_creating_under(monkeypatch, shared, errno.EROFS)
    rc, _, err = run_cli(capsys, *EVAL, "--data", dataset, "--out", tmp_path / "ev", "--leaderboard",
                         shared / "lb.csv")
    line = one_error_line(err)
    assert rc == 1 and str(shared) in line and "EROFS" in line
    assert not (tmp_path / "ev" / "per_group.csv").exists()


def test_export_finds_an_unwritable_output_before_exporting(tmp_path, capsys, monkeypatch):
    pytest.importorskip("onnx")
    pytest.importorskip("torch")
    import omnibench.deploy.onnx_export as onnx_export

    exported = []
    monkeypatch.setattr(onnx_export, "_export_fp32", lambda *a, **k: exported.append(a))
    dst = tmp_path / "ro"
    dst.mkdir()
    _fail_creating_under(monkeypatch, dst)
    rc, _, err = run_cli(capsys, "export", "--model-size", "tiny", "--frames", "2", "--height", "16",
                         "--onnx", dst / "tiny.onnx")
    line = one_error_line(err)
    assert rc == 1 and str(dst) in line and "EACCES" in line
    assert exported == [] and list(dst.iterdir()) == []


def _time_one(path: str, k: int, barrier) -> None:
    from omnibench.bench.timings_table import TimingRow, append_timing

    row = TimingRow(method=f"m{k:02d}", variant="", preset="", weights="random", backend="torch", device="cpu",
                    precision="fp32", frames=4, height=32, width=64, warmup=0, iters=1, median_ms=1.0 + k,
                    p90_ms=1.0 + k, mean_ms=1.0 + k, std_ms=0.0, fps=1000.0 / (1 + k), e2e_median_ms=None,
                    e2e_p90_ms=None, e2e_mean_ms=None, peak_mem_mb=None, threads=1, driver="", versions="{}",
                    power_mode="", source="measured", date="2026-01-01", git_commit="")
    barrier.wait()
    append_timing(row, path)


def test_sixteen_concurrent_timings_appends_all_land(tmp_path):
    from omnibench.bench.timings_table import read_timings

    path = tmp_path / "timings.csv"
    ctx = multiprocessing.get_context("fork")
    barrier = ctx.Barrier(16)
    procs = [ctx.Process(target=_time_one, args=(str(path), k, barrier)) for k in range(16)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
    assert [p.exitcode for p in procs] == [0] * 16
    assert sorted(r.method for r in read_timings(path)) == [f"m{k:02d}" for k in range(16)]
