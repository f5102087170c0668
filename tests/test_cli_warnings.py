"""The command line shows a library warning as one line ``warning: MESSAGE`` on stderr (no file:line,
no source line), and a render shows each distinct warning its workers raised once per scene file,
however many workers loaded the scene."""

import os
import subprocess
import sys
import warnings
from pathlib import Path

from omnibench.cli import main

REPO = Path(__file__).resolve().parents[1]
SKIPPED = "skipped 1 face(s) with fewer than 3 corners"


def _floor_with_a_bad_face(folder: Path) -> Path:
    """A 10 m floor quad (Z-up, metres) and one two-corner face the OBJ loader skips with a MeshWarning."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "floor.obj"
    path.write_text("v -5 -5 0\nv 5 -5 0\nv 5 5 0\nv -5 5 0\nf 1 2 3 4\nf 1 2\n")
    return path


def _render_args(mesh: Path, out: Path, workers: int) -> list[str]:
    return ["render", "--scenes", f"mesh:{mesh}", "--groups-per-scene", "2", "--groups-per-shard", "1",
            "--height", "16", "--workers", str(workers), "--no-progress", "--out", str(out)]


def test_render_workers_warning_shows_once_as_one_line(tmp_path):
    mesh = _floor_with_a_bad_face(tmp_path / "scene")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)}
    # -W always: Python's once-per-location registry must not be what makes it "once"
    r = subprocess.run([sys.executable, "-W", "always", "-m", "omnibench", *_render_args(mesh, tmp_path / "ds", 2)],
                       capture_output=True, text=True, env=env, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if SKIPPED in ln]
    # two shards, two workers: both load the scene and both raise the warning
    assert lines == [f"warning: OBJ file {mesh}: {SKIPPED}"], r.stderr
    assert "MeshWarning" not in r.stderr and "warnings.warn" not in r.stderr


def test_in_process_render_and_library_warnings_are_one_line(tmp_path, capsys):
    mesh = _floor_with_a_bad_face(tmp_path / "scene")
    assert main(_render_args(mesh, tmp_path / "ds", 1)) == 0
    err = capsys.readouterr().err
    assert [ln for ln in err.splitlines() if SKIPPED in ln] == [f"warning: OBJ file {mesh}: {SKIPPED}"]
    # the hook is the command's only: afterwards Python's own format is back
    assert warnings.showwarning.__module__ != "omnibench.cli"
