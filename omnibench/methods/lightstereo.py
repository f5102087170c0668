"""``lightstereo``: LightStereo-M (Guo et al., ICRA 2025) from a user's OpenStereo checkout.

The paper fine-tuned LightStereo-M on its own training data and "split ERP into stereo pairs and
convert disparity to depth". Here the pairs are the ring's adjacent pairs, rectified spherically
(Cassini; ``--option rectification=pinhole`` for the limited-coverage pinhole variant), from the
ERP views or (``--option input=native``) from the cameras' own images, by
:mod:`omnibench.methods.stereo_common`, which also turns disparity into range and merges the pairs
into each view's ERP. This module is the matcher:

* **input** — rectified uint8 RGB -> float [0, 1] -> ImageNet normalisation (mean 0.485 0.456 0.406,
  std 0.229 0.224 0.225; OpenStereo's ``NormalizeImage``) -> padded to multiples of 32 (the network
  needs it) on the **top and right** with edge values, OpenStereo's ``RightTopPad`` convention;
* **forward** — ``model({'left': L, 'right': R})['disp_pred']`` [B, 1, H, W], pixels;
* **output** — cropped back to the rectified size (rows from the top pad on, columns up to the
  width), so the disparity is in the rectified pair's pixels.

Building the model: only ``stereo/modeling/models/lightstereo`` and the handful of modules it imports
are loaded. ``stereo/modeling/__init__.py`` imports every trainer and raises when FoundationStereo's
imports fail (OpenStereo v2 with its pinned ``timm==0.4.12``), so the two package ``__init__`` files
are bypassed by registering the packages by path. The MobileNetV2 backbone asks timm for ImageNet
weights (``pretrained=True``), a download: construction runs with ``pretrained=False`` and the
checkpoint then provides every weight (loaded strictly, so nothing is left random).
"""

from __future__ import annotations

import contextlib
import importlib
import re
import sys
import types
from pathlib import Path
from typing import Any, Callable

import numpy as np

from omnibench.errors import DependencyError, InputError
from omnibench.methods.base import TimingModel
from omnibench.methods.normalization import IMAGENET, IMAGENET_MEAN, IMAGENET_STD
from omnibench.methods.options import OptionType
from omnibench.methods.registry import register_method
from omnibench.methods.stereo_common import (STEREO_OPTIONS, StereoConfig, StereoMethod,
                                             StereoPairInput, check_weights, checkout_path, load_torch_weights,
                                             prepend_sys_path, torch_device)

PAD_MULTIPLE = 32
OPENSTEREO_URL = "https://github.com/XiandaGuo/OpenStereo (branch v2)"
LIGHTSTEREO_FILE = "stereo/modeling/models/lightstereo/lightstereo.py"
DEFAULT_CONFIG = "cfgs/lightstereo/lightstereo_m_sceneflow.yaml"
#: File names of the public LightStereo checkpoints (OpenStereo model zoo, see baselines/README.md).
PUBLIC_CHECKPOINTS = re.compile(r"^LightStereo-[SMLX]+-(SceneFlow|KITTI)", re.IGNORECASE)


def pad_right_top(x, multiple: int = PAD_MULTIPLE):
    """Pad a [B, C, H, W] tensor on the top and right with edge values to multiples of ``multiple``.
    Returns (padded, pad_top, pad_right)."""
    import torch.nn.functional as F

    h, w = x.shape[-2:]
    pt = (-h) % multiple
    pr = (-w) % multiple
    if pt or pr:
        x = F.pad(x, (0, pr, pt, 0), mode="replicate")
    return x, pt, pr


def torchvision_version(torch_version: str) -> str | None:
    """The torchvision release built against ``torch_version`` (a local tag such as ``+cpu`` is
    ignored), by PyTorch's release pairing: torch 2.N.P ships with torchvision 0.(N + 15).P
    (2.13.0 with 0.28.0, 2.4.1 with 0.19.1), except the 2.0 line, whose torchvision patch releases
    are one ahead (2.0.0 with 0.15.1, 2.0.1 with 0.15.2). None for a torch outside 2.x or a version
    that is not ``MAJOR.MINOR.PATCH``."""
    m = re.match(r"^(\d+)\.(\d+)\.(\d+)", torch_version)
    if m is None or m.group(1) != "2":
        return None
    minor, patch = int(m.group(2)), int(m.group(3))
    return f"0.{minor + 15}.{patch + 1 if minor == 0 else patch}"


