"""Choose the ``--splat paper`` thresholds on training/validation data, then measure them held out.

The paper's distance-aware splatting (§III-C) gives k = k(d) in {1, 3, 5, 7}, monotone in 1/d, but no
thresholds. This script sweeps candidate thresholds (R7, R5, R3: k = 7 / 5 / 3 nearer than each, metres
at 320 ERP rows; ``omnibench eval --splat-ranges R7,R5,R3``) on a *selection* render (training or
validation data, never the test split), picks the one with the lowest fused AbsRel there, and reports
on a *held-out* render, for every candidate and the chosen one: how often k > 1 fires (share of the
splatted points, and of k = 3 / 5 / 7), and fused AbsRel against k = 1 everywhere.

Per-view depth (``--source``): ``gt`` (each view's ground-truth range) or ``gt-smooth`` (the GT range
box-averaged over F x F pixels within the valid region and resized back, a stand-in for a network's
edge-blurred prediction; ``--smooth F``). Fusion: ``fuse_views(strategy="mean", splat="paper")``, scored
against view 0's GT on the pixels every candidate covers (one common mask per group), means over groups.

    python benchmarks/bench_splat_ranges.py --select renders/demo-train-320 --heldout renders/demo-test-320 \\
        --source gt-smooth --json benchmarks/results/splat_ranges.json
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import torch

#: candidates: (label, thresholds). "k=1" puts every threshold below any range in an indoor scene.
DEFAULT_CANDIDATES = ("0.001,0.002,0.003", "0.125,0.25,0.5", "0.25,0.5,1", "0.5,1,2", "0.75,1.5,3", "1,2,4")


def _smooth(depth: torch.Tensor, valid: torch.Tensor, f: int) -> torch.Tensor:
    """[S, H, W] range (metres, each view's own ERP) box-averaged over f x f valid pixels, resized back
    to H x W (nearest), 0 where invalid: an edge-blurred per-view prediction derived from GT."""
    import torch.nn.functional as F

    d = torch.where(valid, depth, torch.zeros_like(depth))[:, None]
    m = valid[:, None].float()
    num = F.avg_pool2d(d, f, f, ceil_mode=True)
    den = F.avg_pool2d(m, f, f, ceil_mode=True)
    low = torch.where(den > 0, num / den.clamp_min(1e-9), torch.zeros_like(num))
    up = F.interpolate(low, size=depth.shape[-2:], mode="nearest")[:, 0]
    return torch.where(valid, up, torch.zeros_like(up))


def _k_shares(depth, T_ref_cam, fov, height: int, ranges) -> dict:
    """Share of the splatted points (finite range > 0 inside the view's FOV) given k = 1 / 3 / 5 / 7 by
    the paper rule at ``ranges``; the points' distance d is measured from view 0's camera (metres)."""
    from omnibench.geometry.splat import paper_footprint_sizes
    from omnibench.model.fusion import view_points

    pts = view_points(depth, T_ref_cam)  # [S, H, W, 3] in view 0's frame, metres
    ok = fov & torch.isfinite(depth) & (depth > 0)
    d = torch.linalg.norm(pts[ok], dim=-1)
    k = paper_footprint_sizes(d, height, ranges)
    n = max(1, int(k.numel()))
    return {f"k{kk}": float((k == kk).sum()) / n for kk in (1, 3, 5, 7)} | {"points": int(k.numel())}


def sweep(data: str, candidates, source: str, smooth: int) -> dict:
    """Fused AbsRel / RMSE and the k shares of every candidate on dataset ``data`` (means over groups)."""
    from omnibench.data import OmniDataset
    from omnibench.eval.metrics import compute_metrics
    from omnibench.model.fusion import fuse_views

    ds = OmniDataset(data)
    per = {c: {"abs_rel": [], "rmse": [], "k1": [], "k3": [], "k5": [], "k7": []} for c in candidates}
    height = 0
    t0 = time.monotonic()
    for i in range(len(ds)):
        it = ds[i]
        gt, valid, fov, T = it["depth"], it["valid"], it["fov_mask"], it["T_ref_cam"]
        height = int(gt.shape[-2])
        pred = torch.where(valid, gt, torch.zeros_like(gt)) if source == "gt" else _smooth(gt, valid, smooth)
        fused = {c: fuse_views(pred, T, fov, strategy="mean", splat="paper",
                               paper_ranges_m=tuple(float(x) for x in c.split(","))) for c in candidates}
        first = next(iter(fused.values()))
        common = valid[0] & first.view_mask.any(0)
        for f in fused.values():
            common &= f.coverage
        for c, f in fused.items():
            m = compute_metrics(f.depth, gt[0], mask=common)
            per[c]["abs_rel"].append(float(m["abs_rel"]))
            per[c]["rmse"].append(float(m["rmse"]))
            for k, v in _k_shares(pred, T, fov, height, tuple(float(x) for x in c.split(","))).items():
                if k != "points":
                    per[c][k].append(v)
    res = {c: {k: float(np.mean(v)) for k, v in vals.items()} for c, vals in per.items()}
    return {"data": data, "groups": len(ds), "height": height, "seconds": round(time.monotonic() - t0, 1),
            "candidates": res}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--select", required=True, help="training or validation render the thresholds are chosen on")
    ap.add_argument("--heldout", required=True, help="held-out render the chosen thresholds are measured on")
    ap.add_argument("--source", choices=("gt", "gt-smooth"), default="gt-smooth")
    ap.add_argument("--smooth", type=int, default=4, help="gt-smooth: box size in pixels (default 4)")
    ap.add_argument("--candidates", nargs="+", default=list(DEFAULT_CANDIDATES), metavar="R7,R5,R3")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    k1 = args.candidates[0]
    sel = sweep(args.select, args.candidates, args.source, args.smooth)
    chosen = min(args.candidates, key=lambda c: sel["candidates"][c]["abs_rel"])
    held = sweep(args.heldout, args.candidates, args.source, args.smooth)
    report = {"machine": f"{platform.node()} {platform.processor() or platform.machine()}, torch "
                         f"{torch.__version__}, {args.threads} thread(s)",
              "source": args.source, "smooth": args.smooth, "k1_candidate": k1, "chosen": chosen,
              "select": sel, "heldout": held}
    for name, r in (("selection", sel), ("held-out", held)):
        base = r["candidates"][k1]["abs_rel"]
        print(f"\n{name}: {r['data']} ({r['groups']} groups, {r['height']} rows, per-view depth {args.source}, "
              f"{r['seconds']} s)")
        for c in args.candidates:
            v = r["candidates"][c]
            mark = "  <- chosen" if c == chosen else ""
            print(f"  {c:<18} k>1 on {1 - v['k1']:.4f} of points (k3 {v['k3']:.4f} k5 {v['k5']:.4f} "
                  f"k7 {v['k7']:.4f})  AbsRel {v['abs_rel']:.5f} ({v['abs_rel'] / base:.3f}x k=1)  "
                  f"RMSE {v['rmse']:.4f}{mark}", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
