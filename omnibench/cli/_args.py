"""Argument helpers shared by the command modules (not a command: the leading underscore keeps it
out of the sub-command discovery)."""

from __future__ import annotations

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
