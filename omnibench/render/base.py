"""Renderer protocol: ERP RGB + range depth of S camera centres in one scene.

Frames: poses are ``T_world_cam`` (4x4 float64, camera frame OpenCV, world Z-up, metres); each
view's ERP rays are ``omnibench.geometry.erp.ray_grid`` rotated into the world by R_world_cam.
Outputs are whole-sphere (docs/design.md §3): the FOV only matters for the network input mask.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, Sequence, runtime_checkable

import numpy as np



@dataclass(frozen=True)
class RenderConfig:
    """Render settings stored verbatim in the manifest.

    height: ERP height in pixels (width = 2 * height).
    max_range: range cap in metres; farther hits are invalid (depth 0).
    depth_noise: relative std of optional multiplicative Gaussian range noise (0 = exact).
    spp: colour samples per pixel: 1 = the pixel-centre ray; N > 1 = the mean, in linear light, of N
        stratified sub-pixel samples (``omnibench.render.supersample``); depth/valid stay the centre ray's.
    normals: also return per-view unit surface normals in the camera frame (``RenderedView.normals``).
    native: also render each camera's own image and depth (``omnibench.render.native``): a
        calibrated camera in its model at ``native_scale`` times its resolution (intrinsics scaled
        alike), a FOV-only camera as an equidistant fisheye of its FOV, ``native_size`` pixels square.
    """

    height: int = 320
    max_range: float = 100.0
    depth_noise: float = 0.0
    spp: int = 1
    normals: bool = False
    native: bool = False
    native_size: int = 512
    native_scale: float = 1.0


@dataclass
class RenderedView:
    """rgb [H, W, 3] uint8 sRGB; depth [H, W] float32 range (m), 0 = no hit; valid [H, W] bool.

    depth_half: optional [H, W] float16, exactly ``depth.astype(np.float16)`` (round to nearest
    even), when the backend computed it alongside (writers of ``half`` depth cells use it instead
    of casting again); None otherwise.
    normals: [H, W, 3] float32 unit vectors in the camera frame (OpenCV), facing the camera, zero
    where not valid — or None when not requested."""

    rgb: np.ndarray
    depth: np.ndarray
    valid: np.ndarray
    depth_half: np.ndarray | None = None
    normals: np.ndarray | None = None


class Renderer(Protocol):
    """A backend that has loaded one scene and renders any number of groups in it."""

    name: str

    def render(self, T_world_cam: Sequence[np.ndarray], config: RenderConfig,
               seed: int = 0) -> list[RenderedView]:
        """Render one ERP view per pose; ``seed`` drives the optional depth noise only."""
        ...

    def close(self) -> None:
        ...


@runtime_checkable
class CameraRayCaster(Protocol):
    """The optional part of the renderer interface that ``render --native`` needs: casting one
    view's arbitrary rays (``omnibench.render.native`` makes them from each camera model)."""

    def cast_camera_rays(self, T_world_cam: np.ndarray, directions: np.ndarray, max_range: float,
                         normals: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Cast rays from the camera centre of ``T_world_cam`` [4, 4] (camera OpenCV -> world Z-up,
        metres) along ``directions`` [N, 3] float32 unit vectors in the camera frame. Returns range
        [N] float32 (metres, 0 = no hit within ``max_range``), colour [N, 3] uint8 sRGB (black for a
        miss) and, with ``normals``, unit normals [N, 3] float32 in the camera frame facing the camera
        (0 for a miss), else None."""
        ...


@runtime_checkable
class IntersectionSceneLender(Protocol):
    """The optional part of the renderer interface: a renderer that ray-casts a loaded Mitsuba
    scene lends it to free-space placement (``omnibench.rigs.raycast.caster_for_renderer``), so
    placement casts in the renderer's BVH instead of building a second one. Renderers without it
    (pyrender, most plugins) get a geometry-only caster built by placement."""

    def intersection_scene(self) -> tuple[Any, Any, Any, np.ndarray, np.ndarray]:
        """``(mitsuba, drjit, mi.Scene, V [N, 3] float32, F [M, 3] uint32)``: the loaded one-mesh
        scene (world frame Z-up, metres; a preliminary intersection's ``prim_index`` is the row
        of ``F``) and its vertices and faces."""
        ...
