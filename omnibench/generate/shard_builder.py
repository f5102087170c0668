"""Rendering one shard: the code every executor runs (in-process, pool worker or Ray task).

A shard is a run of consecutive groups of one scene. Everything random in a group derives from its
seed :func:`group_seed` (global seed, scene id, group index), so a shard's bytes do not depend on
which process renders it, in which order, or how often it was interrupted.
"""

from __future__ import annotations

import hashlib
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from omnibench.data.schema import group_to_row
from omnibench.data.writer import ShardInfo, ShardWriter, sha256_bytes
from omnibench.errors import InputError
from omnibench.provenance import compute_platform
from omnibench.records import Group, View
from omnibench.rigs.placement import PlacementConfig
from omnibench.rigs.spec import RigSampler
from omnibench.scenes.sources import SceneRef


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


@dataclass(frozen=True)
class WorkerSettings:
    """What every worker renders with: the plan's records, whole (plain, picklable).

    job: the ``omnibench.generate.job.RenderJob`` (its ``render`` and ``textures`` records, renderer,
    depth dtype, seed; typed Any: the job module imports the executors, which import this one);
    scenes: the planned ``SceneRef``s by ``ShardTask.scene_index``; rig: the ``RigSampler``;
    placement: the merged ``PlacementConfig``; render_threads: 0 = the renderer's default."""

    job: Any
    scenes: tuple[SceneRef, ...]
    rig: RigSampler
    placement: PlacementConfig
    config_sha256: str
    render_threads: int = 0

    @classmethod
    def for_plan(cls, plan, render_threads: int = 0) -> "WorkerSettings":
        """The records of ``plan`` (an ``omnibench.generate.plan.RenderPlan``), passed through whole."""
        return cls(job=plan.job, scenes=plan.refs, rig=plan.rig, placement=plan.placement,
                   config_sha256=plan.config_sha256, render_threads=render_threads)


def release_for_lender(scene, renderer) -> bool:
    """Drop ``scene``'s mesh arrays (``Scene.release_mesh_arrays``: bounds and triangle count stay)
    when ``renderer`` lends its own loaded scene to placement (``IntersectionSceneLender``): then
    nothing of a shard reads them again — placement casts in the renderer's scene and gathers the
    hit faces' normals from its buffers, and needs of the scene only its bounds, ``meta`` and
    flags — so on a 5 M-triangle OBJ the worker no longer holds ~112 MB of float32 vertices, int32
    faces and float32 uv beside the renderer's copy. The worker also marks the scene
    ``geometry_disposable`` before the build, so the Mitsuba renderer drops them itself as soon as
    its tables hold their copy (before its BVH and atlas); this call then only records that they
    are gone. Returns whether they are dropped."""
    from omnibench.render.base import IntersectionSceneLender

    if not isinstance(renderer, IntersectionSceneLender):
        return False   # placement builds its own caster from the scene's meshes (pyrender, plugins)
    scene.release_mesh_arrays()
    return True


class SceneCache:
    """Per-process state: the last loaded scene with its renderer (a worker renders all groups of a
    scene after loading it once). Once the renderer is built, a scene whose renderer lends its
    loaded scene to placement keeps only its bounds, flags and ``meta`` (:func:`release_for_lender`).
    The process's large freed blocks go back to the OS (:func:`omnibench.generate.heap.return_large_blocks`),
    so one scene's load temporaries do not stay resident through its renderer's build."""

    def __init__(self, settings: WorkerSettings):
        from omnibench.generate.heap import return_large_blocks

        return_large_blocks()
        self.settings = settings
        self._loaded: tuple[str, Any, Any] | None = None  # (scene_id, scene, renderer)
        self.load_warnings: list[str] = []  # warnings raised while loading the current scene

    def scene_and_renderer(self, task: ShardTask):
        if self._loaded is not None and self._loaded[0] == task.scene_id:
            return self._loaded[1], self._loaded[2]
        self.close()
        ref = self.settings.scenes[task.scene_index]
        from omnibench.render import make_renderer

        import warnings

        from omnibench.scenes.mesh_loader import MeshWarning

        textures = self.settings.job.textures
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", MeshWarning)
            scene = ref.load(missing_textures=textures.missing_textures)
        self.load_warnings = [str(w.message) for w in caught if issubclass(w.category, MeshWarning)]
        for w in caught:  # recorded for the manifest, and still a warning for whoever runs the build
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        if textures.texture_max_size is not None:
            from omnibench.scenes.texture_image import limit_scene_textures

            limit_scene_textures(scene, textures.texture_max_size)
        # a renderer that copies the mesh arrays may drop them while it builds (Mitsuba does; pyrender
        # ignores the flag, and placement then reads them for its own caster)
        scene.geometry_disposable = True
        renderer = make_renderer(self.settings.job.renderer, scene)
        release_for_lender(scene, renderer)
        self._loaded = (task.scene_id, scene, renderer)
        return scene, renderer

    def close(self) -> None:
        if self._loaded is not None:
            try:
                self._loaded[2].close()
            finally:
                self._loaded = None


