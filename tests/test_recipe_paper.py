"""``train --recipe paper`` trains the confidence head, so weighted fusion has a trained C."""

from __future__ import annotations

import torch

from omnibench.model.loss import erp_depth_loss
from omnibench.recipes import get_recipe, recipe_report


def test_the_paper_recipe_weights_the_loss_by_the_networks_confidence():
    recipe = get_recipe("paper")
    assert recipe.settings["confidence_loss"] is True
    text = recipe_report(recipe, {"epochs": 1})
    stated = text[text.index("stated by the paper:"):text.index("left open by the paper, chosen here:")]
    chosen = text[text.index("left open by the paper, chosen here:"):text.index("overridden on the command line")]
    assert "from the network or set to 1" in stated
    assert "confidence regulariser" in chosen and "not given in the paper" in chosen
    assert "epochs=1" in text[text.index("overridden on the command line"):]


def test_the_confidence_term_reaches_the_confidence_head():
    """With the recipe's confidence loss the loss depends on C (its gradient w.r.t. C is non-zero), as
    the C = 1 loss cannot; so the head that predicts C is trained."""
    g = torch.Generator().manual_seed(0)
    target = 1.0 + 3.0 * torch.rand(1, 2, 8, 16, generator=g)
    pred = target * (1.0 + 0.2 * torch.randn(1, 2, 8, 16, generator=g))
    valid = torch.ones_like(target, dtype=torch.bool)
    conf = (1.0 + torch.rand(1, 2, 8, 16, generator=g)).requires_grad_(True)
    terms = erp_depth_loss(pred, target, valid, confidence=conf)
    assert float(terms.reg.abs()) > 0   # the confidence term is in the loss
    terms.total.backward()
    assert conf.grad is not None and float(conf.grad.abs().sum()) > 0
    plain = erp_depth_loss(pred, target, valid, confidence=None).total
    assert not torch.isclose(terms.total.detach(), plain)
