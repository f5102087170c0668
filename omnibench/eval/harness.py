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
from omnibench.errors import FileOperationError, InputError, OmnibenchError, PredictionWarning
from omnibench.fs.atomic import atomic_open, atomic_write_text
from omnibench.fs.fingerprint import changed_files, fingerprint_files, summarize_changes
from omnibench.fs.guard import output_folder
from omnibench.eval.metrics import compute_metrics, metric_keys, metric_specs
from omnibench.eval.protocol import (EvalConfig, available, ground_truth, make_group_input, median_align,
                                     protocol_differences, summarize)
from omnibench.methods.base import GroupInput, Method, MethodOutput

_ROW_KEYS = ("method", "group_id", "scene_id", "view")
#: ``runtime_s``: wall seconds of the method's ``predict`` on the whole group (every view row of a
#: group repeats it; input adapters included, fusion and metrics not). ``scale``: ``metric``,
#: ``median-aligned`` (``--align median``) or ``scale-free-unaligned`` (an up-to-scale method scored raw).
_RUN_KEYS = ("runtime_s", "scale")


def per_group_columns() -> tuple[str, ...]:
    """per_group.csv's header: the row keys, every registered metric (docs/design.md §7), runtime, scale."""
    return (*_ROW_KEYS, *metric_keys(), *_RUN_KEYS)


def legacy_per_group_columns() -> tuple[str, ...]:
    """The columns before ``runtime_s``/``scale`` existed; such files are read (runtime NaN, scale "")."""
    return (*_ROW_KEYS, *metric_keys())


PER_GROUP_FILE = "per_group.csv"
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


# --------------------------------------------------------------------------- method outputs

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


