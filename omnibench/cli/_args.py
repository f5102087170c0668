"""Argument helpers shared by the command modules (not a command: the leading underscore keeps it
out of the sub-command discovery)."""

from __future__ import annotations

import argparse

from omnibench.errors import InputError


def key_values(items, flag: str, form: str = "KEY=VALUE") -> dict[str, str]:
    """Parse repeated ``KEY=VALUE`` options into a dict; malformed or repeated keys are an error
    naming ``flag``."""
    out: dict[str, str] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise InputError(f"{flag} {item!r}: expected {form}")
        if key in out:
            raise InputError(f"{flag}: {key} given twice")
        out[key] = value
    return out


def add_dataset_option(parser: argparse.ArgumentParser, help: str = "dataset folder (manifest.json + shards/)") -> None:
    """``--data DIR``, the dataset option of every command; the older positional ``DIR`` stays
    accepted (hidden from the help)."""
    parser.add_argument("--data", metavar="DIR", help=f"{help} (required)")
    parser.add_argument("path", nargs="?", help=argparse.SUPPRESS)


def dataset_path(args) -> str:
    """The dataset folder given as ``--data DIR`` or as the positional ``DIR``."""
    if args.data and args.path and args.data != args.path:
        raise InputError(f"two datasets given: --data {args.data} and {args.path}; give one")
    if not (args.data or args.path):
        raise InputError("pass --data DIR (the dataset folder)")
    return args.data or args.path
