"""The evaluation loop: groups → methods → (fusion) → masks → metrics → per_group.csv → summaries.

Fusion has one home, here: every method returns per-view range and confidence, and
:func:`fuse_output` fuses them into view 0's frame under ``EvalConfig.fusion`` / ``splat``
(:func:`omnibench.model.fusion.fuse_views`); only a method whose registry entry declares
``fuses_itself`` returns its own ``fused_depth`` instead, which is scored as given.

``evaluate`` takes any iterable of :class:`omnibench.records.Group` (a ``DatasetReader``'s
``iter_groups()``, or groups built in memory) and a dict of built methods, so it is independent of
where the data comes from. Frames (docs/design.md §3, §7): fused scoring carries every view's prediction into
view 0's camera frame (metres, OpenCV) on view 0's ERP grid; per-view scoring keeps each view in its
own frame. Depth is range in metres, 0 = not predicted.

Resuming: rows go to ``OUT/per_group.csv`` one group at a time (all methods of a group in one append,
flushed), and ``OUT/eval_config.json`` records the protocol and the methods. A restarted run skips the
groups whose rows are complete, recomputes a partly written group, and computes the summaries from the
de-duplicated rows of the selected groups only — nothing is counted twice.
"""

from __future__ import annotations

import csv
import json
import os
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import numpy as np

from omnibench.data.names import check_group_id
from omnibench.errors import InputError, OmnibenchError, PredictionWarning
from omnibench.eval.metrics import compute_metrics, metric_keys
from omnibench.eval.per_group import PER_GROUP_FILE, append_rows, load_rows, open_append, write_rows_atomic
from omnibench.eval.protocol import EvalConfig, available, ground_truth, make_group_input, median_align, protocol_differences, summarize
from omnibench.fs.atomic import atomic_write_text
from omnibench.fs.fingerprint import changed_files, fingerprint_files, summarize_changes
from omnibench.fs.guard import output_folder
from omnibench.methods.base import GroupInput, Method, MethodOutput


CONFIG_FILE = "eval_config.json"


@dataclass
class EvalResult:
    """What an evaluation run produced. ``summaries``: method name → summary metrics (see
    :func:`omnibench.eval.protocol.summarize`); ``warnings``: every prediction fault met (also issued
    through :mod:`warnings`); ``figures``/``point_clouds``: files written."""

    out_dir: Path
    per_group_csv: Path
    summaries: dict[str, dict[str, Any]]
    descriptions: dict[str, dict[str, Any]]
    n_groups_selected: int
    n_groups_computed: int
    n_groups_reused: int
    warnings: list[str] = field(default_factory=list)
    figures: list[Path] = field(default_factory=list)
    point_clouds: list[Path] = field(default_factory=list)


