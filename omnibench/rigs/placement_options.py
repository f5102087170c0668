"""The user-facing surface of :class:`~omnibench.rigs.placement.PlacementConfig`: typed parsing of
``--placement KEY=VALUE`` strings, of a ``placement:`` mapping in a rig YAML or a dataset preset,
and their merge (defaults < rig YAML < preset < command line).

Units: metres and degrees, as in ``PlacementConfig``. Values on the command line:
``indoor=true|false|auto``, ``height_range=0.5,1.8`` (min,max metres), ``max_backface=none`` to
disable the inside-object test, plain numbers for the others.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

from omnibench.errors import InputError

FLAG = "--placement"

_TRUE = {"true", "yes", "on", "1"}
_FALSE = {"false", "no", "off", "0"}


def placement_fields() -> dict[str, Any]:
    """Field name -> default of :class:`PlacementConfig` (every key ``--placement`` accepts)."""
    from omnibench.rigs.placement import PlacementConfig

    return {f.name: f.default for f in dataclasses.fields(PlacementConfig)}


def _number(key: str, value: Any, where: str, integer: bool = False) -> float | int:
    if isinstance(value, bool):
        raise InputError(f"{where}: {key} must be a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{where}: {key} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise InputError(f"{where}: {key} must be finite, got {value!r}")
    if integer:
        if x != int(x):
            raise InputError(f"{where}: {key} must be an integer, got {value!r}")
        return int(x)
    return x


def parse_value(key: str, value: Any, where: str = FLAG) -> Any:
    """One placement value (a string from the command line, or a YAML scalar/list) to its type."""
    fields = placement_fields()
    if key not in fields:
        raise InputError(f"{where}: unknown placement key {key!r}; choose from {', '.join(fields)}")
    if key == "indoor":
        if isinstance(value, bool) or value is None:
            return value if value is not None else "auto"
        v = str(value).strip().lower()
        if v in _TRUE:
            return True
        if v in _FALSE:
            return False
        if v in ("auto", "none", ""):
            return "auto"
        raise InputError(f"{where}: indoor must be true, false or auto, got {value!r}")
    if key == "height_range":
        parts = value if isinstance(value, (list, tuple)) else str(value).replace(" ", "").split(",")
        if len(parts) != 2:
            raise InputError(f"{where}: height_range must be MIN,MAX metres (e.g. 0.5,1.8), got {value!r}")
        return (_number(key, parts[0], where), _number(key, parts[1], where))
    if key == "max_backface" and (value is None or str(value).strip().lower() in ("none", "off")):
        return None
    if key in ("max_tries", "num_directions"):
        return _number(key, value, where, integer=True)
    return _number(key, value, where)


def parse_placement(items: Mapping[str, Any], where: str = FLAG) -> dict[str, Any]:
    """A placement mapping (strings or YAML values) to typed values, checked by
    ``PlacementConfig.validate`` (errors name ``where``)."""
    if not isinstance(items, Mapping):
        raise InputError(f"{where}: placement must be a mapping of KEY: VALUE, got {type(items).__name__}")
    out = {str(k): parse_value(str(k), v, where) for k, v in items.items()}
    check(out, where)
    return out


def check(placement: Mapping[str, Any], where: str = FLAG) -> None:
    """Raise InputError (naming ``where``) unless ``placement`` makes a valid PlacementConfig."""
    try:
        make_config(placement).validate()
    except (InputError, TypeError) as e:
        raise InputError(f"{where}: {e}") from None


def make_config(placement: Mapping[str, Any] | None):
    """``PlacementConfig`` from typed values (lists become tuples); None or {} -> the defaults."""
    from omnibench.rigs.placement import PlacementConfig

    values = dict(placement or {})
    if "height_range" in values:
        values["height_range"] = tuple(float(x) for x in values["height_range"])
    return PlacementConfig(**values)


def merged(*layers: Mapping[str, Any] | None) -> dict[str, Any]:
    """Later layers override earlier ones key by key (defaults < rig YAML < preset < command line)."""
    out: dict[str, Any] = {}
    for layer in layers:
        out.update(layer or {})
    return out


def to_json(placement: Mapping[str, Any]) -> dict[str, Any]:
    """JSON-able copy (tuples as lists) for manifests and config hashes."""
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in sorted(placement.items())}
