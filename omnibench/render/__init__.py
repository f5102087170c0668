"""Renderers: ERP RGB + range depth of camera poses in a loaded scene (docs/design.md §5).

``make_renderer(name, scene)`` returns a :class:`~omnibench.render.base.Renderer` built by the
renderer registered as ``name`` (``mitsuba``, ``pyrender``, or a plugin's; ``omnibench.render.registry``);
``renderer.render(T_world_cam_list, RenderConfig(...), seed)`` gives one
:class:`~omnibench.render.base.RenderedView` per pose (whole sphere, range in metres, 0 = no hit).
Heavy libraries (mitsuba, pyrender/OpenGL) are imported only when a renderer is made.
"""

from __future__ import annotations

from omnibench.errors import InputError, OmnibenchError
from omnibench.render.base import RenderConfig, RenderedView, Renderer
from omnibench.render.llvm import check_llvm
from omnibench.render.registry import DEFAULT_RENDERER, available_renderers, register_renderer, renderer_entry


def make_renderer(name: str, scene, **options) -> Renderer:
    """Build the renderer ``name`` for ``scene`` (a :class:`omnibench.scenes.base.Scene`, world Z-up, metres).

    options: ``mitsuba``: ``variant`` (e.g. ``"llvm_ad_rgb"``; default auto: CUDA if present);
    ``pyrender``: ``platform`` (``"osmesa"`` default, or ``"egl"``), ``face_size`` (cube face pixels,
    default from the ERP height so the ERP is not undersampled).
    Raises InputError for an unknown name and DependencyError when the backend cannot run here.
    """
    key = (name or DEFAULT_RENDERER).lower()
    try:
        entry = renderer_entry(key)
    except OmnibenchError:
        raise InputError(f"unknown renderer {name!r}; choose one of {', '.join(available_renderers())}") from None
    return entry.builder(scene, **options)


__all__ = ["RenderConfig", "RenderedView", "Renderer", "available_renderers", "check_llvm",
           "make_renderer", "register_renderer"]
