"""The ``omnibench`` command: one argparse app; every sub-command lives in its own module here.

A command module defines ``register(subparsers)`` which adds its parser and sets ``func`` to a
function ``(args) -> int`` (the exit code). Modules import heavy libraries (torch, mitsuba) inside
their functions so ``omnibench --help`` stays fast. Library code raises
:class:`omnibench.errors.OmnibenchError`; this front end prints it as one clear line and exits 2
(1 for an OS error: disk full, read-only file system, permissions, a file where a folder belongs).
Warnings (a mesh loader's skipped faces, a prediction treated as missing) are shown as one line
``warning: MESSAGE`` on stderr while a command runs, not in Python's file:line + source format.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys
import warnings

import omnibench
from omnibench.cli._style import Parser
from omnibench.errors import FileOperationError, OmnibenchError


def _os_error_line(e: OSError) -> str:
    """``cannot <operation> <path>: <reason> (<ERRNO>)``; the operation is the innermost omnibench
    function the error came through (e.g. ``contact_sheet``), the best name for it there is."""
    import errno
    import traceback

    frames = [f for f in traceback.extract_tb(e.__traceback__) if "omnibench" in f.filename]
    where = f" (in {frames[-1].name})" if frames else ""
    code = errno.errorcode.get(e.errno or 0, "")
    paths = " -> ".join(str(p) for p in (e.filename, e.filename2) if p is not None) or "(no path given)"
    op = "write" if e.errno in (errno.ENOSPC, errno.EROFS, errno.EDQUOT) else "access"
    return f"cannot {op} {paths}: {e.strerror or e}" + (f" ({code})" if code else "") + where


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """``warnings.showwarning`` for the command line: one line, no source location (the message
    names its file where it has one)."""
    text = " ".join(str(message).split())
    try:
        print(f"warning: {text}", file=file or sys.stderr)
    except OSError:  # stderr closed: a warning is not worth a crash
        pass


class _VersionAction(argparse.Action):
    """``--version``: the package version and, in a git checkout, its commit (looked up only when asked)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        from omnibench.provenance import git_commit

        commit = git_commit()
        print(f"omnibench {omnibench.__version__}" + (f" (commit {commit})" if commit else ""))
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="omnibench",
        description="Omnidirectional multi-fisheye depth: render RGB-D datasets, train and evaluate "
                    "FastViDAR and baselines, time and export models.",
        epilog="Run 'omnibench COMMAND --help' for a command's options; 'omnibench doctor' says what works "
               "on this machine.",
    )
    parser.add_argument("--version", action=_VersionAction, help="print the version (and git commit) and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    modules = []
    for info in pkgutil.iter_modules(__path__):
        if info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"{__name__}.{info.name}")
        if hasattr(mod, "register"):
            modules.append(mod)
    for mod in sorted(modules, key=lambda m: (getattr(m, "ORDER", 100), m.__name__)):
        mod.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0 if args.command is None else 2
    try:
        with warnings.catch_warnings():   # restores showwarning afterwards (main() is also called in-process)
            warnings.showwarning = _show_warning
            return int(args.func(args) or 0)
    except FileOperationError as e:
        print(f"omnibench {args.command}: error: {e}", file=sys.stderr)
        return 1
    except OmnibenchError as e:
        print(f"omnibench {args.command}: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # whoever read our output (`| head`) has gone: stop quietly, as Unix tools do; stdout goes
        # to /dev/null so the interpreter's final flush cannot fail again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except OSError as e:
        # an OS error no library call turned into a FileOperationError: still one line, naming the path
        print(f"omnibench {args.command}: error: {_os_error_line(e)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"omnibench {args.command}: interrupted; finished work is kept, re-run to resume",
              file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