def check_output(name: str, out: MethodOutput, gi: GroupInput, method: Method) -> tuple[MethodOutput, list[str]]:
    """Validate a method's output shapes and sanitise values: NaN/inf/negative → 0 (not predicted), with
    a message per fault (returned, and issued as :class:`PredictionWarning`). Wrong shapes raise, and
    so does an output against the method's declaration: per-view depth from a method that does not
    fuse itself, only ``fused_depth`` from one that does (``Method.fuses_itself``)."""
    S, H, W = gi.num_views, gi.height, gi.width
    msgs: list[str] = []

    def clean(arr, shape, what):
        if arr is None:
            return None
        a = np.asarray(arr.detach().cpu().numpy() if hasattr(arr, "detach") else arr, dtype=np.float32)
        if a.shape != shape:
            raise InputError(f"method {name!r} returned {what} of shape {a.shape} for group {gi.group_id}; "
                             f"expected {shape}")
        bad = ~np.isfinite(a) | (a < 0)
        if bad.any():
            n_nan = int((~np.isfinite(a)).sum())
            n_neg = int(bad.sum()) - n_nan
            msgs.append(f"{name}: group {gi.group_id} {what}: {n_nan} NaN/inf and {n_neg} negative values "
                        f"treated as not predicted")
            a = np.where(bad, 0.0, a).astype(np.float32)
        return a

    depth = clean(out.depth, (S, H, W), "depth")
    conf = clean(out.confidence, (S, H, W), "confidence")
    fused = clean(out.fused_depth, (H, W), "fused_depth")
    fconf = clean(out.fused_confidence, (H, W), "fused_confidence")
    if method.fuses_itself:
        if fused is None or depth is not None:
            raise InputError(f"method {name!r} declares fuses_itself but returned "
                             f"{'no fused_depth' if fused is None else 'per-view depth'} for group {gi.group_id}; "
                             f"a method that fuses itself returns only fused_depth (view 0's frame)")
    elif depth is None:
        raise InputError(f"method {name!r} returned no per-view depth for group {gi.group_id}"
                         + ("" if fused is None else ", only fused_depth: a method returning its own fused "
                            "depth must declare fuses_itself=True in its registry entry"))
    elif fused is not None or fconf is not None or "fused_rgb" in out.info:
        raise InputError(f"method {name!r} returned fused output beside its per-view depth for group "
                         f"{gi.group_id}; per-view methods leave fusion to the harness (EvalConfig.fusion)")
    for m in msgs:
        warnings.warn(m, PredictionWarning, stacklevel=3)
    return MethodOutput(depth=depth, confidence=conf, fused_depth=fused, fused_confidence=fconf,
                        info=dict(out.info)), msgs


@dataclass
class Fused:
    """A fused prediction in view 0's frame: range [H, W] (0 = not predicted), confidence, rgb [H,W,3]."""

    depth: np.ndarray
    confidence: np.ndarray | None = None
    rgb: np.ndarray | None = None


def fuse_output(out: MethodOutput, gi: GroupInput, strategy: str, splat: str = "footprint",
                splat_ranges=None) -> Fused:
    """View 0's fused depth of a checked method output (:func:`check_output`): for a method that fuses
    itself, its ``fused_depth`` as given (colours from ``info["fused_rgb"]`` if set); for every other
    method the ERP fusion :func:`omnibench.model.fusion.fuse_views` of its per-view range with
    ``strategy`` (``mean``/``nearest``/``weighted``: the confidence-weighted mean of its per-view
    ``confidence``) and splatting rule ``splat`` (``splat_ranges``: the ``paper`` rule's thresholds,
    metres at 320 rows; None = the default), carrying FOV masks, confidences and colours along.

    Frames and units: per-view range in metres in each view's own camera frame (``gi.T_ref_cam``
    maps it into view 0's); the result is range in metres from view 0's camera on view 0's ERP grid,
    0 = not predicted."""
    if out.depth is None:
        return Fused(out.fused_depth, out.fused_confidence, out.info.get("fused_rgb"))
    if strategy == "none":
        raise OmnibenchError("internal: fuse_output called with fusion 'none'")
    try:
        from omnibench.model.fusion import fuse_views
    except ImportError as e:
        raise OmnibenchError(f"fused scoring needs omnibench.model.fusion.fuse_views, which failed to import: {e}") from e

    res = fuse_views(out.depth, gi.T_ref_cam, gi.fov_mask, confidence=out.confidence,
                     rgb=gi.rgb.astype(np.float32), strategy=strategy, splat=splat,
                     paper_ranges_m=splat_ranges)
    depth = np.asarray(res.depth, dtype=np.float32)
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0).astype(np.float32)
    rgb = None if res.rgb is None else np.clip(np.round(np.asarray(res.rgb)), 0, 255).astype(np.uint8)
    conf = None if res.confidence is None else np.asarray(res.confidence, dtype=np.float32)
    return Fused(depth, conf, rgb)


