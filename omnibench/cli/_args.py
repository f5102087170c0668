"""Argument helpers shared by the command modules (not a command: the leading underscore keeps it
out of the sub-command discovery)."""

from __future__ import annotations

import argparse

from omnibench.errors import InputError


#: Largest ``--seed``: torch and numpy take any seed of 63 bits.
MAX_SEED = 2**63 - 1


def seed(text: str) -> int:
    """argparse type of ``--seed``: an integer in 0..2**63-1 (torch refuses seeds past 64 bits with
    an overflow deep inside, after the work has started)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid int value: {text!r}") from None
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be an integer in 0..2**63-1, got {text}")
    return value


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
    """``--data DIR``, the dataset option of every command that reads one dataset."""
    parser.add_argument("--data", metavar="DIR", help=f"{help} (required)")


def option_or_positional(option_value, positional_value, flag: str, what: str, usage: str) -> str:
    """The value of an option that may also be given as a positional argument: the one given, or an
    InputError when both differ or neither is given (``usage`` says what to pass)."""
    if option_value and positional_value and option_value != positional_value:
        raise InputError(f"two {what} given: {flag} {option_value} and {positional_value}; give one")
    if not (option_value or positional_value):
        raise InputError(f"pass {usage}")
    return option_value or positional_value


def dataset_path(args) -> str:
    """The dataset folder given as ``--data DIR``; an InputError saying what to pass when it is missing."""
    if not args.data:
        raise InputError("pass --data DIR (the dataset folder)")
    return args.data
