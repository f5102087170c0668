"""``omnibench train``: train FastViDAR on an omnibench dataset (also data-parallel under torchrun)."""

from __future__ import annotations

import json

from omnibench.cli._style import LazyBar, add_output_options, show_progress

ORDER = 30


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "train", help="train FastViDAR (AHA) on a rendered dataset",
        description="Train FastViDAR on a dataset made by 'omnibench render'. AdamW + OneCycleLR (10% warm-up, "
                    "cosine), AMP on CUDA, gradient clipping, per-epoch CSV log and checkpoints in --out "
                    "(config.json first, then per save train_state.pt, last.safetensors, best.safetensors when "
                    "validated, log.csv); --out must be new, empty or a training run. Under torchrun "
                    "the same command trains data-parallel (DDP; NCCL on GPUs, gloo on CPU).")
    p.add_argument("--data", required=True, help="training dataset folder (manifest.json + shards/)")
    p.add_argument("--val-data", default=None, help="validation dataset folder; without it validation is "
                                                    "skipped unless --val-fraction holds out training scenes")
    p.add_argument("--recipe", default=None, choices=["paper"],
                   help="a training recipe: 'paper' = FastViDAR §IV (AdamW, lr 1e-4, batch 20, 20 epochs, "
                        "OneCycleLR 10%% warm-up + cosine, the paper's loss with C = 1, preset base, no "
                        "augmentation); prints what the paper leaves open and what was chosen. Options given "
                        "explicitly override it")
    p.add_argument("--out", required=True, help="run directory for checkpoints and logs")
    p.add_argument("--model-size", default=None, choices=["tiny", "small", "base"],
                   help="FastViDAR size, widths and depths of docs/model.md (default tiny; base with --recipe paper)")
    p.add_argument("--variant", default=None, choices=["aha", "no-global", "window", "full"],
                   help="attention variant: aha (the paper's; default), no-global, window or full")
    p.add_argument("--epochs", type=int, default=None, help="epochs of the one-cycle schedule (default 20)")
    p.add_argument("--batch-size", type=int, default=None, help="global batch size (groups per step, all processes; "
                                                                "default 20)")
    p.add_argument("--lr", type=float, default=None, help="peak learning rate of the one-cycle schedule (default 1e-4)")
    p.add_argument("--weight-decay", type=float, default=0.05, help="AdamW weight decay")
    p.add_argument("--height", type=int, default=None, help="resize groups to this ERP height (default: as stored)")
    p.add_argument("--val-fraction", type=float, default=None,
                   help="share of training scenes held out for validation when --val-data is absent (default 0: "
                        "nothing is held out)")
    p.add_argument("--grad-weight", type=float, default=0.5, help="lambda of the multi-scale gradient loss term")
    p.add_argument("--no-confidence-loss", action="store_const", const=True, default=None,
                   help="do not weight the loss by the predicted confidence (and drop its -alpha log C term; "
                        "always so with --recipe paper)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out where its last save left it; refused when the dataset's "
                        "content, the settings or the recipe differ from the run's")
    p.add_argument("--force", action="store_true",
                   help="with --resume: continue although the dataset, settings (lr, weight decay, loss, "
                        "augmentation, seed ...) or recipe changed; the change is recorded in config.json. "
                        "The network and the schedule's length can never change")
    p.add_argument("--seed", type=int, default=0, help="seed of weights, data order and augmentations")
    p.add_argument("--max-minutes", type=float, default=None,
                   help="stop (resumably) after this many minutes of training in this call; the summary then "
                        "says the run was cut short (default: none, the steps decide)")
    p.add_argument("--max-steps", type=int, default=None, help="stop (resumably) after this many steps")
    p.add_argument("--workers", type=int, default=0, help="DataLoader worker processes (0: load in the main process)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads per process (default: torch's)")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda | cuda:N")
    p.add_argument("--no-amp", action="store_true", help="disable mixed precision on CUDA")
    p.add_argument("--loss-space", choices=["metric", "log"], default=None,
                   help="metric: the paper's Huber loss on range in metres; log: the same loss on log range "
                        "(relative errors; what the demo recipe uses); default metric")
    p.add_argument("--huber-delta", type=float, default=None,
                   help="Huber delta (default 1.0 m for metric, 0.1 for log)")
    p.add_argument("--augment", default=None,
                   help="training-batch augmentations, comma-separated (mirror, color), or 'none' (default "
                        "mirror,color; none with --recipe paper)")
    p.add_argument("--override", action="append", default=[], metavar="KEY=JSON",
                   help="model setting override, e.g. --override channels=24 (repeatable)")
    add_output_options(p)
    p.set_defaults(func=run)


