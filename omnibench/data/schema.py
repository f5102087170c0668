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
from omnibench.records import Group, NativeView, View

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
SCHEMAS = (SCHEMA, SCHEMA_V1)   # + the optional-column schemas below

#: The ``huggingface`` schema metadata of every shard: the features ``datasets`` applies to the
#: columns. ``Sequence`` (not ``List``) so that datasets 2.x/3.x read it too; 4.x maps it to List.
HF_FEATURES = {"rgb": {"feature": {"_type": "Image"}, "_type": "Sequence"},
               "depth": {"feature": {"dtype": "large_binary", "_type": "Value"}, "_type": "Sequence"}}
META_HUGGINGFACE = b"huggingface"


def cell_bytes(cell) -> bytes:
    """The file bytes of an ``rgb`` or ``depth`` cell (an rgb cell is ``{bytes, path}`` from format 2)."""
    return cell["bytes"] if isinstance(cell, dict) else cell


#: Optional column (``render --normals``): per view an EXR half file, channels X Y Z, unit surface
#: normals in the camera frame (OpenCV), facing the camera, 0 where invalid. Shards without it use
#: :data:`SCHEMA` unchanged.
NORMALS_FIELD = pa.field("normals", pa.list_(pa.large_binary()), nullable=True)

#: Optional columns (``render --native``): per view the camera's own image (PNG cells, the Hugging
#: Face ``Image`` storage like ``rgb``), its range along each pixel's ray (EXR like ``depth``, at the
#: camera's resolution) and its model as one JSON string of Kalibr camchain keys
#: (``omnibench.geometry.kalibr.camera_to_camchain``); ``native_normals`` with ``--normals`` too.
NATIVE_FIELDS = (
    pa.field("native_rgb", pa.list_(pa.struct([pa.field("bytes", pa.binary()), pa.field("path", pa.string())]))),
    pa.field("native_depth", pa.list_(pa.large_binary()), nullable=True),
    pa.field("native_camera", pa.list_(pa.string()), nullable=True),
)
NATIVE_NORMALS_FIELD = pa.field("native_normals", pa.list_(pa.large_binary()), nullable=True)
NATIVE_COLUMNS = tuple(f.name for f in NATIVE_FIELDS)


def schema_for(normals: bool = False, native: bool = False) -> pa.Schema:
    """The shard schema with or without the normals and native columns (in that order)."""
    schema = SCHEMA.append(NORMALS_FIELD) if normals else SCHEMA
    if native:
        for f in NATIVE_FIELDS + ((NATIVE_NORMALS_FIELD,) if normals else ()):
            schema = schema.append(f)
    return schema


#: Every schema a shard may have (format 1, and format 2 with each optional column set).
SCHEMAS = SCHEMAS + tuple(schema_for(n, k) for n in (False, True) for k in (False, True) if n or k)
#: The schema with every optional column.
FULL_SCHEMA = schema_for(True, True)


def hf_metadata(native: bool = False) -> dict[bytes, bytes]:
    """The ``huggingface`` schema metadata of a shard: :data:`HF_FEATURES`, plus ``native_rgb`` as a
    sequence of images for a shard with native views."""
    features = dict(HF_FEATURES)
    if native:
        features["native_rgb"] = HF_FEATURES["rgb"]
    return {META_HUGGINGFACE: json.dumps({"info": {"features": features}}, sort_keys=True).encode()}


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
        **(_native_cells(group, depth_dtype) if any(v.native is not None for v in group.views) else {}),
    }


def native_camera_json(camera) -> str:
    """A ``native_camera`` cell: ``camera`` (an ``omnibench.geometry.cameras`` model, pixels in the
    OpenCV convention) as compact JSON of its Kalibr camchain keys, keys sorted (``convert
    --camera-out`` writes the same text for a photo's camera)."""
    from omnibench.geometry.kalibr import camera_to_camchain

    return json.dumps(camera_to_camchain(camera), sort_keys=True, separators=(",", ":"))


