"""Learning benchmark: FastViDAR-tiny trained on demo-train, scored on demo-test.

For every (variant, seed): train with the same step budget (same epochs, batch, LR schedule; a
wall-clock cap as a safety net), then score the *last* checkpoint on the test set:

* per-view: every view's prediction against its own whole-sphere GT;
* fused (view 0's frame, the paper's tables): no-fusion (view 0's own prediction), mean, nearest,
  weighted, on the pixels the fusion covers;
* the best constant-depth predictors: the median test GT depth (what the issue names) and the
  AbsRel-optimal constant (the 1/D-weighted median), the lower AbsRel of the two is the bar.

Prints a table and writes ``--json`` (metrics + per-epoch curves). Usage:

    nice -n 5 python benchmarks/bench_learning.py --train renders/demo/demo-train --test renders/demo/demo-test \
        --epochs 4 --batch-size 4 --height 64 --seeds 0 1 2 --variants aha no-global --out /tmp/learn

(the recipe of ``omnibench demo``; defaults ``--loss-space log --augment mirror,color --threads 1``).
``--rescore`` re-scores the finished runs in ``--out`` without training. Scores also split each
view's error into the pixels its camera sees (``per_view_in_fov``) and the rest (``per_view_out_fov``).
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import statistics
import time
from pathlib import Path

import numpy as np
import torch


def constant_baselines(test_ds) -> dict:
    from omnibench.eval.metrics import compute_metrics

    items = [test_ds[i] for i in range(len(test_ds))]
    gts = [it["depth"].numpy() for it in items]
    fovs = [it["fov_mask"].numpy() for it in items]
    allv = np.concatenate([g[g > 0] for g in gts])
    med = float(np.median(allv))
    # AbsRel = E[|c - D| / D] is minimised by the median of D weighted by 1/D
    order = np.argsort(allv)
    w = 1.0 / allv[order]
    c_opt = float(allv[order][np.searchsorted(np.cumsum(w), 0.5 * w.sum())])
    out = {}
    for name, c in (("median_gt", med), ("absrel_optimal", c_opt)):
        per_view = [compute_metrics(np.full_like(g, c), g, mask=g > 0, per_item=True) for g in gts]
        in_fov = [compute_metrics(np.full_like(g, c), g, mask=(g > 0) & f, per_item=True) for g, f in zip(gts, fovs)]
        out[name] = {"depth_m": c, "abs_rel": float(np.mean([m["abs_rel"].mean() for m in per_view])),
                     "abs_rel_in_fov": float(np.mean([np.nanmean(m["abs_rel"]) for m in in_fov])),
                     "abs_rel_view0": float(np.mean([m["abs_rel"][0] for m in per_view]))}
    return out


def score(model, test_ds, height) -> dict:
    """Per-view and fused metrics of ``model`` on ``test_ds`` (groups averaged)."""
    from omnibench.eval.metrics import compute_metrics
    from omnibench.model.fusion import fuse_views

    rows = {k: [] for k in ("per_view", "per_view_in_fov", "per_view_out_fov", "no_fusion", "mean", "nearest",
                            "weighted")}
    keys = ("abs_rel", "rmse", "delta1")
    model.eval()
    with torch.no_grad():
        for i in range(len(test_ds)):
            it = test_ds[i]
            out = model(it["images"][None], it["fov_mask"][None])
            d, c = out["depth"][0], out["confidence"][0]
            gt = it["depth"]
            m = compute_metrics(d, gt, mask=it["valid"], per_item=True)
            rows["per_view"].append({k: float(m[k].mean()) for k in keys})
            # where the error comes from: pixels each camera sees vs the rest of its sphere
            for name, region in (("per_view_in_fov", it["fov_mask"]), ("per_view_out_fov", ~it["fov_mask"])):
                mr = compute_metrics(d, gt, mask=it["valid"] & region, per_item=True)
                rows[name].append({k: float(np.nanmean(mr[k].numpy())) for k in keys})
            fused = {s: fuse_views(d, it["T_ref_cam"], it["fov_mask"], confidence=c, strategy=s)
                     for s in ("mean", "nearest", "weighted")}
            cover = fused["mean"].coverage & it["valid"][0]  # one mask for all strategies
            for s, r in fused.items():
                mm = compute_metrics(r.depth, gt[0], mask=cover)
                rows[s].append({k: mm[k] for k in keys})
            mm = compute_metrics(d[0], gt[0], mask=cover)
            rows["no_fusion"].append({k: mm[k] for k in keys})
    return {name: {k: float(np.mean([r[k] for r in rs])) for k in keys} for name, rs in rows.items()}


def main() -> int:
    from omnibench.data import OmniDataset
    from omnibench.train.config import TrainConfig
    from omnibench.train.loop import train

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train", required=True)
    ap.add_argument("--test", required=True)
    ap.add_argument("--out", default="/tmp/omnibench-learning")
    ap.add_argument("--variants", nargs="+", default=["aha", "no-global"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--epochs", type=int, default=6)
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--height", type=int, default=64)
    ap.add_argument("--max-minutes", type=float, default=30.0)
    ap.add_argument("--loss-space", choices=["metric", "log"], default="log")
    ap.add_argument("--huber-delta", type=float, default=None, help="default: 1.0 metric, 0.1 log")
    ap.add_argument("--grad-weight", type=float, default=0.5)
    ap.add_argument("--augment", default="mirror,color", help="comma list of TrainConfig augmentations; '' = none")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (1: fastest on a shared CPU)")
    ap.add_argument("--json", default="benchmarks/results/learning.json")
    ap.add_argument("--rescore", action="store_true",
                    help="score the finished runs in --out (<variant>-s<seed>/last.safetensors) instead of training")
    args = ap.parse_args()

    torch.set_num_threads(args.threads)
    test_ds = OmniDataset(args.test, resize=args.height)
    const = constant_baselines(test_ds)
    bar = min(v["abs_rel"] for v in const.values())
    print(f"constant predictors on {args.test}: " + ", ".join(
        f"{k} {v['depth_m']:.3f} m -> AbsRel {v['abs_rel']:.4f}" for k, v in const.items()), flush=True)
    runs = []
    for variant in args.variants:
        for seed in args.seeds:
            run_dir = Path(args.out) / f"{variant}-s{seed}"
            if args.rescore:
                from omnibench.model.checkpoint import load_model

                model, _ = load_model(run_dir / "last.safetensors")
                state = json.loads((run_dir / "config.json").read_text())
                curve = list(csv.DictReader(open(run_dir / "log.csv")))
                runs.append({"variant": variant, "seed": seed, "steps": int(curve[-1]["step"]),
                             "total_steps": state["total_steps"], "stopped_early": False,
                             "minutes": sum(float(r["seconds"]) for r in curve) / 60,
                             "scores": score(model, test_ds, args.height),
                             "curve": [{k: r[k] for k in ("epoch", "step", "lr", "train_loss", "seconds")}
                                       for r in curve]})
                continue
            shutil.rmtree(run_dir, ignore_errors=True)
            cfg = TrainConfig(data=args.train, out=str(run_dir), preset="tiny", variant=variant,
                              epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, height=args.height,
                              val_fraction=0.0, seed=seed, max_minutes=args.max_minutes,
                              num_threads=args.threads, loss_space=args.loss_space,
                              huber_delta=args.huber_delta if args.huber_delta is not None else
                              (0.1 if args.loss_space == "log" else 1.0), grad_weight=args.grad_weight,
                              augment=tuple(a for a in args.augment.split(",") if a))
            t0 = time.monotonic()
            res = train(cfg)
            minutes = (time.monotonic() - t0) / 60
            sc = score(res.model, test_ds, args.height)
            curve = list(csv.DictReader(open(run_dir / "log.csv")))
            runs.append({"variant": variant, "seed": seed, "steps": res.steps, "total_steps": res.total_steps,
                         "stopped_early": res.stopped_early, "minutes": minutes, "scores": sc,
                         "curve": [{k: r[k] for k in ("epoch", "step", "lr", "train_loss", "seconds")} for r in curve]})
            pv = sc["per_view"]["abs_rel"]
            print(f"{variant:<10} seed {seed}: {res.steps}/{res.total_steps} steps in {minutes:.1f} min; "
                  f"per-view AbsRel {pv:.4f} ({pv / bar:.2f}x constant), fused mean {sc['mean']['abs_rel']:.4f}, "
                  f"nearest {sc['nearest']['abs_rel']:.4f}, weighted {sc['weighted']['abs_rel']:.4f}, "
                  f"no-fusion {sc['no_fusion']['abs_rel']:.4f}", flush=True)
    summary = {}
    for variant in args.variants:
        rs = [r for r in runs if r["variant"] == variant]
        summary[variant] = {}
        for mode in ("per_view", "per_view_in_fov", "per_view_out_fov", "no_fusion", "mean", "nearest", "weighted"):
            for k in ("abs_rel", "rmse", "delta1"):
                vals = [r["scores"][mode][k] for r in rs]
                summary[variant][f"{mode}.{k}"] = {"mean": statistics.mean(vals),
                                                   "std": statistics.pstdev(vals), "values": vals}
        summary[variant]["beats_half_constant_every_seed"] = all(
            r["scores"]["per_view"]["abs_rel"] <= 0.5 * bar for r in rs)
    print("\nsummary (mean ± std over seeds, AbsRel):")
    for variant, s in summary.items():
        print(f"{variant:<10} " + "  ".join(f"{m} {s[m + '.abs_rel']['mean']:.4f}±{s[m + '.abs_rel']['std']:.4f}"
                                             for m in ("per_view", "no_fusion", "mean", "nearest", "weighted"))
              + f"  <= half constant on every seed: {s['beats_half_constant_every_seed']}")
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps({"args": vars(args), "constant": const, "bar_abs_rel": bar,
                                           "runs": runs, "summary": summary}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
