"""Helpers the hostile-input tests share: one in-process CLI call, its one error line, a tree's bytes."""

from __future__ import annotations

from pathlib import Path

from omnibench.cli import main as cli


def run_cli(capsys, *argv):
    """(exit code, stdout, stderr) of one in-process ``omnibench`` call; never a traceback."""
    capsys.readouterr()
    rc = cli([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return rc, out, err


def one_error_line(err: str) -> str:
    """The one ``error:`` line of a command's stderr (fails when there is none or several)."""
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) == 1, err
    return lines[0]


def files_under(root: Path, skip: tuple[str, ...] = ()) -> dict[str, bytes]:
    """Every file below ``root`` (relative path -> bytes), leaving out the names in ``skip``."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(Path(root).rglob("*"))
            if p.is_file() and p.name not in skip}


def tree(root: Path) -> dict[str, bytes]:
    """:func:`files_under` without the render/train lock file (taking a lock writes a pid into it)."""
    return files_under(root, skip=(".omnibench.lock",))
