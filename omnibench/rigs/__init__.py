"""Rigs: samplers of S-camera rigid rigs and their free-space placement in a scene (docs/design.md §5).

Frames: rig frame Z-up (metres), cameras OpenCV, ``T_rig_cam`` camera -> rig, ``T_world_rig`` rig ->
world. ``load_rig(name_or_path)`` gives a :class:`RigSampler`; ``sample_group_poses(scene, sampler,
seed)`` draws a rig and places it, every random choice derived from ``seed``.
"""

from omnibench.rigs.loader import list_presets, load_rig
from omnibench.rigs.placement import GroupPoses, PlacementConfig, PlacementError, place_rig, sample_group_poses
from omnibench.rigs.samplers import FixedRigSampler, RandomRigSampler, RingRigSampler, kalibr_rig
from omnibench.rigs.spec import RigCamera, RigSampler, RigSpec

__all__ = ["FixedRigSampler", "GroupPoses", "PlacementConfig", "PlacementError", "RandomRigSampler",
           "RigCamera", "RigSampler", "RigSpec", "RingRigSampler", "kalibr_rig", "list_presets", "load_rig",
           "place_rig", "sample_group_poses"]
