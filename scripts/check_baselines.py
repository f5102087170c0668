"""Run the baseline adapters against a user's upstream checkouts with random weights and tiny inputs.

    python scripts/check_baselines.py lightstereo --repo OpenStereo [--save-reference ref.pt | --compare-reference ref.pt]
    python scripts/check_baselines.py vggt --repo vggt [--weights model.pt] [--config full|no-track] [--make-weights model.pt]
    python scripts/check_baselines.py omnistereo --repo OmniStereo

Each prints what ran (upstream file, package versions, shapes) and exits non-zero on a failure.

* ``lightstereo``: builds LightStereo-M from the checkout through omnibench's loader (package
  ``__init__`` bypass, no ImageNet download, the ``act1`` of timm < 0.6 restored on newer timm), runs
  the network on a fixed random pair and the whole adapter on a small synthetic ring. With
  ``--save-reference`` it stores the random weights, the pair and ``disp_pred``; ``--compare-reference``
  (run under another timm) loads those weights as a checkpoint and compares ``disp_pred`` bit for bit.
* ``vggt``: ``--make-weights`` writes a random state dict of the chosen config (``full`` = VGGT-1B,
  5 GB); otherwise loads ``--weights`` (or random weights) with omnibench's memory-mapped loader and
  reports the peak resident memory (``ru_maxrss``) next to the file size, then runs the adapter.
* ``omnistereo``: imports its model module and reports the first missing module by name (its model
  needs CUDA at construction, so without a GPU only the import and the input adapter run).
"""

from __future__ import annotations

import argparse
import importlib
import math
import resource
import sys
import time
from pathlib import Path

import numpy as np

from omnibench.geometry.poses import se3
from omnibench.methods.base import GroupInput


