"""Dataset presets: the paper's data recipes (§IV-A, docs/design.md §5) and the small demo sets.

A preset fills options of :meth:`~omnibench.generate.job.RenderJob.from_options` (the job's and its
records' field names); options given explicitly on the command line override it. ``{HM3D_ROOT}`` /
``{S2D3DS_ROOT}`` in a preset's scene spec come from the environment variables
``OMNIBENCH_HM3D_ROOT`` / ``OMNIBENCH_S2D3DS_ROOT`` (or pass ``--scenes``).

Numbers:

* ``hm3d-train``: the paper has 421,127 training groups from 800 scenes = 526.4 per scene;
  526 per scene gives 420,800 groups (-0.08 %).
* ``hm3d-test``: the paper has 52,484 test groups from 200 scenes = 262.4 per scene. HM3D v0.2
  publishes only 100 *val* scenes (the test GLBs are withheld), so the preset renders the 100 val
  scenes at the paper's density, 262 per scene = 26,200 groups — half the paper's test set. The
  spec ``hm3d:ROOT:test`` reads ``ROOT/val/`` and labels the groups ``test`` (so ``eval --split
  test`` selects them); the scene refs record that val stands in for test.
* ``hm3d-zeroshot-train``: the closest public approximation of the training set of the paper's
  zero-shot model (Table III: "the complete HM3D dataset with 1,000 scenes plus 200 publicly
  available Blend scenes"): every public HM3D v0.2 scene, 800 train + 100 val = 900, at the
  ``hm3d-train`` density (526 groups per scene; the paper does not give this set's size). The 200
  Blender scenes are not public as a set: export your own to glTF and add them with
  ``--extra-scenes mesh:PATH`` (any scene spec; they must not include 2D-3D-S). A model trained on
  it has seen the val scenes, so evaluate it on 2D-3D-S only, never on ``hm3d-test``.
* ``s2d3ds-zeroshot``: the 220 deg ring, 1000 groups for each of the 6 areas = 6000; the
  2D-3D-S release splits area 5 into meshes 5a and 5b, which share area 5's thousand (500 each).
* ``demo-train`` / ``demo-test``: built-in procedural scenes for ``omnibench demo``, which must
  render, train and evaluate in ~15 min on a 2-core CPU: 128 train scenes x 8 groups = 1024 and
  8 test scenes x 4 groups = 32 (the ``demo:test`` indices, disjoint from train) at 64 x 128, with
  the upright ``random-level`` rig (real robot rigs are upright; the hm3d presets keep the paper's
  SO(3) ``random`` rig). 64 rows (2.25x fewer pixels than 96; the tiny model's 1/32 grid is 2 x 4
  tokens) let ``omnibench demo`` train ~1000 steps (0.2-0.3 s each here) in its time bound, and
  1024 groups replace the 192 on which the tiny model overfitted (``benchmarks/RESULTS.md (FastViDAR: complexity, latency, learning)`` §3).
  Rendering both takes under two minutes here.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

from omnibench.errors import InputError


@dataclass(frozen=True)
class Preset:
    name: str
    description: str
    fields: dict[str, Any]
    #: groups for particular scenes, keyed by the end of the scene id (e.g. ``area_5a``)
    groups_by_scene_suffix: dict[str, int] = field(default_factory=dict)
    expected_groups: str = ""
    #: a training set: ``--extra-scenes`` may not add scenes whose source holds only test data
    #: (``SceneSource.test_only``: 2D-3D-S, the zero-shot test set)
    training: bool = False


PRESETS: dict[str, Preset] = {p.name: p for p in [
    Preset("hm3d-train", "paper §IV-A HM3D training set: 800 train scenes, random 4-camera rig "
                         "(FOV 160-360 deg), 640x320, 526 groups/scene",
           {"scenes": "hm3d:{HM3D_ROOT}:train", "rig": "random", "groups_per_scene": 526, "height": 320,
            "up": "z"},
           training=True, expected_groups="800 scenes x 526 = 420,800 (paper: 421,127)"),
    Preset("hm3d-test", "paper §IV-A HM3D test set at the paper's per-scene density; the 100 public "
                        "val scenes stand in for the paper's 200 test scenes",
           {"scenes": "hm3d:{HM3D_ROOT}:test", "rig": "random", "groups_per_scene": 262, "height": 320,
            "up": "z"},
           expected_groups="100 val scenes x 262 = 26,200 (paper: 200 test scenes, 52,484)"),
    Preset("hm3d-zeroshot-train", "paper §IV zero-shot training set, public approximation: all 900 public "
                                  "HM3D scenes (800 train + 100 val), 526 groups/scene; add your own Blender "
                                  "glTF exports with --extra-scenes mesh:PATH",
           {"scenes": "hm3d:{HM3D_ROOT}:train,hm3d:{HM3D_ROOT}:val", "rig": "random", "groups_per_scene": 526,
            "height": 320, "up": "z"},
           training=True, expected_groups="900 scenes x 526 = 473,400 + 526 per --extra-scenes scene "
                           "(paper: 1,000 HM3D + 200 Blender scenes)"),
    Preset("s2d3ds-zeroshot", "paper §IV-A 2D-3D-S zero-shot set: 4 x 220 deg ring (20 mm radius), "
                              "1000 groups per area, areas 5a + 5b share area 5's 1000",
           {"scenes": "s2d3ds:{S2D3DS_ROOT}:area_1,area_2,area_3,area_4,area_5a,area_5b,area_6",
            "rig": "s2d3ds-ring", "groups_per_scene": 1000, "height": 320, "up": "z"},
           groups_by_scene_suffix={"area_5a": 500, "area_5b": 500},
           expected_groups="5 x 1000 + 2 x 500 = 6,000 (paper: 6,000)"),
    Preset("demo-train", "built-in procedural train scenes for 'omnibench demo': 128 scenes x 8 groups, "
                         "64x128, upright random 4-camera rig (random-level)",
           {"scenes": "demo:train", "rig": "random-level", "groups_per_scene": 8, "height": 64, "up": "z",
            "max_scenes": 128},
           expected_groups="128 x 8 = 1024"),
    Preset("demo-test", "built-in procedural test scenes for 'omnibench demo': 8 scenes x 4 groups, "
                        "64x128, upright random 4-camera rig (random-level)",
           {"scenes": "demo:test", "rig": "random-level", "groups_per_scene": 4, "height": 64, "up": "z",
            "max_scenes": 8},
           expected_groups="8 x 4 = 32"),
]}

_ROOT_VARS = {"HM3D_ROOT": "OMNIBENCH_HM3D_ROOT", "S2D3DS_ROOT": "OMNIBENCH_S2D3DS_ROOT"}


def get_preset(name: str) -> Preset:
    try:
        return PRESETS[name]
    except KeyError:
        raise InputError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)} "
                         f"(see 'omnibench render --list-presets')") from None


def resolve_scene_template(spec: str, preset: str) -> str:
    """Fill ``{HM3D_ROOT}`` / ``{S2D3DS_ROOT}`` from the environment, or explain what to set."""
    for key, var in _ROOT_VARS.items():
        token = "{" + key + "}"
        if token in spec:
            root = os.environ.get(var)
            if not root:
                raise InputError(f"preset {preset!r} needs the dataset root: set {var}=/path/to/data "
                                 f"or pass --scenes (e.g. {spec.replace(token, '/data/' + key.split('_')[0].lower())})")
            spec = spec.replace(token, root)
    return spec


def format_presets() -> str:
    """A table of the presets for ``--list-presets``."""
    lines = []
    for p in PRESETS.values():
        f = p.fields
        lines.append(f"{p.name}\n  {p.description}\n  scenes={f['scenes']} rig={f['rig']} "
                     f"groups/scene={f['groups_per_scene']} height={f['height']} "
                     f"(width {2 * f['height']})" + (f" max_scenes={f['max_scenes']}" if 'max_scenes' in f else "")
                     + f"\n  groups: {p.expected_groups}")
    return "\n".join(lines)
