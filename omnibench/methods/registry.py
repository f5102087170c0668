"""Method registry: one decorator, one name -> builder (the timm pattern).

    @register_method("sgbm", help="OpenCV StereoSGBM on rectified adjacent pairs")
    def build_sgbm(**options) -> Method: ...

Builders receive the CLI's method options as keyword arguments (``checkpoint``, ``weights``,
``repo``, ``device``, ``pred_dir``, ``fusion``, ...) and ignore those they do not use. Adapter
modules are imported lazily by :func:`available_methods` / :func:`build_method`, so importing the
registry costs nothing and a missing optional dependency only matters when its method is asked for.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable

from omnibench.errors import OmnibenchError
from omnibench.methods.base import Method

#: Modules that register methods when imported.
ADAPTER_MODULES = (
    "omnibench.methods.fastvidar",
    "omnibench.methods.predictions",
    "omnibench.methods.sgbm",
    "omnibench.methods.vggt",
    "omnibench.methods.lightstereo",
    "omnibench.methods.omnistereo",
)


@dataclass(frozen=True)
class MethodEntry:
    name: str
    builder: Callable[..., Method]
    help: str


_REGISTRY: dict[str, MethodEntry] = {}


def register_method(name: str, help: str = "") -> Callable:
    """Decorator registering ``builder(**options) -> Method`` under ``name``."""

    def deco(builder: Callable[..., Method]) -> Callable[..., Method]:
        if name in _REGISTRY and _REGISTRY[name].builder is not builder:
            raise ValueError(f"method {name!r} is registered twice")
        _REGISTRY[name] = MethodEntry(name, builder, help or (builder.__doc__ or "").strip().split("\n")[0])
        return builder

    return deco


def _load_adapters() -> None:
    for mod in ADAPTER_MODULES:
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as e:
            # an adapter module not written yet or whose own import failed on a missing optional
            # package must not hide the others; building that method reports the problem.
            if e.name != mod and not mod.startswith(str(e.name)):
                raise


def available_methods() -> dict[str, MethodEntry]:
    """All registered methods by name."""
    _load_adapters()
    return dict(sorted(_REGISTRY.items()))


def build_method(name: str, **options) -> Method:
    """Build the method registered as ``name``; unknown names give a clear error listing the known."""
    methods = available_methods()
    if name not in methods:
        raise OmnibenchError(f"unknown method {name!r}; available: {', '.join(methods) or '(none)'}")
    return methods[name].builder(**options)
