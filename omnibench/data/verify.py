"""``verify_dataset``: check every shard of a dataset folder against its manifest and decode every cell.

Per shard listed in the manifest: the file exists, its size, sha256 and row count match, its
schema is the shard schema, its footer names it, its group ids are the expected consecutive
``<scene_id>/<index>``, and every PNG / EXR cell decodes to the stated size with finite, non-negative
depth. Native views (``render --native``) are checked alike: the ``native_rgb`` / ``native_depth`` /
``native_camera`` columns all present, in every shard when the manifest's config records
``native``, each holding ``num_views`` entries; every ``native_camera`` cell a camchain camera
(``omnibench.geometry.kalibr.camera_from_camchain``) whose resolution the PNG and EXR cells have.
Shards the plan lists but the manifest does not (interrupted or failed scenes) are reported as
missing, and so are recorded shards whose file is gone (MISSING, not CORRUPT); ``*.parquet`` files
the manifest does not know and stale temp files are reported too.
"""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import pyarrow.parquet as pq

from omnibench.data import codecs
from omnibench.data.manifest import SHARDS_DIR, load_manifest, manifest_path
from omnibench.data.schema import META_SHARD, NATIVE_COLUMNS, SCHEMAS, cell_bytes, native_view, row_problems, \
    view_problems
from omnibench.data.writer import is_temp_name
from omnibench.fs.fingerprint import sha256_file
from omnibench.errors import InputError


@dataclass
class ShardProblem:
    shard: str
    problem: str


@dataclass
class VerifyReport:
    root: str
    shards_checked: int = 0
    groups_checked: int = 0
    cells_checked: int = 0
    bytes_checked: int = 0
    corrupt: list[ShardProblem] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    extra: list[str] = field(default_factory=list)
    stale_temps: list[str] = field(default_factory=list)
    failed_scenes: list[dict] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """True when every planned shard is present and sound (extra files only warn)."""
        return not self.corrupt and not self.missing


def _check_rows(table, name: str, rec: dict, decode: bool, report: VerifyReport) -> list[str]:
    problems = []
    d = table.to_pydict()
    n = table.num_rows
    scene = rec.get("scene_id")
    first = rec.get("first_group")
    for r in range(n):
        gid = d["group_id"][r]
        if scene is not None and first is not None and gid != f"{scene}/{first + r}":
            problems.append(f"row {r}: group id {gid!r}, expected {scene}/{first + r}")
        row = {k: d[k][r] for k in ("group_id", "num_views", "height", "width", "fov_deg", "rgb", "depth",
                                     "T_world_cam") + NATIVE_COLUMNS + ("native_normals",) if k in d}
        problems += row_problems(row)
        s, h, w = row["num_views"], row["height"], row["width"]
        if not (isinstance(s, int) and all(isinstance(row[c], list) and len(row[c]) == s for c in ("rgb", "depth"))):
            continue  # cells cannot be matched to views
        if not decode:
            continue
        for k in range(s):
            try:
                rgb = codecs.decode_png(cell_bytes(d["rgb"][r][k]))
                depth = codecs.decode_exr(d["depth"][r][k])
                problems += view_problems(gid, k, h, w, rgb, depth)
            except InputError as e:
                problems.append(f"{gid} view {k}: {e}")
            report.cells_checked += 2
        problems += _check_native(row, report)
        report.groups_checked += 1
    return problems


def _check_native(row: dict, report: VerifyReport) -> list[str]:
    """The problems of one row's native cells (decoded by ``schema.native_view``), each naming the
    group and view; none when the row has no native views or its columns do not match its views
    (``row_problems`` reports that)."""
    s = row["num_views"]
    if any(not isinstance(row.get(c), list) or len(row[c]) != s for c in NATIVE_COLUMNS):
        return []
    problems = []
    for k in range(s):
        try:
            native_view(row, k)
        except InputError as e:
            problems.append(str(e))
        report.cells_checked += len(NATIVE_COLUMNS) + (row.get("native_normals") is not None)
    return problems