def _native_cells(group: Group, depth_dtype: str) -> dict[str, list]:
    """The native columns of a group whose views all carry a :class:`~omnibench.records.NativeView`."""
    natives = []
    for i, v in enumerate(group.views):
        n = v.native
        if n is None:
            raise InputError(f"group {group.group_id!r} view {i}: no native view while others have one")
        shape = (n.camera.height, n.camera.width)
        if n.rgb.shape != shape + (3,) or n.depth.shape != shape:
            raise InputError(f"group {group.group_id!r} view {i}: native rgb {n.rgb.shape} / depth {n.depth.shape} "
                             f"do not match its camera's {shape[1]}x{shape[0]}")
        natives.append(n)
    cells = {"native_rgb": [{"bytes": codecs.encode_png(n.rgb, codecs.PNG_LEVEL), "path": None} for n in natives],
             "native_depth": [codecs.encode_exr(n.depth, depth_dtype) for n in natives],
             "native_camera": [native_camera_json(n.camera) for n in natives]}
    if any(n.normals is not None for n in natives):
        cells["native_normals"] = [codecs.encode_normals_exr(n.normals) for n in natives]
    return cells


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
    present = [k for k in NATIVE_COLUMNS if row.get(k) is not None]
    if present and (len(present) < len(NATIVE_COLUMNS) or any(len(row[k]) != s for k in NATIVE_COLUMNS)):
        problems.append(f"{gid}: native columns {present} do not all hold num_views={s} entries")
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
    elif not codecs.depth_finite_non_negative(depth):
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
        native = native_view(row, i, as_stored=depth_as_stored) if row.get("native_rgb") is not None else None
        views.append(View(rgb=rgb, depth=depth, valid=codecs.depth_valid(depth), fov_deg=float(row["fov_deg"][i]),
                          T_world_cam=T[i], normals=normals, native=native))
    try:
        rig = json.loads(row["rig"]) if row["rig"] else {}
    except json.JSONDecodeError as e:
        raise InputError(f"group {gid!r}: rig column is not JSON ({e})") from e
    return Group(group_id=row["group_id"], dataset=row["dataset"], scene_id=row["scene_id"],
                 split=row["split"], views=views, rig=rig, seed=int(row["seed"]),
                 renderer=row["renderer"])


def native_camera_of(row: dict[str, Any], i: int):
    """View ``i``'s native camera model from the row's ``native_camera`` JSON (InputError if bad)."""
    from omnibench.geometry.kalibr import camera_from_camchain

    gid = row.get("group_id", "?")
    try:
        entry = json.loads(row["native_camera"][i])
    except (TypeError, ValueError, IndexError) as e:
        raise InputError(f"group {gid!r} view {i}: native_camera is not a JSON object ({e})") from None
    return camera_from_camchain(entry, f"group {gid!r} view {i} native_camera", "camera")


def native_view(row: dict[str, Any], i: int, as_stored: bool = False) -> NativeView:
    """View ``i``'s decoded :class:`~omnibench.records.NativeView`: PNG and EXR of the size its
    ``native_camera`` states, depth (range, metres) finite and non-negative; InputError otherwise."""
    gid = row.get("group_id", "?")
    camera = native_camera_of(row, i)
    try:
        rgb = codecs.decode_png(cell_bytes(row["native_rgb"][i]))
        depth = codecs.decode_exr(row["native_depth"][i], as_stored=as_stored)
        normals = codecs.decode_normals_exr(row["native_normals"][i]) if row.get("native_normals") is not None \
            else None
    except (InputError, IndexError) as e:
        raise InputError(f"group {gid!r} view {i}: native: {e}") from e
    problems = view_problems(f"{gid} native", i, camera.height, camera.width, rgb, depth)
    if normals is not None and normals.shape != rgb.shape:
        problems.append(f"{gid} native view {i}: normals are {normals.shape}, expected {rgb.shape}")
    if problems:
        raise InputError(problems[0])
    return NativeView(rgb=rgb, depth=depth, camera=camera, normals=normals)
