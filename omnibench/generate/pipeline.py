"""The render pipeline behind ``omnibench render``: plan, resume, execute, record (docs/design.md §4).

``render_dataset(RenderJob(...), progress=callback) -> RenderSummary``:

1. **Plan** (:func:`omnibench.generate.plan.plan_render`): scenes, shards, the rig, the data config.
2. **Resume** (:func:`omnibench.generate.resume.resume`, under an advisory lock on the output
   folder, ``OUT/.omnibench.lock``): which finished shards are kept, which are rendered again.
3. **Execute** the missing shards with the chosen executor (``omnibench.generate.executors``);
   each finished shard is renamed into place and the manifest is rewritten atomically. A scene
   that fails to load, place or render is recorded in the manifest with its error and the others go on.

Group seeds come from (seed, scene id, group index) alone (``shard_builder.group_seed``), so any
worker count, executor or interruption yields the same decoded data.
"""

from __future__ import annotations

import os
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from omnibench.data.card import write_dataset_card
from omnibench.data.manifest import SHARDS_DIR, load_manifest
from omnibench.data.writer import atomic_write_bytes, clear_stale_temps, commit_temp
from omnibench.fs.atomic import fault_point
from omnibench.fs.guard import output_folder
from omnibench.fs.lock import folder_lock
from omnibench.generate.executors import InProcessExecutor, LocalPoolExecutor, RayExecutor, ShardDone, ShardFailed
from omnibench.generate.job import RenderJob
from omnibench.generate.plan import RenderPlan, check_size, plan_render
from omnibench.generate.resume import ManifestState, resume
from omnibench.generate.shard_builder import ShardTask, WorkerSettings

__all__ = ["ProgressEvent", "RenderSummary", "render_dataset"]


@dataclass
class ProgressEvent:
    """Reported to ``progress``: ``kind`` is ``start`` | ``group`` | ``shard`` | ``failed`` | ``end``."""

    kind: str
    groups_done: int
    groups_total: int
    shards_done: int
    shards_total: int
    message: str = ""


@dataclass
class RenderSummary:
    out: str
    groups_total: int
    groups_rendered: int
    groups_reused: int
    shards_total: int
    shards_rendered: int
    shards_reused: int
    bytes_total: int
    seconds: float
    failed_scenes: list[dict[str, Any]]
    cleared_temps: list[str]
    rerendered: list[str]
    manifest_path: str
    #: the dataset card written (None: a README.md not written by omnibench was kept)
    card_path: str | None = None
    #: shards re-rendered because their scene's input files changed (``force``)
    outdated: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.failed_scenes

    @property
    def groups_per_second(self) -> float:
        return self.groups_rendered / self.seconds if self.seconds > 0 else 0.0