def scored_prediction(out: MethodOutput, gi: GroupInput, config: EvalConfig,
                      name: str) -> tuple[np.ndarray, Fused | None]:
    """The prediction [K, H, W] that is scored (K = 1 fused, or S per view) and the fused result."""
    if config.scoring == "fused":
        f = fuse_output(out, gi, config.fusion, config.splat, config.splat_ranges)
        return f.depth[None], f
    if out.depth is None:
        raise InputError(f"method {name!r} predicts only fused depth (view 0's frame); it cannot be scored "
                         f"--mode per-view or --fusion none: use --mode fused")
    return out.depth, None


def _method_inputs(methods: Mapping[str, Method], old: Mapping[str, Any]) -> dict[str, dict]:
    """Fingerprints of every method's input files (method → label → fingerprint); hashes reused from
    the previous record while a file's size and mtime are unchanged."""
    out = {}
    for name, m in methods.items():
        files = m.input_files() if hasattr(m, "input_files") else {}
        prev = old.get(name) if isinstance(old.get(name), dict) else None
        out[name] = fingerprint_files({str(k): v for k, v in files.items()}, prev)
    return out


def _resume_record(out_dir: Path, config: EvalConfig, methods: Mapping[str, Method],
                   descriptions: dict[str, dict], dataset: Mapping[str, Any], force: bool) -> tuple[dict, set[str] | None]:
    """Compare what ``out_dir`` holds with this run and write the new ``eval_config.json``.

    The resume key is the protocol, the dataset's content hash, each method's settings (checkpoint
    sha256 included) and the fingerprints of each method's input files (prediction files,
    checkpoint). Returns (record, methods whose old rows must be dropped; None = drop every row).
    Without ``force`` any difference is an InputError saying what changed and how to go on."""
    import omnibench
    from omnibench.provenance import git_commit, utc_now

    path = out_dir / CONFIG_FILE
    run = {"omnibench_version": omnibench.__version__, "git_commit": git_commit(), "date": utc_now()}
    record = {"scoring_key": config.scoring_key(), "config": config.to_dict(),
              "dataset": {k: dataset.get(k, "") for k in ("dataset", "manifest_sha256")}, "methods": {},
              "inputs": {}, "created": run, "last_run": run}
    old: dict = {}
    if path.exists():
        try:
            old = json.loads(path.read_text())
            if not isinstance(old, dict):
                raise ValueError("not a JSON object")
        except (OSError, UnicodeDecodeError, ValueError) as e:
            raise InputError(f"{path}: unreadable ({e}); remove it or choose another --out") from e
    old_inputs = old.get("inputs") if isinstance(old.get("inputs"), dict) else {}
    record["inputs"] = _method_inputs(methods, old_inputs)
    how = "choose another --out, or pass --force to recompute"
    drop: set[str] | None = set()
    if old:
        whole = []
        if old.get("scoring_key") != record["scoring_key"]:
            diffs = protocol_differences(old["config"], record["config"]) if isinstance(old.get("config"), dict) else []
            whole.append(f"{out_dir} holds results of another protocol"
                         + (f" ({'; '.join(diffs)})" if diffs else "") + f" (see {path})")
        if old.get("dataset") != record["dataset"]:
            whole.append(f"{out_dir} holds results on another dataset or dataset content "
                         f"({old.get('dataset')} -> {record['dataset']})")
        per_method: dict[str, str] = {}
        for name, desc in descriptions.items():
            prev = (old.get("methods") or {}).get(name)
            if prev is not None and prev != desc:
                per_method[name] = f"{out_dir} holds rows of method {name!r} with other settings ({prev})"
            elif prev is not None and name in old_inputs:
                changes = changed_files(old_inputs[name], record["inputs"][name])
                if changes:
                    per_method[name] = (f"the input files of method {name!r} changed since its rows in {out_dir} "
                                        f"were computed: {summarize_changes(changes)}")
        problems = whole + list(per_method.values())
        if problems and not force:
            raise InputError(f"{problems[0]}; {how}")
        if whole:
            drop = None
        else:
            drop = set(per_method)
            record["methods"] = {k: v for k, v in (old.get("methods") or {}).items() if k not in drop}
            record["inputs"] = {**{k: v for k, v in old_inputs.items() if k not in drop}, **record["inputs"]}
            record["created"] = old.get("created", run)
    record["methods"].update(descriptions)
    atomic_write_text(path, json.dumps(record, indent=2, sort_keys=True))
    return record, drop