def _overrides(items) -> dict:
    from omnibench.cli._args import key_values

    out: dict = {}
    for k, v in key_values(items, "--override").items():
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


#: what an option left out means without a recipe
_DEFAULTS = dict(preset="tiny", variant="aha", epochs=20, batch_size=20, lr=1e-4, val_fraction=0.0,
                 loss_space="metric", augment=("mirror", "color"), confidence_loss=True)


def _explicit(args) -> dict:
    """The recipe-covered TrainConfig fields the command line gave explicitly."""
    given = {k: getattr(args, a) for k, a in (("preset", "model_size"), ("variant", "variant"), ("epochs", "epochs"),
                                              ("batch_size", "batch_size"), ("lr", "lr"),
                                              ("val_fraction", "val_fraction"), ("loss_space", "loss_space"))
             if getattr(args, a) is not None}
    if args.augment is not None:
        given["augment"] = tuple(a for a in args.augment.split(",") if a and a != "none")
    if args.no_confidence_loss:
        given["confidence_loss"] = False
    if args.huber_delta is not None:
        given["huber_delta"] = args.huber_delta
    return given


def config_from_args(args):
    """The TrainConfig the parsed command line asks for (recipe, then explicit options on top)."""
    from omnibench.recipes import get_recipe
    from omnibench.train.config import TrainConfig

    settings = dict(_DEFAULTS)
    if getattr(args, "recipe", None):
        settings.update(get_recipe(args.recipe).settings)
    given = _explicit(args)
    settings.update(given)
    if "huber_delta" not in given:
        settings["huber_delta"] = 0.1 if settings["loss_space"] == "log" else 1.0
    return TrainConfig(data=args.data, val_data=args.val_data, out=args.out, weight_decay=args.weight_decay,
                       height=args.height, grad_weight=args.grad_weight, resume=args.resume, seed=args.seed,
                       max_minutes=args.max_minutes, max_steps=args.max_steps, num_workers=args.workers,
                       num_threads=args.threads, device=args.device, amp=not args.no_amp,
                       model_overrides=_overrides(args.override), recipe=getattr(args, "recipe", None),
                       force=args.force, **settings)


def run(args) -> int:
    from omnibench.train.loop import train
    from omnibench.train.processes import dist_info

    cfg = config_from_args(args)
    main = dist_info()[1] == 0
    if args.recipe and main and not args.quiet:
        from omnibench.recipes import get_recipe, recipe_report

        recipe = get_recipe(args.recipe)
        over = {k: v for k, v in _explicit(args).items() if k in recipe.settings and recipe.settings[k] != v}
        print(recipe_report(recipe, over), flush=True)
    bar = LazyBar(main and show_progress(args), unit="step")

    def progress(ev):
        if ev["event"] == "step":
            bar.show(ev["step"], ev["total_steps"],
                     {"epoch": ev["epoch"], "loss": f"{ev['loss']:.4f}", "lr": f"{ev['lr']:.2e}"})
        elif ev["event"] == "epoch":
            va = ev.get("val_abs_rel")
            if main and not args.quiet:
                bar.write(f"epoch {ev['epoch']}: loss {ev['train_loss']:.4f}"
                          + (f", val AbsRel {va:.4f} RMSE {ev['val_rmse']:.3f} d1 {ev['val_delta1']:.3f}"
                             if va not in ("", None) else ""))

    with bar:
        res = train(cfg, progress=progress)
    if main and not args.quiet:
        print(f"validation: {res.validation}")
        if res.stopped_early:
            cap = (f"--max-minutes {args.max_minutes:g}" if res.stopped_by == "max_minutes"
                   else f"--max-steps {args.max_steps}")
            state = (f"cut short by {cap} at step {res.steps} of {res.total_steps}: the schedule is unfinished "
                     f"(continue with --resume)")
        else:
            state = f"finished: {res.steps}/{res.total_steps} steps"
        print(f"{state}; {res.epochs_done} epochs logged in {res.run_dir}/log.csv")
        if res.best_abs_rel is not None:
            print(f"best val AbsRel {res.best_abs_rel:.4f} -> {res.best_checkpoint}")
    if main:
        print(f"last checkpoint: {res.last_checkpoint}")
    return 0
