"""Textures land right side up and un-mirrored, with their stored sRGB values, in both backends.

A quad 2 m in front of a level camera (looking along world +X, so its right is world -Y and up is
world +Z) carries a 2x2-quadrant texture, each quadrant a different colour. ``SceneMesh.uv`` has v
up and texture row 0 at the top, so the texture's top-left quadrant must appear up-left of the ERP
centre, exactly as a photo of the quad would show it.
"""

from __future__ import annotations

import numpy as np
import pytest

from omnibench.geometry import poses
from omnibench.render import RenderConfig, make_renderer
from omnibench.scenes.base import Scene, SceneMesh

TL, TR, BL, BR = (220, 30, 40), (30, 200, 60), (40, 50, 210), (250, 240, 90)


def quadrant_texture(n: int = 8) -> np.ndarray:
    tex = np.zeros((2 * n, 2 * n, 3), np.uint8)
    tex[:n, :n], tex[:n, n:], tex[n:, :n], tex[n:, n:] = TL, TR, BL, BR
    return tex


def textured_quad_scene() -> Scene:
    # corners as seen from the camera: bottom-left, bottom-right, top-right, top-left
    V = np.array([[2.0, 1.0, -1.0], [2.0, -1.0, -1.0], [2.0, -1.0, 1.0], [2.0, 1.0, 1.0]], np.float32)
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    quad = SceneMesh("quad", V, np.array([[0, 1, 2], [0, 2, 3]], np.int32), uv=uv, texture=quadrant_texture())
    return Scene("quad", "test", "all", [quad], indoor=False)


@pytest.mark.parametrize("backend", ["mitsuba", "pyrender"])
def test_texture_orientation(backend):
    H = 64
    W = 2 * H
    renderer = make_renderer(backend, textured_quad_scene())
    view = renderer.render([poses.se3(poses.camera_rotation(0.0))], RenderConfig(height=H))[0]
    renderer.close()
    # The quad spans +-45 deg around the image centre: sample well inside each quadrant (+-22.5 deg).
    d = H // 8  # 22.5 deg in ERP pixels (H rows = 180 deg)
    cu, cv = W // 2, H // 2
    samples = {"top-left": view.rgb[cv - d, cu - d], "top-right": view.rgb[cv - d, cu + d - 1],
               "bottom-left": view.rgb[cv + d - 1, cu - d], "bottom-right": view.rgb[cv + d - 1, cu + d - 1]}
    expected = {"top-left": TL, "top-right": TR, "bottom-left": BL, "bottom-right": BR}
    for where, colour in expected.items():
        assert tuple(int(c) for c in samples[where]) == colour, f"{backend}: {where} shows {samples[where]}"
    # behind the camera there is nothing
    assert not view.valid[cv, 0] and tuple(view.rgb[cv, 0]) == (0, 0, 0)


@pytest.mark.parametrize("backend", ["mitsuba", "pyrender"])
def test_vertex_and_base_colours_unchanged(backend):
    """Base colours and vertex colours come out as stored (no sRGB linearisation on the way)."""
    wall = SceneMesh("wall", np.array([[2, 0, -1], [2, -1, -1], [2, -1, 1], [2, 0, 1]], np.float32),
                     np.array([[0, 1, 2], [0, 2, 3]], np.int32), base_color=(37, 128, 201))
    vc = np.full((4, 3), (90, 15, 170), np.uint8)
    wall2 = SceneMesh("wall2", np.array([[2, 1, -1], [2, 0, -1], [2, 0, 1], [2, 1, 1]], np.float32),
                      np.array([[0, 1, 2], [0, 2, 3]], np.int32), vertex_colors=vc)
    renderer = make_renderer(backend, Scene("walls", "test", "all", [wall, wall2], indoor=False))
    view = renderer.render([poses.se3(poses.camera_rotation(0.0))], RenderConfig(height=64))[0]
    renderer.close()
    assert tuple(int(c) for c in view.rgb[32, 64 + 6]) == (37, 128, 201)   # right of centre: world -Y
    assert tuple(int(c) for c in view.rgb[32, 64 - 7]) == (90, 15, 170)
