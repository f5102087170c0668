"""The CSV leaderboard (``leaderboard/leaderboard.csv``): one summary row per evaluated method and setting.

Columns (docs/design.md §7) record everything that changes a number: method, variant, checkpoint sha256,
dataset + split + manifest hash, mode, fusion, mask policy, alignment, averaging, the range cap and
the other metric settings, ``limit`` (``none`` = the complete split), the splatting rule and the
paper rule's thresholds (``splat_ranges``), group/scene counts, the metrics, and provenance (omnibench version, git
commit, date). ``source`` is ``measured`` for every row this code writes (the paper's numbers live in
``paper_reference.csv`` and are ``reported``).

Appending is idempotent per ``run_id`` (a hash of method description + dataset + split + protocol):
re-running the same evaluation replaces its row instead of adding a second one. Writes are atomic,
and an append (read, merge, rewrite) holds the file's sidecar lock (``omnibench.fs.lock.file_lock``),
so concurrent evaluations appending to one shared leaderboard all land. Columns a user added to the
file (notes of their own) are kept, after omnibench's columns.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
from pathlib import Path
from typing import Any, Iterable, Mapping

from omnibench.errors import InputError

DEFAULT_LEADERBOARD = Path("leaderboard") / "leaderboard.csv"

_SETTING_COLUMNS = (
    "method", "variant", "checkpoint_sha256", "dataset", "split", "manifest_sha256",
    "mode", "fusion", "mask", "alignment", "averaging", "range_cap", "min_depth", "clamp", "area_weighting",
    "eps", "limit", "n_groups", "n_scenes",
)
_PROVENANCE_COLUMNS = ("source", "notes", "omnibench_version", "git_commit", "date", "run_id", "out_dir",
                       "preset", "input_size", "paper_data", "splat", "splat_ranges",
                       "train_data_sha256", "train_sets", "train_test_overlap")


def leaderboard_columns() -> tuple[str, ...]:
    """The CSV header: settings, every registered metric (``omnibench.eval.metrics``), provenance."""
    from omnibench.eval.metrics import metric_keys

    return (*_SETTING_COLUMNS, *metric_keys(), *_PROVENANCE_COLUMNS)


def _s(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def summary_row(method: str, description: Mapping[str, Any], summary: Mapping[str, Any], config,
                dataset: Mapping[str, Any], out_dir: str | os.PathLike = "") -> dict[str, str]:
    """One leaderboard row from an :class:`~omnibench.eval.harness.EvalResult` entry.

    ``config``: the :class:`~omnibench.eval.protocol.EvalConfig`; ``dataset``: ``dataset`` name and
    ``manifest_sha256``. The mode recorded is the scoring actually done (``--fusion none`` scores per view).
    """
    import omnibench
    from omnibench.eval.metrics import metric_keys
    from omnibench.provenance import git_commit, utc_now

    mc = config.metrics
    clamp = "" if mc.clamp_min is None and mc.clamp_max is None else f"{_s(mc.clamp_min)}:{_s(mc.clamp_max)}"
    row = {
        "method": method, "variant": description.get("variant", ""),
        "checkpoint_sha256": description.get("checkpoint_sha256", ""),
        "dataset": dataset.get("dataset", ""), "split": config.split or "all",
        "manifest_sha256": dataset.get("manifest_sha256", ""),
        "mode": config.scoring, "fusion": config.fusion_used, "mask": config.mask, "alignment": config.align,
        "averaging": config.average, "range_cap": _s(mc.max_depth) or "none", "min_depth": _s(mc.min_depth) or "none",
        "clamp": clamp or "none", "area_weighting": "cos_lat" if mc.area_weighting else "none", "eps": _s(mc.eps),
        "n_groups": _s(summary.get("n_groups")), "n_scenes": _s(summary.get("n_scenes")),
        **{k: _s(summary.get(k)) for k in metric_keys()},
        "source": "measured", "notes": description.get("notes", ""),
        "omnibench_version": omnibench.__version__, "git_commit": git_commit(), "date": utc_now(),
        "out_dir": str(out_dir), "preset": description.get("preset", ""),
        "input_size": dataset.get("input_size", ""), "paper_data": dataset.get("paper_data", ""),
        "splat": getattr(config, "splat", "footprint"),
        # the thresholds the paper rule used (its default when not set); empty for the footprint rule
        "splat_ranges": (",".join(_s(x) for x in config.paper_ranges_m)
                         if getattr(config, "splat", "footprint") == "paper" else ""),
        "limit": "none" if config.limit is None else str(config.limit),
        # what the weights were trained on (``Method.training_data``; run_eval fills the overlap)
        "train_data_sha256": description.get("train_data_sha256", ""),
        "train_sets": description.get("train_sets", ""),
        "train_test_overlap": description.get("train_test_overlap", ""),
    }
    key = {k: row[k] for k in ("method", "variant", "checkpoint_sha256", "dataset", "split", "manifest_sha256",
                               "mode", "fusion", "mask", "alignment", "averaging", "range_cap", "min_depth",
                               "clamp", "area_weighting", "eps", "notes", "splat")}
    key["limit"] = config.limit
    if config.splat_ranges is not None:  # set thresholds are another run; the default keeps older run ids
        key["splat_ranges"] = row["splat_ranges"]
    row["run_id"] = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    return row


def _read(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    """(header, rows) of the leaderboard CSV at ``path``; ([], []) when it does not exist or is empty."""
    from omnibench.fs.csvfile import csv_errors, open_csv

    if not path.exists():
        return [], []
    with open_csv(path) as f:
        reader = csv.DictReader(f)
        with csv_errors(path, reader, "leaderboard CSV"):
            fields = list(reader.fieldnames or [])
            if not fields:
                return [], []
            missing = {"method", "abs_rel"} - set(fields)
            if missing:
                raise InputError(f"{path}: not an omnibench leaderboard (missing columns {sorted(missing)})")
            rows = []
            for r in reader:
                if None in r:
                    raise InputError(f"{path}, line {reader.line_num}: more cells than the header has columns")
                rows.append({k: (v or "") for k, v in r.items()})
    return fields, rows


def _columns(fields: Iterable[str]) -> list[str]:
    """omnibench's columns, then the other columns of header ``fields`` in their order."""
    known = leaderboard_columns()
    return [*known, *[c for c in fields if c not in known]]


