"""ERP-weighted loss: zero for a perfect prediction, cos(phi) row weights, masked pixels contribute
nothing, Huber values by hand, the confidence regulariser, and gradients flow to the network."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from omnibench.geometry import erp
from omnibench.model.loss import erp_depth_loss


pytestmark = pytest.mark.usefixtures("one_torch_thread")



def _target(b=1, s=2, h=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    return 1.0 + 4.0 * torch.rand(b, s, h, 2 * h, generator=g)


def test_zero_for_perfect_prediction():
    t = _target()
    v = torch.ones_like(t, dtype=torch.bool)
    terms = erp_depth_loss(t.clone(), t, v)
    assert float(terms.total) == 0.0 and float(terms.grad) == 0.0


def test_row_weights_are_cos_phi():
    h = 16
    t = torch.full((1, 1, h, 2 * h), 2.0)
    v = torch.ones_like(t, dtype=torch.bool)
    losses = []
    for row in (0, 5, 8):
        p = t.clone()
        p[..., row, 3] += 0.5  # one pixel off by 0.5 m: Huber = 0.125
        losses.append(float(erp_depth_loss(p, t, v, grad_weight=0.0).total))
    phi = [math.pi * (0.5 - (r + 0.5) / h) for r in (0, 5, 8)]  # by hand, docs/design.md §3
    norm = 2 * h * np.cos([math.pi * (0.5 - (r + 0.5) / h) for r in range(h)]).sum()
    for l, f in zip(losses, phi):
        assert l == pytest.approx(0.125 * math.cos(f) / norm, rel=1e-5)
    np.testing.assert_allclose(erp.row_weights(h)[[0, 5, 8]], np.cos(phi))


def test_huber_delta_one_by_hand():
    t = torch.full((1, 1, 4, 8), 3.0)
    v = torch.ones_like(t, dtype=torch.bool)
    p = t + 2.0  # |r| = 2 > delta: rho = delta * (|r| - delta / 2) = 1.5 everywhere, gradients match
    assert float(erp_depth_loss(p, t, v).total) == pytest.approx(1.5, rel=1e-6)
    p = t + 0.4  # rho = r^2 / 2
    assert float(erp_depth_loss(p, t, v).total) == pytest.approx(0.08, rel=1e-5)


def test_masked_pixels_contribute_nothing():
    t = _target()
    v = torch.rand(t.shape, generator=torch.Generator().manual_seed(1)) > 0.3
    p = t + 0.3 * torch.randn(t.shape, generator=torch.Generator().manual_seed(2))
    base = erp_depth_loss(p, t, v)
    p2, t2 = p.clone(), t.clone()
    p2[~v] = 1000.0
    t2[~v] = float("nan")  # invalid GT may hold anything
    other = erp_depth_loss(p2, t2, v)
    assert float(other.total) == pytest.approx(float(base.total), rel=1e-6)
    assert float(other.grad) == pytest.approx(float(base.grad), rel=1e-6)
    # a view with no valid pixel is skipped, not averaged in as 0
    v3 = v.clone()
    v3[:, 1] = False
    one = erp_depth_loss(p[:, :1], t[:, :1], v[:, :1])
    assert float(erp_depth_loss(p, t, v3).total) == pytest.approx(float(one.total), rel=1e-6)


def test_gradient_term_sees_structure_the_data_term_misses():
    t = _target()
    v = torch.ones_like(t, dtype=torch.bool)
    shifted = erp_depth_loss(t + 0.2, t, v)  # constant offset: no gradient error
    noisy = t + 0.2 * torch.sign(torch.randn(t.shape, generator=torch.Generator().manual_seed(3)))
    rough = erp_depth_loss(noisy, t, v)
    assert float(shifted.grad) < 1e-10 < float(rough.grad)
    assert float(shifted.data) == pytest.approx(float(rough.data), rel=1e-6)


def test_confidence_regulariser_and_gradients_flow():
    from omnibench.model import build_model

    torch.manual_seed(0)
    m = build_model("tiny", "aha", channels=8, heads=2)
    x = torch.rand(1, 2, 3, 32, 64)
    t = _target(1, 2, 32)
    v = torch.ones_like(t, dtype=torch.bool)
    out = m(x)
    terms = erp_depth_loss(out["depth"], t, v, out["confidence"])
    assert float(terms.reg.detach()) < 0  # -alpha * log C with C >= 1
    terms.total.backward()
    grads = [p.grad for p in m.parameters() if p.requires_grad]
    assert all(g is not None for g in grads)
    assert sum(float(g.abs().sum()) for g in grads) > 0
    assert float(m.stem[0][0].weight.grad.abs().sum()) > 0 and float(m.cam_embed.grad.abs().sum()) > 0
    # with confidence, the optimum C is alpha / rho: small residual -> confidence pushed up
    c = torch.full_like(t, 2.0, requires_grad=True)
    erp_depth_loss(t + 0.01, t, v, c, alpha=0.2).total.backward()
    assert float(c.grad.mean()) < 0
    c2 = torch.full_like(t, 2.0, requires_grad=True)
    erp_depth_loss(t + 3.0, t, v, c2, alpha=0.2).total.backward()
    assert float(c2.grad.mean()) > 0
