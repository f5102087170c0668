"""``omnibench demo``: the whole loop on a fresh machine — render, train, evaluate, report.

Steps (each reused when its output is already complete, so a second run only reprints the results):

1. render the ``demo-train`` and ``demo-test`` presets (built-in procedural scenes) with
   ``render_dataset`` (resumable: finished shards are kept);
2. train the ``tiny`` FastViDAR (``omnibench.train.loop.train``) with the recipe that
   ``benchmarks/bench_learning.py`` validated (``benchmarks/RESULTS.md (FastViDAR: complexity, latency, learning)`` §3): 4 epochs x 256
   steps of batch 4 on the 1024 demo-train groups, AdamW one-cycle peak lr 1e-3, the loss on log
   range (Huber delta 0.1), mirror + colour augmentation, one torch thread, no validation split
   (demo-test is the held-out set). The step count decides, so the numbers do not depend on the
   machine's speed; ``train_minutes`` (default none) caps the time of one call. A run that reached
   its planned steps (``demo_train.json``) is reused; an interrupted or cut-short one is resumed
   from ``train_state.pt`` (again under ``train_minutes``), and one still short of its steps is
   reported as cut short (:class:`DemoTraining`), its leaderboard rows noted so
   (:func:`omnibench.methods.fastvidar.training_cut_short`);
3. evaluate FastViDAR and every registered method that needs no weights (``sgbm``) on ``demo-test``
   under the paper's protocol (fused, mean fusion, per-method mask, scene averaging), with figures;
   FastViDAR also under the other three fusion strategies (nearest, weighted, and no fusion scored
   per view), so the demo's own fusion table (``tables/fusion.demo-test.md``) has every row;
4. write the leaderboard rows, the regenerated tables and the figures under ``root`` (default
   ``renders/demo/``, git-ignored). The demo data is not the paper's, so its rows fill tables of their
   own (``tables/<table>.demo-test.*``); the paper tables keep only the paper's rows and *missing*.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

from omnibench.errors import InputError, OmnibenchError

#: methods that run offline without weights, evaluated beside FastViDAR when registered
OFFLINE_BASELINES = ("sgbm",)

#: the fusion strategies FastViDAR is evaluated with (the paper's Table II rows); the first is the paper's
FUSIONS = ("mean", "nearest", "weighted", "none")


@dataclass
class DemoConfig:
    """Settings of the demo; the defaults take about 5 minutes on a 2-core CPU (benchmarks/RESULTS.md)."""

    root: str = "renders/demo"
    #: wall-clock cap of one call's training in minutes (None: none, the planned steps decide)
    train_minutes: float | None = None
    epochs: int = 4
    batch_size: int = 4
    lr: float = 1e-3
    loss_space: str = "log"
    huber_delta: float = 0.1
    augment: tuple[str, ...] = ("mirror", "color")
    #: torch threads for training (1 is several times faster than 2 on a loaded 2-core CPU)
    threads: int = 1
    seed: int = 0
    workers: int = 1
    figures: int = 4
    baselines: tuple[str, ...] = OFFLINE_BASELINES
    device: str = "cpu"
    #: RenderJob.from_options options over the presets (e.g. a smaller demo: max_scenes, groups_per_scene, height)
    render_overrides: dict = field(default_factory=dict)
    #: cap the training at this many steps (None: epochs x steps per epoch); a cap below the
    #: schedule's end leaves the training cut short, like ``train_minutes``
    max_steps: int | None = None


@dataclass
class DemoTraining:
    """Where the demo's training stands after a call.

    ``planned``: the one-cycle schedule's steps (epochs x steps per epoch); ``steps``: the steps
    trained so far, ``start``: those trained before this call; ``cut_short``: ``steps < planned``
    (``stopped_by`` names the cap: ``train_minutes`` or ``max_steps``); ``reused``: nothing to train."""

    steps: int
    planned: int
    start: int
    reused: bool
    stopped_by: str | None = None

    @property
    def cut_short(self) -> bool:
        return self.steps < self.planned

    def describe(self, cfg: "DemoConfig") -> str:
        """One line for the summary: reused, done, or cut short with the step reached and planned."""
        if not self.cut_short:
            if self.reused:
                return f"reused ({self.steps}/{self.planned} steps)"
            return f"done ({self.steps}/{self.planned} steps" + (f", from step {self.start})" if self.start else ")")
        cap = {"train_minutes": f"--train-minutes {cfg.train_minutes:g}" if cfg.train_minutes is not None else "",
               "max_steps": f"max_steps {cfg.max_steps}"}.get(self.stopped_by or "", "")
        return (f"CUT SHORT at step {self.steps} of {self.planned}" + (f" by {cap}" if cap else "") +
                " — its numbers are not the demo's; run the demo again to continue the training")


@dataclass
class DemoResult:
    root: Path
    train_dir: Path
    test_dir: Path
    run_dir: Path
    eval_dir: Path
    leaderboard: Path
    tables: list[Path]
    figures: list[Path]
    rows: list[dict]
    training: DemoTraining
    reused: dict[str, bool] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)


#: progress(step, done, total, message) — step in render-train, render-test, train, eval:<method>
DemoProgress = Callable[[str, int, int | None, str], None]


def _render(preset: str, out: Path, cfg: DemoConfig, progress: DemoProgress | None) -> bool:
    from omnibench.generate.job import RenderJob
    from omnibench.generate.pipeline import render_dataset

    def cb(ev):
        if progress:
            progress(f"render {preset}", ev.groups_done, ev.groups_total, ev.kind)

    job = RenderJob.from_options(str(out), preset=preset, seed=cfg.seed, workers=cfg.workers, **cfg.render_overrides)
    summary = render_dataset(job, progress=cb)
    if not summary.ok:
        raise OmnibenchError(f"demo: rendering {preset} into {out} failed for scenes "
                             f"{[f.get('scene_id', f) for f in summary.failed_scenes]}; see {summary.manifest_path}")
    return summary.groups_rendered == 0


def _train(train_dir: Path, run_dir: Path, cfg: DemoConfig, progress: DemoProgress | None) -> DemoTraining:
    from omnibench.fs.atomic import atomic_write_text
    from omnibench.train.config import TrainConfig
    from omnibench.train.loop import train

    marker = run_dir / "demo_train.json"
    # what defines the trained model; train_minutes does not (it only decides how far one call gets)
    settings = {"preset": "tiny", "variant": "aha", "epochs": cfg.epochs, "batch_size": cfg.batch_size,
                "lr": cfg.lr, "seed": cfg.seed, "max_steps": cfg.max_steps, "loss_space": cfg.loss_space,
                "huber_delta": cfg.huber_delta, "augment": list(cfg.augment)}
    start = 0
    if marker.exists():
        try:
            done = json.loads(marker.read_text())
            if not isinstance(done, dict):
                raise ValueError("not a JSON object")
        except (OSError, UnicodeDecodeError, ValueError) as e:
            raise OmnibenchError(f"demo: {marker} is unreadable ({e}); delete {run_dir} or pass another --root") from e
        if done.get("settings") != settings:
            raise OmnibenchError(f"demo: {run_dir} holds a training run with other settings "
                                 f"({done.get('settings')}); delete it or pass another --root")
        start = int(done.get("steps") or 0)
        finished = done.get("steps") == done.get("total_steps") and not done.get("stopped_early")
        if finished and (run_dir / "last.safetensors").exists():
            return DemoTraining(start, int(done["total_steps"]), start, reused=True)
    # train_state.pt is the run's commit (weights included); last.safetensors is rewritten from it on resume
    resume = (run_dir / "train_state.pt").exists()
    if marker.exists() and not resume:
        raise OmnibenchError(f"demo: {run_dir} holds a cut-short training run without train_state.pt to "
                             f"continue it from; delete it or pass another --root")
    tc = TrainConfig(data=str(train_dir), out=str(run_dir), preset="tiny", variant="aha", epochs=cfg.epochs,
                     batch_size=cfg.batch_size, lr=cfg.lr, seed=cfg.seed, max_minutes=cfg.train_minutes,
                     resume=resume, device=cfg.device, max_steps=cfg.max_steps, val_fraction=0.0,
                     loss_space=cfg.loss_space, huber_delta=cfg.huber_delta, augment=tuple(cfg.augment),
                     num_threads=cfg.threads)

    def cb(ev: dict):
        if progress and ev.get("event") == "step":
            progress("train", int(ev["step"]), int(ev["total_steps"]),
                     f"epoch {ev.get('epoch')} loss {float(ev.get('loss', float('nan'))):.3f}")

    res = train(tc, progress=cb)
    stopped_by = {"max_minutes": "train_minutes", "max_steps": "max_steps"}.get(res.stopped_by or "")
    atomic_write_text(marker, json.dumps({"settings": settings, "train_minutes": cfg.train_minutes,
                                          "steps": res.steps, "total_steps": res.total_steps,
                                          "epochs_done": res.epochs_done, "stopped_early": res.stopped_early,
                                          "stopped_by": stopped_by, "validation": res.validation}, indent=2))
    return DemoTraining(res.steps, res.total_steps, start, reused=False, stopped_by=stopped_by)


def run_demo(cfg: DemoConfig = DemoConfig(), progress: DemoProgress | None = None) -> DemoResult:
    """Run (or finish, or just re-report) the demo; see the module docstring."""
    from omnibench.eval.runner import run_eval
    from omnibench.eval.leaderboard import read_leaderboard
    from omnibench.eval.protocol import EvalConfig
    from omnibench.eval.tables import REFERENCE_PATH, load_reference, write_tables
    from omnibench.methods.registry import available_methods

    tm = cfg.train_minutes
    if tm is not None and (isinstance(tm, bool) or not isinstance(tm, (int, float)) or not 0 < tm < float("inf")):
        raise InputError(f"demo: --train-minutes must be a positive number of minutes, got {tm!r}")
    root = Path(cfg.root)
    train_dir, test_dir = root / "demo-train", root / "demo-test"
    run_dir, eval_dir = root / "run-tiny-aha", root / "eval"
    lb = root / "leaderboard.csv"
    reused = {"render-train": _render("demo-train", train_dir, cfg, progress),
              "render-test": _render("demo-test", test_dir, cfg, progress)}
    training = _train(train_dir, run_dir, cfg, progress)
    reused["train"] = training.reused
    # a checkpoint trained further in this call replaces the one earlier evaluations scored
    recompute = training.steps != training.start
    known = available_methods()
    methods = ["fastvidar"] + [b for b in cfg.baselines if b in known]
    skipped = {b: "not registered" for b in cfg.baselines if b not in known}
    rows: list[dict] = []
    figures: list[Path] = []
    # the paper's protocol: fused, per-method mask, scene averaging; mean fusion first (with figures)
    runs = [("fastvidar", f) for f in FUSIONS] + [(b, "mean") for b in methods[1:]]
    for name, fusion in runs:
        label = name if fusion == "mean" else f"{name}-{fusion}"

        def cb(done, total, gid, _n=label):
            if progress:
                progress(f"eval {_n}", done, total, gid)

        ec = EvalConfig(split="test", fusion=fusion)
        try:
            res, r = run_eval([name], test_dir, eval_dir / label, ec,
                              {"checkpoint": str(run_dir), "device": cfg.device},
                              leaderboard=lb, figures=cfg.figures if fusion == "mean" else 0, progress=cb,
                              force=recompute and name == "fastvidar")
        except OmnibenchError as e:
            if name == "fastvidar":
                raise
            skipped[name] = str(e)
            continue
        reused[f"eval {label}"] = res.n_groups_computed == 0
        rows.extend(r)
        figures.extend(res.figures)
    # the demo's tables hold what this run measured beside the paper's numbers; no timings were taken
    tables = write_tables(root / "tables", read_leaderboard(lb), load_reference(REFERENCE_PATH), [])
    return DemoResult(root, train_dir, test_dir, run_dir, eval_dir, lb, tables, figures, rows, training, reused,
                      skipped)


def demo_config_dict(cfg: DemoConfig) -> dict[str, Any]:
    return asdict(cfg)
