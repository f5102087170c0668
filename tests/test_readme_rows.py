"""README.md's "What you type" table, run as written: every row one after another in one folder.

Each command is taken from the table exactly as spelt and run in-process (``omnibench.cli.main``), in
table order, so rows that feed each other (render -> train -> eval -> tables) must agree on their
paths. Only sizes are shrunk, by appending options the command accepts (:data:`SHRINK`; argparse keeps
the last value). Inputs no row makes (a mesh, a camchain and photos, your own predictions) are
created by the test. Rows needing licensed data or a GPU are listed in :data:`SKIPPED` with the
reason; they are still parsed by the real argument parser, so an option the CLI lost fails here too.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import shlex
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"

#: Rows not run here, each with why (exact command text as the README spells it).
SKIPPED = {
    "omnibench render --preset s2d3ds-zeroshot --out renders/s2d3ds --dry-run":
        "licensed data: Stanford 2D-3D-S under OMNIBENCH_S2D3DS_ROOT",
    "omnibench train --recipe paper --data renders/hm3d-train --out runs/paper":
        "licensed data: a dataset rendered from HM3D",
    "omnibench render --preset hm3d-zeroshot-train --extra-scenes mesh:exports/ --out renders/zeroshot":
        "licensed data: HM3D under OMNIBENCH_HM3D_ROOT",
    "omnibench bench --method fastvidar --model-size base --variant aha --device cuda --precision fp16":
        "GPU: --device cuda",
    "scripts/orin_nx.sh":
        "Jetson Orin NX: runs trtexec on the device",
    'omnibench bench import-trtexec --times times.json --device "Jetson Orin NX 16GB" --power-mode MAXN':
        "Jetson Orin NX: reads the times.json that scripts/orin_nx.sh writes there",
}

#: Options appended to shrink a command's work (sizes only; the command's own options).
SHRINK = {
    "render": ["--height", "32", "--groups-per-scene", "1", "--max-scenes", "1"],
    "train": ["--epochs", "1", "--batch-size", "1", "--max-steps", "1"],
    "complexity": ["--height", "32", "--model-size", "tiny"],
    "eval": ["--limit", "1"],
    "figures": ["--figures", "1", "--limit", "1"],
    "export": ["--model-size", "tiny", "--height", "32"],
    "convert": ["--height", "32"],
    "infer": ["--height", "32"],
}


def readme_rows() -> list[tuple[str, list[str]]]:
    """(task, commands) of each row of the "What you type" table; a command is a code span starting
    with ``omnibench `` or ``scripts/``."""
    text = README.read_text()
    section = text.split("## What you type", 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in section.splitlines():
        if not line.startswith("|") or set(line) <= set("|-: "):
            continue
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells[0] == "task":
            continue
        spans = re.findall(r"`([^`]+)`", cells[1])
        rows.append((cells[0], [c for c in spans if c.startswith(("omnibench ", "scripts/"))]))
    return rows


def _commands() -> list[str]:
    return [c for _, cmds in readme_rows() for c in cmds]


def test_the_table_is_found_and_every_skip_is_a_row():
    rows = readme_rows()
    assert len(rows) >= 15 and all(task for task, _ in rows)
    cmds = _commands()
    assert len(cmds) >= 20
    stale = set(SKIPPED) - set(cmds)
    assert not stale, f"SKIPPED names commands the README no longer has: {stale}"
    for c in cmds:
        assert "..." not in c, f"README row is not a command one can type: {c}"


@pytest.mark.parametrize("cmd", sorted(SKIPPED))
def test_skipped_rows_still_parse(cmd):
    """A skipped row cannot run here, but its options must still exist."""
    if cmd.startswith("scripts/"):
        assert (ROOT / cmd.split()[0]).is_file()
        return
    from omnibench.cli import build_parser

    args = build_parser().parse_args(shlex.split(cmd)[1:])
    assert getattr(args, "func", None) is not None


# --------------------------------------------------------------------------- inputs no row makes

def _write_meshes(folder: Path) -> None:
    """room.glb: a closed 4 x 3 x 5 m box; yard.glb: open ground with three 2 m blocks (glTF Y-up, metres)."""
    import trimesh

    room = trimesh.creation.box(extents=[4.0, 3.0, 5.0])
    room.apply_translation([0.0, 1.5, 0.0])
    room.invert()  # faces look inwards
    room.visual.vertex_colors = np.tile([200, 180, 150, 255], (len(room.vertices), 1)).astype(np.uint8)
    room.export(folder / "room.glb")
    parts = [trimesh.creation.box(extents=[20.0, 0.1, 20.0])]
    parts[0].apply_translation([0.0, -0.05, 0.0])
    for x, z in ((3.0, 2.0), (-4.0, 1.0), (1.0, -5.0)):
        block = trimesh.creation.box(extents=[1.0, 2.0, 1.0])
        block.apply_translation([x, 1.0, z])
        parts.append(block)
    yard = trimesh.util.concatenate(parts)
    yard.visual.vertex_colors = np.tile([90, 160, 80, 255], (len(yard.vertices), 1)).astype(np.uint8)
    yard.export(folder / "yard.glb")


def _write_rig(folder: Path) -> None:
    """camchain.yaml (Kalibr: two back-to-back 64 x 64 equidistant fisheyes, 4 cm apart) and photos."""
    import cv2

    cam = ("  camera_model: pinhole\n  distortion_model: equidistant\n  intrinsics: [16.7, 16.7, 31.5, 31.5]\n"
           "  distortion_coeffs: [0.0, 0.0, 0.0, 0.0]\n  resolution: [64, 64]\n")
    # T_cn_cnm1 = cam0 -> cam1: cam1 is turned 180 degrees about its y axis and 4 cm behind
    T = [[-1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -0.04], [0.0, 0.0, 0.0, 1.0]]
    rows = "\n".join(f"    - [{', '.join(f'{v:.6f}' for v in row)}]" for row in T)
    (folder / "camchain.yaml").write_text(f"cam0:\n{cam}cam1:\n{cam}  T_cn_cnm1:\n{rows}\n")
    yy, xx = np.mgrid[0:64, 0:64]
    for name, phase in (("cam0.png", 0), ("a.png", 0), ("b.png", 32)):
        img = np.stack([(xx * 4 + phase) % 256, (yy * 4) % 256, ((xx + yy) * 2) % 256], -1).astype(np.uint8)
        cv2.imwrite(str(folder / name), img)


def _write_predictions(folder: Path, data: Path, pred_dir: Path) -> None:
    """Your own predictions in the documented layout, fused ones: view 0's (whole-sphere) ground-truth
    range as each group's ``fused.exr``, which must then score exactly."""
    from omnibench.data import open_dataset
    from omnibench.methods.predictions import fused_path, write_depth_exr

    for g in open_dataset(folder / data).iter_groups():
        path = fused_path(folder / pred_dir, g.group_id)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_depth_exr(path, g.views[0].depth)


