"""Renderer registry (the shape of every registry, ``omnibench.registry``; docs/design.md §9).

``@register_renderer("name", help=..., set_threads=...)`` on ``builder(scene, **options) -> Renderer``.
Built-ins live in ``omnibench.render.backends``; installed packages add renderers through the
``omnibench.renderers`` entry-point group. Metadata:

* ``set_threads``: ``set_threads(n)`` sizes the renderer's own thread pool (called once per render
  worker when the workers share the cores), or None when it has none to size.
* ``native``: True when the renderer implements ``omnibench.render.base.CameraRayCaster``, so that
  ``render --native`` can cast each camera model's own rays with it.
"""

from __future__ import annotations

from typing import Callable

from omnibench.registry import Entry, Registry

DEFAULT_RENDERER = "mitsuba"

RENDERERS_REGISTRY: Registry = Registry("renderer", "omnibench.renderers", ("omnibench.render.backends",),
                                        defaults={"set_threads": None, "native": False})


def register_renderer(name: str, *, help: str = "", set_threads: Callable[[int], None] | None = None,
                      native: bool = False) -> Callable:
    """Decorator registering ``builder(scene, **options) -> Renderer`` under ``name``."""
    return RENDERERS_REGISTRY.register(name, help=help, set_threads=set_threads, native=native)


def available_renderers() -> dict[str, Entry]:
    """Every registered renderer by name (built-ins and entry points)."""
    return RENDERERS_REGISTRY.entries()


def renderer_entry(name: str) -> Entry:
    """The entry of ``name``; unknown names raise OmnibenchError listing the known ones."""
    return RENDERERS_REGISTRY.get(name)
