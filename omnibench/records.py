"""Typed records that cross module boundaries (renderer -> writer -> reader -> methods -> eval).

Frames and units follow docs/design.md §3: depth is *range* in metres (0 = invalid), poses are float64 4x4
``T_world_cam`` (camera frame OpenCV, world Z-up), images are ERP with W = 2H.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class NativeView:
    """What a rig camera itself sees (``render --native``), in its own model and resolution.

    rgb: [h, w, 3] uint8 sRGB; depth: [h, w] float32 range in metres along the ray of
    ``camera.unproject(u, v)`` (pixel centres at integers, OpenCV convention), 0 where invalid
    (outside the model's valid region, outside the FOV, or no hit within range); camera: the model
    exactly as rendered (``omnibench.geometry.cameras``); normals: [h, w, 3] float32 unit normals in
    the camera frame (OpenCV), facing the camera, 0 where invalid, or None."""

    rgb: np.ndarray
    depth: np.ndarray
    camera: Any
    normals: np.ndarray | None = None

    @property
    def valid(self) -> np.ndarray:
        return self.depth > 0


@dataclass
class View:
    """One ERP view of a group.

    rgb: [H, W, 3] uint8 sRGB over the whole sphere (not FOV-masked).
    depth: [H, W] float32 range in metres along each ERP ray, 0 where invalid.
    valid: [H, W] bool, True where ``depth`` holds a hit.
    fov_deg: the camera's field of view (degrees); its FOV mask is derived from it.
    T_world_cam: [4, 4] float64 pose of this camera in the world.
    depth_half: optional [H, W] float16 equal to ``depth.astype(np.float16)`` (from the renderer, so
        that writing ``half`` depth cells needs no second cast); None when not computed.
    normals: [H, W, 3] float32 unit surface normals in this camera's frame (OpenCV), facing the
        camera, 0 where invalid; None unless rendered with ``--normals``.
    native: the camera's own image and depth (:class:`NativeView`), None unless rendered with
        ``--native``.
    """

    rgb: np.ndarray
    depth: np.ndarray
    valid: np.ndarray
    fov_deg: float
    T_world_cam: np.ndarray
    depth_half: np.ndarray | None = None
    normals: np.ndarray | None = None
    native: NativeView | None = None

    @property
    def height(self) -> int:
        return int(self.depth.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth.shape[1])


@dataclass
class Group:
    """One rig placement in one scene: S views sharing a time instant (docs/design.md §3 "Group").

    ``group_id`` is ``<scene_id>/<index>``; ``split`` is the split of the scene spec that made it.
    ``rig`` holds the rig's name and parameters (JSON-serialisable).
    """

    group_id: str
    dataset: str
    scene_id: str
    split: str
    views: list[View]
    rig: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    renderer: str = ""

    @property
    def num_views(self) -> int:
        return len(self.views)

    @property
    def height(self) -> int:
        return self.views[0].height

    @property
    def width(self) -> int:
        return self.views[0].width

    @property
    def fov_deg(self) -> list[float]:
        return [float(v.fov_deg) for v in self.views]

    @property
    def T_world_cam(self) -> np.ndarray:
        """[S, 4, 4] float64 camera poses in the world."""
        return np.stack([v.T_world_cam for v in self.views]).astype(np.float64)

    @property
    def T_ref_cam(self) -> np.ndarray:
        """[S, 4, 4] float64 poses relative to view 0 (view 0's camera frame is the reference)."""
        from omnibench.geometry.poses import invert

        T = self.T_world_cam
        return invert(T[0])[None] @ T