def _run(cmd: str) -> tuple[int, str, str]:
    """Exit code, stdout and stderr of one README command run in-process, shrunk by :data:`SHRINK`."""
    from omnibench.cli import main

    argv = shlex.split(cmd)[1:]
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv + SHRINK.get(argv[0], []))
    return rc, out.getvalue(), err.getvalue()


def test_every_row_runs_in_order_in_one_folder(tmp_path, monkeypatch, one_torch_thread):
    monkeypatch.chdir(tmp_path)
    _write_meshes(tmp_path)
    _write_rig(tmp_path)
    ran = []
    for task, cmds in readme_rows():
        for cmd in cmds:
            if cmd in SKIPPED:
                continue
            assert cmd.startswith("omnibench "), f"row {task!r}: {cmd} is neither run nor in SKIPPED"
            argv = shlex.split(cmd)
            if "--pred-dir" in argv:
                data = argv[argv.index("--data") + 1]
                _write_predictions(tmp_path, Path(data), Path(argv[argv.index("--pred-dir") + 1]))
            rc, out, err = _run(cmd)
            assert rc == 0, f"README row {task!r} failed: {cmd}\n{out[-2000:]}\n{err[-2000:]}"
            ran.append((cmd, out))
    assert len(ran) + len(SKIPPED) == len(_commands())

    # what the rows made, where the next rows look for it
    assert (tmp_path / "room.ply").stat().st_size > 0
    for d in ("renders/train", "renders/test", "renders/yard"):
        assert (tmp_path / d / "manifest.json").is_file()
    assert any((tmp_path / "runs/tiny").glob("*.safetensors"))
    assert (tmp_path / "fastvidar.onnx").stat().st_size > 0
    assert (tmp_path / "cam0_erp.png").is_file() and (tmp_path / "cam0_mask.png").is_file()
    assert json.loads((tmp_path / "cam0_camera.json").read_text())["resolution"] == [64, 64]
    assert (tmp_path / "out" / "fused_range.exr").is_file()
    assert any((tmp_path / "results/figures").rglob("*.png"))
    # one leaderboard gathers eval's two methods and the predictions row; the tables read it
    import csv

    with open(tmp_path / "results/leaderboard.csv", newline="") as f:
        board = list(csv.DictReader(f))
    assert {r["method"] for r in board} == {"fastvidar", "sgbm", "predictions"}
    # the ground truth given as predictions scores exactly
    pred = [r for r in board if r["method"] == "predictions"]
    assert len(pred) == 1 and float(pred[0]["abs_rel"]) == 0.0 and float(pred[0]["delta1"]) == 1.0
    assert (tmp_path / "results/tables/main.md").is_file()
    # the first example lists the 1000 training rooms (a header, then one row each)
    listing = next(out for cmd, out in ran if cmd.startswith("omnibench scenes list")).splitlines()
    assert listing[0].startswith("scene_id") and len(listing) == 1001
    assert listing[1].split()[:4] == ["demo_0000", "demo", "train", "demo:0"]
