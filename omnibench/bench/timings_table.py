"""The timings table ``leaderboard/timings.csv``: one row per timing run (measured here or imported).

Columns are fixed, in this order (rows are appended only to a file with exactly this header; docs/deploy.md):
``method, variant, preset, weights, backend, device, precision, frames, height, width, warmup, iters,
median_ms, p90_ms, mean_ms, std_ms, fps, e2e_median_ms, e2e_p90_ms, e2e_mean_ms, peak_mem_mb, threads,
driver, versions, power_mode, source, date, git_commit``.

Meaning of the columns (times in milliseconds per group of ``frames`` views, batch 1):

* ``median_ms/p90_ms/mean_ms/std_ms``: **model-only** time (network forward on device-resident
  inputs; for trtexec rows the "GPU Compute Time"). ``fps`` = 1000 / ``median_ms``.
* ``e2e_*``: **end-to-end** time (host uint8 images -> preprocessing -> network -> ERP fusion ->
  fused depth on the host; for trtexec rows the "Latency" = H2D + GPU compute + D2H). Empty when
  not measured.
* ``weights``: ``random`` (architecture timed with random weights), ``checkpoint:<sha256[:12]>``, or
  ``n/a`` (methods without learned weights, e.g. SGBM).
* ``versions``: a JSON object (library versions and the facts of the protocol: timer, memory
  measure, e2e definition, nvpmodel/clocks for Jetson rows).
* ``source``: ``measured`` (``omnibench bench``) or ``trtexec`` (imported from a trtexec log/JSON).

Empty cells mean "not measured". Writes are atomic (temp file + rename), so an interrupted write
never truncates the table.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import os
from dataclasses import dataclass, fields
from pathlib import Path

from omnibench.errors import InputError

SOURCES = ("measured", "trtexec")


@dataclass
class TimingRow:
    """One row of the timings table (see the module docstring for each column's meaning)."""

    method: str
    variant: str
    preset: str
    weights: str
    backend: str
    device: str
    precision: str
    frames: int
    height: int
    width: int
    warmup: int
    iters: int
    median_ms: float
    p90_ms: float
    mean_ms: float
    std_ms: float | None
    fps: float
    e2e_median_ms: float | None
    e2e_p90_ms: float | None
    e2e_mean_ms: float | None
    peak_mem_mb: float | None
    threads: int | None
    driver: str
    versions: str
    power_mode: str
    source: str
    date: str
    git_commit: str


COLUMNS: tuple[str, ...] = tuple(f.name for f in fields(TimingRow))

_INT_COLUMNS = {"frames", "height", "width", "warmup", "iters", "threads"}
_FLOAT_COLUMNS = {"median_ms", "p90_ms", "mean_ms", "std_ms", "fps", "e2e_median_ms", "e2e_p90_ms",
                  "e2e_mean_ms", "peak_mem_mb"}
_OPTIONAL = {"std_ms", "e2e_median_ms", "e2e_p90_ms", "e2e_mean_ms", "peak_mem_mb", "threads"}


def _format_cell(name: str, value) -> str:
    if value is None:
        return ""
    if name in _FLOAT_COLUMNS:
        v = float(value)
        if not math.isfinite(v):
            return ""
        return f"{v:.9g}"
    return str(value)


def _parse_cell(name: str, text: str, path: Path, line: int):
    if text == "":
        if name in _OPTIONAL:
            return None
        if name in _INT_COLUMNS or name in _FLOAT_COLUMNS:
            raise InputError(f"{path}: line {line}: column {name!r} is empty but required")
        return ""
    try:
        if name in _INT_COLUMNS:
            return int(text)
        if name in _FLOAT_COLUMNS:
            return float(text)
    except ValueError:
        raise InputError(f"{path}: line {line}: column {name!r} has {text!r}, not a number") from None
    return text


def validate_row(row: TimingRow) -> None:
    """Check a row before it is written: required numbers finite and positive, known source."""
    if row.source not in SOURCES:
        raise InputError(f"timings row: source must be one of {SOURCES}, got {row.source!r}")
    for name in ("method", "backend", "device", "precision"):
        if not getattr(row, name):
            raise InputError(f"timings row: column {name!r} is empty")
    for name in ("median_ms", "p90_ms", "mean_ms", "fps"):
        v = getattr(row, name)
        if v is None or not math.isfinite(float(v)) or float(v) <= 0:
            raise InputError(f"timings row: {name} must be a positive number, got {v!r}")
    for name in ("frames", "height", "width", "iters"):
        if int(getattr(row, name)) <= 0:
            raise InputError(f"timings row: {name} must be positive, got {getattr(row, name)!r}")


def _row_to_line(row: TimingRow) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(
        [_format_cell(name, getattr(row, name)) for name in COLUMNS])
    return buf.getvalue()


def _header_line() -> str:
    return ",".join(COLUMNS) + "\n"


def append_timing(row: TimingRow, path: str | os.PathLike) -> Path:
    """Append ``row`` to the timings CSV at ``path`` (created with its header if missing).

    An existing file whose header differs from :data:`COLUMNS` is refused (InputError) rather than
    extended with misaligned columns. The write is atomic: the old content plus the new row go to
    a temporary file that replaces the table, under the table's sidecar lock
    (``omnibench.fs.lock.file_lock``), so concurrent appends all land.
    """
    from omnibench.fs.atomic import atomic_write_text
    from omnibench.fs.lock import file_lock

    validate_row(row)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with file_lock(path):
        old = ""
        if path.exists():
            old = path.read_text(encoding="utf-8")
            if old.strip():
                first = old.splitlines()[0].strip()
                if first != ",".join(COLUMNS):
                    raise InputError(
                        f"{path}: header does not match the timings columns; expected {','.join(COLUMNS)!r}, "
                        f"found {first!r}. Move the file away or pass another --timings path.")
                if not old.endswith("\n"):
                    old += "\n"
            else:
                old = ""
        atomic_write_text(path, (old or _header_line()) + _row_to_line(row))
    return path


def read_timings(path: str | os.PathLike) -> list[TimingRow]:
    """Read every row of the timings CSV; a missing file gives []; a malformed one an InputError."""
    path = Path(path)
    if not path.exists():
        return []
    with path.open(encoding="utf-8", newline="") as f:
        reader = csv.reader(f)
        try:
            header = next(reader)
        except StopIteration:
            return []
        if tuple(header) != COLUMNS:
            raise InputError(f"{path}: header does not match the timings columns {','.join(COLUMNS)!r}")
        rows = []
        for i, cells in enumerate(reader, start=2):
            if not cells:
                continue
            if len(cells) != len(COLUMNS):
                raise InputError(f"{path}: line {i} has {len(cells)} cells, expected {len(COLUMNS)}")
            values = {name: _parse_cell(name, text, path, i) for name, text in zip(COLUMNS, cells)}
            rows.append(TimingRow(**values))
    return rows


def row_as_dict(row: TimingRow) -> dict:
    """The row as a plain dict (column -> value), e.g. for pandas or JSON."""
    return dataclasses.asdict(row)
