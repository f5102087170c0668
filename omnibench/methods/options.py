"""Per-method ``--option KEY=VALUE`` settings: their types, checked before a method is built.

``omnibench eval --option sgbm_block_size=abc`` or an unknown key (a typo such as ``sgbm_blocksize``)
is an error naming the method, the key and the valid keys, instead of a traceback or a setting
silently ignored. Values arrive as strings from the command line (or as Python values from library
callers) and leave as the declared type. Every method, built-in or plugin, declares its keys where
it registers: ``register_method(name, options={"key": OptionType(...)})``; an entry without
``options`` receives its options unchecked. ``omnibench.methods.registry.check_method_options``
applies a method's declaration.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping

from omnibench.errors import InputError

#: Options every method receives from dedicated flags (``--checkpoint``, ``--device`` ...), not ``--option``.
#: Fusion, splatting and alignment are not among them: they are protocol settings (``EvalConfig``).
COMMON_OPTIONS = ("checkpoint", "weights", "repo", "pred_dir", "device", "threads")
#: Protocol settings that a caller might mistake for method options: refused with a pointer to ``EvalConfig``.
PROTOCOL_SETTINGS = ("fusion", "splat", "align")


#: What a method builds its camera images from: ``resampled`` from the ERP views, or ``native``, each
#: camera's own image (datasets rendered with ``render --native``).
INPUT_SOURCES = ("resampled", "native")


@dataclass(frozen=True)
class OptionType:
    """One setting: ``kind`` int | float | bool | str | choice; bounds for numbers; ``choices``; ``check``
    a predicate with ``rule`` explaining it."""

    kind: str
    help: str = ""
    min: float | None = None
    max: float | None = None
    choices: tuple[str, ...] = ()
    check: Callable[[Any], bool] | None = None
    rule: str = ""

    def describe(self) -> str:
        if self.kind == "choice":
            return "|".join(self.choices)
        bounds = ""
        if self.min is not None or self.max is not None:
            bounds = f" in [{'' if self.min is None else f'{self.min:g}'}, {'' if self.max is None else f'{self.max:g}'}]"
        return self.kind + bounds + (f", {self.rule}" if self.rule else "")

    def parse(self, method: str, key: str, value: Any) -> Any:
        def bad(why: str) -> InputError:
            return InputError(f"--option {key}={value!r} for method {method!r}: {why} (expected {self.describe()})")

        if self.kind == "int":
            if isinstance(value, bool):
                raise bad("not an integer")
            try:
                v: Any = int(value) if not isinstance(value, float) or value.is_integer() else None
            except (TypeError, ValueError):
                v = None
            if v is None:
                raise bad("not an integer")
        elif self.kind == "float":
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise bad("not a number") from None
            if v != v or v in (float("inf"), float("-inf")):
                raise bad("not a finite number")
        elif self.kind == "bool":
            if isinstance(value, bool):
                v = value
            else:
                text = str(value).strip().lower()
                if text in ("1", "true", "yes", "y", "on"):
                    v = True
                elif text in ("0", "false", "no", "n", "off"):
                    v = False
                else:
                    raise bad("not true/false")
        elif self.kind == "choice":
            v = str(value)
            if v not in self.choices:
                raise bad("not one of the choices")
        else:
            v = str(value)
        if self.min is not None and v < self.min:
            raise bad("too small")
        if self.max is not None and v > self.max:
            raise bad("too large")
        if self.check is not None and not self.check(v):
            raise bad(self.rule or "invalid")
        return v


#: ``--option input=resampled|native`` of the methods that build camera images (OmniStereo's fisheyes,
#: the stereo methods' rectified pairs).
INPUT_OPTION = OptionType("choice", "camera images resampled from the ERP views, or each camera's own image",
                          choices=INPUT_SOURCES)


def check_options(method: str, declared: Mapping[str, OptionType] | None, options: Mapping[str, Any],
                  others: Iterable[Mapping[str, OptionType] | None] = ()) -> dict[str, Any]:
    """``options`` for building ``method``, whose registry entry declares ``declared`` (None: no
    declaration, options pass unchecked): common flags pass through; ``--option`` keys are parsed to
    their declared type. A key neither ``method`` nor any other method of the run (``others``: their
    declarations) declares is an error listing ``method``'s keys; a key of another method is left out
    for this one. ``fusion``/``splat``/``align`` are refused for every method: the harness applies
    them from :class:`~omnibench.eval.protocol.EvalConfig`, so a method never sees them."""
    for key in PROTOCOL_SETTINGS:
        if key in options:
            raise InputError(f"method option {key!r} for method {method!r}: {key} is an evaluation setting "
                             f"(EvalConfig.{key}, --{key}), not a method option")
    if declared is None:
        return dict(options)
    known: set[str] = set()
    undeclared = False
    for d in others:
        undeclared |= d is None
        known |= set(d or ())
    out: dict[str, Any] = {}
    for key, value in options.items():
        if key in COMMON_OPTIONS:
            out[key] = value
        elif key in declared:
            out[key] = declared[key].parse(method, key, value)
        elif key not in known and not undeclared:
            valid = ", ".join(f"{k} ({t.describe()})" for k, t in sorted(declared.items())) or "none"
            raise InputError(f"--option {key}: method {method!r} has no such setting; its settings: {valid}")
    return out


__all__ = ["COMMON_OPTIONS", "PROTOCOL_SETTINGS", "INPUT_OPTION", "INPUT_SOURCES", "OptionType", "check_options"]
