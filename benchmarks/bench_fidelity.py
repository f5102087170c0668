"""Paper-fidelity benchmarks: the splatting rule (``--splat paper`` vs ``footprint``) and the
positional bias (``pos_bias=learned`` vs ``conv``), measured side by side in one run.

``oracle``: ground-truth range of every view pushed through ERP fusion (``fuse_views``) and scored
against view 0's GT: AbsRel / RMSE on the pixels every compared rule covers (one common mask), and
each rule's coverage (share of view 0's valid pixels inside the rig's FOV that receive a value).
Also sweeps the paper rule's distance thresholds (``--paper-ranges``) to choose them, and scores the
footprint rule without its tangent-plane ranges (``footprint-no-normals``) to show where its lead comes from.

``learn``: trains FastViDAR-tiny with each ``pos_bias`` for the same step budget and seeds (the demo
recipe: log-range loss, AdamW one-cycle lr 1e-3, batch 4, mirror + colour augmentation, 1 thread),
then scores the last checkpoint on the test set: per-view AbsRel, and fused AbsRel under every
fusion strategy x splat rule on one common mask per model.

    python benchmarks/bench_fidelity.py oracle --data renders/demo/demo-test
    python benchmarks/bench_fidelity.py learn --train renders/demo/demo-train \\
        --test renders/demo/demo-test --epochs 2 --seeds 0 1 2 --json benchmarks/results/fidelity_learn.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
import torch

STRATEGIES = ("mean", "nearest", "weighted")


def _metrics(pred, gt, mask) -> dict:
    from omnibench.eval.metrics import compute_metrics

    m = compute_metrics(pred, gt, mask=mask)
    return {k: float(m[k]) for k in ("abs_rel", "rmse", "delta1")}


def _configs(paper_ranges):
    out = [("footprint", None), ("footprint-no-normals", None)]
    out += [(f"paper{'' if r is None else ':' + ','.join(f'{x:g}' for x in r)}", r) for r in paper_ranges]
    return out


def oracle(args) -> dict:
    from omnibench.data import OmniDataset
    from omnibench.model.fusion import fuse_views

    ranges = [None] + [tuple(float(x) for x in r.split(",")) for r in args.paper_ranges]
    configs = _configs(ranges)
    report = {}
    for data in args.data:
        ds = OmniDataset(data)
        rows = {name: [] for name, _ in configs}
        cover_rows = {name: [] for name, _ in configs}
        t0 = time.monotonic()
        for i in range(len(ds)):
            it = ds[i]
            gt, valid, fov, T = it["depth"], it["valid"], it["fov_mask"], it["T_ref_cam"]
            gt_in = torch.where(valid, gt, torch.zeros_like(gt))
            fused = {}
            for name, r in configs:
                rule = "paper" if name.startswith("paper") else "footprint"
                fused[name] = fuse_views(gt_in, T, fov, strategy=args.strategy, splat=rule, paper_ranges_m=r,
                                         surface_aware=name != "footprint-no-normals")
            # the pixels of view 0 that some view's FOV reaches (the fused target) and every rule covers
            seen = valid[0] & fused["footprint"].view_mask.any(0)
            common = seen.clone()
            for f in fused.values():
                common &= f.coverage
            for name, f in fused.items():
                rows[name].append(_metrics(f.depth, gt[0], common))
                cover_rows[name].append(float((f.coverage & seen).sum()) / max(1, int(seen.sum())))
        res = {}
        for name, _ in configs:
            res[name] = {k: float(np.mean([r[k] for r in rows[name]])) for k in ("abs_rel", "rmse", "delta1")}
            res[name]["coverage"] = float(np.mean(cover_rows[name]))
        report[data] = {"groups": len(ds), "height": int(ds[0]["depth"].shape[-2]), "strategy": args.strategy,
                        "seconds": round(time.monotonic() - t0, 1), "rules": res}
        print(f"\n{data}: {len(ds)} groups at {report[data]['height']} rows, fusion {args.strategy} of GT")
        base = res["footprint"]["abs_rel"]
        for name, _ in configs:
            r = res[name]
            print(f"  {name:<22} AbsRel {r['abs_rel']:.5f} ({r['abs_rel'] / base:.2f}x footprint)  "
                  f"RMSE {r['rmse']:.4f}  d1 {r['delta1']:.4f}  coverage {r['coverage']:.4f}", flush=True)
    return report


def score(model, ds) -> dict:
    """Per-view AbsRel and fused metrics (strategy x splat rule, one common mask) of ``model`` on ``ds``."""
    from omnibench.eval.metrics import compute_metrics
    from omnibench.model.fusion import fuse_views

    names = ["no_fusion"] + [f"{s}/{r}" for s in STRATEGIES for r in ("footprint", "paper")]
    rows = {n: [] for n in names}
    per_view = []
    cover = {n: [] for n in names}
    model.eval()
    with torch.no_grad():
        for i in range(len(ds)):
            it = ds[i]
            out = model(it["images"][None], it["fov_mask"][None])
            d, c = out["depth"][0], out["confidence"][0]
            gt = it["depth"]
            m = compute_metrics(d, gt, mask=it["valid"], per_item=True)
            per_view.append(float(m["abs_rel"].mean()))
            fused = {f"{s}/{r}": fuse_views(d, it["T_ref_cam"], it["fov_mask"], confidence=c, strategy=s, splat=r)
                     for s in STRATEGIES for r in ("footprint", "paper")}
            seen = it["valid"][0] & fused["mean/footprint"].view_mask.any(0)
            common = seen.clone()
            for f in fused.values():
                common = common & f.coverage
            rows["no_fusion"].append(_metrics(d[0], gt[0], common))
            cover["no_fusion"].append(1.0)
            for n, f in fused.items():
                rows[n].append(_metrics(f.depth, gt[0], common))
                cover[n].append(float((f.coverage & seen).sum()) / max(1, int(seen.sum())))
    res = {n: {k: float(np.mean([r[k] for r in rs])) for k in ("abs_rel", "rmse", "delta1")} for n, rs in rows.items()}
    for n in names:
        res[n]["coverage"] = float(np.mean(cover[n]))
    res["per_view"] = {"abs_rel": float(np.mean(per_view))}
    return res


def learn(args) -> dict:
    from omnibench.data import OmniDataset
    from omnibench.train.config import TrainConfig
    from omnibench.train.loop import train

    torch.set_num_threads(args.threads)
    test = OmniDataset(args.test)
    runs = []
    for pos in args.pos_bias:
        for seed in args.seeds:
            run_dir = Path(args.out) / f"{pos}-s{seed}"
            cfg = TrainConfig(data=args.train, out=str(run_dir), preset="tiny", variant="aha", epochs=args.epochs,
                              batch_size=args.batch_size, lr=args.lr, val_fraction=0.0, seed=seed,
                              num_threads=args.threads, loss_space="log", huber_delta=0.1,
                              augment=("mirror", "color"), model_overrides={"pos_bias": pos},
                              resume=(run_dir / "train_state.pt").exists())
            t0 = time.monotonic()
            res = train(cfg)
            minutes = (time.monotonic() - t0) / 60
            sc = score(res.model, test)
            runs.append({"pos_bias": pos, "seed": seed, "steps": res.steps, "minutes": round(minutes, 2),
                         "final_train_loss": res.history[-1]["train_loss"] if res.history else None, "scores": sc})
            print(f"{pos:<8} seed {seed}: {res.steps} steps in {minutes:.1f} min; per-view AbsRel "
                  f"{sc['per_view']['abs_rel']:.4f}; fused mean/footprint {sc['mean/footprint']['abs_rel']:.4f}, "
                  f"mean/paper {sc['mean/paper']['abs_rel']:.4f}, no-fusion {sc['no_fusion']['abs_rel']:.4f}",
                  flush=True)
    summary = {}
    for pos in args.pos_bias:
        rs = [r for r in runs if r["pos_bias"] == pos]
        summary[pos] = {n: {"median": statistics.median([r["scores"][n]["abs_rel"] for r in rs]),
                            "values": [r["scores"][n]["abs_rel"] for r in rs]} for n in rs[0]["scores"]}
    print("\nmedian AbsRel over seeds (per-seed values):")
    for pos, s in summary.items():
        for n, v in s.items():
            print(f"  {pos:<8} {n:<20} {v['median']:.4f}  {[round(x, 4) for x in v['values']]}")
    return {"runs": runs, "summary": summary}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    o = sub.add_parser("oracle")
    o.add_argument("--data", nargs="+", required=True)
    o.add_argument("--strategy", default="mean", choices=STRATEGIES)
    o.add_argument("--paper-ranges", nargs="*", default=["0.25,0.5,1", "1,2,4", "2,4,8"],
                   help="extra paper-rule thresholds to sweep (metres at 320 rows), besides the default")
    o.add_argument("--json", default=None)
    le = sub.add_parser("learn")
    le.add_argument("--train", required=True)
    le.add_argument("--test", required=True)
    le.add_argument("--out", default="/tmp/omnibench-fidelity")
    le.add_argument("--pos-bias", nargs="+", default=["conv", "learned"])
    le.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    le.add_argument("--epochs", type=int, default=2)
    le.add_argument("--batch-size", type=int, default=4)
    le.add_argument("--lr", type=float, default=1e-3)
    le.add_argument("--threads", type=int, default=1)
    le.add_argument("--json", default=None)
    args = ap.parse_args()
    torch.set_num_threads(getattr(args, "threads", 1))
    t0 = time.monotonic()
    rep = oracle(args) if args.cmd == "oracle" else learn(args)
    print(f"\ntotal {time.monotonic() - t0:.0f} s")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"args": vars(args), "report": rep}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
