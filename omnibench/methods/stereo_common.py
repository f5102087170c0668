"""Shared pieces of the baseline adapters: stereo pair handling (``sgbm``, ``lightstereo``), the
weights manifest and user checkouts (all third-party adapters).

Stereo adapters are three stages (the robustmvd pattern of :mod:`omnibench.methods.base`):

1. **input adapter** :meth:`StereoMethod.prepare` — for every adjacent pair (i, i+1 mod S) of the
   ring, rectify the two views (:mod:`omnibench.geometry.rectify`, spherical by default) and resample
   their FOV-masked ERP images and FOV masks onto the rectified grid, or with ``input=native`` the
   cameras' own images (``render --native``) through their own models;
2. **forward** — a *matcher*: ``matcher(StereoPairInput) -> disparity [h, w]`` in rectified pixels
   (left image, the right one is shifted left), NaN or <= 0 where it has no match. This is the only
   part a network replaces, and the only part oracle tests swap;
3. **output adapter** :meth:`StereoMethod.finish` — disparity -> range on the rectified grid
   (triangulation), kept where the left pixel and its right match lie inside both cameras' FOV, then
   back to each view's own ERP frame: the pair's *left* view by exact inverse lookup, its *right*
   view by splatting the triangulated points (:func:`omnibench.geometry.splat.splat_to_erp`).

Merging the two pairs that touch a view (view i is the left of pair (i, i+1) and the right of pair
(i-1, i)): per ERP pixel, the pair whose baseline is most perpendicular to the pixel's ray wins
(largest cos(alpha), alpha = angle from the plane normal to the baseline). Depth from disparity has an
error growing like 1 / cos(alpha), so this keeps the better-conditioned estimate instead of averaging
a good value with a poor one; pixels with |alpha| > ``alpha_max_deg`` are dropped in every pair.
The output ``confidence`` is that cos(alpha) (a geometric quality, not a learned one).

Frames and units: rig poses ``T_ref_cam`` (metres, OpenCV frames, view 0 = reference); output depth
is range in metres in each view's own frame on its ERP grid, 0 = not predicted (docs/design.md §3).
"""

from __future__ import annotations

import hashlib
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from omnibench.errors import DependencyError, InputError
from omnibench.resources import asset_path
from omnibench.geometry.rectify import (RectifiedPair, erp_alpha, range_to_left_erp, range_to_right_erp,
                                        rectify_camera_images, rectify_images, rectify_pair, right_match_valid)
from omnibench.methods.base import GroupInput, Method, MethodOutput, native_inputs
from omnibench.fs.fingerprint import sha256_file
from omnibench.methods.options import INPUT_OPTION, INPUT_SOURCES, OptionType

#: The ``--option`` settings every rectified-pair stereo method accepts (part of its registry entry's ``options``).
STEREO_OPTIONS = {
    "rectification": OptionType("choice", "pair rectification", choices=("spherical", "pinhole")),
    "oversample": OptionType("float", "rectified-image oversampling", min=0.1, max=8.0),
    "min_range": OptionType("float", "nearest range in metres", min=0.0),
    "input": INPUT_OPTION,
}

# =============================================================================== stereo pairs


@dataclass
class StereoPairInput:
    """One rectified pair, ready for a matcher.

    left / right: [h, w, 3] uint8 rectified colour images (0 outside the cameras' FOV).
    left_valid / right_valid: [h, w] bool, the rectified pixel lies inside that camera's FOV.
    max_disparity: largest disparity (pixels) of a point at ``min_range`` metres (the search range).
    """

    pair: RectifiedPair
    left: np.ndarray
    right: np.ndarray
    left_valid: np.ndarray
    right_valid: np.ndarray
    max_disparity: float


@dataclass
class StereoConfig:
    """Rectification and range choices shared by the stereo adapters.

    projection: ``spherical`` (Cassini, near-full coverage) or ``pinhole`` (limited coverage).
    oversample: rectified pixels per ERP pixel along each axis (finer angular disparity).
    min_range: nearest range (metres) the disparity search must reach (0.3 m indoors).
    alpha_max_deg: pixels whose ray is closer than 90 - alpha_max_deg to the baseline are dropped.
    pinhole_fov_deg: field of view of the pinhole rectification.
    input: ``resampled`` (rectified images from the ERP views) or ``native`` (from each camera's own
        image through its own model: ``GroupInput.native``).
    """

    projection: str = "spherical"
    oversample: float = 1.0
    min_range: float = 0.3
    alpha_max_deg: float = 80.0
    pinhole_fov_deg: float = 110.0
    input: str = "resampled"

    def __post_init__(self):
        from omnibench.geometry.rectify import PROJECTIONS

        if self.projection not in PROJECTIONS:
            raise InputError(f"unknown rectification {self.projection!r}; choose one of {', '.join(PROJECTIONS)}")
        if not self.oversample > 0 or not self.min_range > 0:
            raise InputError(f"oversample and min_range must be positive, got {self.oversample}, {self.min_range}")
        if not 0 < self.alpha_max_deg < 90:
            raise InputError(f"alpha_max_deg must be in (0, 90), got {self.alpha_max_deg}")
        if not 0 < self.pinhole_fov_deg < 170:
            raise InputError(f"pinhole_fov_deg must be in (0, 170), got {self.pinhole_fov_deg}")
        if self.input not in INPUT_SOURCES:
            raise InputError(f"stereo input must be one of {', '.join(INPUT_SOURCES)}, got {self.input!r}")


