"""The render job: what ``omnibench render`` does, as typed records, and its resolution of presets.

A :class:`RenderJob` is checked when it is made and holds one record per concern: the render
settings (:class:`~omnibench.render.base.RenderConfig`: height, range cap, depth noise, spp,
normals), the texture settings (:class:`TextureConfig`) and the placement overrides (typed
``PlacementConfig`` fields). Defaults live on those dataclasses only; the CLI reads them from there.

:meth:`RenderJob.from_options` builds a job from flat options (the CLI's flags, by field name),
where None means "not given": a given option beats the preset's value, which beats the default.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Mapping

from omnibench.data import codecs
from omnibench.errors import InputError
from omnibench.generate.executors import EXECUTORS
from omnibench.render.base import RenderConfig
from omnibench.render.registry import DEFAULT_RENDERER
from omnibench.scenes.obj import MISSING_TEXTURES
from omnibench.scenes.sources import UP_AXES


@dataclass(frozen=True)
class TextureConfig:
    """How scenes' textures are read.

    missing_textures: ``error`` (a missing MTL or texture file fails the scene) or ``grey`` (OBJ:
        the material's Kd colour renders instead; recorded in the manifest).
    texture_max_size: textures whose longer side exceeds this many pixels are shrunk to fit (area
        filter); None keeps them as stored.
    """

    missing_textures: str = "error"
    texture_max_size: int | None = None


#: The records a job holds, by field name; ``from_options`` takes their fields by name.
_RECORDS: dict[str, type] = {"render": RenderConfig, "textures": TextureConfig}


@dataclass(frozen=True)
class RenderJob:
    """Everything ``omnibench render`` does, checked (InputError names the CLI flag).

    scenes: a scene spec (``omnibench.scenes.spec``); up: the source meshes' up axis (``z`` | ``y``);
    rig: a rig preset name, rig YAML or Kalibr camchain (``omnibench.rigs.load_rig``).
    render: the render settings every group is rendered with; textures: how textures are read.
    placement: ``PlacementConfig`` fields given by a preset or ``--placement KEY=VALUE`` (typed);
    they override a ``placement:`` mapping in the rig YAML (merged when the job is planned).
    groups_by_scene_suffix: groups for the scenes whose id ends with a key (else groups_per_scene).
    depth_dtype: ``float32`` | ``half`` EXR depth cells. force: re-render the scenes whose input
    files changed since their shards were made (else a resume stops with an error).
    """

    out: str
    scenes: str | None = None
    groups_per_scene: int | None = None
    rig: str = "random"
    up: str = "z"
    seed: int = 0
    max_scenes: int | None = None
    groups_by_scene_suffix: Mapping[str, int] = field(default_factory=dict)
    groups_per_shard: int = 64
    render: RenderConfig = RenderConfig()
    textures: TextureConfig = TextureConfig()
    placement: Mapping[str, Any] = field(default_factory=dict)
    renderer: str = DEFAULT_RENDERER
    depth_dtype: str = "half"
    workers: int = 1
    executor: str = "local"
    ray_address: str | None = None
    force: bool = False

    def __post_init__(self) -> None:
        from omnibench.rigs.placement_options import parse_placement

        object.__setattr__(self, "placement", parse_placement(self.placement))
        object.__setattr__(self, "groups_by_scene_suffix", dict(self.groups_by_scene_suffix))
        self._check()

    def _check(self) -> None:
        r, t = self.render, self.textures
        if not self.scenes:
            raise InputError("no scenes: pass --scenes SPEC (e.g. demo:train) or --preset NAME")
        if self.groups_per_scene is None:
            raise InputError("pass --groups-per-scene N (or a --preset)")
        for flag, v, lo in (("height", r.height, 2), ("groups-per-scene", self.groups_per_scene, 1),
                            ("groups-per-shard", self.groups_per_shard, 1), ("workers", self.workers, 1)):
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                raise InputError(f"--{flag} must be an integer >= {lo}, got {v!r}")
        from omnibench.geometry.erp import MAX_HEIGHT

        if r.height > MAX_HEIGHT:
            raise InputError(f"--height must be at most {MAX_HEIGHT} (ERP rows; width 2x), got {r.height}")
        if not isinstance(r.spp, int) or isinstance(r.spp, bool) or not 1 <= r.spp <= 256:
            raise InputError(f"--spp must be an integer in 1..256, got {r.spp!r}")
        if not r.max_range > 0:
            raise InputError(f"--max-range must be > 0 m, got {r.max_range}")
        if not 0 <= r.depth_noise < 1:
            raise InputError(f"depth_noise is a relative std in [0, 1), got {r.depth_noise!r}")
        from omnibench.render.postprocess import validate_config

        validate_config(r)   # what every backend checks: here the --native settings and a finite range
        if t.missing_textures not in MISSING_TEXTURES:
            raise InputError(f"--missing-textures {t.missing_textures!r}: choose {' or '.join(MISSING_TEXTURES)}")
        if t.texture_max_size is not None and (not isinstance(t.texture_max_size, int)
                                               or t.texture_max_size < 1):
            raise InputError(f"--texture-max-size must be an integer >= 1 (pixels), got {t.texture_max_size!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise InputError(f"--seed must be an integer >= 0, got {self.seed!r}")
        if self.depth_dtype not in codecs.DEPTH_DTYPES:
            raise InputError(f"--depth-dtype {self.depth_dtype!r}: choose one of {', '.join(codecs.DEPTH_DTYPES)}")
        if self.executor not in EXECUTORS:
            raise InputError(f"--executor {self.executor!r}: choose {' or '.join(EXECUTORS)}")
        from omnibench.render.registry import available_renderers, renderer_entry

        if self.renderer not in available_renderers():
            raise InputError(f"--renderer {self.renderer!r}: choose one of {', '.join(available_renderers())}")
        if self.up not in UP_AXES:
            raise InputError(f"--up {self.up!r}: choose {' or '.join(UP_AXES)}")
        if r.native and not renderer_entry(self.renderer).meta.get("native"):
            native = [n for n, e in available_renderers().items() if e.meta.get("native")]
            raise InputError(f"--native: renderer {self.renderer!r} cannot cast the rays of a camera model; "
                             f"use --renderer {' or '.join(native) or 'mitsuba'}")

    @classmethod
    def from_options(cls, out: str, *, preset: str | None = None, extra_scenes: str | None = None,
                     placement: Mapping[str, Any] | None = None, **options: Any) -> "RenderJob":
        """The job of flat options: this class's fields and its records' fields by name
        (``height=``, ``spp=``, ``missing_textures=`` ...). An option that is None is not given:
        it takes the preset's value, else the dataclass default. ``placement``: ``--placement``
        values (strings or typed), over the preset's. ``extra_scenes``: a spec appended to the
        preset's or ``scenes``."""
        from omnibench.generate.presets import get_preset, resolve_scene_template
        from omnibench.rigs.placement_options import merged, parse_placement

        names = option_names()
        unknown = sorted(set(options) - names)
        if unknown:
            raise InputError(f"unknown render option(s) {', '.join(unknown)}; choose from {', '.join(sorted(names))}")
        values: dict[str, Any] = {}
        preset_placement: dict[str, Any] = {}
        if preset:
            p = get_preset(preset)
            values.update({k: v for k, v in p.fields.items() if k != "placement"})
            if p.groups_by_scene_suffix:
                values["groups_by_scene_suffix"] = dict(p.groups_by_scene_suffix)
            preset_placement = parse_placement(p.fields.get("placement") or {}, f"preset {preset!r} placement")
        values.update({k: v for k, v in options.items() if v is not None})
        scenes = values.pop("scenes", None)
        if preset and scenes:
            scenes = resolve_scene_template(scenes, preset)
        if extra_scenes:
            if preset and get_preset(preset).training:
                _refuse_test_scenes(extra_scenes, preset, values.get("up") or "z")
            scenes = f"{scenes},{extra_scenes}" if scenes else extra_scenes
        records = {attr: rec(**{f.name: values.pop(f.name) for f in dataclasses.fields(rec) if f.name in values})
                   for attr, rec in _RECORDS.items()}
        return cls(out=out, scenes=scenes, placement=merged(preset_placement, parse_placement(placement or {})),
                   **records, **values)


def _refuse_test_scenes(extra_scenes: str, preset: str, up: str) -> None:
    """A training preset takes no ``--extra-scenes`` whose source holds only test data: training on
    the zero-shot test scenes would make every zero-shot score meaningless."""
    from omnibench.scenes.sources import scene_source
    from omnibench.scenes.spec import parse_scene_spec

    bad = [r for r in parse_scene_spec(extra_scenes, up=up) if getattr(scene_source(r.dataset), "test_only", False)]
    if bad:
        names = ", ".join(r.scene_id for r in bad[:4]) + (f" and {len(bad) - 4} more" if len(bad) > 4 else "")
        raise InputError(f"--extra-scenes {extra_scenes!r}: {names} belong to {bad[0].dataset}, a zero-shot test "
                         f"set; preset {preset!r} is a training set and cannot include them")


def option_names() -> set[str]:
    """The flat option names :meth:`RenderJob.from_options` takes (besides ``preset``,
    ``extra_scenes`` and ``placement``)."""
    top = {f.name for f in dataclasses.fields(RenderJob)} - set(_RECORDS) - {"out", "placement"}
    return top | {f.name for rec in _RECORDS.values() for f in dataclasses.fields(rec)}
