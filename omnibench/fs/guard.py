"""Outputs never land on inputs, and output paths are checked before any work starts.

:func:`refuse_overlap` refuses an output path equal to an input file, or inside an input folder
(e.g. ``--sheet DS/manifest.json``, ``convert --image b.png --out b.png``, ``--out DS/shards``); the
caller names the input files (a dataset's: :func:`omnibench.data.manifest.dataset_inputs`; a
checkpoint's: :func:`omnibench.model.checkpoint.checkpoint_input`), so this module knows no format.
:func:`output_folder` / :func:`output_file` turn "the output is a file", "the parent is a file" and
"not writable" into one clear error before hours of work, instead of a traceback after them; both
refuse an empty path (``--out ""`` would otherwise mean the working folder).
:func:`check_writable` proves a folder takes a new file before the work whose result goes there.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable, Mapping

from omnibench.errors import FileOperationError, InputError


def _real(p: str | os.PathLike) -> Path:
    return Path(os.path.realpath(os.path.abspath(os.fspath(p))))


def is_within(path: str | os.PathLike, folder: str | os.PathLike) -> bool:
    """True when ``path`` is ``folder`` or lies inside it (symlinks resolved)."""
    p, f = _real(path), _real(folder)
    return p == f or f in p.parents


def refuse_overlap(outputs: Mapping[str, str | os.PathLike | None],
                   inputs: Mapping[str, str | os.PathLike | None]) -> None:
    """Refuse any output (label → path) that is an input file or lies inside an input folder
    (label → path). ``None`` entries are skipped. Paths are compared after resolving symlinks."""
    for olabel, out in outputs.items():
        if out is None:
            continue
        for ilabel, inp in inputs.items():
            if inp is None:
                continue
            if is_within(out, inp):
                what = "is" if _real(out) == _real(inp) else "is inside"
                raise InputError(f"{olabel} {out} {what} the input {ilabel} {inp}; writing there would "
                                 f"destroy it: choose another output path")


def given_path(path: str | os.PathLike | None, flag: str) -> Path:
    """``path`` as a Path; an InputError when it is missing, empty or only whitespace (``Path("")`` is
    the working folder, never what a user meant to write into)."""
    if path is None or not os.fspath(path).strip():
        raise InputError(f"{flag} is empty: give a path to write to")
    return Path(path)


def output_folder(path: str | os.PathLike, flag: str = "--out", create: bool = True) -> Path:
    """``path`` as an output folder: refused when empty, when it (or a parent) is a file; created when
    ``create``."""
    p = given_path(path, flag)
    if p.exists() and not p.is_dir():
        raise InputError(f"{flag} {p}: is a file, not a folder; choose a folder path")
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"{flag} {p}: {parent} is a file, not a folder")
            break
    if create:
        try:
            p.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise FileOperationError(p, "create folder", e) from e
    return p


def output_file(path: str | os.PathLike, flag: str, suffixes: Iterable[str] | None = None,
                create: bool = False) -> Path:
    """``path`` as an output file: refused when it is a folder, its parent is a file, or (with
    ``suffixes``) its extension is not one of them, or the path is empty. The parent folder is made
    only with ``create`` (for a write that follows at once): a check made before the work leaves the
    disk as it is, and the writer makes the folder."""
    p = given_path(path, flag)
    if str(path).endswith(("/", os.sep)) or p.is_dir():
        raise InputError(f"{flag} {p}: is a folder; give a file path")
    if suffixes is not None:
        sfx = tuple(s.lower() for s in suffixes)
        if p.suffix.lower() not in sfx:
            raise InputError(f"{flag} {p}: unsupported extension {p.suffix or '(none)'!r}; use "
                             f"{', '.join(sfx)}")
    output_folder(p.parent, flag=f"{flag} folder", create=create)
    return p


def check_writable(folder: str | os.PathLike) -> None:
    """Create and remove one temp file (omnibench's temp naming) in ``folder``, or, when it does not
    exist yet, in the nearest folder above it that does (where it would be made; nothing is made
    here): a read-only file system, a missing permission or a full inode table is a
    FileOperationError now, not after the work whose result was meant for it."""
    from omnibench.fs.atomic import temp_path_for

    folder = Path(folder)
    while not folder.is_dir() and folder != folder.parent:
        folder = folder.parent
    probe = temp_path_for(folder / "write-probe")
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
    except OSError as e:
        raise FileOperationError(folder, "write in folder", e) from e
    os.close(fd)
    try:
        os.unlink(probe)
    except OSError as e:
        raise FileOperationError(probe, "remove", e) from e


__all__ = ["check_writable", "given_path", "is_within", "output_file", "output_folder", "refuse_overlap"]
