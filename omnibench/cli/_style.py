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


class LazyBar:
    """A tqdm progress bar drawn at its first update, so that an error raised before any progress (a
    bad path, a refused output) is the command's only output. ``enabled``: whether to draw at all
    (:func:`show_progress`); the keywords go to ``tqdm``. Use as a context manager, or call
    :meth:`close`, which is a no-op for a bar never drawn."""

    def __init__(self, enabled: bool, **tqdm_kwargs):
        self._kwargs = {"dynamic_ncols": True, **tqdm_kwargs, "disable": not enabled}
        self._bar = None

    def _drawn(self):
        if self._bar is None:
            from tqdm import tqdm

            self._bar = tqdm(**self._kwargs)
        return self._bar

    def show(self, n: int, total: int | None = None, postfix: str | dict | None = None) -> None:
        """Set the count to ``n`` (of ``total``, when given) and the text after the bar."""
        bar = self._drawn()
        if total is not None and bar.total != total:
            bar.total = total
        bar.n = n
        if isinstance(postfix, dict):
            bar.set_postfix(postfix, refresh=False)
        elif postfix is not None:
            bar.set_postfix_str(postfix, refresh=False)
        bar.refresh()

    def update(self, k: int = 1) -> None:
        self._drawn().update(k)

    def write(self, text: str) -> None:
        """Print a line above the bar (or plainly, before the bar is drawn)."""
        from tqdm import tqdm

        (self._bar.write if self._bar is not None else tqdm.write)(text)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
