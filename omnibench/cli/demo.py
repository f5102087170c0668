"""``omnibench demo``: render the demo data, train tiny FastViDAR, evaluate it and SGBM, print the results."""

from __future__ import annotations

from omnibench.cli._style import add_output_options, info, show_progress

ORDER = 5


def register(sub) -> None:
    p = sub.add_parser(
        "demo", help="the whole loop on this machine: render, train tiny FastViDAR, evaluate, report",
        description="Render the demo-train/demo-test presets (procedural scenes), train the tiny FastViDAR for its "
                    "planned steps (4 epochs x 256 steps; no time limit unless --train-minutes), evaluate it and "
                    "the offline baselines (sgbm) on demo-test under the paper's protocol, then print the "
                    "leaderboard and where the tables and figures are. Every finished step is reused on a second "
                    "run; a training cut short by --train-minutes is continued. About 5 minutes on a 2-core CPU.")
    from omnibench.workflows.demo import DemoConfig

    d = DemoConfig()  # one place for the defaults: the recipe benchmarks/bench_learning.py validated
    p.add_argument("--root", default=d.root, help="where everything goes (relative to the current folder)")
    p.add_argument("--train-minutes", type=float, default=d.train_minutes, metavar="M",
                   help="stop this call's training after M minutes (default: no limit). A training cut short "
                        "is reported so, its leaderboard rows say so in 'notes', and the next run continues it")
    p.add_argument("--epochs", type=int, default=d.epochs,
                   help="epochs of the one-cycle schedule (256 steps each at the default batch size)")
    p.add_argument("--batch-size", type=int, default=d.batch_size, help="training batch size (groups per step)")
    p.add_argument("--lr", type=float, default=d.lr, help="peak learning rate")
    p.add_argument("--workers", type=int, default=d.workers, help="render worker processes")
    p.add_argument("--figures", type=int, default=d.figures, metavar="N",
                   help="PNG panels for the first N test groups, per method")
    p.add_argument("--device", default=d.device, help="torch device for training and evaluation (cpu, cuda[:N])")
    p.add_argument("--seed", type=int, default=d.seed, help="seed of rendering, training and evaluation")
    add_output_options(p)
    p.set_defaults(func=run)


def run(args) -> int:
    import time

    from tqdm import tqdm

    from omnibench.workflows.demo import DemoConfig, run_demo
    from omnibench.eval.leaderboard import format_table

    bars: dict[str, tqdm] = {}

    def progress(step, done, total, msg):
        if not show_progress(args):
            return
        bar = bars.get(step)
        if bar is None:
            for b in bars.values():
                b.close()
            bar = bars[step] = tqdm(desc=step, total=total, unit="step" if step == "train" else "group",
                                    dynamic_ncols=True)
        if total is not None and bar.total != total:
            bar.total = total
        bar.n = done
        bar.set_postfix_str(str(msg)[:40], refresh=False)
        bar.refresh()

    t0 = time.monotonic()
    cfg = DemoConfig(root=args.root, train_minutes=args.train_minutes, epochs=args.epochs, batch_size=args.batch_size,
                     lr=args.lr, seed=args.seed, workers=args.workers, figures=args.figures, device=args.device)
    try:
        res = run_demo(cfg, progress)
    finally:
        for b in bars.values():
            b.close()
    print()
    print(format_table(res.rows))
    print()
    for step, was in res.reused.items():
        if step != "train":
            info(args, f"{step:14s} {'reused' if was else 'done'}")
        elif res.training.cut_short:
            print(f"{'train':14s} {res.training.describe(cfg)}")
            print(f"{'':14s} (the fastvidar rows above, and in {res.leaderboard}, note "
                  f"'training cut short at step {res.training.steps} of {res.training.planned}')")
        else:
            info(args, f"{'train':14s} {res.training.describe(cfg)}")
    for name, why in res.skipped.items():
        print(f"{name:14s} skipped: {why}")
    print(f"\ndata:        {res.train_dir}, {res.test_dir}")
    print(f"checkpoint:  {res.run_dir}")
    print(f"leaderboard: {res.leaderboard}")
    print(f"tables:      {res.tables[0].parent if res.tables else '-'}")
    for d in sorted({f.parent for f in res.figures}):
        print(f"figures:     {d} ({sum(1 for f in res.figures if f.parent == d)} PNG)")
    info(args, f"total time:  {time.monotonic() - t0:.0f} s")
    return 0
