"""Training recipes: named sets of :class:`omnibench.train.config.TrainConfig` settings (docs/model.md).

``paper``: what FastViDAR §IV states, and for everything it leaves open the choice omnibench makes,
each listed by :func:`recipe_report` (``omnibench train --recipe paper`` prints it). Settings given
explicitly (command line or caller) override the recipe.
"""

from __future__ import annotations

from dataclasses import dataclass

from omnibench.errors import InputError


@dataclass(frozen=True)
class Recipe:
    name: str
    description: str
    #: TrainConfig fields the recipe sets
    settings: dict
    #: (setting, value, source) rows: what the paper states and what omnibench chose where it is silent
    stated: tuple[tuple[str, str], ...]
    chosen: tuple[tuple[str, str, str], ...]


PAPER = Recipe(
    name="paper",
    description="FastViDAR §IV: AdamW, lr 1e-4, batch 20, 20 epochs, OneCycleLR (10 % warm-up, cosine), "
                "ERP-weighted Huber + multi-scale gradient loss weighted by the network's confidence C",
    settings=dict(preset="base", variant="aha", epochs=20, batch_size=20, lr=1e-4, warmup_pct=0.1,
                  loss_space="metric", huber_delta=1.0, confidence_loss=True, augment=(), val_fraction=0.0),
    stated=(
        ("optimizer", "AdamW"),
        ("learning rate", "1e-4 (peak of the one-cycle schedule)"),
        ("batch size", "20 groups (global, over every process)"),
        ("epochs", "20"),
        ("schedule", "OneCycleLR, 10 % warm-up, cosine annealing"),
        ("loss", "ERP cos(latitude)-weighted masked Huber data term (delta = 1) + lambda * multi-scale "
                 "gradient term, mean over the S views, each pixel weighted by a confidence C_s 'from the "
                 "network or set to 1' (§III-D): from the network here, so weighted fusion and the fused "
                 "confidence of §III-C have a trained C"),
        ("variant", "aha (window + frame + global attention), window 7 x 7, stage 4 with N4 = 2 layers"),
        ("input", "S = 4 ERP views at 640 x 320 (the dataset's stored size unless --height is given)"),
    ),
    chosen=(
        ("width / depth / heads", "preset base: C = 64 (512 at 1/32), L = 4 AHA blocks, 8 heads of 64, MLP "
                                  "ratio 4, conv blocks (2, 2, 3), DPT head 128", "docs/model.md, model/presets.py"),
        ("lambda (gradient term)", "0.5", "not given in the paper"),
        ("confidence regulariser", "-alpha * log C with alpha = 0.2 inside the data term (C >= 1 from the "
                                   "head); without a regulariser C * rho is minimised by the smallest C, so "
                                   "the head would learn nothing", "not given in the paper"),
        ("gradient scales R", "4", "not given in the paper"),
        ("loss space", "metric (range in metres), as the paper writes the loss", "paper's equations"),
        ("weight decay", "0.05", "not given in the paper"),
        ("gradient clipping", "max norm 1.0", "not given in the paper"),
        ("mixed precision", "bf16 autocast on CUDA (fp16 + GradScaler where bf16 is unsupported), off on CPU",
         "not given in the paper"),
        ("positional bias", "the model's pos_bias default (docs/model.md; --override pos_bias=learned|conv)",
         "paper: 'learnable positional bias', form not given"),
        ("augmentation", "none (pass --augment mirror,color to add it)", "not mentioned in the paper"),
        ("validation", "only with --val-data (or an explicit --val-fraction); nothing is held out otherwise",
         "not mentioned in the paper"),
        ("data order", "a seeded permutation per epoch; the incomplete last batch is dropped", "not given"),
    ),
)

RECIPES = {r.name: r for r in (PAPER,)}


def get_recipe(name: str) -> Recipe:
    try:
        return RECIPES[name]
    except KeyError:
        raise InputError(f"unknown training recipe {name!r}; choose one of {', '.join(RECIPES)}") from None


def recipe_report(recipe: Recipe, overridden: dict | None = None) -> str:
    """The text ``omnibench train --recipe`` prints: what the paper states, what it leaves open and
    what was chosen, and the recipe settings the caller overrode (``overridden``: field -> value)."""
    lines = [f"recipe {recipe.name}: {recipe.description}", "stated by the paper:"]
    lines += [f"  {k}: {v}" for k, v in recipe.stated]
    lines.append("left open by the paper, chosen here:")
    lines += [f"  {k}: {v}  [{src}]" for k, v, src in recipe.chosen]
    if overridden:
        lines.append("overridden on the command line: " + ", ".join(f"{k}={v!r}" for k, v in sorted(overridden.items())))
    return "\n".join(lines)
