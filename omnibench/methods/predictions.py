"""Bring your own predictions: score depth maps written by any tool (``--method predictions``).

Layout (the same that ``omnibench eval --save-predictions DIR`` writes for any method)::

    DIR/<scene_id>/<index>/view<k>.exr              range of view k, in view k's own camera frame
    DIR/<scene_id>/<index>/view<k>_confidence.exr   optional confidence of view k (used by --fusion weighted)
    DIR/<scene_id>/<index>/fused.exr                optional: a prediction already fused into view 0's frame

``<scene_id>/<index>`` is the dataset's ``group_id``. Each file is a single-channel float32 (or half)
OpenEXR of ERP **range** in metres (docs/design.md §3: OpenCV camera frame, W = 2H, pixel centres at +0.5), of
the dataset's H × W; 0 = not predicted. A folder holds either per-view files, which the harness
fuses under ``--fusion``/``--splat`` like any method's output, or only ``fused.exr`` files (what a
method that fuses itself saves), scored in fused mode as they are; one folder never mixes the two.

Bad input (documented treatment, never silent):

* a missing ``view<k>.exr`` (``fused.exr`` in a fused-only folder), an unreadable file, a wrong H × W,
  or a folder holding both per-view files and ``fused.exr`` → a clear
  :class:`~omnibench.errors.InputError` naming the file or folder;
* NaN, ±inf or negative values → treated as **not predicted** (they lower coverage), each file's count
  reported through :mod:`warnings` (:class:`omnibench.errors.PredictionWarning`) and in the
  output's ``info["warnings"]``, which the harness collects and ``omnibench eval`` prints.
"""

from __future__ import annotations

import hashlib
import os
import stat
import warnings
from pathlib import Path

import numpy as np

from omnibench.errors import InputError, PredictionWarning
from omnibench.methods.base import GroupInput, Method, MethodOutput
from omnibench.methods.registry import register_method


def group_dir(root: Path, group_id: str) -> Path:
    """``root/<scene_id>/<index>``; a group id not of that form (``../x/1``, ``/abs/0``) is refused, so
    nothing is read or written outside ``root``."""
    from omnibench.data.names import check_group_id

    check_group_id(group_id, f"predictions under {root}")
    return Path(root) / group_id


def view_path(root: Path, group_id: str, k: int) -> Path:
    return group_dir(root, group_id) / f"view{k}.exr"


def confidence_path(root: Path, group_id: str, k: int) -> Path:
    return group_dir(root, group_id) / f"view{k}_confidence.exr"


def fused_path(root: Path, group_id: str) -> Path:
    return group_dir(root, group_id) / "fused.exr"


def write_depth_exr(path: Path, depth: np.ndarray) -> None:
    """Write an [H, W] float32 map as a single-channel EXR (atomic: temp file + rename)."""
    from omnibench.data.codecs import encode_exr

    path = Path(path)
    from omnibench.fs.atomic import atomic_write_bytes
    from omnibench.fs.guard import output_folder

    output_folder(path.parent, "prediction folder")
    atomic_write_bytes(path, encode_exr(np.asarray(depth, dtype=np.float32), "float32"))


#: Largest prediction file read when the expected size is not known (bytes).
MAX_PREDICTION_BYTES = 1 << 30


def max_prediction_bytes(shape: tuple[int, int] | None) -> int:
    """The largest plausible EXR of an [H, W] map: 4 channels of float32 uncompressed (a
    single-channel file needs a quarter of that) plus 1 MiB of header and offset tables."""
    if shape is None:
        return MAX_PREDICTION_BYTES
    return 16 * int(shape[0]) * int(shape[1]) + (1 << 20)


def _read_prediction_bytes(path: Path, limit: int) -> bytes:
    """The bytes of ``path`` if it is a regular file of at most ``limit`` bytes. Opened non-blocking
    and checked on the open descriptor, so a FIFO neither hangs the open nor is read, and a device
    (``/dev/zero``) is refused before any byte is read."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise InputError(f"prediction file missing: {path}") from None
    except OSError as e:
        raise InputError(f"cannot read prediction file {path}: {e.strerror}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise InputError(f"prediction file {path} is not a regular file; refusing to read it")
        if st.st_size > limit:
            raise InputError(f"prediction file {path} is {st.st_size} B, more than the {limit} B an EXR of "
                             f"this size can need; refusing to read it")
        with os.fdopen(fd, "rb", closefd=False) as f:
            data = f.read(limit + 1)
    except OSError as e:
        raise InputError(f"cannot read prediction file {path}: {e.strerror}") from None
    finally:
        os.close(fd)
    if len(data) > limit:  # grew while being read
        raise InputError(f"prediction file {path} is more than {limit} B; refusing to read it")
    return data


def read_depth_exr(path: Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Read a single-channel EXR as [H, W] float32; InputError naming the file when it is not a
    regular file, is larger than an EXR of ``shape`` can be, is unreadable or of the wrong ``shape``."""
    from omnibench.data.codecs import decode_exr

    path = Path(path)
    data = _read_prediction_bytes(path, max_prediction_bytes(shape))
    try:
        arr = decode_exr(data)
    except InputError as e:
        raise InputError(f"{path}: {e}") from e
    if shape is not None and tuple(arr.shape) != tuple(shape):
        raise InputError(f"{path}: prediction is {arr.shape[0]}x{arr.shape[1]} (HxW) but the dataset's "
                         f"views are {shape[0]}x{shape[1]}")
    return arr