def rss_mb() -> float:
    """Peak resident set size of this process so far, MiB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def ring_group(height: int = 32, views: int = 4, radius: float = 0.1, seed: int = 0) -> GroupInput:
    """A synthetic 4-camera ring (outward, 90 degrees apart, 200 degree FOV) with random colours."""
    from omnibench.geometry.erp import fov_mask

    rng = np.random.default_rng(seed)
    poses = []
    for k in range(views):
        a = 2 * math.pi * k / views
        R = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
        poses.append(se3(R, R @ np.array([0.0, 0.0, radius])))
    T = np.stack(poses)
    T = np.einsum("ij,sjk->sik", np.linalg.inv(T[0]), T)
    mask = np.stack([fov_mask(height, 200.0) for _ in range(views)])
    rgb = (rng.integers(0, 256, (views, height, 2 * height, 3)) * mask[..., None]).astype(np.uint8)
    return GroupInput("check/0", "check", rgb, mask, [200.0] * views, T)


def versions() -> str:
    out = []
    for name in ("torch", "timm", "torchvision", "huggingface_hub", "safetensors"):
        try:
            m = importlib.import_module(name)
            out.append(f"{name} {getattr(m, '__version__', '?')}")
        except Exception as e:  # noqa: BLE001 - report, do not fail: the check says what is importable
            out.append(f"{name} not importable ({type(e).__name__})")
    return ", ".join(out)


def check_lightstereo(args) -> int:
    import torch

    from omnibench.methods.lightstereo import LightStereoMatcher, build_lightstereo_model
    from omnibench.methods.stereo_common import StereoConfig, StereoMethod

    repo = Path(args.repo).resolve()
    print(f"lightstereo: {repo}; {versions()}")
    weights = Path(args.compare_reference) if args.compare_reference else None
    torch.manual_seed(0)
    model, cfg = build_lightstereo_model(repo, weights)
    print(f"  built {type(model).__module__}.{type(model).__name__} MAX_DISP={cfg.MAX_DISP} "
          f"blocks={list(cfg.AGGREGATION_BLOCKS)}; act1 = {type(model.backbone.act1).__name__}, "
          f"bn1 = {type(model.backbone.bn1).__name__}; {sum(p.numel() for p in model.parameters())} parameters")
    if weights is not None:
        ref = torch.load(str(weights), map_location="cpu", weights_only=False)
        with torch.no_grad():
            disp = model({"left": ref["left"], "right": ref["right"]})["disp_pred"]
        same = torch.equal(disp, ref["disp_pred"])
        diff = float((disp - ref["disp_pred"]).abs().max())
        print(f"  disp_pred {tuple(disp.shape)} vs the reference made with timm {ref['timm']}: "
              f"bit-identical={same}, max |diff| = {diff:.3g} px")
        if not same:
            return 1
    else:
        gen = torch.Generator().manual_seed(1)
        left = torch.randn(1, 3, 64, 128, generator=gen)
        right = torch.roll(left, -3, dims=-1)
        with torch.no_grad():
            disp = model({"left": left, "right": right})["disp_pred"]
        print(f"  disp_pred {tuple(disp.shape)} for a 64x128 pair, mean {float(disp.mean()):.4f} px")
        if args.save_reference:
            import timm

            torch.save({"model_state": model.state_dict(), "left": left, "right": right, "disp_pred": disp,
                        "timm": timm.__version__}, args.save_reference)
            print(f"  saved weights, pair and disp_pred to {args.save_reference}")
    g = ring_group()
    method = StereoMethod(LightStereoMatcher(model), StereoConfig())
    t0 = time.perf_counter()
    out = method.predict(g)
    print(f"  adapter on a 4-view 32x64 ring: depth {out.depth.shape}, "
          f"{int((out.depth > 0).sum())} px predicted, {time.perf_counter() - t0:.1f} s")
    return 0


#: VGGT-1B as published, and the same without its track head (the adapter never queries tracks).
VGGT_CONFIGS = {"full": {}, "no-track": {"enable_track": False}}


def check_vggt(args) -> int:
    import torch

    from omnibench.methods.vggt import VGGTMethod, VGGTNetwork, import_vggt, load_vggt_model

    VGGT = import_vggt(args.repo)
    print(f"vggt: {sys.modules['vggt.models.vggt'].__file__}; {versions()}")
    kwargs = VGGT_CONFIGS[args.config]
    if args.make_weights:
        torch.manual_seed(0)
        model = VGGT(**kwargs)
        torch.save(model.state_dict(), args.make_weights)
        size = Path(args.make_weights).stat().st_size
        print(f"  wrote random {args.config} weights: {args.make_weights}, {size / 2**30:.2f} GiB, "
              f"peak RSS {rss_mb():.0f} MiB")
        return 0
    before = rss_mb()
    t0 = time.perf_counter()
    if args.eager_load:  # the plain way, for comparison: random model, then a full in-memory state dict
        model = VGGT(**kwargs)
        model.load_state_dict(torch.load(args.weights, map_location="cpu", weights_only=True))
        report = "eager: VGGT() then torch.load + load_state_dict"
    else:
        model, report = load_vggt_model(VGGT, args.weights, model_kwargs=kwargs)
    size = Path(args.weights).stat().st_size
    print(f"  loaded {args.weights} ({size / 2**20:.0f} MiB) in {time.perf_counter() - t0:.1f} s: {report}; "
          f"peak RSS {rss_mb():.0f} MiB (before loading {before:.0f} MiB) = "
          f"{rss_mb() / (size / 2**20):.2f} x the file")
    if args.load_only:
        return 0
    method = VGGTMethod(VGGTNetwork(model.eval(), "cpu"), image_size=args.size,
                        points_from=args.points)
    g = ring_group(views=2)
    t0 = time.perf_counter()
    out = method.predict(g)
    print(f"  adapter ({args.points}) on 2 views -> {out.info['pinhole_views']} pinholes of {args.size}^2: "
          f"fused {out.fused_depth.shape}, {int((out.fused_depth > 0).sum())} px, "
          f"{time.perf_counter() - t0:.1f} s, peak RSS {rss_mb():.0f} MiB")
    return 0


def check_omnistereo(args) -> int:
    from omnibench.errors import DependencyError
    from omnibench.methods.omnistereo import OmniStereoMethod, import_omnistereo

    repo = Path(args.repo).resolve()
    print(f"omnistereo: {repo}; {versions()}")
    try:
        import_omnistereo(repo)
        print("  models.omnistereo imported")
    except DependencyError as e:
        print(f"  {e}")
    inp = OmniStereoMethod(lambda i: None, fisheye_size=96).prepare(ring_group())
    print(f"  input adapter: {len(inp.images)} fisheyes {inp.images[0].shape}, FOV given {inp.fov_deg} deg, "
          f"OCamCalib fit <= {max(inp.ocam_errors_px):.3f} px")
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="method", required=True)
    ls = sub.add_parser("lightstereo")
    ls.add_argument("--repo", required=True)
    ls.add_argument("--save-reference")
    ls.add_argument("--compare-reference")
    vg = sub.add_parser("vggt")
    vg.add_argument("--repo")
    vg.add_argument("--weights")
    vg.add_argument("--make-weights")
    vg.add_argument("--config", choices=tuple(VGGT_CONFIGS), default="full")
    vg.add_argument("--size", type=int, default=70)
    vg.add_argument("--points", choices=("points", "depth"), default="depth")
    vg.add_argument("--load-only", action="store_true")
    vg.add_argument("--eager-load", action="store_true", help="load the plain way, for comparison")
    om = sub.add_parser("omnistereo")
    om.add_argument("--repo", required=True)
    args = p.parse_args(argv)
    return {"lightstereo": check_lightstereo, "vggt": check_vggt, "omnistereo": check_omnistereo}[args.method](args)


if __name__ == "__main__":
    sys.exit(main())