ProgressFn = Callable[[int, int | None, str], None]


def select_groups(groups: Iterable, config: EvalConfig) -> Iterable:
    """Groups of ``config.split`` (all when None), at most ``config.limit`` of them, in dataset order."""
    n = 0
    for g in groups:
        if config.split is not None and g.split != config.split:
            continue
        if config.limit is not None and n >= config.limit:
            return
        n += 1
        yield g


def _check_methods(methods: Mapping[str, Method], config: EvalConfig) -> None:
    if not methods:
        raise InputError("evaluate needs at least one method")
    if config.mask == "common" and len(methods) < 2:
        warnings.warn("--mask common with a single method is the same as per-method", PredictionWarning, stacklevel=3)
    if config.scoring == "per-view":
        for name, m in methods.items():
            if m.fuses_itself:
                raise InputError(f"method {name!r} predicts only fused depth (view 0's frame); "
                                 f"use --mode fused with a fusion other than 'none'")


def _predict(methods: Mapping[str, Method], gi: GroupInput, config: EvalConfig,
             scale_free: set[str]) -> tuple[dict[str, MethodOutput], dict[str, float], list[str]]:
    """Every method's checked output for one group, its ``predict`` wall seconds, and the prediction
    faults met. A method whose output declares ``info["scale_free"]`` joins ``scale_free``."""
    outs: dict[str, MethodOutput] = {}
    runtime: dict[str, float] = {}
    msgs: list[str] = []
    for name, m in methods.items():
        t0 = time.perf_counter()
        raw = m.predict(gi)
        runtime[name] = time.perf_counter() - t0
        if raw.info.get("scale_free") and name not in scale_free:
            scale_free.add(name)  # declared by the output only
            if config.align == "none":
                msgs.append(_scale_free_warning(name, None))
        outs[name], faults = check_output(name, raw, gi, m)
        msgs.extend(faults)
        msgs.extend(str(w) for w in outs[name].info.get("warnings", []))
    return outs, runtime, msgs


def _save_predictions(pred_root: Path, group_id: str, outs: Mapping[str, MethodOutput]) -> None:
    from omnibench.methods.predictions import save_method_output

    for name, o in outs.items():
        save_method_output(pred_root if len(outs) == 1 else pred_root / name, group_id, o)


def _score(group, gi: GroupInput, outs: Mapping[str, MethodOutput], config: EvalConfig,
           runtime: Mapping[str, float], scale_free: set[str]) -> tuple[list[dict[str, Any]], dict[str, Fused | None]]:
    """per_group rows of one group (every method, every scored view) and the fused predictions."""
    view_labels, gt = ground_truth(group, config.scoring)
    preds: dict[str, np.ndarray] = {}
    fused: dict[str, Fused | None] = {}
    for name, o in outs.items():
        p, f = scored_prediction(o, gi, config, name)
        if config.align == "median":
            p = np.stack([median_align(p[k], gt[k])[0] for k in range(len(p))])
        preds[name], fused[name] = p, f
    common = None
    if config.mask == "common":
        common = np.logical_and.reduce([available(p) for p in preds.values()])
    rows = []
    for name, p in preds.items():
        met = compute_metrics(p, gt, mask=common, config=config.metrics, per_item=True)
        if common is not None:
            # coverage stays the method's own share of GT-valid pixels; only the scored mask is common
            own = compute_metrics(p, gt, config=config.metrics, per_item=True)
            met["coverage"] = own["coverage"]
        scale = ("median-aligned" if config.align == "median"
                 else "scale-free-unaligned" if name in scale_free else "metric")
        for k, lab in enumerate(view_labels):
            rows.append({"method": name, "group_id": group.group_id, "scene_id": group.scene_id,
                         "view": lab, **{m_: met[m_][k].item() for m_ in metric_keys()},
                         "runtime_s": runtime[name], "scale": scale})
    return rows, fused


