"""The built-in renderers, registered by name: ``mitsuba`` (default) and ``pyrender``.

Each builder imports its heavy library only when called, so listing the renderers (CLI choices)
costs nothing. Builder signature (every renderer, plugins included): ``builder(scene, **options)
-> Renderer`` (``omnibench.render.base.Renderer``; scene in the world frame, Z-up, metres).
"""

from __future__ import annotations

from omnibench.render.registry import register_renderer


def _drjit_threads(n: int) -> None:
    """Dr.Jit's thread pool size, so N render workers share the cores instead of oversubscribing."""
    import drjit

    drjit.set_thread_count(int(n))


@register_renderer("mitsuba", help="Mitsuba 3 path tracer (LLVM CPU or CUDA); the reference renderer",
                   set_threads=_drjit_threads, native=True)
def build_mitsuba(scene, **options):
    """Options: ``variant`` (e.g. ``"llvm_ad_rgb"``; default auto: CUDA if present)."""
    from omnibench.render.mitsuba_backend import MitsubaRenderer

    return MitsubaRenderer(scene, **options)


@register_renderer("pyrender", help="pyrender rasteriser (OSMesa or EGL), cube map resampled to ERP")
def build_pyrender(scene, **options):
    """Options: ``platform`` (``"osmesa"`` default, or ``"egl"``), ``face_size`` (cube face pixels,
    default from the ERP height so the ERP is not undersampled)."""
    from omnibench.render.pyrender_backend import PyrenderRenderer

    return PyrenderRenderer(scene, **options)
