"""The Parquet schema of a shard (docs/design.md §4) and the Group <-> row conversion.

One row per group. ``T_world_cam`` is the S poses flattened row-major (16·S float64, camera frame
OpenCV, world Z-up, metres); ``fov_deg`` lists the S fields of view in degrees; ``rgb`` and
``depth`` list S complete PNG / single-channel EXR files (range in metres, 0 = invalid).

An ``rgb`` cell is a struct ``{bytes: PNG file, path: null}``, the storage of the Hugging Face
``datasets`` ``Image`` feature, and every shard's schema carries the ``huggingface`` metadata naming
it, so ``datasets.load_dataset("parquet", data_files=...)`` decodes colour as images; ``depth``
cells stay plain EXR bytes. Format 1 shards (``rgb`` as plain PNG bytes) are read too: such datasets
exist on disk (docs/design.md §4).
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pyarrow as pa

from omnibench.data import codecs
from omnibench.errors import InputError
from omnibench.records import Group, View

#: Bumped when the on-disk layout changes incompatibly.
FORMAT_VERSION = 2
#: Key-value metadata keys stored in every shard's Parquet footer.
META_FORMAT = b"omnibench.format_version"
META_CONFIG = b"omnibench.config_sha256"
META_SHARD = b"omnibench.shard"

SCHEMA = pa.schema([
    pa.field("group_id", pa.string(), nullable=False),
    pa.field("dataset", pa.string(), nullable=False),
    pa.field("scene_id", pa.string(), nullable=False),
    pa.field("split", pa.string(), nullable=False),
    pa.field("num_views", pa.int32(), nullable=False),
    pa.field("height", pa.int32(), nullable=False),
    pa.field("width", pa.int32(), nullable=False),
    pa.field("fov_deg", pa.list_(pa.float64()), nullable=False),
    pa.field("T_world_cam", pa.list_(pa.float64()), nullable=False),
    # nullable, binary (not large_binary) and this struct: exactly the Arrow type of datasets'
    # List(Image()), which it requires before it applies the feature; row groups stay far below
    # binary's 2 GiB offset limit (writer.ROW_GROUP_MAX_BYTES).
    pa.field("rgb", pa.list_(pa.struct([pa.field("bytes", pa.binary()), pa.field("path", pa.string())]))),
    # large_binary: 64-bit offsets, so a row group of big cells never hits binary's 2 GiB limit.
    pa.field("depth", pa.list_(pa.large_binary()), nullable=False),
    pa.field("rig", pa.string(), nullable=False),
    pa.field("seed", pa.int64(), nullable=False),
    pa.field("renderer", pa.string(), nullable=False),
])

#: The format 1 schema (``rgb`` cells as plain PNG bytes); its shards are read and verified.
SCHEMA_V1 = SCHEMA.set(SCHEMA.get_field_index("rgb"), pa.field("rgb", pa.list_(pa.large_binary()), nullable=False))
SCHEMAS = (SCHEMA, SCHEMA_V1)   # + SCHEMA_WITH_NORMALS below

#: The ``huggingface`` schema metadata of every shard: the features ``datasets`` applies to the
#: columns. ``Sequence`` (not ``List``) so that datasets 2.x/3.x read it too; 4.x maps it to List.
HF_FEATURES = {"rgb": {"feature": {"_type": "Image"}, "_type": "Sequence"},
               "depth": {"feature": {"dtype": "large_binary", "_type": "Value"}, "_type": "Sequence"}}
META_HUGGINGFACE = b"huggingface"
HF_METADATA = {META_HUGGINGFACE: json.dumps({"info": {"features": HF_FEATURES}}, sort_keys=True).encode()}


def cell_bytes(cell) -> bytes:
    """The file bytes of an ``rgb`` or ``depth`` cell (an rgb cell is ``{bytes, path}`` from format 2)."""
    return cell["bytes"] if isinstance(cell, dict) else cell


#: Optional column (``render --normals``): per view an EXR half file, channels X Y Z, unit surface
#: normals in the camera frame (OpenCV), facing the camera, 0 where invalid. Shards without it use
#: :data:`SCHEMA` unchanged.
NORMALS_FIELD = pa.field("normals", pa.list_(pa.large_binary()), nullable=True)
SCHEMA_WITH_NORMALS = SCHEMA.append(NORMALS_FIELD)
SCHEMAS = SCHEMAS + (SCHEMA_WITH_NORMALS,)


def schema_for(normals: bool) -> pa.Schema:
    """The shard schema with or without the normals column."""
    return SCHEMA_WITH_NORMALS if normals else SCHEMA


#: Columns holding encoded image files: no dictionary encoding (identical blobs would otherwise
#: collapse and fake tiny shards); their Parquet compression is ``writer.BLOB_COMPRESSION``.
BLOB_COLUMNS = ("rgb", "depth")
SCALAR_COLUMNS = tuple(n for n in SCHEMA.names if n not in BLOB_COLUMNS)


def group_to_row(group: Group, depth_dtype: str = "half") -> dict[str, Any]:
    """Encode a :class:`~omnibench.records.Group` into one Parquet row (a dict of column values)."""
    if not group.views:
        raise InputError(f"group {group.group_id!r} has no views")
    h, w = group.height, group.width
    for i, v in enumerate(group.views):
        if v.rgb.shape != (h, w, 3) or v.depth.shape != (h, w):
            raise InputError(f"group {group.group_id!r} view {i}: rgb {v.rgb.shape} / depth "
                             f"{v.depth.shape} do not match view 0's {h}x{w}")
    T = group.T_world_cam
    return {
        "group_id": group.group_id,
        "dataset": group.dataset,
        "scene_id": group.scene_id,
        "split": group.split,
        "num_views": group.num_views,
        "height": h,
        "width": w,
        "fov_deg": [float(f) for f in group.fov_deg],
        "T_world_cam": [float(x) for x in T.reshape(-1)],
        "rgb": [{"bytes": codecs.encode_png(v.rgb, codecs.PNG_LEVEL), "path": None} for v in group.views],
        "depth": [codecs.encode_exr(_depth_to_encode(v, depth_dtype), depth_dtype) for v in group.views],
        "rig": json.dumps(group.rig, sort_keys=True, separators=(",", ":")),
        "seed": int(group.seed),
        "renderer": group.renderer,
        **({"normals": [codecs.encode_normals_exr(_normals_of(group, i)) for i in range(len(group.views))]}
           if any(v.normals is not None for v in group.views) else {}),
    }


def _normals_of(group: Group, i: int) -> np.ndarray:
    n = group.views[i].normals
    if n is None or n.shape != (group.height, group.width, 3):
        raise InputError(f"group {group.group_id!r} view {i}: normals must be [{group.height}, "
                         f"{group.width}, 3] when any view has them")
    return n


def _depth_to_encode(view: View, depth_dtype: str) -> np.ndarray:
    """The view's range map for a ``depth_dtype`` cell: the renderer's half copy when it has one
    (the same values as casting ``depth``), else ``depth``."""
    half = view.depth_half
    if depth_dtype in ("half", "float16") and half is not None and half.dtype == np.float16 \
            and half.shape == view.depth.shape:
        return half
    return view.depth


def rows_to_table(rows: list[dict[str, Any]]) -> pa.Table:
    """Rows from :func:`group_to_row` -> a table with exactly :data:`SCHEMA`."""
    return pa.Table.from_pylist(rows, schema=SCHEMA)


def row_problems(row: dict[str, Any]) -> list[str]:
    """What is wrong with one shard row's scalar and pose columns (cells not decoded): the size
    (``width == 2 * height``), list columns of ``num_views`` entries, ``T_world_cam`` (row-major 4x4
    per view, metres) finite, ``fov_deg`` positive and finite. ``verify`` reports every problem;
    :func:`row_to_group` refuses a row with any, so readers (``eval``, ``train``) stop where
    ``verify`` says CORRUPT."""
    gid = row.get("group_id")
    s, h, w = row.get("num_views"), row.get("height"), row.get("width")
    problems = []
    if not all(isinstance(v, int) and v > 0 for v in (s, h, w)):
        return [f"{gid}: num_views {s!r}, height {h!r}, width {w!r} are not positive counts"]
    if w != 2 * h:
        problems.append(f"{gid}: width {w} != 2 x height {h}")
    if any(not isinstance(row.get(k), list) or len(row[k]) != s for k in ("fov_deg", "rgb", "depth")):
        problems.append(f"{gid}: list columns do not hold num_views={s} entries")
        return problems
    T = np.asarray(row["T_world_cam"] if row.get("T_world_cam") is not None else [], dtype=np.float64)
    if T.size != 16 * s or not np.all(np.isfinite(T)):
        problems.append(f"{gid}: T_world_cam holds {T.size} values (expected {16 * s}) or non-finite ones")
    if not all(f is not None and 0 < f and math.isfinite(f) for f in row["fov_deg"]):
        problems.append(f"{gid}: fov_deg {row['fov_deg']} not positive/finite")
    return problems


def view_problems(gid: str, k: int, height: int, width: int, rgb: np.ndarray, depth: np.ndarray) -> list[str]:
    """What is wrong with view ``k``'s decoded cells: the PNG (h, w, 3) and the EXR (h, w) of the
    row's stated size, depth (range, metres) finite and non-negative."""
    problems = []
    if rgb.shape != (height, width, 3):
        problems.append(f"{gid} view {k}: PNG is {rgb.shape}, expected {(height, width, 3)}")
    if depth.shape != (height, width):
        problems.append(f"{gid} view {k}: EXR is {depth.shape}, expected {(height, width)}")
    elif not np.all(np.isfinite(depth)) or depth.min() < 0:
        problems.append(f"{gid} view {k}: depth has negative or non-finite values")
    return problems


