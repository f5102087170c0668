"""Planning a render (docs/design.md §4): scenes, shards, the rig and the hashed data config.

``plan_render(job)`` parses the scene spec (cheap, no mesh is loaded), reads the rig once (its
sampler and the ``placement:`` mapping of its YAML), and cuts each scene's groups into consecutive
shards of ``groups_per_shard`` named ``<scene>-<k>.parquet``. The plan carries the parsed
``SceneRef``s, the rig sampler and the merged ``PlacementConfig``: workers receive them whole and
parse or read nothing again.
"""

from __future__ import annotations

import bisect
import hashlib
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omnibench.data import codecs
from omnibench.data.manifest import config_sha256
from omnibench.data.schema import FORMAT_VERSION
from omnibench.errors import InputError
from omnibench.generate.job import RenderJob
from omnibench.generate.shard_builder import ShardTask
from omnibench.rigs.placement import PlacementConfig
from omnibench.rigs.spec import RigSampler
from omnibench.scenes.sources import SceneRef

__all__ = ["MAX_SHARDS", "PlannedScene", "PlannedShards", "RenderPlan", "SceneShardNames", "check_size",
           "data_config", "groups_for", "plan_render", "shard_name"]

#: Most shards one render may plan: the manifest lists every shard (a few hundred bytes each) and
#: readers refuse a manifest over ``MANIFEST_MAX_BYTES`` (256 MiB).
MAX_SHARDS = 500_000


class SceneShardNames(Sequence):
    """The shard names of one scene, ``shard_name(scene_id, k)`` for ``k < count``, made on access:
    a plan costs memory per scene, not per shard or group."""

    def __init__(self, scene_id: str, count: int):
        self.scene_id, self.count = scene_id, count

    def __len__(self) -> int:
        return self.count

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(self.count))]
        if k < 0:
            k += self.count
        if not 0 <= k < self.count:
            raise IndexError(f"shard {k} of scene {self.scene_id!r} out of range ({self.count} shards)")
        return shard_name(self.scene_id, k)

    def __contains__(self, name) -> bool:
        prefix = shard_name(self.scene_id, 0)[: -len("00000.parquet")]
        if not isinstance(name, str) or not name.startswith(prefix) or not name.endswith(".parquet"):
            return False
        digits = name[len(prefix): -len(".parquet")]
        return digits.isdigit() and int(digits) < self.count and shard_name(self.scene_id, int(digits)) == name

    def __eq__(self, other) -> bool:
        return list(self) == list(other) if isinstance(other, Sequence) else NotImplemented

    def __repr__(self) -> str:
        return f"SceneShardNames({self.scene_id!r}, {self.count})"


@dataclass
class PlannedScene:
    index: int
    scene_id: str
    dataset: str
    split: str
    source: str
    num_groups: int
    shards: SceneShardNames
    ref: SceneRef


class PlannedShards(Sequence):
    """Every shard of a plan in order (scene by scene, groups consecutive), each
    :class:`ShardTask` computed from the scene's group count on access; memory is O(scenes)."""

    def __init__(self, scenes: list[PlannedScene], groups_per_shard: int):
        self.scenes, self.per_shard = scenes, groups_per_shard
        self.starts: list[int] = []   # index of each scene's first shard
        total = 0
        for sc in scenes:
            self.starts.append(total)
            total += len(sc.shards)
        self.total = total

    def __len__(self) -> int:
        return self.total

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(self.total))]
        if i < 0:
            i += self.total
        if not 0 <= i < self.total:
            raise IndexError(f"shard {i} out of range ({self.total} shards)")
        si = bisect.bisect_right(self.starts, i) - 1
        sc, k = self.scenes[si], i - self.starts[si]
        first = k * self.per_shard
        return ShardTask(name=sc.shards[k], scene_index=sc.index, scene_id=sc.scene_id, dataset=sc.ref.dataset,
                         split=sc.split, first=first, count=min(self.per_shard, sc.num_groups - first))

    def __iter__(self):
        for i in range(self.total):
            yield self[i]


@dataclass
class RenderPlan:
    """A checked job, its scenes and shards, the rig sampler and merged placement every worker
    uses, and the data config (hashed: a resumed run must match it exactly). ``rig_files``: the
    files the rig was read from (fingerprinted in the manifest's ``rig_inputs``)."""

    job: RenderJob
    scenes: list[PlannedScene]
    shards: PlannedShards
    config: dict[str, Any]
    config_sha256: str
    rig: RigSampler
    placement: PlacementConfig
    rig_files: tuple[Path, ...] = ()

    @property
    def num_groups(self) -> int:
        return sum(s.num_groups for s in self.scenes)

    @property
    def refs(self) -> tuple[SceneRef, ...]:
        """The planned scenes' refs, by ``ShardTask.scene_index``."""
        return tuple(s.ref for s in self.scenes)


_SAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def shard_name(scene_id: str, k: int) -> str:
    """Deterministic file name of shard ``k`` of a scene; ids with unsafe characters get a hash suffix."""
    safe = _SAFE.sub("_", scene_id).strip("._") or "scene"
    if safe != scene_id:
        safe = f"{safe}~{hashlib.sha256(scene_id.encode()).hexdigest()[:8]}"
    return f"{safe}-{k:05d}.parquet"


def groups_for(job: RenderJob, scene_id: str) -> int:
    """Groups of scene ``scene_id``: the first ``groups_by_scene_suffix`` entry its id ends with,
    else ``groups_per_scene``."""
    for suffix, n in job.groups_by_scene_suffix.items():
        if scene_id.endswith(suffix):
            return int(n)
    return int(job.groups_per_scene)


def data_config(job: RenderJob, placement: dict[str, Any], scene_ids: list[str]) -> dict[str, Any]:
    """The fields that define the data (hashed; a resumed run must match them exactly).
    ``placement``: the merged placement mapping (rig YAML < preset < command line) as JSON.
    Settings added after the first datasets appear only when not at their default, so datasets
    rendered before them keep their hash."""
    r, t = job.render, job.textures
    config = {
        "format_version": FORMAT_VERSION,
        "scenes": job.scenes, "up": job.up, "max_scenes": job.max_scenes, "rig": job.rig,
        "groups_per_scene": job.groups_per_scene, "groups_by_scene_suffix": dict(job.groups_by_scene_suffix),
        "height": r.height, "width": 2 * r.height, "seed": job.seed, "renderer": job.renderer,
        "depth_dtype": job.depth_dtype, "groups_per_shard": job.groups_per_shard,
        "max_range": r.max_range, "depth_noise": r.depth_noise, "placement": placement,
        "codecs": {"rgb": f"png zlib level {codecs.PNG_LEVEL}, parquet column zstd level -1",
                   "depth": f"exr {job.depth_dtype} ZIP level {codecs.EXR_ZIP_LEVEL}, channel "
                            f"{codecs.DEPTH_CHANNEL}"},
        **({"missing_textures": t.missing_textures} if t.missing_textures != "error" else {}),
        **({"spp": r.spp} if r.spp != 1 else {}),
        **({"normals": True, "normals_codec": "exr half, channels X Y Z, camera frame (OpenCV)"}
           if r.normals else {}),
        **({"texture_max_size": int(t.texture_max_size)} if t.texture_max_size is not None else {}),
        **({"native": {"size": r.native_size, "scale": float(r.native_scale),
                       "codecs": "native_rgb png, native_depth exr like depth, native_camera JSON camchain keys"}}
           if r.native else {}),
        "scene_ids": list(scene_ids),
    }
    return config


def plan_render(job: RenderJob) -> RenderPlan:
    """List ``job``'s scenes and shards, load its rig (no mesh is loaded, nothing is written)."""
    from omnibench.rigs.loader import read_rig
    from omnibench.rigs.placement_options import check, make_config, merged, to_json
    from omnibench.scenes.spec import parse_scene_spec

    rig, rig_placement, rig_files = read_rig(job.rig)
    placement = to_json(merged(rig_placement, job.placement))
    check(placement, f"placement of rig {job.rig!r} with the job's overrides")
    refs = parse_scene_spec(job.scenes, up=job.up)
    if job.max_scenes is not None:
        refs = refs[: int(job.max_scenes)]
    if not refs:
        raise InputError(f"scene spec {job.scenes!r} lists no scenes")
    seen: dict[str, int] = {}
    scenes = []
    for i, ref in enumerate(refs):
        if ref.scene_id in seen:
            raise InputError(f"scene spec {job.scenes!r} lists scene {ref.scene_id!r} twice "
                             f"(positions {seen[ref.scene_id]} and {i})")
        seen[ref.scene_id] = i
        n = groups_for(job, ref.scene_id)
        names = SceneShardNames(ref.scene_id, -(-n // job.groups_per_shard))
        scenes.append(PlannedScene(i, ref.scene_id, ref.dataset, ref.split, str(getattr(ref, "source", "")),
                                   n, names, ref))
    config = data_config(job, placement, [s.scene_id for s in scenes])
    return RenderPlan(job, scenes, PlannedShards(scenes, job.groups_per_shard), config, config_sha256(config),
                      rig, make_config(placement), rig_files)


def check_size(plan: RenderPlan) -> None:
    """Refuse a plan of more than :data:`MAX_SHARDS` shards (InputError): its manifest, which lists
    every shard, would be larger than readers accept. Asked before anything is written."""
    if len(plan.shards) > MAX_SHARDS:
        raise InputError(f"the render plans {len(plan.shards)} shards ({plan.num_groups} groups); at most "
                         f"{MAX_SHARDS} shards fit a manifest: lower --groups-per-scene or raise "
                         f"--groups-per-shard")
