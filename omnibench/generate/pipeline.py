"""The render pipeline behind ``omnibench render``: plan, resume, execute, record (docs/design.md §4).

``render_dataset(RenderJob(...), progress=callback) -> RenderSummary``:

1. **Plan** (:func:`plan_render`): parse the scene spec (cheap, no mesh loading), cut each scene's
   groups into consecutive shards of ``groups_per_shard`` named ``<scene>-<k>.parquet``.
2. **Resume** (under an advisory lock on the output folder, ``OUT/.omnibench.lock``): refuse an
   output folder rendered with a different config, or one whose scenes' input files (mesh, MTL,
   textures: fingerprinted in the manifest's ``scene_inputs``) changed unless ``force`` re-renders
   those scenes; delete omnibench's own stale temp files (only in a folder with a manifest); keep a
   finished shard only when its size, sha256 and row count match the manifest (a shard
   file the manifest does not list yet — the main process died between rename and manifest
   update — is adopted when its footer names this config and shard and its row count is right);
   everything else is rendered again.
3. **Execute** the missing shards with the chosen executor; each finished shard is renamed into
   place and the manifest is rewritten atomically. A scene that fails to load, place or render is
   recorded in the manifest with its error and the others go on.

Group seeds come from (seed, scene id, group index) alone (:func:`group_seed`), so any worker
count, executor or interruption yields the same decoded data.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import re
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import pyarrow.parquet as pq

from omnibench import provenance
from omnibench.data import codecs
from omnibench.generate.executors import EXECUTORS, InProcessExecutor, LocalPoolExecutor, RayExecutor, ShardDone, \
    ShardFailed
from omnibench.data.manifest import FORMAT_NAME, SHARDS_DIR, config_sha256, content_sha256, load_manifest, \
    save_manifest
from omnibench.generate.presets import get_preset, resolve_scene_template
from omnibench.data.card import write_dataset_card
from omnibench.data.schema import FORMAT_VERSION, META_CONFIG, META_SHARD
from omnibench.generate.shard_builder import ShardTask, WorkerSettings, group_seed
from omnibench.data.writer import ShardInfo, atomic_write_bytes, clear_stale_temps, commit_temp
from omnibench.fs.fingerprint import sha256_file
from omnibench.errors import FileOperationError, InputError
from omnibench.fs.atomic import fault_point
from omnibench.fs.fingerprint import changed_files, fingerprint_files, summarize_changes
from omnibench.fs.guard import output_folder
from omnibench.fs.lock import folder_lock

__all__ = ["RenderJob", "RenderPlan", "RenderSummary", "ProgressEvent", "plan_render", "render_dataset",
           "group_seed", "shard_name", "estimate_plan"]



@dataclass
class RenderJob:
    """Everything ``omnibench render`` does. Fields left None take the preset's value, then the default.

    height: ERP height in pixels (width = 2·height); depth_dtype: ``float32`` | ``half``;
    max_range: range cap in metres; up: the source meshes' up axis (``z`` or ``y``).
    placement: ``PlacementConfig`` fields (``--placement KEY=VALUE``); they override a preset's,
    which override a ``placement:`` mapping in the rig YAML. missing_textures: ``error`` | ``grey``
    (OBJ). spp: colour samples per pixel (1 = the pixel-centre ray only). normals: also write
    a per-view camera-frame surface-normal cell.
    """

    out: str
    scenes: str | None = None
    rig: str | None = None
    groups_per_scene: int | None = None
    height: int | None = None
    seed: int = 0
    workers: int = 1
    renderer: str = "mitsuba"
    depth_dtype: str = "half"
    groups_per_shard: int = 64
    preset: str | None = None
    executor: str = "local"
    ray_address: str | None = None
    up: str | None = None
    max_range: float = 100.0
    depth_noise: float = 0.0
    max_scenes: int | None = None
    placement: dict[str, Any] = field(default_factory=dict)
    groups_by_scene_suffix: dict[str, int] = field(default_factory=dict)
    missing_textures: str | None = None
    #: re-render the scenes whose input files changed since their shards were made (else: an error)
    force: bool = False
    spp: int | None = None
    normals: bool | None = None
    #: a scene spec appended to the preset's or ``scenes`` (e.g. the user's own glTF exports)
    extra_scenes: str | None = None
    texture_max_size: int | None = None

    def resolved(self) -> "RenderJob":
        """A copy with the preset and defaults filled in and every value checked."""
        job = dataclasses.replace(self)
        if job.preset:
            p = get_preset(job.preset)
            for k, v in p.fields.items():
                if getattr(job, k) is None:
                    setattr(job, k, v)
            if not job.groups_by_scene_suffix:
                job.groups_by_scene_suffix = dict(p.groups_by_scene_suffix)
            job.scenes = resolve_scene_template(job.scenes, job.preset)
            preset_placement = p.fields.get("placement") or {}
        else:
            preset_placement = {}
        if job.extra_scenes:
            job.scenes = f"{job.scenes},{job.extra_scenes}" if job.scenes else job.extra_scenes
        job.rig = job.rig or "random"
        job.up = job.up or "z"
        job.height = 320 if job.height is None else job.height
        job.missing_textures = job.missing_textures or "error"
        job.spp = 1 if job.spp is None else job.spp
        job.normals = bool(job.normals)
        from omnibench.rigs.loader import rig_placement
        from omnibench.rigs.placement_options import merged, parse_placement, to_json

        job.placement = to_json(merged(rig_placement(job.rig),
                                       parse_placement(preset_placement, f"preset {job.preset!r} placement"),
                                       parse_placement(job.placement)))
        if job.missing_textures not in ("error", "grey"):
            raise InputError(f"--missing-textures {job.missing_textures!r}: choose error or grey")
        if not isinstance(job.spp, int) or isinstance(job.spp, bool) or not 1 <= job.spp <= 256:
            raise InputError(f"--spp must be an integer in 1..256, got {job.spp!r}")
        if not job.scenes:
            raise InputError("no scenes: pass --scenes SPEC (e.g. demo:train) or --preset NAME")
        if job.groups_per_scene is None:
            raise InputError("pass --groups-per-scene N (or a --preset)")
        for name, lo in (("height", 2), ("groups_per_scene", 1), ("groups_per_shard", 1), ("workers", 1)):
            v = getattr(job, name)
            if not isinstance(v, int) or v < lo:
                raise InputError(f"--{name.replace('_', '-')} must be an integer >= {lo}, got {v!r}")
        if job.seed < 0:
            raise InputError(f"--seed must be >= 0, got {job.seed}")
        if job.depth_dtype not in codecs.DEPTH_DTYPES:
            raise InputError(f"--depth-dtype {job.depth_dtype!r}: choose one of {', '.join(codecs.DEPTH_DTYPES)}")
        if job.executor not in EXECUTORS:
            raise InputError(f"--executor {job.executor!r}: choose {' or '.join(EXECUTORS)}")
        from omnibench.render.registry import available_renderers

        if job.renderer not in available_renderers():
            raise InputError(f"--renderer {job.renderer!r}: choose one of {', '.join(available_renderers())}")
        if job.up not in ("y", "z"):
            raise InputError(f"--up {job.up!r}: choose y or z")
        if job.texture_max_size is not None and (not isinstance(job.texture_max_size, int)
                                                 or job.texture_max_size < 1):
            raise InputError(f"--texture-max-size must be an integer >= 1 (pixels), got {job.texture_max_size!r}")
        if not job.max_range > 0:
            raise InputError(f"max_range must be > 0 m, got {job.max_range}")
        return job

    def data_config(self) -> dict[str, Any]:
        """The fields that define the data (hashed; a resumed run must match them exactly).
        ``texture_max_size`` appears only when set, so datasets rendered without it keep their hash."""
        config = {
            "format_version": FORMAT_VERSION,
            "scenes": self.scenes, "up": self.up, "max_scenes": self.max_scenes, "rig": self.rig,
            "groups_per_scene": self.groups_per_scene, "groups_by_scene_suffix": self.groups_by_scene_suffix,
            "height": self.height, "width": 2 * self.height, "seed": self.seed, "renderer": self.renderer,
            "depth_dtype": self.depth_dtype, "groups_per_shard": self.groups_per_shard,
            "max_range": self.max_range, "depth_noise": self.depth_noise, "placement": self.placement,
            "codecs": {"rgb": f"png zlib level {codecs.PNG_LEVEL}, parquet column zstd level -1",
                       "depth": f"exr {self.depth_dtype} ZIP level {codecs.EXR_ZIP_LEVEL}, channel "
                                f"{codecs.DEPTH_CHANNEL}"},
            # recorded only when not the default: a dataset on disk whose config lacks these keys was
            # rendered with the defaults, and its config hash (checked on resume) must stay the same
            **({"missing_textures": self.missing_textures} if self.missing_textures not in (None, "error") else {}),
            **({"spp": self.spp} if self.spp not in (None, 1) else {}),
            **({"normals": True, "normals_codec": "exr half, channels X Y Z, camera frame (OpenCV)"}
               if self.normals else {}),
        }
        if self.texture_max_size is not None:
            config["texture_max_size"] = int(self.texture_max_size)
        return config


@dataclass
class PlannedScene:
    index: int
    scene_id: str
    dataset: str
    split: str
    source: str
    num_groups: int
    shards: list[str]


@dataclass
class RenderPlan:
    job: RenderJob
    scenes: list[PlannedScene]
    shards: list[ShardTask]
    config: dict[str, Any]
    config_sha256: str

    @property
    def num_groups(self) -> int:
        return sum(s.num_groups for s in self.scenes)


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


_SAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def shard_name(scene_id: str, k: int) -> str:
    """Deterministic file name of shard ``k`` of a scene; ids with unsafe characters get a hash suffix."""
    safe = _SAFE.sub("_", scene_id).strip("._") or "scene"
    if safe != scene_id:
        safe = f"{safe}~{hashlib.sha256(scene_id.encode()).hexdigest()[:8]}"
    return f"{safe}-{k:05d}.parquet"


def _groups_for(job: RenderJob, scene_id: str) -> int:
    for suffix, n in job.groups_by_scene_suffix.items():
        if scene_id.endswith(suffix):
            return int(n)
    return int(job.groups_per_scene)


def plan_render(job: RenderJob) -> RenderPlan:
    """Resolve ``job`` and list its scenes and shards (no mesh is loaded, nothing is written)."""
    from omnibench.scenes.spec import parse_scene_spec

    job = job.resolved()
    refs = parse_scene_spec(job.scenes, up=job.up)
    if job.max_scenes is not None:
        refs = refs[: int(job.max_scenes)]
    if not refs:
        raise InputError(f"scene spec {job.scenes!r} lists no scenes")
    seen = {}
    scenes, shards = [], []
    for i, ref in enumerate(refs):
        if ref.scene_id in seen:
            raise InputError(f"scene spec {job.scenes!r} lists scene {ref.scene_id!r} twice "
                             f"(positions {seen[ref.scene_id]} and {i})")
        seen[ref.scene_id] = i
        n = _groups_for(job, ref.scene_id)
        names = []
        for k, first in enumerate(range(0, n, job.groups_per_shard)):
            t = ShardTask(name=shard_name(ref.scene_id, k), scene_index=i, scene_id=ref.scene_id,
                          dataset=ref.dataset, split=ref.split, first=first,
                          count=min(job.groups_per_shard, n - first))
            shards.append(t)
            names.append(t.name)
        scenes.append(PlannedScene(i, ref.scene_id, ref.dataset, ref.split, str(getattr(ref, "source", "")),
                                   n, names))
    config = job.data_config()
    config["scene_ids"] = [s.scene_id for s in scenes]
    return RenderPlan(job, scenes, shards, config, config_sha256(config))


def estimate_plan(plan: RenderPlan) -> dict[str, float]:
    """Bytes and single-core-equivalent CPU seconds of a plan (the summary of
    ``omnibench.generate.dryrun.dry_run``, which also checks every scene file's header)."""
    from omnibench.generate.dryrun import dry_run

    d = dry_run(plan)
    return {"views_per_group": d.views_per_group, "bytes_per_group": d.bytes_per_group, "bytes": d.bytes,
            "cpu_seconds": d.cpu_seconds}


# -- resume -----------------------------------------------------------------------------------

def _shard_matches(path: Path, rec: dict) -> bool:
    try:
        st = path.stat()
    except OSError:
        return False
    if st.st_size != rec.get("bytes"):
        return False
    try:
        if pq.ParquetFile(path).metadata.num_rows != rec.get("rows"):
            return False
    except Exception:
        return False
    return sha256_file(path) == rec.get("sha256")


def _adopt(path: Path, task: ShardTask, cfg_hash: str) -> ShardInfo | None:
    """A shard file without a manifest entry: keep it if its footer says it is this very shard."""
    try:
        md = pq.ParquetFile(path).metadata
        kv = md.metadata or {}
        if kv.get(META_CONFIG, b"").decode() != cfg_hash or kv.get(META_SHARD, b"").decode() != task.name:
            return None
        if md.num_rows != task.count:
            return None
        ids = pq.read_table(path, columns=["group_id"]).column("group_id").to_pylist()
        if ids != [f"{task.scene_id}/{i}" for i in task.group_indices]:
            return None
    except Exception:
        return None
    return ShardInfo(task.name, task.count, path.stat().st_size, sha256_file(path))


def _config_diff(old: dict, new: dict) -> list[str]:
    keys = sorted(set(old) | set(new))
    return [k for k in keys if old.get(k) != new.get(k)]


class _ManifestState:
    """The manifest being maintained during a run (saved atomically after every change)."""

    def __init__(self, root: Path, plan: RenderPlan, previous: dict | None):
        self.root = root
        self.plan = plan
        now = provenance.utc_now()
        self.data: dict[str, Any] = {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "config": plan.config,
            "config_sha256": plan.config_sha256,
            "created": (previous or {}).get("created", now),
            "updated": now,
            "versions": provenance.dependency_versions(),
            "git_commit": provenance.git_commit(),
            "machine": provenance.machine_info(),
            "shards": {},
            "failed_scenes": [],
            "complete": False,
        }

    def add_shard(self, task: ShardTask, info: ShardInfo) -> None:
        self.data["shards"][task.name] = {"scene_id": task.scene_id, "split": task.split,
                                          "first_group": task.first, "rows": info.rows,
                                          "bytes": info.bytes, "sha256": info.sha256,
                                          **({"scene": info.scene} if info.scene else {}),
                                          **({"platform": info.platform} if info.platform else {})}

    def add_failure(self, scene: PlannedScene, error: str, tb: str, shard: str) -> None:
        self.data["failed_scenes"].append({"scene_id": scene.scene_id, "dataset": scene.dataset,
                                           "source": scene.source, "shard": shard, "error": error,
                                           "traceback": tb[-4000:]})

    def save(self) -> None:
        shards = self.data["shards"]
        failed = {f["scene_id"] for f in self.data["failed_scenes"]}
        scenes = []
        for s in self.plan.scenes:
            done = sum(1 for n in s.shards if n in shards)
            status = "failed" if s.scene_id in failed else ("done" if done == len(s.shards) else "pending")
            entry = {"scene_id": s.scene_id, "dataset": s.dataset, "split": s.split, "source": s.source,
                     "groups": s.num_groups, "shards": s.shards, "status": status}
            facts = next((shards[n]["scene"] for n in s.shards if n in shards and shards[n].get("scene")), None)
            if facts:
                entry.update(facts)   # placement (indoor decision), load_warnings
            scenes.append(entry)
        self.data["scenes"] = scenes
        groups = sum(r["rows"] for r in shards.values())
        splits: dict[str, int] = {}
        for r in shards.values():
            splits[r["split"]] = splits.get(r["split"], 0) + r["rows"]
        self.data["counts"] = {
            "scenes_planned": len(self.plan.scenes), "scenes_done": sum(1 for s in scenes if s["status"] == "done"),
            "scenes_failed": len(failed), "groups_planned": self.plan.num_groups, "groups": groups,
            "groups_by_split": splits, "shards_planned": len(self.plan.shards), "shards": len(shards),
            "bytes": sum(r["bytes"] for r in shards.values()),
        }
        self.data["complete"] = len(shards) == len(self.plan.shards)
        self.data["content_sha256"] = content_sha256(self.data)
        self.data["updated"] = provenance.utc_now()
        save_manifest(self.root, self.data)


def _make_executor(job: RenderJob, settings: WorkerSettings, shards_dir: Path):
    if job.executor == "ray":
        return RayExecutor(settings, address=job.ray_address, num_cpus=max(1, job.workers))
    if job.workers == 1:
        return InProcessExecutor(settings)
    return LocalPoolExecutor(settings, job.workers, shards_dir)


def _worker_settings(job: RenderJob, plan: RenderPlan) -> WorkerSettings:
    """What every worker needs to rebuild scenes, rig and renderer on its own."""
    return WorkerSettings(
        scenes=job.scenes, up=job.up, rig=job.rig, renderer=job.renderer, height=job.height, seed=job.seed,
        depth_dtype=job.depth_dtype, max_range=job.max_range, depth_noise=job.depth_noise,
        config_sha256=plan.config_sha256, placement=dict(job.placement), missing_textures=job.missing_textures,
        spp=job.spp, normals=job.normals, texture_max_size=job.texture_max_size,
        render_threads=max(1, (os.cpu_count() or 1) // job.workers) if job.workers > 1 else 0)


class _ShardRun:
    """Executes the shards still to do and records each outcome: a finished shard is committed
    (renamed or written atomically into place) and the manifest saved; a failed one marks its scene
    failed (once), cancels that scene's other shards and takes back its groups from the progress.
    Progress events count groups and shards of this run only (not the reused ones). The warnings a
    shard's build raised (in whichever process) are issued here again, each distinct message once
    per scene file: every worker that loads a scene raises its loader's warnings anew."""

    def __init__(self, plan: RenderPlan, state: _ManifestState, shards_dir: Path, total_groups: int,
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


def _scene_inputs(plan: RenderPlan, previous: dict | None) -> dict[str, dict[str, dict]]:
    """Fingerprints of every scene's input files (scene id → path → fingerprint), hashes reused from
    the previous manifest while a file's size and mtime are unchanged."""
    from omnibench.scenes.inputs import scene_input_files

    old = (previous or {}).get("scene_inputs") or {}
    out = {}
    for s in plan.scenes:
        files = {str(p): p for p in scene_input_files(s.dataset, s.source)}
        prev = old.get(s.scene_id) if isinstance(old.get(s.scene_id), dict) else None
        out[s.scene_id] = fingerprint_files(files, prev)
    return out


def _changed_scenes(plan: RenderPlan, previous: dict, inputs: dict) -> dict[str, list[str]]:
    """Scenes with shards in ``previous`` whose input fingerprints differ from ``inputs``."""
    old = previous.get("scene_inputs")
    if not isinstance(old, dict):  # a manifest from before fingerprints were recorded: nothing to compare
        return {}
    rendered = {rec.get("scene_id") for rec in previous.get("shards", {}).values()}
    return {s.scene_id: changes for s in plan.scenes
            if s.scene_id in rendered and s.scene_id in old
            and (changes := changed_files(old[s.scene_id], inputs[s.scene_id]))}


def _resume(plan: RenderPlan, root: Path, previous: dict | None):
    """Check ``root`` against the plan and decide what to keep: returns (manifest state, shards to
    render, damaged shard names to re-render, groups reused, temp files cleared, shards of changed
    scenes to re-render)."""
    job = plan.job
    shards_dir = root / SHARDS_DIR
    if previous is not None and previous.get("config_sha256") != plan.config_sha256:
        diff = _config_diff(previous.get("config", {}), plan.config)
        raise InputError(f"{root} holds a dataset rendered with a different config (differs in: "
                         f"{', '.join(diff) or 'format'}); pick another --out or delete the folder")
    # the split is in every row but not in the config hash: a shard whose groups carry another
    # split than the spec now gives its scene cannot be reused, and is the user's to delete
    for task in plan.shards:
        old_split = ((previous or {}).get("shards", {}).get(task.name) or {}).get("split")
        if old_split is not None and old_split != task.split:
            raise InputError(f"{root} holds shard {task.name} with groups of split {old_split!r}; the scene spec "
                             f"now gives scene {task.scene_id} split {task.split!r}; pick another --out or "
                             f"delete the folder")
    if previous is None and shards_dir.is_dir() and any(p.suffix == ".parquet" for p in shards_dir.iterdir()):
        raise InputError(f"{shards_dir} holds shards but {root}/manifest.json is missing; "
                         f"pick another --out or delete the folder")
    inputs = _scene_inputs(plan, previous)
    changed = _changed_scenes(plan, previous, inputs) if previous is not None else {}
    gone = {sid: [c for c in ch if c.endswith(" is gone")] for sid, ch in changed.items()}
    gone = {sid: g for sid, g in gone.items() if g}
    if gone:  # --force would delete finished shards of a scene that can no longer be rendered
        sid, missing = next(iter(gone.items()))
        raise InputError(f"{root}: scene {sid} was rendered from files that are no longer there: "
                         f"{summarize_changes(missing)}; restore them, or render into a new --out")
    if changed and not job.force:
        sid, changes = next(iter(changed.items()))
        more = f" (and {len(changed) - 1} more scene(s))" if len(changed) > 1 else ""
        raise InputError(f"{root}: the input files of scene {sid} changed since its shards were rendered: "
                         f"{summarize_changes(changes)}{more}; re-run with --force to re-render the scenes "
                         f"whose inputs changed, or choose a new --out")
    try:
        shards_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise FileOperationError(shards_dir, "create folder", e) from e
    # only a folder whose manifest omnibench wrote has temp files of ours to clear
    cleared = clear_stale_temps(shards_dir) + clear_stale_temps(root) if previous is not None else []

    state = _ManifestState(root, plan, previous)
    state.data["scene_inputs"] = inputs
    prev_shards = (previous or {}).get("shards", {})
    todo: list[ShardTask] = []
    rerendered: list[str] = []
    outdated: list[str] = []
    reused_groups = 0
    for task in plan.shards:
        path = shards_dir / task.name
        rec = prev_shards.get(task.name)
        if task.scene_id in changed:
            if path.is_file():
                path.unlink()
            outdated.append(task.name)
            todo.append(task)
            continue
        if rec is not None and rec.get("rows") == task.count and _shard_matches(path, rec):
            state.add_shard(task, ShardInfo(task.name, rec["rows"], rec["bytes"], rec["sha256"],
                                            scene=rec.get("scene") or {}, platform=rec.get("platform") or {}))
            reused_groups += task.count
            continue
        if path.exists():
            info = _adopt(path, task, plan.config_sha256) if rec is None else None
            if info is not None:
                state.add_shard(task, info)
                reused_groups += task.count
                continue
            if path.is_file():
                path.unlink()
            rerendered.append(task.name)
        todo.append(task)
    state.save()
    return state, todo, rerendered, reused_groups, cleared, outdated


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
    job = plan.job
    shards_dir = root / SHARDS_DIR
    state, todo, rerendered, reused_groups, cleared, outdated = _resume(plan, root, previous)
    run = _ShardRun(plan, state, shards_dir, sum(t.count for t in todo), len(todo), progress)
    run.emit("start")
    if todo:
        run.execute(_make_executor(job, _worker_settings(job, plan), shards_dir), todo)
    state.save()
    card = write_dataset_card(root, state.data)
    run.emit("end")
    m = state.data
    return RenderSummary(
        out=str(root), groups_total=plan.num_groups, groups_rendered=run.rendered_groups,
        groups_reused=reused_groups, shards_total=len(plan.shards), shards_rendered=run.done_shards,
        shards_reused=len(plan.shards) - len(todo), bytes_total=m["counts"]["bytes"],
        seconds=time.perf_counter() - t0, failed_scenes=list(m["failed_scenes"]), cleared_temps=cleared,
        rerendered=rerendered, manifest_path=str(root / "manifest.json"), outdated=outdated,
        card_path=None if card is None else str(card))