def sanitize(arr: np.ndarray, path: Path) -> tuple[np.ndarray, str | None]:
    """NaN/inf/negative → 0 (not predicted); returns the cleaned map and a message when any was found."""
    bad = ~np.isfinite(arr) | (arr < 0)
    if not bad.any():
        return arr, None
    n_nan = int((~np.isfinite(arr)).sum())
    msg = (f"{path}: {n_nan} NaN/inf and {int(bad.sum()) - n_nan} negative values treated as not predicted")
    return np.where(bad, 0.0, arr).astype(np.float32), msg


def save_method_output(root: str | os.PathLike, group_id: str, out: MethodOutput) -> None:
    """Write a method's output for one group in the layout above (per-view range + confidence, or
    ``fused.exr`` when the method predicts only fused depth)."""
    root = Path(root)
    if out.depth is not None:
        for k in range(out.depth.shape[0]):
            write_depth_exr(view_path(root, group_id, k), out.depth[k])
            if out.confidence is not None:
                write_depth_exr(confidence_path(root, group_id, k), out.confidence[k])
    else:
        write_depth_exr(fused_path(root, group_id), out.fused_depth)


def saved_output_complete(root: str | os.PathLike, group_id: str, num_views: int) -> bool:
    """True when :func:`save_method_output` finished group ``group_id`` under ``root``: its
    ``fused.exr``, or ``view<k>.exr`` for every one of ``num_views`` views with
    ``view<k>_confidence.exr`` for all or none of them. Each file is written atomically, so a save
    cut short (a full disk, a kill) leaves some of a group's files missing, never one half-written."""
    root = Path(root)
    if fused_path(root, group_id).is_file():
        return True
    views = [view_path(root, group_id, k).is_file() for k in range(num_views)]
    confs = [confidence_path(root, group_id, k).is_file() for k in range(num_views)]
    return all(views) and (all(confs) or not any(confs))


class PredictionsMethod(Method):
    """Reads ``DIR/<group_id>/view<k>.exr`` (see the module docstring)."""

    name = "predictions"

    def __init__(self, pred_dir: str | os.PathLike):
        self.root = Path(pred_dir)
        if not self.root.is_dir():
            raise InputError(f"--pred-dir {self.root}: not a directory")
        per_view = next(self.root.rglob("view0.exr"), None)
        fused = next(self.root.rglob("fused.exr"), None)
        if per_view is not None and fused is not None:
            raise InputError(f"--pred-dir {self.root}: holds both per-view predictions ({per_view}) and fused "
                             f"ones ({fused}); a folder holds view<k>.exr files, which --fusion fuses, or only "
                             f"fused.exr files")
        self._fused_files = fused is not None

    @property
    def fuses_itself(self) -> bool:
        """True for a folder of ``fused.exr`` files: predictions fused by the method that made them."""
        return self._fused_files

    def predict(self, group: GroupInput) -> MethodOutput:
        shape = (group.height, group.width)
        msgs: list[str] = []

        def load(path):
            arr, msg = sanitize(read_depth_exr(path, shape), path)
            if msg:
                msgs.append(msg)
                warnings.warn(msg, PredictionWarning, stacklevel=3)
            return arr

        folder = group_dir(self.root, group.group_id)
        if not folder.is_dir():
            raise InputError(f"no predictions for group {group.group_id}: {folder} does not exist")
        if self._fused_files:
            fp = fused_path(self.root, group.group_id)
            if not fp.exists():
                raise InputError(f"no predictions for group {group.group_id}: {fp} does not exist (the folder "
                                 f"holds fused.exr predictions)")
            return MethodOutput(fused_depth=load(fp), info={"warnings": msgs})
        depth = np.stack([load(view_path(self.root, group.group_id, k)) for k in range(group.num_views)])
        cps = [confidence_path(self.root, group.group_id, k) for k in range(group.num_views)]
        conf = np.stack([load(p) for p in cps]) if all(p.exists() for p in cps) else None
        return MethodOutput(depth=depth, confidence=conf, info={"warnings": msgs})

    def describe(self) -> dict:
        h = hashlib.sha256(str(self.root.resolve()).encode()).hexdigest()[:12]
        return {"variant": "", "checkpoint_sha256": "", "notes": f"pred_dir={self.root} ({h})"}

    def input_files(self) -> dict[str, Path]:
        """Every prediction file (``<scene_id>/<index>/<name>.exr`` → path): eval's resume key."""
        return {p.relative_to(self.root).as_posix(): p for p in sorted(self.root.rglob("*.exr")) if p.is_file()}


@register_method("predictions", label="Predictions", options={},
                 help="score your own depth maps: --pred-dir DIR/<scene_id>/<index>/view<k>.exr")
def build_predictions(pred_dir=None, **_options) -> Method:
    """Bring-your-own predictions from ``pred_dir``."""
    if not pred_dir:
        raise InputError("--method predictions needs --pred-dir DIR (layout DIR/<scene_id>/<index>/view<k>.exr)")
    return PredictionsMethod(pred_dir)
