"""Atomic shard files: Parquet bytes built in memory, written to a temp name, fsynced, renamed.

The writes go through :mod:`omnibench.fs.atomic`: temp names are hidden and end in ``.tmp`` — never
``.parquet`` — so no reader, glob or re-run ever mistakes a half-written file for a shard;
:func:`clear_stale_temps` removes them (and nothing else).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
import pyarrow as pa
import pyarrow.parquet as pq

from omnibench.data.schema import BLOB_COLUMNS, FORMAT_VERSION, FULL_SCHEMA, META_CONFIG, META_FORMAT, \
    META_SHARD, SCALAR_COLUMNS, SCHEMA, cell_bytes, hf_metadata, schema_for
# the one atomic-write implementation; re-exported here for the shard writers' callers
from omnibench.fs.atomic import TEMP_SUFFIX, atomic_write_bytes, clear_temps, commit_temp, fsync_dir, \
    is_temp_name, temp_path_for, write_temp  # noqa: F401

#: Hard cap on the in-memory size of one row group (docs/design.md §4: <= ~128 MB).
ROW_GROUP_MAX_BYTES = 128 * 1024 * 1024
#: Target size (encoded cells): a random-access read of one group decodes its whole row group's
#: column chunks, so a shuffled training read pays for every group sharing it. 1 MiB puts each
#: 640x320 group (~2.8 MB of cells) in a row group of its own and ~8 groups of 64x128 together;
#: footers stay small (one entry per row group).
ROW_GROUP_BYTES = 1024 * 1024
#: Parquet page compression of the blob columns: ``rgb`` cells are stored PNGs (codecs.PNG_LEVEL = 0)
#: that zstd's fast level -1 shrinks well at little cost (other levels, lz4 and no compression are
#: compared in benchmarks/RESULTS.md, "Dataset writing"); ``depth`` cells are ZIP EXRs already.
BLOB_COMPRESSION = {"rgb": ("zstd", -1), "depth": ("none", None), "normals": ("none", None),
                    "native_rgb": ("zstd", -1), "native_depth": ("none", None), "native_normals": ("none", None),
                    "native_camera": ("zstd", 1)}


@dataclass(frozen=True)
class ShardInfo:
    """What the manifest records about one finished shard file."""

    name: str
    rows: int
    bytes: int
    sha256: str
    #: JSON-able facts about the shard's scene for the manifest (placement decision, load warnings)
    scene: dict = field(default_factory=dict)
    #: the rendering machine's CPU, ISA and library versions (``provenance.compute_platform``)
    platform: dict = field(default_factory=dict)


def _leaves(name: str) -> list[str]:
    """Parquet leaf column paths of column ``name`` (a list's values live in "<name>.list.element",
    a struct's in "<...>.<child>")."""
    t = FULL_SCHEMA.field(name).type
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

    def __init__(self, config_sha256: str, shard_name: str, row_group_bytes: int = ROW_GROUP_BYTES,
                 normals: bool = False, native: bool = False):
        meta = {META_FORMAT: str(FORMAT_VERSION).encode(), META_CONFIG: config_sha256.encode(),
                META_SHARD: shard_name.encode(), **hf_metadata(native)}
        self.schema = schema_for(normals, native).with_metadata(meta)
        self.row_group_bytes = min(row_group_bytes, ROW_GROUP_MAX_BYTES)
        self._sink = pa.BufferOutputStream()
        # keys are leaf column paths (_leaves)
        compression = {leaf: "zstd" for c in SCALAR_COLUMNS for leaf in _leaves(c)}
        level = {leaf: 1 for c in SCALAR_COLUMNS for leaf in _leaves(c)}
        for c, (codec, lvl) in BLOB_COMPRESSION.items():
            if c not in self.schema.names:
                continue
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
        self._pending_bytes += sum(len(cell_bytes(c)) for c in row["rgb"]) + sum(len(c) for c in row["depth"]) \
            + sum(len(cell_bytes(c)) for k in ("normals", "native_rgb", "native_depth", "native_normals")
                  for c in row.get(k) or ())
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


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


#: Clean-up of an interrupted run's temp files (only names :mod:`omnibench.fs.atomic` makes).
clear_stale_temps = clear_temps