def torchvision_command(torch_version: str, cuda_version: str | None) -> str:
    """The pip command installing the torchvision built for this torch: from PyTorch's CPU wheel
    index for a CPU torch (``cuda_version`` None), from its ``cuXYZ`` index for a CUDA one;
    ``--no-deps`` keeps the installed torch."""
    flavour = f"cu{cuda_version.replace('.', '')}" if cuda_version else "cpu"
    tv = torchvision_version(torch_version)
    spec = f"torchvision=={tv}" if tv else "torchvision"
    return f"pip install --no-deps {spec} --index-url https://download.pytorch.org/whl/{flavour}"


def torchvision_fix() -> str:
    """:func:`torchvision_command` for the importable torch, naming that torch."""
    import torch

    note = "" if torchvision_version(torch.__version__) else "; pick the torchvision release paired with it"
    return f"{torchvision_command(torch.__version__, torch.version.cuda)} (for torch {torch.__version__}{note})"


class LightStereoMatcher:
    """Stereo matcher around a LightStereo-like network (see the module docstring).

    ``network(data: dict) -> dict`` takes ``{'left', 'right'}`` tensors [1, 3, Hp, Wp] (normalised,
    padded) and returns ``{'disp_pred': [1, 1, Hp, Wp]}``; the real model or an oracle.
    """

    def __init__(self, network: Callable[[dict], dict], device: str = "cpu"):
        self.network = network
        self.device = device

    def to_tensor(self, img: np.ndarray):
        import torch

        x = IMAGENET.apply(img)
        return torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))[None].to(self.device)

    def __call__(self, inp: StereoPairInput) -> np.ndarray:
        import torch

        h, w = inp.left.shape[:2]
        left, pt, _ = pad_right_top(self.to_tensor(inp.left))
        right, _, _ = pad_right_top(self.to_tensor(inp.right))
        with torch.no_grad():
            out = self.network({"left": left, "right": right})
        disp = out["disp_pred"]
        if tuple(disp.shape[-2:]) != tuple(left.shape[-2:]):
            raise InputError(f"lightstereo: disp_pred has shape {tuple(disp.shape)} for input {tuple(left.shape)}")
        disp = disp.reshape(disp.shape[-2:])[pt:pt + h, :w]
        return disp.detach().float().cpu().numpy()


# =============================================================================== model construction


class _Cfg(dict):
    """The attribute-style config the LightStereo constructor reads (``cfgs.MAX_DISP``, ``cfgs.get``)."""

    def __getattr__(self, k):
        try:
            return self[k]
        except KeyError:
            raise AttributeError(k) from None


def _register_package(name: str, path: Path) -> None:
    """Put a package in sys.modules by path, without running its ``__init__``."""
    mod = sys.modules.get(name)
    if mod is not None:
        paths = [str(Path(p).resolve()) for p in getattr(mod, "__path__", [])]
        if str(path.resolve()) not in paths:
            raise DependencyError(f"lightstereo: a different '{name}' package is already imported "
                                  f"({paths}); run with only one OpenStereo checkout")
        return
    mod = types.ModuleType(name)
    mod.__path__ = [str(path)]
    mod.__file__ = None
    sys.modules[name] = mod
    parent, _, child = name.rpartition(".")
    if parent:
        setattr(sys.modules[parent], child, mod)


def _restore_act1(model):
    """Give a timm ``features_only`` EfficientNet/MobileNet the separate ``act1`` that LightStereo's
    backbone reads (``self.act1 = model.act1``; forward ``act1(bn1(conv_stem(x)))``).

    timm < 0.6 builds the stem as ``bn1`` (BatchNorm2d) then ``act1`` (ReLU6 for MobileNetV2); timm >= 0.6
    folds the activation into ``bn1`` (``BatchNormAct2d``) and drops ``act1``. With the activation
    already inside ``bn1``, an identity ``act1`` gives the same function and the same state-dict keys
    (``bn1.weight`` / ``bn1.bias`` / ``bn1.running_*``), so checkpoints of either timm load unchanged."""
    import torch.nn as nn

    if hasattr(model, "bn1") and not hasattr(model, "act1"):
        if not isinstance(getattr(model.bn1, "act", None), nn.Module):
            raise DependencyError(f"lightstereo: this timm's {type(model).__name__} has neither 'act1' nor an "
                                  f"activation inside 'bn1'; install a timm whose stem is bn1 + act1 "
                                  f"(< 0.6) or BatchNormAct2d (>= 0.6)")
        model.act1 = nn.Identity()
    return model


@contextlib.contextmanager
def _timm_for_lightstereo():
    """timm.create_model with pretrained=False (the checkpoint supplies the backbone weights, nothing
    is downloaded) and, on timm >= 0.6, the ``act1`` LightStereo expects (:func:`_restore_act1`)."""
    import timm

    original = timm.create_model

    def create_model(*args, **kwargs):
        kwargs["pretrained"] = False
        return _restore_act1(original(*args, **kwargs))

    timm.create_model = create_model
    try:
        yield
    finally:
        timm.create_model = original


