"""The ``per_group.csv`` store of an evaluation: its columns, the durable appends of each group's rows,
reading it back (a line cut by a kill is dropped) and the sorted atomic rewrite at the end."""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Any

import numpy as np

from omnibench.errors import FileOperationError, InputError
from omnibench.eval.metrics import metric_keys, metric_specs
from omnibench.fs.atomic import atomic_open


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


def write_rows_atomic(path: Path, rows: list[dict[str, Any]]) -> None:
    with atomic_open(path, "w", newline="") as f:
        w = csv.writer(f)
        columns = per_group_columns()
        w.writerow(columns)
        for r in rows:
            w.writerow([_fmt(r[k]) for k in columns])


def load_rows(csv_path: Path, drop: set[str] | None) -> dict[tuple[str, str, str], dict]:
    """The rows already in ``per_group.csv`` (de-duplicated, cut lines dropped, rows of the ``drop``
    methods — all when None — removed), rewritten in place; the key is (method, group, view)."""
    existing: dict[tuple[str, str, str], dict] = {}
    if csv_path.exists() and drop is not None:
        for r in read_per_group(csv_path):
            if r["method"] not in drop:
                existing[(r["method"], r["group_id"], r["view"])] = r  # later lines win
    write_rows_atomic(csv_path, list(existing.values()))
    return existing


def open_append(csv_path: Path):
    try:
        return open(csv_path, "a", newline="")
    except OSError as e:
        raise FileOperationError(csv_path, "append to", e) from e


def append_rows(fh, writer, csv_path: Path, rows: list[dict], existing: dict) -> None:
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