def _figure_stem(group_id: str) -> str:
    return group_id.replace("/", "__")


def _write_figures(fig_dir: Path, group, gi: GroupInput, outs, fused, config: EvalConfig, export_ply: bool,
                   ply_ground_truth: bool) -> tuple[Path, list[Path]]:
    from omnibench.eval.figures import export_fused_ply, export_ground_truth_ply, save_group_figure

    fig_dir.mkdir(parents=True, exist_ok=True)
    stem = _figure_stem(group.group_id)
    fig_path = fig_dir / (stem + ".png")
    save_group_figure(fig_path, group, gi, outs, fused, config.metrics)
    plys = []
    if export_ply:
        for name, f in fused.items():
            if f is not None:
                ply = fig_dir / f"{stem}_{name}.ply"
                export_fused_ply(ply, f, gi, method=name)
                plys.append(ply)
        if ply_ground_truth:
            plys.append(export_ground_truth_ply(fig_dir / f"{stem}_gt.ply", group))
    return fig_path, plys


def evaluate(methods: Mapping[str, Method], groups: Iterable, config: EvalConfig, out_dir: str | os.PathLike, *,
             dataset: Mapping[str, Any] | None = None, total: int | None = None,
             save_predictions: str | os.PathLike | None = None, figures: int = 0, export_ply: bool = False,
             ply_ground_truth: bool = False, progress: ProgressFn | None = None, force: bool = False) -> EvalResult:
    """Evaluate ``methods`` (name → built :class:`Method`) on ``groups`` under ``config``; write
    ``out_dir/per_group.csv`` and return the per-method summaries.

    ``dataset``: ``{"dataset", "manifest_sha256", "path"}`` recorded for resume checks. ``total``: the
    number of groups, for the progress callback ``progress(done, total, group_id)``, called with
    ``done=0`` when the first group is ready and after each group. ``save_predictions``:
    write every method's per-view range (``view<k>.exr``, confidence ``view<k>_confidence.exr``, or
    ``fused.exr`` for fused-only methods) under ``DIR/<group_id>/`` (one method) or
    ``DIR/<method>/<group_id>/`` (several). ``figures``: PNG panels for the first N groups under
    ``out_dir/figures/``; ``export_ply``: the fused coloured point cloud of those groups (view 0's frame,
    metres, stated in the PLY header), and with ``ply_ground_truth`` view 0's ground-truth cloud
    ``<group>_gt.ply`` in the same frame. ``force``: recompute instead of refusing when the protocol,
    the dataset content, a method's settings or its input files differ from what ``out_dir`` holds.
    """
    _check_methods(methods, config)
    out_dir = output_folder(out_dir)
    dataset = dict(dataset or {})
    descriptions = {name: {**m.describe(), "fused_only": bool(m.fuses_itself)} for name, m in methods.items()}
    scale_free = {name for name, m in methods.items() if getattr(m, "scale_free", False)}
    early_msgs = [_scale_free_warning(name, descriptions[name]) for name in scale_free if config.align == "none"]
    _, drop = _resume_record(out_dir, config, methods, descriptions, dataset, force)
    csv_path = out_dir / PER_GROUP_FILE
    existing = load_rows(csv_path, drop)

    pred_root = Path(save_predictions) if save_predictions is not None else None
    fig_dir = out_dir / "figures"
    names = list(methods)
    selected: list[str] = []
    computed = reused = 0
    all_msgs: list[str] = list(early_msgs)
    fig_paths: list[Path] = []
    ply_paths: list[Path] = []

    with open_append(csv_path) as fh:
        writer = csv.writer(fh)
        for idx, group in enumerate(select_groups(groups, config)):
            check_group_id(group.group_id, dataset.get("path") or "the evaluated groups", scene_id=group.scene_id)
            if progress and idx == 0:   # checks passed and the first group is read: work starts
                progress(0, total, group.group_id)
            selected.append(group.group_id)
            done, want_fig, need_more = _group_needs(group, idx < figures, config, existing, names, fig_dir, pred_root)
            if done and not need_more:
                reused += 1
                if progress:
                    progress(idx + 1, total, group.group_id)
                continue

            gi = make_group_input(group, str(dataset.get("path") or "") or None)   # the folder, for messages
            outs, runtime, msgs = _predict(methods, gi, config, scale_free)
            all_msgs.extend(msgs)
            if pred_root is not None:
                _save_predictions(pred_root, group.group_id, outs)
            rows, fused = _score(group, gi, outs, config, runtime, scale_free)
            if not done:
                append_rows(fh, writer, csv_path, rows, existing)
                computed += 1
            else:
                reused += 1
            if want_fig:
                fig_path, plys = _write_figures(fig_dir, group, gi, outs, fused, config, export_ply, ply_ground_truth)
                fig_paths.append(fig_path)
                ply_paths.extend(plys)
            if progress:
                progress(idx + 1, total, group.group_id)

    if not selected:
        raise InputError("no group to evaluate" + (f" in split {config.split!r}" if config.split else "")
                         + (f" (dataset {dataset.get('path', '')})" if dataset.get("path") else ""))
    summaries = _finish_rows(csv_path, existing, set(selected), names, config)
    return EvalResult(out_dir=out_dir, per_group_csv=csv_path, summaries=summaries, descriptions=descriptions,
                      n_groups_selected=len(selected), n_groups_computed=computed, n_groups_reused=reused,
                      warnings=all_msgs, figures=fig_paths, point_clouds=ply_paths)


