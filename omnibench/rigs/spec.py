"""Rig records: a rig is S cameras rigidly attached to a rig frame.

Frames and units: the rig frame is Z-up (rig +Z = world up when the rig is placed upright), metres.
``T_rig_cam`` maps the camera frame (OpenCV: +x right, +y down, +z forward) into the rig frame.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from omnibench.geometry import poses
from omnibench.geometry.cameras import CameraModel


@dataclass
class RigCamera:
    """One camera of a rig: ``T_rig_cam`` 4x4 float64 (camera OpenCV -> rig Z-up, metres), its
    field of view in degrees (docs/design.md §3: a cone of full angle ``fov_deg`` around +z) and,
    for a calibrated camera (Kalibr camchain, or a rig YAML's ``camera:``), its own model (pixels
    in the OpenCV convention), which ``render --native`` renders; None for a FOV-only camera."""

    T_rig_cam: np.ndarray
    fov_deg: float
    name: str = ""
    model: CameraModel | None = None

    def __post_init__(self):
        self.T_rig_cam = np.asarray(self.T_rig_cam, dtype=np.float64).reshape(4, 4)
        self.fov_deg = float(self.fov_deg)


@dataclass
class RigSpec:
    """A concrete rig (one draw of a sampler): its cameras in the rig frame."""

    cameras: list[RigCamera]
    name: str = ""
    params: dict[str, Any] = field(default_factory=dict)

    @property
    def num_cameras(self) -> int:
        return len(self.cameras)

    @property
    def T_rig_cam(self) -> np.ndarray:
        """[S, 4, 4] float64 camera poses in the rig frame."""
        return np.stack([c.T_rig_cam for c in self.cameras])

    @property
    def fov_deg(self) -> np.ndarray:
        """[S] float64 fields of view in degrees."""
        return np.array([c.fov_deg for c in self.cameras], dtype=np.float64)

    @property
    def models(self) -> list[CameraModel | None]:
        """[S] each camera's own model, None for a FOV-only camera."""
        return [c.model for c in self.cameras]

    @property
    def centres(self) -> np.ndarray:
        """[S, 3] camera centres in the rig frame (metres)."""
        return self.T_rig_cam[:, :3, 3]

    @property
    def extent(self) -> float:
        """Largest distance of a camera centre from the rig origin (metres)."""
        return float(poses.norm3(self.centres).max()) if self.cameras else 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description: name, sampler params and each camera's pose (16 floats row-major) + FOV."""
        return {
            "name": self.name,
            "params": self.params,
            "cameras": [{"name": c.name, "fov_deg": c.fov_deg, "T_rig_cam": poses.to_flat16(c.T_rig_cam)}
                        for c in self.cameras],
        }


class RigSampler(ABC):
    """Draws a :class:`RigSpec` per group. ``name`` and ``params`` (JSON-able) go to the manifest;
    ``num_cameras`` is the number of cameras every draw has."""

    name: str
    params: dict[str, Any]
    num_cameras: int

    @abstractmethod
    def sample(self, rng: np.random.Generator) -> RigSpec:
        """One rig; every random choice comes from ``rng`` (fixed rigs ignore it)."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, params={self.params!r})"