def import_lightstereo(repo: Path):
    """The ``LightStereo`` class from an OpenStereo checkout, bypassing the failing package inits."""
    try:
        import timm  # noqa: F401
    except ImportError as e:
        # timm imports torchvision first thing: name the package that is really missing
        missing = (getattr(e, "name", None) or "").split(".")[0]
        if missing == "torchvision":
            raise DependencyError(f"lightstereo needs the 'torchvision' package (timm, OpenStereo's backbone, "
                                  f"imports it; {e}): {torchvision_fix()}; see baselines/README.md") from None
        if missing and missing != "timm":
            raise DependencyError(f"lightstereo: importing timm (OpenStereo's backbone) failed: it needs the "
                                  f"{missing!r} package ({e}); see baselines/README.md") from None
        raise DependencyError(f"lightstereo needs the 'timm' package (OpenStereo's backbone; {e}): "
                              f"pip install --no-deps timm, with a torchvision built for this torch "
                              f"({torchvision_fix()}); see baselines/README.md") from None
    except RuntimeError as e:  # PyPI's CUDA torchvision on a CPU torch: its C++ ops fail to register
        if "torchvision" not in str(e):
            raise
        raise DependencyError(f"lightstereo: importing timm failed in torchvision ({e}): this torchvision "
                              f"was not built for the installed torch; {torchvision_fix()}; "
                              f"see baselines/README.md") from None
    prepend_sys_path(repo)
    _register_package("stereo", repo / "stereo")
    _register_package("stereo.modeling", repo / "stereo" / "modeling")
    try:
        module = importlib.import_module("stereo.modeling.models.lightstereo.lightstereo")
    except ImportError as e:
        raise DependencyError(f"lightstereo: importing LightStereo from {repo} failed: {e}") from None
    return module.LightStereo


def lightstereo_config(repo: Path, config: str | None = None) -> _Cfg:
    """The MODEL section of a LightStereo yaml (default: LightStereo-M SceneFlow) as the constructor's cfg."""
    import yaml

    p = Path(config) if config else repo / DEFAULT_CONFIG
    if not p.is_absolute() and not p.exists():
        p = repo / p
    if not p.is_file():
        raise DependencyError(f"lightstereo: config {p} not found in the OpenStereo checkout")
    cfg = yaml.safe_load(p.read_text()).get("MODEL")
    if not isinstance(cfg, dict) or "MAX_DISP" not in cfg:
        raise InputError(f"lightstereo: {p} has no MODEL section with MAX_DISP")
    return _Cfg(cfg)


def load_state(path: Path) -> dict:
    """An OpenStereo checkpoint's state dict: key ``model_state`` or ``model`` or a raw state dict;
    ``module.`` prefixes (DataParallel) stripped. Read as plain data only
    (:func:`omnibench.methods.stereo_common.load_torch_weights`)."""
    ckpt = load_torch_weights(path, "lightstereo")
    state = ckpt
    if isinstance(ckpt, dict):
        for key in ("model_state", "model", "state_dict"):
            if key in ckpt and isinstance(ckpt[key], dict):
                state = ckpt[key]
                break
    if not isinstance(state, dict):
        raise InputError(f"lightstereo: {path} is not a state dict or an OpenStereo checkpoint")
    return {(k[7:] if k.startswith("module.") else k): v for k, v in state.items()}


def build_lightstereo_model(repo: Path, weights: Path | None, config: str | None = None, device: str = "cpu"):
    """LightStereo from the checkout; ``weights`` None leaves random weights (shape tests, timing)."""
    LightStereo = import_lightstereo(repo)
    cfg = lightstereo_config(repo, config)
    with _timm_for_lightstereo():
        model = LightStereo(cfg)
    if weights is not None:
        state = load_state(weights)
        result = model.load_state_dict(state, strict=False)
        if result.missing_keys:
            raise InputError(f"lightstereo: {weights} does not fit {cfg.get('BACKBONE', 'MobileNetv2')} LightStereo "
                             f"(MAX_DISP {cfg.MAX_DISP}, blocks {cfg.AGGREGATION_BLOCKS}): "
                             f"{len(result.missing_keys)} missing keys, e.g. {result.missing_keys[:3]}; "
                             f"pass the config of these weights with --option lightstereo_config=PATH "
                             f"(a yaml under the checkout's cfgs/lightstereo/)")
    return model.eval().to(device), cfg


def _truthy(v) -> bool | None:
    if v is None:
        return None
    if isinstance(v, bool):
        return v
    return str(v).strip().lower() in ("1", "true", "yes", "y", "on")


