"""Rendering one shard: the code every executor runs (in-process, pool worker or Ray task).

A shard is a run of consecutive groups of one scene. Everything random in a group derives from its
seed :func:`group_seed` (global seed, scene id, group index), so a shard's bytes do not depend on
which process renders it, in which order, or how often it was interrupted.
"""

from __future__ import annotations

import hashlib
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from omnibench.data.schema import group_to_row
from omnibench.data.writer import ShardInfo, ShardWriter, sha256_bytes
from omnibench.errors import InputError
from omnibench.provenance import compute_platform
from omnibench.records import Group, View


def group_seed(seed: int, scene_id: str, index: int) -> int:
    """Seed of group ``index`` of scene ``scene_id`` under global ``seed`` (a 63-bit int).

    Built with ``np.random.SeedSequence`` from the global seed, the sha256 of the scene id (a
    stable hash — Python's ``hash()`` is salted per process) and the index.
    """
    if int(seed) < 0 or int(index) < 0:
        raise InputError(f"seed and group index must be >= 0, got seed={seed}, index={index}")
    words = np.frombuffer(hashlib.sha256(scene_id.encode("utf-8")).digest()[:16], dtype="<u4")
    s = int(seed)
    entropy = [s & 0xFFFFFFFF, (s >> 32) & 0xFFFFFFFF, *(int(w) for w in words), int(index)]
    state = np.random.SeedSequence(entropy).generate_state(1, dtype=np.uint64)[0]
    return int(state >> np.uint64(1))


@dataclass(frozen=True)
class ShardTask:
    """One shard to render: groups ``first .. first+count-1`` of scene ``scene_index`` of the plan."""

    name: str
    scene_index: int
    scene_id: str
    dataset: str
    split: str
    first: int
    count: int

    @property
    def group_indices(self) -> range:
        return range(self.first, self.first + self.count)


@dataclass
class WorkerSettings:
    """What a worker needs to rebuild scenes, rig and renderer by itself (plain, picklable)."""

    scenes: str
    up: str
    rig: str
    renderer: str
    height: int
    seed: int
    depth_dtype: str
    max_range: float
    depth_noise: float
    config_sha256: str
    placement: dict[str, Any] = field(default_factory=dict)
    render_threads: int = 0  # 0 = the renderer's default
    missing_textures: str = "error"
    spp: int = 1          # colour samples per pixel
    normals: bool = False  # write per-view normal cells
    texture_max_size: int | None = None  # longer texture side cap (area filter); None = as stored


class SceneCache:
    """Per-process state: the parsed scene list, the rig sampler and the last loaded scene with its
    renderer (a worker renders all groups of a scene after loading it once)."""

    def __init__(self, settings: WorkerSettings):
        self.settings = settings
        self._refs = None
        self._rig = None
        self._loaded: tuple[str, Any, Any] | None = None  # (scene_id, scene, renderer)
        self.load_warnings: list[str] = []  # warnings raised while loading the current scene

    def refs(self):
        if self._refs is None:
            from omnibench.scenes.spec import parse_scene_spec

            self._refs = parse_scene_spec(self.settings.scenes, up=self.settings.up)
        return self._refs

    def rig(self):
        if self._rig is None:
            from omnibench.rigs import load_rig

            self._rig = load_rig(self.settings.rig)
        return self._rig

    def scene_and_renderer(self, task: ShardTask):
        if self._loaded is not None and self._loaded[0] == task.scene_id:
            return self._loaded[1], self._loaded[2]
        self.close()
        refs = self.refs()
        if not 0 <= task.scene_index < len(refs) or refs[task.scene_index].scene_id != task.scene_id:
            raise InputError(f"scene spec {self.settings.scenes!r} no longer lists scene "
                             f"{task.scene_id!r} at position {task.scene_index}")
        from omnibench.render import make_renderer

        import warnings

        from omnibench.scenes.mesh_loader import MeshWarning

        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", MeshWarning)
            scene = refs[task.scene_index].load(missing_textures=self.settings.missing_textures)
        self.load_warnings = [str(w.message) for w in caught if issubclass(w.category, MeshWarning)]
        for w in caught:  # recorded for the manifest, and still a warning for whoever runs the build
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        if self.settings.texture_max_size is not None:
            from omnibench.scenes.texture_image import limit_scene_textures

            limit_scene_textures(scene, self.settings.texture_max_size)
        renderer = make_renderer(self.settings.renderer, scene)
        self._loaded = (task.scene_id, scene, renderer)
        return scene, renderer

    def close(self) -> None:
        if self._loaded is not None:
            try:
                self._loaded[2].close()
            finally:
                self._loaded = None


