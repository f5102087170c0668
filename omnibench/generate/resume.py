"""Resuming a render (docs/design.md §4): what of an output folder is kept, what is rendered again.

Under the pipeline's advisory lock on the output folder: refuse a folder rendered with a different
config, or one whose scenes' input files (mesh, MTL, textures: fingerprinted in the manifest's
``scene_inputs``) changed unless ``force`` re-renders those scenes, or whose rig files (the rig
YAML and the camchain it names, or a camchain given as the rig: ``rig_inputs``) changed unless
``force`` re-renders every shard (the rig shapes every group); delete omnibench's own stale
temp files (only in a folder with a manifest); keep a finished shard only when its size, sha256 and
row count match the manifest (a shard file the manifest does not list yet — the main process died
between rename and manifest update — is adopted when its footer names this config and shard and
its row count is right); everything else is rendered again. :class:`ManifestState` is the manifest
maintained during the run, saved atomically after every change.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from omnibench import provenance
from omnibench.data.manifest import FORMAT_NAME, SHARDS_DIR, content_sha256, save_manifest
from omnibench.data.schema import FORMAT_VERSION, META_CONFIG, META_SHARD
from omnibench.data.writer import ShardInfo, clear_stale_temps
from omnibench.errors import FileOperationError, InputError
from omnibench.fs.fingerprint import changed_files, fingerprint_files, summarize_changes
from omnibench.generate.plan import PlannedScene, RenderPlan
from omnibench.generate.shard_builder import ShardTask
from omnibench.fs.fingerprint import sha256_file

__all__ = ["ManifestState", "Resumed", "config_diff", "resume"]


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


def config_diff(old: dict, new: dict) -> list[str]:
    keys = sorted(set(old) | set(new))
    return [k for k in keys if old.get(k) != new.get(k)]


class ManifestState:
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
                     "groups": s.num_groups, "shards": list(s.shards), "status": status}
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


def _scene_inputs(plan: RenderPlan, previous: dict | None) -> dict[str, dict[str, dict]]:
    """Fingerprints of every scene's input files (scene id → path → fingerprint), hashes reused from
    the previous manifest while a file's size and mtime are unchanged."""
    from omnibench.scenes.sources import scene_source

    old = (previous or {}).get("scene_inputs") or {}
    out = {}
    for s in plan.scenes:
        files = {str(p): p for p in scene_source(s.dataset).input_files(s.ref)}
        prev = old.get(s.scene_id) if isinstance(old.get(s.scene_id), dict) else None
        out[s.scene_id] = fingerprint_files(files, prev)
    return out


def _rig_inputs(plan: RenderPlan, previous: dict | None) -> tuple[dict[str, dict], list[str]]:
    """Fingerprints of the rig's files (path → fingerprint) and how they differ from those of the
    shards already in ``previous`` (nothing to compare for a manifest without shards or without
    ``rig_inputs``)."""
    old = (previous or {}).get("rig_inputs")
    old = old if isinstance(old, dict) else None
    new = fingerprint_files({str(p): p for p in plan.rig_files}, old)
    if old is None or not (previous or {}).get("shards"):
        return new, []
    return new, changed_files(old, new)


def _changed_scenes(plan: RenderPlan, previous: dict, inputs: dict) -> dict[str, list[str]]:
    """Scenes with shards in ``previous`` whose input fingerprints differ from ``inputs``."""
    old = previous.get("scene_inputs")
    if not isinstance(old, dict):  # a manifest from before fingerprints were recorded: nothing to compare
        return {}
    rendered = {rec.get("scene_id") for rec in previous.get("shards", {}).values()}
    return {s.scene_id: changes for s in plan.scenes
            if s.scene_id in rendered and s.scene_id in old
            and (changes := changed_files(old[s.scene_id], inputs[s.scene_id]))}


def _input_changes(plan: RenderPlan, root: Path, previous: dict | None
                   ) -> tuple[dict[str, dict], dict[str, dict], dict[str, list[str]]]:
    """The scene and rig input fingerprints now, and the scenes to re-render because their files
    (or the rig's) changed; InputError for a change without ``force``, or for a scene whose files
    are gone."""
    job = plan.job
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
    rig_inputs, rig_changes = _rig_inputs(plan, previous)
    if rig_changes and not job.force:
        raise InputError(f"{root}: the files of rig {job.rig} changed since its shards were rendered: "
                         f"{summarize_changes(rig_changes)}; re-run with --force to re-render every shard "
                         f"(the rig shapes every group), or choose a new --out")
    if rig_changes:
        changed = {s.scene_id: rig_changes for s in plan.scenes}
    return inputs, rig_inputs, changed


@dataclass
class Resumed:
    """What :func:`resume` decided: the manifest being maintained (finished shards already in it),
    the shards to render, the damaged shards removed for re-rendering, the groups reused, the stale
    temp files cleared and the shards of scenes whose inputs changed (``force``)."""

    state: ManifestState
    todo: list[ShardTask]
    rerendered: list[str]
    reused_groups: int
    cleared: list[str]
    outdated: list[str]


def resume(plan: RenderPlan, root: Path, previous: dict | None) -> Resumed:
    """Check ``root`` (holding manifest ``previous``, or None) against the plan and decide what to
    keep (the rules in this module's docstring). Raises InputError for another config, shards
    without a manifest, or scene inputs that changed (unless ``plan.job.force``)."""
    job = plan.job
    shards_dir = root / SHARDS_DIR
    if previous is not None and previous.get("config_sha256") != plan.config_sha256:
        diff = config_diff(previous.get("config", {}), plan.config)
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
    inputs, rig_inputs, changed = _input_changes(plan, root, previous)
    try:
        shards_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise FileOperationError(shards_dir, "create folder", e) from e
    # only a folder whose manifest omnibench wrote has temp files of ours to clear
    cleared = clear_stale_temps(shards_dir) + clear_stale_temps(root) if previous is not None else []

    state = ManifestState(root, plan, previous)
    state.data["scene_inputs"] = inputs
    state.data["rig_inputs"] = rig_inputs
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
    return Resumed(state, todo, rerendered, reused_groups, cleared, outdated)