def lightstereo_timing_model(options: dict, *, frames: int, height: int, width: int, seed: int,
                             device: str) -> TimingModel:
    """LightStereo's architecture with random weights, called once per adjacent pair of the ring
    (``frames`` pairs) on random [1, 3, height, width] inputs on ``device`` (latency protocol)."""
    import torch

    from omnibench.methods.stereo_common import ring_pairs

    g = torch.Generator().manual_seed(seed)
    repo = checkout_path(options.get("repo"), "lightstereo", "OMNIBENCH_OPENSTEREO_REPO", LIGHTSTEREO_FILE,
                         OPENSTEREO_URL)
    torch.manual_seed(seed)
    model, lcfg = build_lightstereo_model(repo, None, options.get("lightstereo_config"), "cpu")
    pairs = len(ring_pairs(frames))
    left = torch.rand(1, 3, height, width, generator=g).to(device)
    right = torch.rand(1, 3, height, width, generator=g).to(device)

    def call(m):
        return [m({"left": left, "right": right}) for _ in range(pairs)]

    return TimingModel(model, variant=f"LightStereo ({lcfg.get('BACKBONE', 'MobileNetv2')})", call=call,
                       notes={"model_only": f"{pairs} LightStereo pair forwards on [1, 3, {height}, {width}] "
                                            f"(the ring's adjacent pairs of {frames} views)"})


@register_method("lightstereo", help="LightStereo-M (OpenStereo checkout + weights) on rectified adjacent pairs",
                 label="LightStereo", protocol_size=(4, 512, 512), input_norm=IMAGENET,
                 timing_model=lightstereo_timing_model,
                 options={**STEREO_OPTIONS,
                          "lightstereo_config": OptionType("str", "OpenStereo config file of the weights"),
                          "finetuned": OptionType("bool", "the weights were fine-tuned on this data")})
def build_lightstereo(**options) -> StereoMethod:
    """Options: ``repo`` (OpenStereo v2 checkout, or $OMNIBENCH_OPENSTEREO_REPO), ``weights``
    (checkpoint), ``device``, ``lightstereo_config`` (yaml, default LightStereo-M SceneFlow),
    ``finetuned`` (say whether the weights are a fine-tune; inferred from the file name otherwise),
    ``rectification`` (spherical|pinhole), ``oversample`` (1), ``min_range`` (0.3), ``input``
    (resampled|native: pairs rectified from the ERP views or from the cameras' own images of a
    dataset rendered with ``--native``). The checkpoint is read as plain data only."""
    problems = []
    repo = weights = None
    try:
        repo = checkout_path(options.get("repo"), "lightstereo", "OMNIBENCH_OPENSTEREO_REPO", LIGHTSTEREO_FILE,
                             OPENSTEREO_URL)
    except DependencyError as e:
        problems.append(str(e))
    try:
        weights = check_weights(options.get("weights"), "lightstereo", suffixes=(".ckpt", ".pth", ".pt", ".tar"))
    except DependencyError as e:
        problems.append(str(e))
    if problems:
        raise DependencyError(" | ".join(problems))
    device = torch_device(options.get("device"), "lightstereo")
    wfile = weights.files[0] if weights.path.is_dir() else weights.path
    model, cfg = build_lightstereo_model(repo, wfile, options.get("lightstereo_config"), device)
    finetuned = _truthy(options.get("finetuned"))
    if finetuned is None:
        finetuned = not PUBLIC_CHECKPOINTS.match(wfile.name)
    backbone = cfg.get("BACKBONE", "MobileNetv2")
    variant = "LightStereo-M" if list(cfg.AGGREGATION_BLOCKS) == [4, 8, 16] and backbone == "MobileNetv2" \
        else f"LightStereo ({backbone}, blocks {list(cfg.AGGREGATION_BLOCKS)})"
    variant += " fine-tuned" if finetuned else " public"
    desc: dict[str, Any] = {
        "variant": variant, "checkpoint_sha256": weights.sha256,
        "notes": f"{'fine-tuned checkpoint' if finetuned else 'public checkpoint'} {wfile.name}; {weights.note()}; "
                 f"ImageNet normalisation, right/top pad to x32 and crop back",
    }
    config = StereoConfig(projection=options.get("rectification") or "spherical",
                          oversample=float(options.get("oversample") or 1.0),
                          min_range=float(options.get("min_range") or 0.3),
                          input=options.get("input") or "resampled")
    return StereoMethod(LightStereoMatcher(model, device), config, name="lightstereo", description=desc)


__all__ = ["LightStereoMatcher", "pad_right_top", "build_lightstereo", "build_lightstereo_model",
           "import_lightstereo", "lightstereo_timing_model", "load_state", "IMAGENET_MEAN", "IMAGENET_STD"]