def read_leaderboard(path: str | os.PathLike) -> list[dict[str, str]]:
    """Rows of a leaderboard CSV (columns the file lacks read as ''; columns it adds are kept). An
    InputError naming the file for a foreign, damaged or non-text file."""
    path = Path(path)
    fields, rows = _read(path)
    columns = _columns(fields)
    return [{c: r.get(c, "") for c in columns} for r in rows]


def check_leaderboard(path: str | os.PathLike) -> None:
    """Refuse, before an evaluation, a leaderboard that :func:`append_rows` could not append to: a
    foreign or unreadable file, or a folder in which the file cannot be replaced (or made)."""
    from omnibench.fs.guard import check_writable

    path = Path(path)
    _read(path)
    check_writable(path.parent)


def append_rows(path: str | os.PathLike, rows: Iterable[Mapping[str, str]]) -> Path:
    """Add ``rows`` to the leaderboard at ``path`` (created with its header if needed); a row whose
    ``run_id`` is already there replaces the old one. Columns of the file that omnibench does not
    write are kept (empty in the new rows). Atomic (temp file + rename) and locked against concurrent
    appends (the sidecar ``.<name>.omnibench.lock``)."""
    from omnibench.fs.atomic import atomic_open
    from omnibench.fs.lock import file_lock

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    new = list(rows)
    ids = {r.get("run_id") for r in new}
    with file_lock(path):
        fields, old = _read(path)
        kept = [r for r in old if not (r.get("run_id") and r.get("run_id") in ids)]
        columns = _columns(fields)
        with atomic_open(path, "w", newline="", encoding="utf-8") as f:
            w = csv.DictWriter(f, fieldnames=columns)
            w.writeheader()
            for r in (*kept, *new):
                w.writerow({c: r.get(c, "") for c in columns})
    return path


def format_table(rows: Iterable[Mapping[str, str]], columns=("method", "variant", "split", "mode", "fusion",
                                                             "alignment", "n_groups", "abs_rel", "rmse",
                                                             "log10", "delta1", "coverage")) -> str:
    """A plain-text table of leaderboard rows for the terminal (metrics in their registered ``fmt``)."""
    from omnibench.eval.metrics import format_metric, metric_specs

    rows = list(rows)
    metrics = metric_specs()

    def cell(r, c):
        v = r.get(c, "")
        return format_metric(c, v) if c in metrics and not metrics[c].integer else str(v)

    table = [list(columns)] + [[cell(r, c) for c in columns] for r in rows]
    widths = [max(len(t[i]) for t in table) for i in range(len(columns))]
    lines = ["  ".join(v.ljust(w) for v, w in zip(t, widths)) for t in table]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