def row_to_group(row: dict[str, Any], decode: bool = True, depth_as_stored: bool = False) -> Group:
    """One Parquet row (dict of Python values) -> a decoded :class:`Group`; a row with any of
    :func:`row_problems` or :func:`view_problems` is an InputError naming the first.

    ``depth_as_stored``: each view's ``depth`` keeps its stored pixel type (float16 for ``half``
    cells) instead of being widened to float32.

    The valid mask is ``depth > 0`` (docs/design.md §3: 0 means invalid).
    """
    problems = row_problems(row)
    if problems:
        raise InputError(problems[0])
    s, h, w = int(row["num_views"]), int(row["height"]), int(row["width"])
    gid = row.get("group_id", "?")
    T = np.asarray(row["T_world_cam"], dtype=np.float64)
    T = T.reshape(s, 4, 4)
    views = []
    for i in range(s):
        try:
            rgb = codecs.decode_png(cell_bytes(row["rgb"][i]))
            depth = codecs.decode_exr(row["depth"][i], as_stored=depth_as_stored)
        except InputError as e:
            raise InputError(f"group {gid!r} view {i}: {e}") from e
        problems = view_problems(gid, i, h, w, rgb, depth)
        if problems:
            raise InputError(problems[0])
        normals = None
        if row.get("normals") is not None:
            try:
                normals = codecs.decode_normals_exr(row["normals"][i])
            except (InputError, IndexError) as e:
                raise InputError(f"group {gid!r} view {i}: normals: {e}") from e
        views.append(View(rgb=rgb, depth=depth, valid=codecs.depth_valid(depth), fov_deg=float(row["fov_deg"][i]),
                          T_world_cam=T[i], normals=normals))
    try:
        rig = json.loads(row["rig"]) if row["rig"] else {}
    except json.JSONDecodeError as e:
        raise InputError(f"group {gid!r}: rig column is not JSON ({e})") from e
    return Group(group_id=row["group_id"], dataset=row["dataset"], scene_id=row["scene_id"],
                 split=row["split"], views=views, rig=rig, seed=int(row["seed"]),
                 renderer=row["renderer"])
