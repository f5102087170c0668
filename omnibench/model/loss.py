"""ERP-weighted depth loss (paper §III-D, docs/design.md §6).

Per view s (range maps in metres on the view's ERP grid, rows weighted by w(v) = cos phi(v) from
``erp.row_weights``):

* data term  L_data = sum_{u,v} w M C rho(D^ - D) / sum w M, rho = Huber(delta = 1);
* gradient term L_grad = 1/R sum_r sum w_r M_r C_r [rho(dx D^_r - dx D_r) + rho(dy D^_r - dy D_r)] / sum w_r M_r
  at scales r = 0..R-1 (subsampling by 2^r in u and v; w_r are the weights of the sampled rows, i.e.
  the same cos phi weights; finite differences wrap in longitude; a difference counts only where
  both of its pixels are valid);
* L = mean over views (and the batch) of L_data + lambda_grad * L_grad.

The paper writes plain sums; dividing by the view's valid weight keeps the loss independent of
resolution and of how much of a view is valid (a view with no valid pixel is skipped).

Confidence: with ``confidence`` C (>= 1 from the network head) the data and gradient terms are
weighted by C and the regulariser -alpha * log C is added inside the data term's weighted mean:
without it minimising C * rho would drive C to its lower bound; with it the optimum is
C = max(1, alpha / rho), large where the residual is small. ``confidence=None`` means C = 1 and no
regulariser (so a perfect prediction has loss exactly 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from omnibench.geometry import erp


@dataclass
class LossTerms:
    """Scalar tensors: ``total`` (what is minimised), ``data``, ``grad`` (before lambda), ``reg``."""

    total: torch.Tensor
    data: torch.Tensor
    grad: torch.Tensor
    reg: torch.Tensor


def _huber(x, delta):
    return F.huber_loss(x, torch.zeros_like(x), reduction="none", delta=delta)


def erp_depth_loss(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor, confidence=None,
                   grad_weight: float = 0.5, scales: int = 4, delta: float = 1.0,
                   alpha: float = 0.2) -> LossTerms:
    """The loss above. pred, target, valid (bool), confidence: [B, S, H, W] (or [S, H, W]); metres."""
    if pred.ndim == 3:
        pred, target, valid = pred[None], target[None], valid[None]
        confidence = None if confidence is None else confidence[None]
    b, s, h, w = pred.shape
    pred = pred.float()
    target = target.float()
    m = valid.bool() & torch.isfinite(target)
    target = torch.where(m, target, torch.zeros_like(target))
    mf = m.float()
    wrow = torch.as_tensor(erp.row_weights(h), dtype=torch.float32, device=pred.device)
    c = None if confidence is None else confidence.float()

    wm = wrow[:, None] * mf  # [B, S, H, W]
    norm = wm.sum((-1, -2))  # [B, S]
    has = norm > 0
    safe = norm.clamp_min(1e-12)
    res = _huber(torch.where(m, pred - target, torch.zeros_like(pred)), delta)
    if c is None:
        data = (wm * res).sum((-1, -2)) / safe
        reg = torch.zeros_like(data)
    else:
        data = (wm * c * res).sum((-1, -2)) / safe
        reg = (wm * (-alpha * torch.log(c))).sum((-1, -2)) / safe

    grad = torch.zeros_like(data)
    used = 0
    for r in range(max(0, int(scales))):  # R scales (a handful), not a loop over pixels
        st = 2 ** r
        if h // st < 2 or w // st < 2:
            break
        p_r, t_r, m_r = pred[..., ::st, ::st], target[..., ::st, ::st], mf[..., ::st, ::st]
        w_r = wrow[::st][:, None]
        c_r = torch.ones_like(p_r) if c is None else c[..., ::st, ::st]
        # longitude differences wrap around the seam; latitude differences stop at the poles
        dxp = torch.roll(p_r, -1, -1) - p_r
        dxt = torch.roll(t_r, -1, -1) - t_r
        mx = m_r * torch.roll(m_r, -1, -1)
        dyp, dyt = p_r[..., 1:, :] - p_r[..., :-1, :], t_r[..., 1:, :] - t_r[..., :-1, :]
        my = m_r[..., 1:, :] * m_r[..., :-1, :]
        gx = (w_r * mx * c_r * _huber(dxp - dxt, delta) * mx).sum((-1, -2))
        gy = (w_r[:-1] * my * c_r[..., :-1, :] * _huber(dyp - dyt, delta) * my).sum((-1, -2))
        nr = (w_r * m_r).sum((-1, -2)).clamp_min(1e-12)
        grad = grad + (gx + gy) / nr
        used += 1
    grad = grad / max(1, used)

    per_view = data + reg + grad_weight * grad
    hf = has.float()
    cnt = hf.sum().clamp_min(1.0)

    def avg(x):
        return (x * hf).sum() / cnt

    return LossTerms(total=avg(per_view), data=avg(data), grad=avg(grad), reg=avg(reg))