def fuse_output(out: MethodOutput, gi: GroupInput, strategy: str, splat: str = "footprint") -> Fused:
    """View 0's fused depth of a checked method output (:func:`check_output`): for a method that fuses
    itself, its ``fused_depth`` as given (colours from ``info["fused_rgb"]`` if set); for every other
    method the ERP fusion :func:`omnibench.model.fusion.fuse_views` of its per-view range with
    ``strategy`` (``mean``/``nearest``/``weighted``: the confidence-weighted mean of its per-view
    ``confidence``) and splatting rule ``splat``, carrying FOV masks, confidences and colours along.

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
                     rgb=gi.rgb.astype(np.float32), strategy=strategy, splat=splat)
    depth = np.asarray(res.depth, dtype=np.float32)
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0).astype(np.float32)
    rgb = None if res.rgb is None else np.clip(np.round(np.asarray(res.rgb)), 0, 255).astype(np.uint8)
    conf = None if res.confidence is None else np.asarray(res.confidence, dtype=np.float32)
    return Fused(depth, conf, rgb)


def scored_prediction(out: MethodOutput, gi: GroupInput, config: EvalConfig,
                      name: str) -> tuple[np.ndarray, Fused | None]:
    """The prediction [K, H, W] that is scored (K = 1 fused, or S per view) and the fused result."""
    if config.scoring == "fused":
        f = fuse_output(out, gi, config.fusion, config.splat)
        return f.depth[None], f
    if out.depth is None:
        raise InputError(f"method {name!r} predicts only fused depth (view 0's frame); it cannot be scored "
                         f"--mode per-view or --fusion none: use --mode fused")
    return out.depth, None


# --------------------------------------------------------------------------- per_group.csv

def _fmt(v) -> str:
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    return str(v)


def read_per_group(path: Path) -> list[dict[str, Any]]:
    """Rows of a per_group.csv as dicts with float metrics and ``runtime_s`` (``n_pixels`` int)."""
    from omnibench.fs.csvfile import csv_errors

    rows = []
    with open(path, newline="") as f, csv_errors(path, reader := csv.DictReader(f), "per_group.csv"):
        fields = tuple(reader.fieldnames or ())
        if fields not in (per_group_columns(), legacy_per_group_columns()):
            raise InputError(f"{path}: not a per_group.csv written by omnibench eval (columns {reader.fieldnames})")
        legacy = fields == legacy_per_group_columns()
        for r in reader:
            try:
                d: dict[str, Any] = {k: r[k] for k in _ROW_KEYS}
                for k, spec in metric_specs().items():
                    d[k] = int(r[k]) if spec.integer else float(r[k])
                d["runtime_s"] = float("nan") if legacy else float(r["runtime_s"])
                d["scale"] = "" if legacy else r["scale"]
                if d["scale"] is None:
                    raise ValueError
            except (TypeError, ValueError):
                continue  # a line cut by an interrupted write: that group is recomputed
            rows.append(d)
    return rows


def _write_rows_atomic(path: Path, rows: list[dict[str, Any]]) -> None:
    with atomic_open(path, "w", newline="") as f:
        w = csv.writer(f)
        columns = per_group_columns()
        w.writerow(columns)
        for r in rows:
            w.writerow([_fmt(r[k]) for k in columns])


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


# --------------------------------------------------------------------------- the loop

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


def _load_rows(csv_path: Path, drop: set[str] | None) -> dict[tuple[str, str, str], dict]:
    """The rows already in ``per_group.csv`` (de-duplicated, cut lines dropped, rows of the ``drop``
    methods — all when None — removed), rewritten in place; the key is (method, group, view)."""
    existing: dict[tuple[str, str, str], dict] = {}
    if csv_path.exists() and drop is not None:
        for r in read_per_group(csv_path):
            if r["method"] not in drop:
                existing[(r["method"], r["group_id"], r["view"])] = r  # later lines win
    _write_rows_atomic(csv_path, list(existing.values()))
    return existing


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
    existing = _load_rows(csv_path, drop)

    pred_root = Path(save_predictions) if save_predictions is not None else None
    fig_dir = out_dir / "figures"
    names = list(methods)
    selected: list[str] = []
    computed = reused = 0
    all_msgs: list[str] = list(early_msgs)
    fig_paths: list[Path] = []
    ply_paths: list[Path] = []

    with _open_append(csv_path) as fh:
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

            gi = make_group_input(group)
            outs, runtime, msgs = _predict(methods, gi, config, scale_free)
            all_msgs.extend(msgs)
            if pred_root is not None:
                _save_predictions(pred_root, group.group_id, outs)
            rows, fused = _score(group, gi, outs, config, runtime, scale_free)
            if not done:
                _append_rows(fh, writer, csv_path, rows, existing)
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


def _open_append(csv_path: Path):
    try:
        return open(csv_path, "a", newline="")
    except OSError as e:
        raise FileOperationError(csv_path, "append to", e) from e


def _group_needs(group, want_fig: bool, config: EvalConfig, existing: dict, names: list[str], fig_dir: Path,
                 pred_root: Path | None) -> tuple[bool, bool, bool]:
    """(every method's rows of ``group`` are already in ``per_group.csv``, a figure is wanted, a
    wanted figure or saved prediction is missing)."""
    labels = ["fused"] if config.scoring == "fused" else [str(k) for k in range(group.num_views)]
    done = all((n, group.group_id, lab) in existing for n in names for lab in labels)
    need_fig = want_fig and not (fig_dir / (_figure_stem(group.group_id) + ".png")).exists()
    need_pred = pred_root is not None and not _predictions_exist(pred_root, names, group)
    return done, want_fig, need_fig or need_pred


def _append_rows(fh, writer, csv_path: Path, rows: list[dict], existing: dict) -> None:
    """Append one group's rows to ``per_group.csv`` durably (flushed and fsynced, so a kill loses at
    most the line being written, which ``read_per_group`` drops on resume) and record them."""
    try:
        columns = per_group_columns()
        for r in rows:
            writer.writerow([_fmt(r[k]) for k in columns])
        fh.flush()
        os.fsync(fh.fileno())
    except OSError as e:
        raise FileOperationError(csv_path, "append to", e) from e
    for r in rows:
        existing[(r["method"], r["group_id"], r["view"])] = r


def _finish_rows(csv_path: Path, existing: dict, selected: set[str], names: list[str],
                 config: EvalConfig) -> dict[str, Any]:
    """Rewrite ``per_group.csv`` sorted (atomically) and summarize each method over the selected groups."""
    final_rows = sorted(existing.values(), key=lambda r: (r["method"], r["group_id"], r["view"]))
    _write_rows_atomic(csv_path, final_rows)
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
    for n in names:
        d = (root if len(names) == 1 else root / n) / group.group_id
        if not ((d / "view0.exr").exists() or (d / "fused.exr").exists()):
            return False
    return True


# --------------------------------------------------------------------------- dataset-level entry point

def dataset_info(reader, path) -> dict[str, Any]:
    """What is recorded about a dataset: its name, its hash and its path.

    The hash is the content hash of the manifest (render config + every shard's
    sha256, ``omnibench.data.manifest.content_sha256``): unlike the manifest file's bytes it does not
    change when a finished render is re-run (timestamps), so results stay tied to the data itself."""
    m = reader.manifest
    cfg = m.get("config", {}) if isinstance(m.get("config"), dict) else {}
    name = m.get("name") or cfg.get("name") or cfg.get("preset") or Path(path).resolve().name
    digest = getattr(reader, "content_sha256", None) or reader.manifest_sha256
    from omnibench.eval.paper_data import paper_data_of

    size = ""
    if len(reader):
        g = reader[0]
        size = f"{g.num_views}x{g.height}x{g.width}"
    return {"dataset": str(name), "manifest_sha256": digest, "path": str(path), "input_size": size,
            "paper_data": paper_data_of(m)}


def build_methods(names, options: Mapping[str, Any]) -> dict[str, Method]:
    """Build each registered method once (names must be distinct). ``options``: the dedicated flags
    (``checkpoint``, ``device`` ...) and ``--option`` settings, checked against each method's
    registry entry (:func:`omnibench.methods.registry.check_method_options`); fusion, splatting and
    alignment are not among them (they are the ``EvalConfig``'s)."""
    from omnibench.methods.registry import build_method, check_method_options

    if len(set(names)) != len(names):
        raise InputError(f"--method given twice: {list(names)}")
    given = {k: v for k, v in options.items() if v is not None}
    typed = {n: check_method_options(n, given, names) for n in names}
    return {n: build_method(n, **typed[n]) for n in names}  # typed values parse to themselves


def _check_eval_paths(data, out_dir, leaderboard, save_predictions, options: Mapping[str, Any]) -> None:
    """Refuse outputs that would overwrite an input (the dataset's manifest or shards, the checkpoint,
    the prediction files) and output paths of the wrong kind, before any work is done."""
    from omnibench.data.manifest import dataset_inputs
    from omnibench.fs.guard import output_file, refuse_overlap

    inputs: dict[str, Any] = dict(dataset_inputs(data))
    if options.get("checkpoint"):  # model.checkpoint pulls in torch: only when a checkpoint is given
        from omnibench.model.checkpoint import checkpoint_input

        inputs["--checkpoint"] = checkpoint_input(options["checkpoint"])
    for key in ("pred_dir", "weights"):
        if options.get(key):
            inputs[f"--{key.replace('_', '-')}"] = options[key]
    refuse_overlap({"--out": out_dir, "--save-predictions": save_predictions, "--leaderboard": leaderboard},
                   inputs)
    output_folder(out_dir, "--out", create=False)
    if save_predictions is not None:
        output_folder(save_predictions, "--save-predictions", create=False)
    if leaderboard is not None:
        from omnibench.eval.leaderboard import check_leaderboard

        check_leaderboard(output_file(leaderboard, "--leaderboard", suffixes=(".csv",)))


def run_eval(method_names, data, out_dir, config: EvalConfig, options: Mapping[str, Any], *,
             leaderboard: str | os.PathLike | None = None, save_predictions=None, figures: int = 0,
             export_ply: bool = False, ply_ground_truth: bool = False, progress: ProgressFn | None = None,
             methods: Mapping[str, Method] | None = None, force: bool = False):
    """Open dataset ``data``, build the methods, :func:`evaluate`, and append one leaderboard row per method
    (unless ``leaderboard`` is None). Returns (EvalResult, leaderboard rows). ``force``: see :func:`evaluate`."""
    from omnibench.data import open_dataset
    from omnibench.eval.leaderboard import append_rows, summary_row

    _check_eval_paths(data, out_dir, leaderboard, save_predictions, options)
    reader = open_dataset(data)
    info = dataset_info(reader, data)
    if config.split is not None and config.split not in set(reader.group_splits):
        raise InputError(f"--split {config.split!r}: dataset {data} has splits {sorted(set(reader.group_splits))}")
    total = len(reader) if config.split is None else sum(1 for s in reader.group_splits if s == config.split)
    if config.limit is not None:
        total = min(total, config.limit)
    built = dict(methods) if methods is not None else build_methods(list(method_names), options)
    try:
        res = evaluate(built, reader.iter_groups(config.split), config, out_dir, dataset=info, total=total,
                       save_predictions=save_predictions, figures=figures, export_ply=export_ply,
                       ply_ground_truth=ply_ground_truth, progress=progress, force=force)
    finally:
        if methods is None:
            for m in built.values():
                m.close()
    rows = [summary_row(n, res.descriptions[n], res.summaries[n], config, info, out_dir) for n in built]
    if leaderboard is not None:
        append_rows(leaderboard, rows)
    return res, rows
