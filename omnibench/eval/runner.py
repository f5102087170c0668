"""Wiring of an evaluation run: build the methods, check the paths, open the dataset, evaluate, write the leaderboard rows (``omnibench eval``)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

from omnibench.errors import InputError
from omnibench.eval.harness import ProgressFn, evaluate
from omnibench.eval.per_group import append_rows
from omnibench.eval.protocol import EvalConfig
from omnibench.fs.guard import output_folder
from omnibench.methods.base import Method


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


def training_columns(trained: dict | None, test_scenes) -> dict[str, str]:
    """Leaderboard fields of a method's training data: the training manifest's hash, its
    ``dataset:split`` sets and how many of the evaluated scenes it trained on (``N (id, id, ...)``,
    ``0`` for none); empty when the method does not say what it was trained on."""
    if not trained:
        return {}
    common = sorted(set(trained.get("scenes") or ()) & set(test_scenes))
    overlap = str(len(common)) + (f" ({', '.join(common[:3])}{', ...' if len(common) > 3 else ''})" if common else "")
    return {"train_data_sha256": str(trained.get("manifest_sha256", "")),
            "train_sets": "+".join(trained.get("sets") or ()), "train_test_overlap": overlap}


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


def check_eval_paths(data, out_dir, leaderboard, save_predictions, options: Mapping[str, Any]) -> None:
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

    check_eval_paths(data, out_dir, leaderboard, save_predictions, options)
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
        trained_on = {n: training_columns(m.training_data(), reader.scene_ids) for n, m in built.items()}
    finally:
        if methods is None:
            for m in built.values():
                m.close()
    rows = [summary_row(n, {**res.descriptions[n], **trained_on[n]}, res.summaries[n], config, info, out_dir)
            for n in built]
    if leaderboard is not None:
        append_rows(leaderboard, rows)
    return res, rows