def _placement(settings: WorkerSettings):
    if not settings.placement:
        return None
    from omnibench.rigs.placement_options import make_config

    return make_config(settings.placement)


def scene_facts(cache: SceneCache, task: ShardTask) -> dict[str, Any]:
    """What the manifest records about the task's (loaded) scene: how placement decided indoor /
    open, and the loader's warnings (skipped faces, substituted textures)."""
    from omnibench.rigs.placement import PlacementConfig, resolve_indoor

    scene, _ = cache.scene_and_renderer(task)
    facts: dict[str, Any] = {"placement": resolve_indoor(scene, _placement(cache.settings) or PlacementConfig())}
    if cache.load_warnings:
        facts["load_warnings"] = list(cache.load_warnings)
    return facts


def render_group(cache: SceneCache, task: ShardTask, index: int) -> Group:
    """Render group ``index`` of the task's scene as a :class:`Group` (poses ``T_world_cam``,
    world Z-up, metres; depth is range in metres, 0 = invalid)."""
    from omnibench.render.base import RenderConfig
    from omnibench.rigs import sample_group_poses
    from omnibench.rigs.raycast import caster_for_renderer

    s = cache.settings
    scene, renderer = cache.scene_and_renderer(task)
    seed = group_seed(s.seed, task.scene_id, index)
    # placement casts in the renderer's own scene when it lends one (no second BVH; same poses)
    poses = sample_group_poses(scene, cache.rig(), seed, placement=_placement(s),
                               caster=caster_for_renderer(renderer))
    T = np.asarray(poses.T_world_cam, dtype=np.float64)
    config = RenderConfig(height=s.height, max_range=s.max_range, depth_noise=s.depth_noise, spp=s.spp,
                          normals=s.normals)
    rendered = renderer.render([T[i] for i in range(T.shape[0])], config, seed=seed)
    views = [View(rgb=rv.rgb, depth=rv.depth, valid=rv.valid, fov_deg=float(poses.fov_deg[i]),
                  T_world_cam=T[i], depth_half=getattr(rv, "depth_half", None), normals=rv.normals)
                  for i, rv in enumerate(rendered)]
    return Group(group_id=f"{task.scene_id}/{index}", dataset=task.dataset, scene_id=task.scene_id,
                 split=task.split, views=views, rig=dict(poses.rig), seed=seed,
                 renderer=getattr(renderer, "name", s.renderer))


def build_shard(cache: SceneCache, task: ShardTask,
                on_group: Callable[[], None] | None = None) -> tuple[bytes, ShardInfo]:
    """Render and encode every group of ``task``; returns the shard's Parquet bytes and its info.

    Encoding (PNG/EXR cells, Parquet pages) runs on one background thread while this thread
    renders the next group: the codecs are single-threaded, so done in line they would leave a
    core idle while Dr.Jit waits. One thread keeps rows in order; at most two groups wait for it.
    """
    writer = ShardWriter(cache.settings.config_sha256, task.name, normals=cache.settings.normals)
    dtype = cache.settings.depth_dtype

    def encode(group: Group) -> None:
        writer.add_row(group_to_row(group, dtype))

    pending: list[Future] = []
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="omnibench-encode") as pool:
        try:
            for index in task.group_indices:
                group = render_group(cache, task, index)
                pending.append(pool.submit(encode, group))
                del group
                while len(pending) > 2 or (pending and pending[0].done()):
                    pending.pop(0).result()  # re-raises an encoding error here
                    if on_group is not None:
                        on_group()
            while pending:
                pending.pop(0).result()
                if on_group is not None:
                    on_group()
        finally:
            for f in pending:
                f.cancel()
    data = writer.finish()
    return data, ShardInfo(name=task.name, rows=writer.rows, bytes=len(data), sha256=sha256_bytes(data),
                           scene=scene_facts(cache, task), platform=compute_platform())
