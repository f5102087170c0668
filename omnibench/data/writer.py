"""Atomic shard files: Parquet bytes built in memory, written to a temp name, fsynced, renamed.

Temp names start with ``.`` and end with ``.tmp`` — never ``.parquet`` — so no reader, glob or
re-run ever mistakes a half-written file for a shard; :func:`clear_stale_temps` removes them.
"""

from __future__ import annotations

import hashlib
import os
import uuid
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from omnibench.data.schema import BLOB_COLUMNS, FORMAT_VERSION, HF_METADATA, META_CONFIG, META_FORMAT, \
    META_SHARD, SCALAR_COLUMNS, SCHEMA, cell_bytes

#: Hard cap on the in-memory size of one row group (docs/design.md §4: <= ~128 MB).
ROW_GROUP_MAX_BYTES = 128 * 1024 * 1024
#: Target size (encoded cells): a random-access read of one group decodes its whole row group's
#: column chunks, so a shuffled training read pays for every group sharing it. 1 MiB puts each
#: 640x320 group (~2.8 MB of cells) in a row group of its own and ~8 groups of 64x128 together;
#: footers stay small (one entry per row group).
ROW_GROUP_BYTES = 1024 * 1024
TEMP_SUFFIX = ".tmp"
#: Parquet page compression of the blob columns: ``rgb`` cells are stored PNGs (codecs.PNG_LEVEL = 0)
#: that zstd's fast level -1 shrinks ~35 % at ~1.7 ms per 640x320 view (level 1: same size, slower;
#: level -5 / lz4: ~10 % larger for ~0.3 ms less; uncompressed: +0.9 MB per group, and no faster
#: end to end here once the larger file is written; benchmarks/RESULTS.md (Dataset writing));
#: ``depth`` cells are ZIP EXRs already.
BLOB_COMPRESSION = {"rgb": ("zstd", -1), "depth": ("none", None)}


@dataclass(frozen=True)
class ShardInfo:
    """What the manifest records about one finished shard file."""

    name: str
    rows: int
    bytes: int
    sha256: str


def _leaves(name: str) -> list[str]:
    """Parquet leaf column paths of column ``name`` (a list's values live in "<name>.list.element",
    a struct's in "<...>.<child>")."""
    t = SCHEMA.field(name).type
    if not pa.types.is_list(t):
        return [name]
    v = t.value_type
    if pa.types.is_struct(v):
        return [f"{name}.list.element.{v.field(i).name}" for i in range(v.num_fields)]
    return [f"{name}.list.element"]


class ShardWriter:
    """Streams rows (from ``schema.group_to_row``) into Parquet bytes, one row group per
    ~ROW_GROUP_BYTES of cells, so serialisation and column compression run as groups arrive.

    Blob columns: dictionary off; ``rgb`` zstd level -1, ``depth`` uncompressed (see BLOB_COMPRESSION);
    the small scalar columns use dictionary + zstd-1. The footer carries the format version, the
    config hash and the shard name, so a stray file can be matched to the run that made it.
    Row-group boundaries depend only on the cells' sizes, so the bytes are deterministic.
    """

    def __init__(self, config_sha256: str, shard_name: str, row_group_bytes: int = ROW_GROUP_BYTES):
        meta = {META_FORMAT: str(FORMAT_VERSION).encode(), META_CONFIG: config_sha256.encode(),
                META_SHARD: shard_name.encode(), **HF_METADATA}
        self.schema = SCHEMA.with_metadata(meta)
        self.row_group_bytes = min(row_group_bytes, ROW_GROUP_MAX_BYTES)
        self._sink = pa.BufferOutputStream()
        # keys are leaf column paths (_leaves)
        compression = {leaf: "zstd" for c in SCALAR_COLUMNS for leaf in _leaves(c)}
        level = {leaf: 1 for c in SCALAR_COLUMNS for leaf in _leaves(c)}
        for c, (codec, lvl) in BLOB_COMPRESSION.items():
            for leaf in _leaves(c):
                compression[leaf] = codec
                if lvl is not None:
                    level[leaf] = lvl
        self._writer = pq.ParquetWriter(self._sink, self.schema, use_dictionary=list(SCALAR_COLUMNS),
                                        compression=compression, compression_level=level,
                                        write_statistics=list(SCALAR_COLUMNS))
        self._pending: list[dict] = []
        self._pending_bytes = 0
        self.rows = 0

    def add_row(self, row: dict) -> None:
        self._pending.append(row)
        self._pending_bytes += sum(len(cell_bytes(c)) for c in row["rgb"]) + sum(len(c) for c in row["depth"])
        self.rows += 1
        if self._pending_bytes >= self.row_group_bytes:
            self._flush()

    def _flush(self) -> None:
        if self._pending:
            table = pa.Table.from_pylist(self._pending, schema=self.schema)
            self._writer.write_table(table, row_group_size=len(self._pending))
            self._pending, self._pending_bytes = [], 0

    def finish(self) -> bytes:
        self._flush()
        self._writer.close()
        return self._sink.getvalue().to_pybytes()


def table_to_parquet_bytes(table: pa.Table, config_sha256: str, shard_name: str) -> bytes:
    """Serialise a whole shard table (schema :data:`SCHEMA`) to Parquet bytes (see ShardWriter)."""
    if not table.schema.equals(SCHEMA):
        raise ValueError("shard table does not have the omnibench shard schema")
    w = ShardWriter(config_sha256, shard_name)
    for row in table.to_pylist():
        w.add_row(row)
    return w.finish()


def temp_path_for(final: Path) -> Path:
    """A unique temp name beside ``final`` (same filesystem, so the rename is atomic)."""
    return final.with_name(f".{final.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}{TEMP_SUFFIX}")


def write_temp(final: Path, data: bytes) -> Path:
    """Write ``data`` to a fresh temp file beside ``final`` and fsync it; returns the temp path."""
    tmp = temp_path_for(final)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    try:
        view = memoryview(data)
        while view:
            n = os.write(fd, view)
            view = view[n:]
        os.fsync(fd)
    finally:
        os.close(fd)
    return tmp


def fsync_dir(path: Path) -> None:
    """Make a rename inside ``path`` durable."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def commit_temp(tmp: Path, final: Path) -> None:
    """Atomically move a finished temp file to its final name."""
    os.replace(tmp, final)
    fsync_dir(final.parent)


def atomic_write_bytes(final: Path, data: bytes) -> None:
    """Write ``data`` to ``final`` so that ``final`` is either absent/old or complete."""
    final = Path(final)
    commit_temp(write_temp(final, data), final)


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def is_temp_name(name: str) -> bool:
    return name.startswith(".") and name.endswith(TEMP_SUFFIX)


def clear_stale_temps(directory: Path) -> list[str]:
    """Delete temp files left by an interrupted run in ``directory``; returns their names."""
    directory = Path(directory)
    removed = []
    if directory.is_dir():
        for p in sorted(directory.iterdir()):
            if p.is_file() and is_temp_name(p.name):
                p.unlink(missing_ok=True)
                removed.append(p.name)
    return removed
