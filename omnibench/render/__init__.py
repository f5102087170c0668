"""Renderers: ERP RGB + range depth of camera poses in a loaded scene (docs/design.md §5).

``make_renderer("mitsuba"|"pyrender", scene)`` returns a :class:`~omnibench.render.base.Renderer`;
``renderer.render(T_world_cam_list, RenderConfig(...), seed)`` gives one
:class:`~omnibench.render.base.RenderedView` per pose (whole sphere, range in metres, 0 = no hit).
Heavy libraries (mitsuba, pyrender/OpenGL) are imported only when a renderer is made.
"""

from __future__ import annotations

from omnibench.errors import InputError
from omnibench.render.base import RenderConfig, RenderedView, Renderer
from omnibench.render.llvm import check_llvm

RENDERERS = ("mitsuba", "pyrender")


def make_renderer(name: str, scene, **options) -> Renderer:
    """Build the backend ``name`` for ``scene`` (a :class:`omnibench.scenes.base.Scene`, world Z-up, metres).

    options: ``mitsuba``: ``variant`` (e.g. ``"llvm_ad_rgb"``; default auto: CUDA if present);
    ``pyrender``: ``platform`` (``"osmesa"`` default, or ``"egl"``), ``face_size`` (cube face pixels,
    default from the ERP height so the ERP is not undersampled).
    Raises InputError for an unknown name and DependencyError when the backend cannot run here.
    """
    key = (name or "mitsuba").lower()
    if key == "mitsuba":
        from omnibench.render.mitsuba_backend import MitsubaRenderer

        return MitsubaRenderer(scene, **options)
    if key == "pyrender":
        from omnibench.render.pyrender_backend import PyrenderRenderer

        return PyrenderRenderer(scene, **options)
    raise InputError(f"unknown renderer {name!r}; choose one of {', '.join(RENDERERS)}")


__all__ = ["RENDERERS", "RenderConfig", "RenderedView", "Renderer", "check_llvm", "make_renderer"]
