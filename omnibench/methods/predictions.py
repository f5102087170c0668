"""Bring your own predictions: score depth maps written by any tool (``--method predictions``).

Layout (the same that ``omnibench eval --save-predictions DIR`` writes for any method)::

    DIR/<scene_id>/<index>/view<k>.exr              range of view k, in view k's own camera frame
    DIR/<scene_id>/<index>/view<k>_confidence.exr   optional confidence of view k (used by --fusion weighted)
    DIR/<scene_id>/<index>/fused.exr                optional: a prediction already fused into view 0's frame

``<scene_id>/<index>`` is the dataset's ``group_id``. Each file is a single-channel float32 (or half)
OpenEXR of ERP **range** in metres (docs/design.md §3: OpenCV camera frame, W = 2H, pixel centres at +0.5), of
the dataset's H × W; 0 = not predicted. When ``fused.exr`` exists it is scored in fused mode as is
(the per-view files are then optional); otherwise the per-view files are fused like any method's.

Bad input (documented treatment, never silent):

* a missing ``view<k>.exr`` (and no ``fused.exr``), an unreadable file or a wrong H × W → a clear
  :class:`~omnibench.errors.InputError` naming the file;
* NaN, ±inf or negative values → treated as **not predicted** (they lower coverage), each file's count
  reported through :mod:`warnings` (:class:`omnibench.errors.PredictionWarning`) and in the
  output's ``info["warnings"]``, which the harness collects and ``omnibench eval`` prints.
"""

from __future__ import annotations

import hashlib
import os
import warnings
from pathlib import Path

import numpy as np

from omnibench.errors import InputError, PredictionWarning
from omnibench.methods.base import GroupInput, Method, MethodOutput
from omnibench.methods.registry import register_method


def view_path(root: Path, group_id: str, k: int) -> Path:
    return Path(root) / group_id / f"view{k}.exr"


def confidence_path(root: Path, group_id: str, k: int) -> Path:
    return Path(root) / group_id / f"view{k}_confidence.exr"


def fused_path(root: Path, group_id: str) -> Path:
    return Path(root) / group_id / "fused.exr"


def write_depth_exr(path: Path, depth: np.ndarray) -> None:
    """Write an [H, W] float32 map as a single-channel EXR (atomic: temp file + rename)."""
    from omnibench.data.codecs import encode_exr

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(encode_exr(np.asarray(depth, dtype=np.float32), "float32"))
    os.replace(tmp, path)


def read_depth_exr(path: Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Read a single-channel EXR as [H, W] float32; InputError naming the file when unreadable or of
    the wrong ``shape``."""
    from omnibench.data.codecs import decode_exr

    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"prediction file missing: {path}") from None
    except OSError as e:
        raise InputError(f"cannot read prediction file {path}: {e}") from e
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


class PredictionsMethod(Method):
    """Reads ``DIR/<group_id>/view<k>.exr`` (see the module docstring)."""

    name = "predictions"

    def __init__(self, pred_dir: str | os.PathLike):
        self.root = Path(pred_dir)
        if not self.root.is_dir():
            raise InputError(f"--pred-dir {self.root}: not a directory")
        # fused-only when the folder holds fused.exr files and no per-view files at all
        self.fused_only = not any(self.root.rglob("view0.exr")) and any(self.root.rglob("fused.exr"))

    def predict(self, group: GroupInput) -> MethodOutput:
        shape = (group.height, group.width)
        msgs: list[str] = []

        def load(path):
            arr, msg = sanitize(read_depth_exr(path, shape), path)
            if msg:
                msgs.append(msg)
                warnings.warn(msg, PredictionWarning, stacklevel=3)
            return arr

        fp = fused_path(self.root, group.group_id)
        fused = load(fp) if fp.exists() else None
        depth = conf = None
        if fused is None or view_path(self.root, group.group_id, 0).exists():
            if fused is None and not (self.root / group.group_id).is_dir():
                raise InputError(f"no predictions for group {group.group_id}: {self.root / group.group_id} "
                                 f"does not exist")
            depth = np.stack([load(view_path(self.root, group.group_id, k)) for k in range(group.num_views)])
            cps = [confidence_path(self.root, group.group_id, k) for k in range(group.num_views)]
            if all(p.exists() for p in cps):
                conf = np.stack([load(p) for p in cps])
        return MethodOutput(depth=depth, confidence=conf, fused_depth=fused, info={"warnings": msgs})

    def describe(self) -> dict:
        h = hashlib.sha256(str(self.root.resolve()).encode()).hexdigest()[:12]
        return {"variant": "", "checkpoint_sha256": "", "notes": f"pred_dir={self.root} ({h})"}


@register_method("predictions", label="Predictions", help="score your own depth maps: --pred-dir DIR/<scene_id>/<index>/view<k>.exr")
def build_predictions(pred_dir=None, **_options) -> Method:
    """Bring-your-own predictions from ``pred_dir``."""
    if not pred_dir:
        raise InputError("--method predictions needs --pred-dir DIR (layout DIR/<scene_id>/<index>/view<k>.exr)")
    return PredictionsMethod(pred_dir)