def _group_needs(group, want_fig: bool, config: EvalConfig, existing: dict, names: list[str], fig_dir: Path,
                 pred_root: Path | None) -> tuple[bool, bool, bool]:
    """(every method's rows of ``group`` are already in ``per_group.csv``, a figure is wanted, a
    wanted figure or saved prediction is missing)."""
    labels = ["fused"] if config.scoring == "fused" else [str(k) for k in range(group.num_views)]
    done = all((n, group.group_id, lab) in existing for n in names for lab in labels)
    need_fig = want_fig and not (fig_dir / (_figure_stem(group.group_id) + ".png")).exists()
    need_pred = pred_root is not None and not _predictions_exist(pred_root, names, group)
    return done, want_fig, need_fig or need_pred


def _finish_rows(csv_path: Path, existing: dict, selected: set[str], names: list[str],
                 config: EvalConfig) -> dict[str, Any]:
    """Rewrite ``per_group.csv`` sorted (atomically) and summarize each method over the selected groups."""
    final_rows = sorted(existing.values(), key=lambda r: (r["method"], r["group_id"], r["view"]))
    write_rows_atomic(csv_path, final_rows)
    return {name: summarize([r for r in final_rows if r["method"] == name and r["group_id"] in selected],
                            config.average) for name in names}


def _scale_free_warning(name: str, description: dict | None) -> str:
    """Warn (and return the text) that an up-to-scale method is scored without alignment; its
    description's notes (hence its leaderboard row) say so too."""
    msg = (f"method {name!r} predicts up-to-scale (scale-free) depth and --align none scores it raw against "
           f"metric ground truth; use --align median for scale-aligned rows (its rows say "
           f"scale=scale-free-unaligned)")
    if description is not None:
        description["notes"] = "; ".join(x for x in (description.get("notes", ""),
                                                     "scale-free depth scored unaligned (--align none)") if x)
    warnings.warn(msg, PredictionWarning, stacklevel=3)
    return msg


def _predictions_exist(root: Path, names: list[str], group) -> bool:
    """Every method's saved prediction of ``group`` is complete (a partial one is saved again)."""
    from omnibench.methods.predictions import saved_output_complete

    return all(saved_output_complete(root if len(names) == 1 else root / n, group.group_id, group.num_views)
               for n in names)