def verify_dataset(path: str | os.PathLike, decode: bool = True,
                   progress: Callable[[str], None] | None = None) -> VerifyReport:
    """Verify the dataset folder ``path``; returns a report (``report.ok``), never raises for damage.

    Raises InputError only when ``path`` has no readable manifest.
    """
    root = Path(path)
    manifest = load_manifest(root)
    if manifest is None:
        raise InputError(f"{root}: no {manifest_path(root).name}; not an omnibench dataset")
    report = VerifyReport(root=str(root), failed_scenes=list(manifest.get("failed_scenes", [])))
    shards_dir = root / SHARDS_DIR
    recorded = manifest.get("shards", {})
    planned = [n for s in manifest.get("scenes", []) for n in s.get("shards", [])]
    report.missing = [n for n in planned if n not in recorded]
    on_disk = sorted(p.name for p in shards_dir.iterdir()) if shards_dir.is_dir() else []
    report.extra = [n for n in on_disk if n.endswith(".parquet") and n not in recorded]
    report.stale_temps = [n for n in on_disk if is_temp_name(n)] + \
        [n for n in sorted(p.name for p in root.iterdir()) if is_temp_name(n)]
    for name in sorted(recorded):
        rec = recorded[name]
        if progress is not None:
            progress(name)
        p = shards_dir / name
        try:
            st = p.stat()
        except FileNotFoundError:
            report.missing.append(name)
            continue
        except OSError as e:
            report.corrupt.append(ShardProblem(name, f"cannot open: {e.strerror}"))
            continue
        if not stat.S_ISREG(st.st_mode):
            report.corrupt.append(ShardProblem(name, "not a regular file (not read)"))
            continue
        size = st.st_size
        problems = []
        if size != rec.get("bytes"):
            problems.append(f"size {size} B, manifest says {rec.get('bytes')} B")
        digest = sha256_file(p)
        if digest != rec.get("sha256"):
            problems.append(f"sha256 {digest[:12]}..., manifest says {str(rec.get('sha256'))[:12]}...")
        try:
            pf = pq.ParquetFile(p)
            if pf.metadata.num_rows != rec.get("rows"):
                problems.append(f"{pf.metadata.num_rows} rows, manifest says {rec.get('rows')}")
            if not any(pf.schema_arrow.remove_metadata().equals(s) for s in SCHEMAS):
                problems.append("schema differs from the omnibench shard schema")
            elif bool(manifest.get("config", {}).get("native")) != ("native_rgb" in pf.schema_arrow.names):
                problems.append("no native columns, but the manifest's config records native views"
                                if manifest.get("config", {}).get("native") else
                                "native columns, but the manifest's config records no native views")
            kv = pf.schema_arrow.metadata or {}
            if kv.get(META_SHARD, name.encode()).decode() != name:
                problems.append(f"footer names shard {kv[META_SHARD].decode()!r}")
            for rg in range(pf.metadata.num_row_groups):
                problems += _check_rows(pf.read_row_group(rg), name, _rg_rec(rec, pf, rg), decode, report)
        except Exception as e:  # truncated / damaged Parquet: footer or pages unreadable
            problems.append(f"unreadable Parquet ({type(e).__name__}: {e})")
        report.shards_checked += 1
        report.bytes_checked += size
        if problems:
            report.corrupt.append(ShardProblem(name, "; ".join(problems[:5]) +
                                               (f"; ... {len(problems) - 5} more" if len(problems) > 5 else "")))
    return report


def _rg_rec(rec: dict, pf: pq.ParquetFile, rg: int) -> dict:
    """The shard record with ``first_group`` shifted to row group ``rg``'s first row."""
    offset = sum(pf.metadata.row_group(i).num_rows for i in range(rg))
    out = dict(rec)
    if out.get("first_group") is not None:
        out["first_group"] = int(out["first_group"]) + offset
    return out
