"""One help style for every ``omnibench`` command (not a command: the leading underscore keeps it
out of the sub-command discovery).

:class:`Parser` is the parser class of the whole command tree: sub-parsers inherit it, and it
forces :class:`HelpFormatter` whatever ``formatter_class`` a command module passes, so an option
added anywhere later follows the same rules without per-option work:

- an option's default is shown once, as ``(default: X)``, unless its help already says
  ``default`` (then the help's own wording stands); ``None``/``False``/empty defaults are not shown;
- a required option ends with ``(required)``;
- a description or epilog paragraph written on one line is wrapped to the terminal; a paragraph
  written over several lines (examples, lists) is kept as written.
"""

from __future__ import annotations

import argparse
import textwrap


def _default_worth_showing(default) -> bool:
    if default is None or default is False or default is argparse.SUPPRESS:
        return False
    return not (isinstance(default, (str, list, tuple, dict)) and len(default) == 0)


class HelpFormatter(argparse.HelpFormatter):
    def _fill_text(self, text: str, width: int, indent: str) -> str:
        out = []
        for para in text.strip("\n").split("\n\n"):
            lines = para.split("\n")
            if len(lines) == 1 and not para.startswith(" "):
                out.append(textwrap.fill(para, width, initial_indent=indent, subsequent_indent=indent))
            else:
                out.append("\n".join(indent + line for line in lines))
        return "\n\n".join(out)

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if text is argparse.SUPPRESS:
            return text
        if action.option_strings and action.required and "required" not in text:
            text += " (required)"
        shows_default = "default" in text.lower()
        if action.option_strings and not shows_default and action.nargs != 0 and _default_worth_showing(action.default):
            text += " (default: %(default)s)"
        return text


class Parser(argparse.ArgumentParser):
    """ArgumentParser with :class:`HelpFormatter` forced on itself and on every sub-parser."""

    def __init__(self, *args, **kwargs):
        kwargs["formatter_class"] = HelpFormatter
        super().__init__(*args, **kwargs)


def add_output_options(parser: argparse.ArgumentParser, progress: bool = True, quiet_help: str | None = None) -> None:
    """``-q/--quiet`` and (with ``progress``) ``--no-progress``, the same on every long command;
    ``quiet_help`` replaces the standard help of ``-q`` where the command's quiet means more."""
    g = parser.add_argument_group("output")
    g.add_argument("-q", "--quiet", action="store_true",
                   help=quiet_help or ("print only results, warnings and errors"
                                       + (" (implies --no-progress)" if progress else "")))
    if progress:
        g.add_argument("--no-progress", action="store_true", help="no progress bars")


def show_progress(args) -> bool:
    """Whether the command should draw progress bars."""
    return not (getattr(args, "quiet", False) or getattr(args, "no_progress", False))


def info(args, *parts, **kwargs) -> None:
    """Print an informational line unless ``--quiet``; with ``--json`` it goes to stderr, so stdout
    stays one JSON document."""
    import sys

    if not getattr(args, "quiet", False):
        print(*parts, **kwargs, file=sys.stderr if getattr(args, "json", False) else sys.stdout)


def _jsonable(obj):
    import dataclasses

    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    if isinstance(obj, (set, frozenset, tuple)):
        return list(obj)
    return str(obj)


def print_json(obj) -> None:
    """Print ``obj`` as indented JSON (dataclasses as objects; paths and other values as strings)."""
    import json

    print(json.dumps(obj, indent=1, default=_jsonable))
