"""Method adapter contract (robustmvd-style: input adapter -> forward -> output adapter).

A method turns one group into per-view ERP range depth. Frames and units (docs/design.md §3, §7):

* Inputs: ``rgb`` [S, H, W, 3] uint8 ERP images already FOV-masked (0 outside each camera's FOV),
  ``fov_mask`` [S, H, W] bool, ``fov_deg`` per view, ``T_ref_cam`` [S, 4, 4] float64 known rig poses
  with view 0 as the reference frame (metres, OpenCV camera frames).
* Outputs: ``depth`` [S, H, W] float32 range in metres in each view's *own* camera frame on its ERP
  grid, 0 = not predicted, and optional ``confidence`` [S, H, W] (> 0; 0 where not predicted). The
  evaluation harness fuses these into view 0's frame under its ``EvalConfig`` (``fusion``, ``splat``;
  ``weighted`` weights by ``confidence``), so a method never fuses per-view predictions itself.
  A method whose registry entry declares ``fuses_itself=True`` (it predicts in view 0's frame by its
  own means, e.g. OmniStereo, VGGT) instead fills only ``fused_depth`` [H, W] (range in view 0's
  frame), optional ``fused_confidence`` [H, W] and ``info["fused_rgb"]`` [H, W, 3] uint8.
* Native inputs (datasets rendered with ``render --native``): ``native``, per view the camera's own
  image in its own model (:class:`NativeInput`: pixels in the OpenCV convention of
  :mod:`omnibench.geometry.cameras`, rays in the view's camera frame, the same frame as its ERP);
  None when the dataset has none. A method that asks for them calls :func:`native_inputs`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from omnibench.errors import InputError


@dataclass
class NativeInput:
    """One camera's own image as a method may see it (no depth, no normals: never the ground truth).

    rgb: [h, w, 3] uint8, 0 where ``valid`` is False; valid: [h, w] bool, the pixel centre unprojects
    through ``camera`` to a ray inside the view's FOV cone (full angle ``fov_deg`` about +z);
    camera: the :class:`~omnibench.geometry.cameras.CameraModel` the image was rendered in, its rays
    in the view's own camera frame (OpenCV axes, the frame of the view's ERP and of ``T_ref_cam``)."""

    rgb: np.ndarray
    valid: np.ndarray
    camera: Any


@dataclass
class GroupInput:
    """What a method may see of a group (never the ground truth, never RGB outside the FOV).

    ``dataset``: the dataset's folder when the harness knows it, else its name (``Group.dataset``),
    for messages; ``native``: one
    :class:`NativeInput` per view when the dataset was rendered with ``--native``, else None."""

    group_id: str
    scene_id: str
    rgb: np.ndarray
    fov_mask: np.ndarray
    fov_deg: list[float]
    T_ref_cam: np.ndarray
    dataset: str = ""
    native: list[NativeInput] | None = None

    @property
    def num_views(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def height(self) -> int:
        return int(self.rgb.shape[1])

    @property
    def width(self) -> int:
        return int(self.rgb.shape[2])


def native_inputs(group: GroupInput, method: str) -> list[NativeInput]:
    """The native views of ``group`` for a method run with ``--option input=native``; a group
    without them is an :class:`InputError` naming the dataset and how to render them."""
    if group.native is None:
        where = f"dataset {group.dataset!r}" if group.dataset else "the dataset"
        raise InputError(f"{method}: --option input=native needs each camera's own image, but {where} (group "
                         f"{group.group_id}) has none: render it with omnibench render --native, or use "
                         f"--option input=resampled")
    if len(group.native) != group.num_views:
        raise InputError(f"{method}: group {group.group_id} has {len(group.native)} native views for "
                         f"{group.num_views} views")
    return group.native


@dataclass
class MethodOutput:
    """Per-view range depth (view frames), or — for a method that fuses itself — fused range depth
    (view 0's frame); 0 = not predicted."""

    depth: np.ndarray | None = None
    confidence: np.ndarray | None = None
    fused_depth: np.ndarray | None = None
    fused_confidence: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)


class Method(ABC):
    """Base class of every registered method. Subclasses set ``name`` and implement ``predict``."""

    name: str = ""
    #: True when the depth is known only up to a global scale (e.g. VGGT): ``--align none`` then warns
    #: and marks the rows ``scale=scale-free-unaligned``.
    scale_free: bool = False

    @property
    def fuses_itself(self) -> bool:
        """True when ``predict`` returns only ``fused_depth`` made by the method's own fusion: what the
        registry entry of ``name`` declares (``register_method(..., fuses_itself=True)``). A method
        whose outputs vary (``predictions``: a folder of fused files) or one used without the
        registry overrides it."""
        from omnibench.methods.registry import fuses_itself

        return fuses_itself(self.name)

    @abstractmethod
    def predict(self, group: GroupInput) -> MethodOutput:
        """Predict depth for one group (see the module docstring for frames and units)."""

    def describe(self) -> dict[str, Any]:
        """Fields recorded in every result row: ``variant``, ``checkpoint_sha256``, ``notes``."""
        return {"variant": "", "checkpoint_sha256": "", "notes": ""}

    def input_files(self) -> dict[str, Any]:
        """The files this method's predictions depend on (label → path: a checkpoint, prediction
        files). ``omnibench eval`` fingerprints them, so a resumed run notices when they change."""
        return {}

    def training_data(self) -> dict[str, Any] | None:
        """What the method's weights were trained on, when it knows: ``{"manifest_sha256": str,
        "scenes": [scene ids], "sets": ["dataset:split", ...]}``; None (the default) when unknown.
        Leaderboard rows record it, and the paper tables refuse a row whose training scenes are
        among its test scenes."""
        return None

    def close(self) -> None:
        """Release resources (GPU memory, subprocesses)."""


@dataclass
class TimingModel:
    """A method's network as latency measurement times it (``timing_model`` hook of its registry entry).

    module: the torch ``nn.Module`` (moved to the timing device and precision by the timer).
    call: ``call(module) -> outputs`` for one model-only forward on inputs the hook made on the
        timing device; None means the FastViDAR network contract ``module(images [1, S, 3, H, W]
        float in [0, 1], fov_mask [1, S, H, W] bool)``, which can also be exported to ONNX/TensorRT
        and timed end to end.
    variant / preset / weights: recorded in the timings row (``weights``: ``random`` or
        ``checkpoint:<sha256 prefix>``). notes: facts about what was timed, recorded with it.
    """

    module: Any
    variant: str = ""
    preset: str = ""
    weights: str = "random"
    call: Callable[[Any], Any] | None = None
    notes: dict[str, Any] = field(default_factory=dict)
