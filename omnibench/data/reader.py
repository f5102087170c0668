"""Reading a dataset folder: ``open_dataset(path) -> DatasetReader`` (random access across shards).

The reader opens only the shards the manifest lists as finished, indexes their rows from the small
scalar columns, and decodes a group's PNG/EXR cells on access. Parquet files are opened lazily and
per process (the cache is keyed by PID), so a reader that crosses a ``fork`` into DataLoader
workers never shares file handles with its parent.

Reading for decoding is one thread per process (``use_threads=False``: parallelism comes from the
DataLoader workers, and Arrow's pool on top of them would oversubscribe the cores), from a memory-mapped
file, and the PNG/EXR cells go to the decoders as zero-copy views of the Arrow buffers instead of
Python ``bytes`` copies (benchmarks/RESULTS.md, "Feeding a training step").
"""

from __future__ import annotations

import hashlib
import os
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import pyarrow as pa
import pyarrow.parquet as pq

from omnibench.data.manifest import SHARDS_DIR, content_sha256, load_manifest, manifest_path
from omnibench.data.names import check_group_id, check_scene_id, regular_file_inside
from omnibench.data.schema import NATIVE_COLUMNS, NATIVE_NORMALS_FIELD, row_to_group
from omnibench.errors import InputError
from omnibench.records import Group

_NATIVE_CELLS = frozenset(NATIVE_COLUMNS + (NATIVE_NORMALS_FIELD.name,))


@dataclass(frozen=True)
class GroupLocation:
    """Where one group lives: shard file name, row group and row inside that row group."""

    shard: str
    row_group: int
    row: int


class DatasetReader:
    """Random access to the groups of one dataset folder (``manifest.json`` + ``shards/``).

    ``reader[i]`` is the i-th group (shards in name order, rows in file order) as a decoded
    :class:`omnibench.records.Group` (rgb uint8, depth float32 range in metres, poses float64
    ``T_world_cam``). ``split`` restricts the reader to the groups of one split.
    """

    def __init__(self, path: str | os.PathLike, split: str | None = None, max_open_files: int = 8):
        self.root = Path(path)
        manifest = load_manifest(self.root)
        if manifest is None:
            raise InputError(f"{self.root}: no {manifest_path(self.root).name} — not an omnibench dataset "
                             f"(render one with 'omnibench render')")
        self.manifest: dict = manifest
        self.manifest_sha256: str = hashlib.sha256(manifest_path(self.root).read_bytes()).hexdigest()
        self.content_sha256: str = content_sha256(manifest)
        self._max_open = max_open_files
        self._files: OrderedDict[str, pq.ParquetFile] = OrderedDict()
        self._files_pid = os.getpid()
        self._last_key = None
        self._last_table = None
        self._build_index(split)

    # -- index --------------------------------------------------------------------------------
    def _build_index(self, split: str | None) -> None:
        shards = sorted(n for n, s in self.manifest.get("shards", {}).items())
        ids: list[str] = []
        locs: list[GroupLocation] = []
        splits: list[str] = []
        scenes: list[str] = []
        shards_dir = self.root / SHARDS_DIR
        for name in shards:
            path = regular_file_inside(shards_dir, name, "shard listed in the manifest")
            rec = self.manifest["shards"][name]
            size = path.stat().st_size
            if isinstance(rec.get("bytes"), int) and size != rec["bytes"]:
                raise InputError(f"{path}: shard is {size} B but the manifest says {rec.get('bytes')} B (changed "
                                 f"or damaged since it was rendered); {self._advice()}")
            try:
                pf = pq.ParquetFile(path)
                for rg in range(pf.metadata.num_row_groups):
                    t = pf.read_row_group(rg, columns=["group_id", "split", "scene_id"])
                    for r, (gid, sp, sc) in enumerate(zip(t.column("group_id").to_pylist(),
                                                          t.column("split").to_pylist(),
                                                          t.column("scene_id").to_pylist())):
                        check_scene_id(sc, path)
                        check_group_id(gid, path, scene_id=sc)
                        if not isinstance(sp, str):
                            raise InputError(f"{path}: group {gid}: split is {sp!r}; {self._advice()}")
                        if split is not None and sp != split:
                            continue
                        ids.append(gid)
                        splits.append(sp)
                        scenes.append(sc)
                        locs.append(GroupLocation(name, rg, r))
            except InputError:
                raise
            except Exception as e:  # pyarrow raises ArrowInvalid/OSError on a damaged file
                raise InputError(f"{path}: unreadable shard ({type(e).__name__}: {e}); {self._advice()}") from None
        self.split = split
        self.group_ids: list[str] = ids
        self.group_splits: list[str] = splits
        self.group_scenes: list[str] = scenes
        self._locs = locs
        self._pos = {g: i for i, g in enumerate(ids)}

    def _shard_path(self, name: str) -> Path:
        return self.root / SHARDS_DIR / name

    def _advice(self) -> str:
        return (f"run 'omnibench verify --data {self.root}', then re-run 'omnibench render' with the same options "
                f"to repair it")

    def _decode(self, index: int, decode: bool = True, depth_as_stored: bool = False, native: bool = True):
        """Group ``index`` as a raw row dict, or decoded when ``decode`` (native views left undecoded
        unless ``native``); damage is an InputError naming the shard, the row and the group."""
        loc = self._locs[index]
        try:
            table = self._row_group(loc)
            if not decode:
                return {k: v[0] for k, v in table.slice(loc.row, 1).to_pydict().items()}
            skip = () if native else _NATIVE_CELLS
            return row_to_group(_row_views(table, loc.row, skip), depth_as_stored=depth_as_stored)
        except Exception as e:  # pyarrow (ArrowInvalid, OSError "ZSTD decompression failed"), codecs, schema
            self._last_key = self._last_table = None
            try:
                md = self._file(loc.shard).metadata
                row_in_shard = loc.row + sum(md.row_group(i).num_rows for i in range(loc.row_group))
            except Exception:
                row_in_shard = loc.row
            detail = str(e) if isinstance(e, InputError) else f"{type(e).__name__}: {e}"
            raise InputError(f"{self._shard_path(loc.shard)}: damaged data in row {row_in_shard} (group "
                             f"{self.group_ids[index]}, row group {loc.row_group}): {detail}; "
                             f"{self._advice()}") from None

    @property
    def splits(self) -> list[str]:
        """The splits present (sorted)."""
        return sorted(set(self.group_splits))

    @property
    def scene_ids(self) -> list[str]:
        return sorted(set(self.group_scenes))

    def __len__(self) -> int:
        return len(self._locs)

    # -- access -------------------------------------------------------------------------------
    def _file(self, name: str) -> pq.ParquetFile:
        if self._files_pid != os.getpid():  # forked into a worker: never reuse the parent's handles
            self._files = OrderedDict()
            self._files_pid = os.getpid()
        f = self._files.get(name)
        if f is None:
            f = pq.ParquetFile(self._shard_path(name), memory_map=True)
            self._files[name] = f
            while len(self._files) > self._max_open:
                self._files.popitem(last=False)
        else:
            self._files.move_to_end(name)
        return f

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_files"] = OrderedDict()  # handles are per process; reopened lazily
        state["_last_key"] = None
        state["_last_table"] = None
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._files_pid = os.getpid()

    def _row_group(self, loc: GroupLocation):
        # One cached row group: sequential reads inside a row group decode its file chunk once.
        key = (os.getpid(), loc.shard, loc.row_group)
        if self._last_key != key:
            self._last_table = self._file(loc.shard).read_row_group(loc.row_group, use_threads=False)
            self._last_key = key
        return self._last_table

    def row(self, index: int) -> dict:
        """Raw column values of group ``index`` (cells still encoded)."""
        if not -len(self) <= index < len(self):
            raise IndexError(f"group index {index} out of range for {len(self)} groups")
        return self._decode(index, decode=False)

    def __getitem__(self, index: int) -> Group:
        index = int(index)
        if not -len(self) <= index < len(self):
            raise IndexError(f"group index {index} out of range for {len(self)} groups")
        return self._decode(index)

    def read(self, index: int, depth_as_stored: bool = False, native: bool = True) -> Group:
        """``self[index]``; with ``depth_as_stored`` each view's ``depth`` (and ``valid``) come in the
        stored pixel type (float16 for ``--depth-dtype half`` datasets) instead of float32; with
        ``native=False`` the views' ``native`` stay None (their cells are not decoded)."""
        index = int(index)
        if not -len(self) <= index < len(self):
            raise IndexError(f"group index {index} out of range for {len(self)} groups")
        return self._decode(index, depth_as_stored=depth_as_stored, native=native)

    @property
    def has_native(self) -> bool:
        """Whether the dataset's shards hold native views (``render --native``): the first shard's
        schema (every shard of a dataset has the same columns)."""
        first = self._locs[0].shard if self._locs else None
        return first is not None and "native_rgb" in self._file(first).schema_arrow.names

    def index_of(self, group_id: str) -> int:
        try:
            return self._pos[group_id]
        except KeyError:
            raise InputError(f"group {group_id!r} is not in {self.root}") from None

    def get(self, group_id: str) -> Group:
        """The group with id ``<scene_id>/<index>``."""
        return self[self.index_of(group_id)]

    def iter_groups(self, split: str | None = None) -> Iterator[Group]:
        """Decoded groups in dataset order, optionally one split only; reads each row group once."""
        for i in range(len(self._locs)):
            if split is not None and self.group_splits[i] != split:
                continue
            yield self._decode(i)

    def __iter__(self) -> Iterator[Group]:
        return self.iter_groups()