def scene_facts(cache: SceneCache, task: ShardTask) -> dict[str, Any]:
    """What the manifest records about the task's (loaded) scene: how placement decided indoor /
    open, and the loader's warnings (skipped faces, substituted textures)."""
    from omnibench.rigs.placement import resolve_indoor
    from omnibench.rigs.raycast import caster_for_renderer

    scene, renderer = cache.scene_and_renderer(task)
    facts: dict[str, Any] = {"placement": resolve_indoor(scene, cache.settings.placement,
                                                         caster_for_renderer(renderer))}
    if cache.load_warnings:
        facts["load_warnings"] = list(cache.load_warnings)
    return facts


def render_group(cache: SceneCache, task: ShardTask, index: int) -> Group:
    """Render group ``index`` of the task's scene as a :class:`Group` (poses ``T_world_cam``,
    world Z-up, metres; depth is range in metres, 0 = invalid)."""
    from omnibench.rigs import sample_group_poses
    from omnibench.rigs.raycast import caster_for_renderer

    s = cache.settings
    scene, renderer = cache.scene_and_renderer(task)
    seed = group_seed(s.job.seed, task.scene_id, index)
    # placement casts in the renderer's own scene when it lends one (no second BVH; same poses)
    poses = sample_group_poses(scene, s.rig, seed, placement=s.placement, caster=caster_for_renderer(renderer))
    T = np.asarray(poses.T_world_cam, dtype=np.float64)
    rendered = renderer.render([T[i] for i in range(T.shape[0])], s.job.render, seed=seed)
    natives = _native_views(renderer, poses, T, s.job.render, seed)
    views = [View(rgb=rv.rgb, depth=rv.depth, valid=rv.valid, fov_deg=float(poses.fov_deg[i]),
                  T_world_cam=T[i], depth_half=getattr(rv, "depth_half", None), normals=rv.normals,
                  native=natives[i]) for i, rv in enumerate(rendered)]
    return Group(group_id=f"{task.scene_id}/{index}", dataset=task.dataset, scene_id=task.scene_id,
                 split=task.split, views=views, rig=dict(poses.rig), seed=seed,
                 renderer=getattr(renderer, "name", s.job.renderer))


def _native_views(renderer, poses, T: np.ndarray, config, seed: int) -> list:
    """Each view's :class:`~omnibench.records.NativeView` with ``config.native`` (its camera from
    ``omnibench.render.native.native_cameras``), else None per view."""
    if not config.native:
        return [None] * T.shape[0]
    from omnibench.render.native import native_cameras, render_native

    cameras = native_cameras(poses.models, poses.fov_deg, config)
    return render_native(renderer, T, cameras, poses.fov_deg, config, seed=seed)


def build_shard(cache: SceneCache, task: ShardTask,
                on_group: Callable[[], None] | None = None) -> tuple[bytes, ShardInfo]:
    """Render and encode every group of ``task``; returns the shard's Parquet bytes and its info.

    Encoding (PNG/EXR cells, Parquet pages) runs on one background thread while this thread
    renders the next group: the codecs are single-threaded, so done in line they would leave a
    core idle while Dr.Jit waits. One thread keeps rows in order; at most two groups wait for it.
    """
    writer = ShardWriter(cache.settings.config_sha256, task.name, normals=cache.settings.job.render.normals,
                         native=cache.settings.job.render.native)
    dtype = cache.settings.job.depth_dtype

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