def ring_pairs(num_views: int) -> list[tuple[int, int]]:
    """Adjacent pairs of the ring of S views: (i, i+1 mod S); one pair for S = 2."""
    if num_views < 2:
        raise InputError(f"stereo needs at least 2 views per group, got {num_views}")
    if num_views == 2:
        return [(0, 1)]
    return [(i, (i + 1) % num_views) for i in range(num_views)]


class StereoMethod(Method):
    """A stereo baseline on the ring's adjacent pairs: ``prepare`` -> ``matcher`` -> ``finish``."""

    def __init__(self, matcher: Callable[[StereoPairInput], np.ndarray], config: StereoConfig | None = None,
                 name: str = "stereo", description: dict[str, Any] | None = None):
        self.matcher = matcher
        self.config = config or StereoConfig()
        self.name = name
        self._description = description or {"variant": "", "checkpoint_sha256": "", "notes": ""}

    def describe(self) -> dict[str, Any]:
        d = dict(self._description)
        c = self.config
        geo = (f"{c.projection} rectification of adjacent ring pairs, oversample {c.oversample:g}, "
               f"min range {c.min_range:g} m, |alpha| <= {c.alpha_max_deg:g} deg, best-conditioned pair per pixel")
        if c.input == "native":
            geo += "; pairs rectified from the cameras' native images, not the ERP views"
        d["notes"] = "; ".join(x for x in (d.get("notes", ""), geo) if x)
        return d

    # ------------------------------------------------------------------ input adapter
    def rectify(self, group: GroupInput) -> list[RectifiedPair]:
        """Rectified geometry of every ring pair that can do stereo (depends on the poses and FOVs
        only). A pair without a baseline or without a shared field of view predicts nothing; why is
        kept in ``self.skipped`` (and reported in the output's ``info["warnings"]``)."""
        c = self.config
        step = np.pi / group.height / max(c.oversample, 1e-6)
        pairs, self.skipped = [], []
        for i, j in ring_pairs(group.num_views):
            try:
                pairs.append(rectify_pair(group.T_ref_cam[i], group.T_ref_cam[j], step, group.fov_deg[i],
                                          group.fov_deg[j], projection=c.projection, alpha_max_deg=c.alpha_max_deg,
                                          pinhole_fov_deg=c.pinhole_fov_deg, left=i, right=j))
            except InputError as e:  # no baseline / no shared view: this pair cannot do stereo
                self.skipped.append(f"{self.name}: group {group.group_id}: pair ({i}, {j}) skipped: {e}")
        return pairs

    def prepare(self, group: GroupInput) -> list[StereoPairInput]:
        """Rectified image pairs of a group (see the module docstring): resampled from the FOV-masked
        ERP views, or (``input=native``) from the cameras' own images in their own models."""
        native = native_inputs(group, self.name) if self.config.input == "native" else None
        out = []
        for pair in self.rectify(group):
            i, j = pair.left, pair.right
            if native is None:
                L, R, Lv, Rv = rectify_images(pair, group.rgb[i], group.rgb[j], group.fov_mask[i], group.fov_mask[j])
            else:
                a, b = native[i], native[j]
                L, R, Lv, Rv = rectify_camera_images(pair, a.rgb, a.camera, b.rgb, b.camera, a.valid, b.valid)
            L = np.where(Lv[..., None], L, 0).astype(np.uint8)
            R = np.where(Rv[..., None], R, 0).astype(np.uint8)
            out.append(StereoPairInput(pair, L, R, Lv, Rv, pair.max_disparity_px(self.config.min_range)))
        return out

    # ------------------------------------------------------------------ output adapter
    def pair_range(self, inp: StereoPairInput, disparity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Disparity -> (range from the left camera [h, w], valid [h, w]) on the rectified grid."""
        disp = np.asarray(disparity, dtype=np.float64)
        if disp.shape != (inp.pair.height, inp.pair.width):
            raise InputError(f"{self.name}: the matcher returned disparity of shape {disp.shape} for a "
                             f"{inp.pair.height}x{inp.pair.width} rectified pair")
        disp = np.where(np.isfinite(disp), disp, 0.0)
        rng, ok = inp.pair.disparity_to_range(disp)
        ok &= inp.left_valid & right_match_valid(inp.pair, disp, inp.right_valid)
        return np.where(ok, rng, 0.0).astype(np.float32), ok

    def finish(self, group: GroupInput, inputs: Sequence[StereoPairInput],
               disparities: Sequence[np.ndarray]) -> MethodOutput:
        """Per-view ERP range from every pair's disparity (best-conditioned pair per pixel)."""
        S, H, W = group.num_views, group.height, group.width
        cos_max = float(np.cos(np.radians(self.config.alpha_max_deg)))
        best = np.zeros((S, H, W), dtype=np.float32)
        quality = np.full((S, H, W), -1.0, dtype=np.float32)
        for inp, disp in zip(inputs, disparities):
            rng, ok = self.pair_range(inp, disp)
            pair = inp.pair
            for side, view, to_erp in (("left", pair.left, lambda: range_to_left_erp(pair, rng, ok, H)),
                                       ("right", pair.right,
                                        lambda: range_to_right_erp(pair, rng, ok, H, self.config.oversample))):
                d = to_erp()
                q = np.cos(erp_alpha(pair, side, H)).astype(np.float32)
                take = (d > 0) & (q >= cos_max) & (q > quality[view])
                best[view] = np.where(take, d, best[view])
                quality[view] = np.where(take, q, quality[view])
        conf = np.where(best > 0, quality, 0.0).astype(np.float32)
        return MethodOutput(depth=best, confidence=conf,
                            info={"warnings": list(getattr(self, "skipped", [])),
                                  "pairs": [(p.pair.left, p.pair.right) for p in inputs],
                                  "rectified_size": [(p.pair.height, p.pair.width) for p in inputs]})

    def predict(self, group: GroupInput) -> MethodOutput:
        inputs = self.prepare(group)
        disparities = [self.matcher(inp) for inp in inputs]
        return self.finish(group, inputs, disparities)


# =============================================================================== weights manifest

#: The manifest shipped with the package (the source tree's ``baselines/weights.sha256`` is its
#: user-facing copy); ``OMNIBENCH_WEIGHTS_MANIFEST`` overrides it.
DEFAULT_MANIFEST = asset_path("baselines", "weights.sha256")


def read_manifest(path: str | os.PathLike | None = None) -> dict[str, str]:
    """Parse ``baselines/weights.sha256``: ``sha256sum`` lines ``<64 hex>  <file name>``; ``#``
    comments and blank lines are ignored. Returns {file name: hash}; {} when the file is absent."""
    p = Path(path or os.environ.get("OMNIBENCH_WEIGHTS_MANIFEST") or DEFAULT_MANIFEST)
    if not p.is_file():
        return {}
    out: dict[str, str] = {}
    for n, line in enumerate(p.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split(None, 1)
        if len(parts) != 2 or len(parts[0]) != 64 or any(c not in "0123456789abcdef" for c in parts[0].lower()):
            raise InputError(f"{p}:{n}: expected '<sha256>  <file name>', got {line!r}")
        out[parts[1].lstrip("*").strip()] = parts[0].lower()
    return out


@dataclass
class CheckedWeights:
    """A weights file that passed the manifest check: its path, sha256 and how it was checked."""

    path: Path
    sha256: str
    status: str  # "verified" (listed, hash matches) or "unlisted" (not in the manifest)
    files: list[Path] = field(default_factory=list)

    def note(self) -> str:
        if self.status == "verified":
            return f"weights {self.path.name} sha256 verified against baselines/weights.sha256"
        return f"weights {self.path.name} not listed in baselines/weights.sha256 (sha256 recorded)"


def check_weights(path: str | os.PathLike | None, method: str, option: str = "--weights",
                  manifest: str | os.PathLike | None = None, suffixes: Sequence[str] = ()) -> CheckedWeights:
    """Resolve and verify a weights file (or a folder holding exactly one file with a ``suffixes``
    ending). A missing path is a :class:`DependencyError` naming ``baselines/README.md``; a file listed in
    the manifest with another hash is an :class:`InputError` (wrong or corrupt download)."""
    if not path:
        raise DependencyError(f"{method} needs {option} PATH (a local checkpoint; nothing is downloaded). "
                              f"See baselines/README.md for where to get it and where to put it.")
    p = Path(path).expanduser()
    if not p.exists():
        raise DependencyError(f"{method}: {option} {p} does not exist. See baselines/README.md.")
    files = [p]
    if p.is_dir():
        files = sorted(q for q in p.iterdir() if q.is_file() and (not suffixes or q.name.endswith(tuple(suffixes))))
        if not files:
            raise DependencyError(f"{method}: {option} {p} is a folder without a weights file "
                                  f"({', '.join(suffixes) or 'any'}). See baselines/README.md.")
    digest = hashlib.sha256()
    listed = read_manifest(manifest)
    status = "verified"
    for f in files:
        h = sha256_file(f)
        digest.update(h.encode())
        if f.name in listed:
            if listed[f.name] != h:
                raise InputError(f"{method}: {f} has sha256 {h}, but baselines/weights.sha256 lists "
                                 f"{listed[f.name]} for {f.name}: a different or corrupt file")
        else:
            status = "unlisted"
    sha = sha256_file(files[0]) if len(files) == 1 else digest.hexdigest()
    return CheckedWeights(p, sha, status, files)


def load_torch_weights(path: str | os.PathLike, method: str):
    """A third-party ``torch.save`` file's contents, read with ``weights_only=True``: tensors and plain
    containers only, so a file cannot run code. A file that pickles anything else is refused, with
    how to save its weights as plain data in a Python the user trusts; omnibench never unpickles it."""
    import pickle

    import torch

    try:
        return torch.load(str(path), map_location="cpu", weights_only=True)
    except OSError as e:
        raise InputError(f"{method}: cannot read weights {path}: {e.strerror or e}") from None
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, TypeError, AttributeError, KeyError,
            ImportError, UnicodeDecodeError) as e:
        first = (str(e).strip().splitlines() or [""])[0][:240]
        raise InputError(f"{method}: {path} holds more than tensors and plain containers ({type(e).__name__}: "
                         f"{first}); it is not loaded, as its pickle could run code. If you trust the file, save its "
                         f"weights as plain tensors in your own Python and pass that file: "
                         f"torch.save(torch.load('{path}', weights_only=False)['STATE_KEY'], 'weights.pth') "
                         f"(STATE_KEY: the checkpoint's state-dict key, e.g. state_dict or model_state)") from None


# =============================================================================== user checkouts


def checkout_path(repo: str | os.PathLike | None, method: str, env: str, marker: str, url: str) -> Path:
    """A user's clone of a third-party repository: ``repo`` option, else the ``env`` variable.
    ``marker`` is a file that must exist inside it (so a wrong folder fails clearly)."""
    r = repo or os.environ.get(env)
    if not r:
        raise DependencyError(f"{method} needs a local checkout of {url}: pass --repo PATH (or set {env}). "
                              f"See baselines/README.md.")
    p = Path(r).expanduser().resolve()
    if not (p / marker).is_file():
        raise DependencyError(f"{method}: {p} is not a checkout of {url} ({marker} is missing). "
                              f"See baselines/README.md.")
    return p


def prepend_sys_path(path: Path) -> None:
    """Make a checkout importable (idempotent)."""
    s = str(path)
    if s not in sys.path:
        sys.path.insert(0, s)


def torch_device(device: str | None, method: str, need_cuda: bool = False) -> str:
    """Resolve the ``--device`` option: None/"auto" -> cuda when available, else cpu. With
    ``need_cuda`` a machine without CUDA is a :class:`DependencyError` that says so."""
    import torch

    has_cuda = torch.cuda.is_available()
    dev = (device or "auto").lower()
    if dev == "auto":
        dev = "cuda" if has_cuda else "cpu"
    try:
        parsed = torch.device(dev)
    except (RuntimeError, ValueError):
        raise InputError(f"{method}: --device {device!r} is not a torch device (auto, cpu, cuda, cuda:N)") from None
    if parsed.type not in ("cpu", "cuda", "mps"):
        raise InputError(f"{method}: --device {device!r}: choose auto, cpu, cuda or cuda:N")
    if parsed.type == "mps" and not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
        raise DependencyError(f"{method}: --device mps but torch sees no MPS device on this machine; use --device cpu")
    if dev.startswith("cuda") and not has_cuda:
        raise DependencyError(f"{method}: --device {dev} but torch sees no CUDA GPU on this machine"
                              + (f" ({method} runs on CUDA only)" if need_cuda else "; use --device cpu"))
    if has_cuda and parsed.index is not None and parsed.index >= torch.cuda.device_count():
        raise DependencyError(f"{method}: --device {dev} but torch sees {torch.cuda.device_count()} CUDA GPU(s)")
    if need_cuda and not dev.startswith("cuda"):
        raise DependencyError(f"{method} runs on a CUDA GPU only (its code calls .cuda()); "
                              f"this machine has {'a GPU: pass --device cuda' if has_cuda else 'no CUDA GPU'}")
    return dev