def _cell_view(scalar):
    """A binary cell as a zero-copy ``memoryview`` of its Arrow buffer (None for a null cell)."""
    buf = scalar.as_buffer()
    return None if buf is None else memoryview(buf)


def _row_views(table: pa.Table, row: int, skip=()) -> dict:
    """Row ``row`` of ``table`` as the dict ``to_pydict`` would give (one value per column), except that
    cells of list-of-binary columns (``depth``, ``normals``) and of list-of-``{bytes, path}`` columns
    (``rgb``) hold ``memoryview``s of the Arrow buffers: the decoders read them in place, so the
    megabytes of a group's cells are not copied into Python ``bytes`` first. Columns in ``skip`` are
    left out."""
    out = {}
    for name in table.column_names:
        if name in skip:
            continue
        cell = table.column(name)[row]
        t = cell.type
        if not (pa.types.is_list(t) or pa.types.is_large_list(t)) or not cell.is_valid:
            out[name] = cell.as_py()
        elif pa.types.is_binary(t.value_type) or pa.types.is_large_binary(t.value_type):
            out[name] = [_cell_view(c) for c in cell.values]
        elif pa.types.is_struct(t.value_type) and t.value_type.get_field_index("bytes") >= 0:
            out[name] = [c.as_py() if not c.is_valid else
                         {**{k: v.as_py() for k, v in c.items() if k != "bytes"}, "bytes": _cell_view(c["bytes"])}
                         for c in cell.values]
        else:
            out[name] = cell.as_py()
    return out


def open_dataset(path: str | os.PathLike, split: str | None = None) -> DatasetReader:
    """Open the dataset folder ``path`` (``manifest.json`` + ``shards/*.parquet``)."""
    return DatasetReader(path, split=split)


__all__ = ["DatasetReader", "GroupLocation", "open_dataset"]