def _make_executor(plan: RenderPlan, shards_dir: Path):
    job = plan.job
    # what every worker renders with: the plan's records, whole (nothing is parsed or read again)
    settings = WorkerSettings.for_plan(
        plan, render_threads=max(1, (os.cpu_count() or 1) // job.workers) if job.workers > 1 else 0)
    if job.executor == "ray":
        return RayExecutor(settings, address=job.ray_address, num_cpus=max(1, job.workers))
    if job.workers == 1:
        return InProcessExecutor(settings)
    return LocalPoolExecutor(settings, job.workers, shards_dir)


class _ShardRun:
    """Executes the shards still to do and records each outcome: a finished shard is committed
    (renamed or written atomically into place) and the manifest saved; a failed one marks its scene
    failed (once), cancels that scene's other shards and takes back its groups from the progress.
    Progress events count groups and shards of this run only (not the reused ones). The warnings a
    shard's build raised (in whichever process) are issued here again, each distinct message once
    per scene file: every worker that loads a scene raises its loader's warnings anew."""

    def __init__(self, plan: RenderPlan, state: ManifestState, shards_dir: Path, total_groups: int,
                 total_shards: int, progress: Callable[[ProgressEvent], None] | None):
        self.plan, self.state, self.shards_dir = plan, state, shards_dir
        self.total_groups, self.total_shards, self.progress = total_groups, total_shards, progress
        self.done_groups = self.done_shards = self.rendered_groups = 0
        self.scenes_by_id = {s.scene_id: s for s in plan.scenes}
        self.failed_ids: set[str] = set()
        self.groups_seen: dict[str, int] = {}   # shard name -> groups reported so far
        self.warned: set[tuple[str, str]] = set()   # (message, scene source) already issued

    def emit(self, kind: str, message: str = "") -> None:
        if self.progress is not None:
            self.progress(ProgressEvent(kind, self.done_groups, self.total_groups, self.done_shards,
                                        self.total_shards, message))

    def on_group(self, name: str) -> None:
        self.done_groups += 1
        self.groups_seen[name] = self.groups_seen.get(name, 0) + 1
        self.emit("group")

    def forward_warnings(self, ev: ShardDone | ShardFailed) -> None:
        scene = self.scenes_by_id.get(ev.task.scene_id)
        source = scene.source if scene is not None else ev.task.scene_id
        for w in ev.warnings:
            if (w.message, source) in self.warned:
                continue
            self.warned.add((w.message, source))
            # a loader's warning names its file; anything else gets the scene it came from
            text = w.message if source in w.message else f"{w.message} (scene {ev.task.scene_id})"
            warnings.warn(text, w.category_class(), stacklevel=2)

    def execute(self, executor, todo: list[ShardTask]) -> None:
        try:
            for ev in executor.run(todo, self.on_group):
                self.forward_warnings(ev)
                if isinstance(ev, ShardDone):
                    self.commit(ev)
                else:
                    assert isinstance(ev, ShardFailed)
                    self.fail(ev, executor)
        finally:
            executor.close()

    def commit(self, ev: ShardDone) -> None:
        final = self.shards_dir / ev.task.name
        if ev.temp_path is not None:
            commit_temp(Path(ev.temp_path), final)
        else:
            atomic_write_bytes(final, ev.data)
        fault_point("shard-renamed")  # tests: a kill here leaves a shard the manifest lacks
        self.state.add_shard(ev.task, ev.info)
        self.state.save()
        fault_point("shard-committed")  # tests: slow the commits down so a kill lands mid-run
        self.done_shards += 1
        self.rendered_groups += ev.info.rows
        self.emit("shard", ev.task.name)

    def fail(self, ev: ShardFailed, executor) -> None:
        sid = ev.task.scene_id
        self.done_groups -= self.groups_seen.pop(ev.task.name, 0)   # reported, but lost with the shard
        if sid not in self.failed_ids:
            self.failed_ids.add(sid)
            executor.cancel_scene(sid)
            self.state.add_failure(self.scenes_by_id[sid], ev.error, ev.traceback, ev.task.name)
            self.state.save()
        self.emit("failed", f"{sid}: {ev.error}")


def render_dataset(job: RenderJob, progress: Callable[[ProgressEvent], None] | None = None,
                   plan: RenderPlan | None = None) -> RenderSummary:
    """Render (or finish rendering) the dataset described by ``job`` into ``job.out``.

    Returns a summary; scenes that failed are listed in it and in the manifest (the caller decides
    the exit code). Raises InputError for a bad job, an output folder holding another config or
    another render in progress (``OUT/.omnibench.lock``), or scene inputs that changed (unless
    ``job.force``); FileOperationError for an OS error (disk full, read-only), with temp files removed.
    """
    t0 = time.perf_counter()
    plan = plan or plan_render(job)
    check_size(plan)
    root = output_folder(plan.job.out)
    with folder_lock(root, "render"):
        previous = load_manifest(root)
        try:
            return _render_locked(plan, root, previous, progress, t0)
        except BaseException:
            # our own temp files (the lock makes any omnibench temp here ours or stale): never left behind
            if previous is not None or (root / "manifest.json").exists():
                clear_stale_temps(root / SHARDS_DIR)
                clear_stale_temps(root)
            raise


def _render_locked(plan: RenderPlan, root: Path, previous: dict | None,
                   progress: Callable[[ProgressEvent], None] | None, t0: float) -> RenderSummary:
    shards_dir = root / SHARDS_DIR
    kept = resume(plan, root, previous)
    state, todo = kept.state, kept.todo
    run = _ShardRun(plan, state, shards_dir, sum(t.count for t in todo), len(todo), progress)
    run.emit("start")
    if todo:
        run.execute(_make_executor(plan, shards_dir), todo)
    state.save()
    card = write_dataset_card(root, state.data)
    run.emit("end")
    m = state.data
    return RenderSummary(
        out=str(root), groups_total=plan.num_groups, groups_rendered=run.rendered_groups,
        groups_reused=kept.reused_groups, shards_total=len(plan.shards), shards_rendered=run.done_shards,
        shards_reused=len(plan.shards) - len(todo), bytes_total=m["counts"]["bytes"],
        seconds=time.perf_counter() - t0, failed_scenes=list(m["failed_scenes"]), cleared_temps=kept.cleared,
        rerendered=kept.rerendered, manifest_path=str(root / "manifest.json"), outdated=kept.outdated,
        card_path=None if card is None else str(card))
