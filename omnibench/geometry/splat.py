"""The one splatting routine: 3D points -> an ERP image of a target camera (docs/design.md §6).

Used by ERP fusion (``omnibench.model.fusion``), the baseline adapters (point clouds -> ERP depth)
and point-cloud export. Frames and units: the points are given in the *target* camera frame
(OpenCV: +x right, +y down, +z forward), in metres; the output is that camera's ERP grid
(W = 2H, pixel centres at +0.5, ``omnibench.geometry.erp``), holding **range** (Euclidean distance
from the target camera centre, metres; 0 = empty).

Two footprint rules (``rule=``, :data:`SPLAT_RULES`), both vectorized torch (CPU or CUDA, no Python
loop over points or pixels), both a k x k footprint per point with k in {1, 3, 5, 7}, longitude
wrapping, rows beyond the poles dropped and an ``amin`` z-buffer deciding the nearest surface:

* ``"footprint"`` (omnibench's rule). k is the magnification of the point's *source* pixel seen from
  the target: with ``footprint="auto"`` k = the smallest odd number >= ``reference_range / range``
  (5 % slack: k = 1 up to 1.05, 3 up to 3.05, 5 up to 5.05, else 7; capped by ``max_footprint``),
  where ``reference_range`` is the point's range in the view it was sampled from (default: the
  median range), so a point seen from its own camera gets k = 1. The z-buffer winner's surface is
  the samples within ``rel_tolerance`` of the nearest range; ``range`` and ``values`` are their
  weighted mean (weight 1 / (1 + offset^2) of a footprint sample at pixel offset (du, dv), so a
  point's own pixel counts most). With ``normals`` each sample's range is where the target pixel's
  centre ray meets the point's tangent plane.
* ``"paper"`` (FastViDAR §III-C, "Distance-aware splatting on ERP"). k depends on the point's
  distance d = |p| only, monotone in 1/d (near - large, far - small): with x = (1 / d) * (H / 320)
  (1/d measured in pixels of the paper's 320-row ERP, so a footprint covers the same solid angle
  at any resolution), k = 7 if x >= 1 / ``PAPER_RANGES_M[0]``, 5 if x >= 1 / ``PAPER_RANGES_M[1]``,
  3 if x >= 1 / ``PAPER_RANGES_M[2]``, else 1. Depth is the bare ``amin`` (the nearest sample's
  range); ``values`` are the unweighted sum / count of the samples that pass the z-test (within
  ``rel_tolerance`` of the nearest range: the paper's "sum/count for color" restricted to the
  visible surface, so an occluded point does not bleed its colour). No normals.

Light hole filling is the caller's step (``omnibench.model.fusion``), the same for both rules.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from omnibench.errors import InputError
from omnibench.geometry import erp

_ALLOWED_K = (1, 3, 5, 7)

#: the footprint rules of :func:`splat_to_erp`
SPLAT_RULES = ("footprint", "paper")

#: the paper rule's default distance thresholds (metres, at the paper's 320-row ERP): k = 7 nearer than
#: the first, 5 nearer than the second, 3 nearer than the third, else 1. The paper gives none; these
#: fire only on surfaces within 0.5 m at 320 rows. ``omnibench eval --splat-ranges`` sets others, chosen
#: on training or validation data with benchmarks/bench_splat_ranges.py (benchmarks/RESULTS.md)
PAPER_RANGES_M = (0.125, 0.25, 0.5)

#: the ERP height at which :data:`PAPER_RANGES_M` hold (the paper's 640 x 320 input)
PAPER_HEIGHT = 320


@dataclass
class SplatResult:
    """Result of :func:`splat_to_erp` on the target camera's ERP grid ([H, W], W = 2H).

    range: [H, W] float32 range in metres from the target camera centre (0 = empty).
    count: [H, W] int32 number of accepted footprint samples (winning surface) per pixel.
    values: [H, W, C] float32 mean of the accepted samples' values, or None when none were given.
    hit: [H, W] bool, ``count > 0``.
    Arrays are numpy when the points were numpy, torch (on the points' device) when torch.
    """

    range: Any
    count: Any
    values: Any
    hit: Any


def footprint_sizes(ranges, reference_range, max_footprint: int = 7):
    """The ``footprint`` rule's k (odd, in {1, 3, 5, 7}, <= ``max_footprint``) per point.

    ``ranges`` [N] (metres, > 0) and ``reference_range`` (scalar or [N], metres) are torch tensors;
    k is the smallest odd integer >= ``reference_range / ranges`` - 0.05, clamped to [1, max_footprint].
    """
    import torch

    ratio = reference_range / ranges.clamp_min(1e-12)
    # the smallest odd k covering the magnified source pixel (5 % slack so a point seen from its own
    # camera, ratio 1, stays 1 x 1): <= 1.05 -> 1, (1.05, 3.05] -> 3, (3.05, 5.05] -> 5, above -> 7
    k = 2 * torch.ceil((ratio - 1.05) / 2.0).clamp_min(0).long() + 1
    return k.clamp(1, max_footprint)


def paper_footprint_sizes(ranges, height: int, ranges_m=PAPER_RANGES_M, max_footprint: int = 7):
    """The ``paper`` rule's k per point: from distance only, monotone in 1/d, k in {1, 3, 5, 7}.

    ``ranges`` [N] torch, metres (> 0) from the target camera; ``height`` the output ERP height;
    ``ranges_m`` three increasing distances (metres at :data:`PAPER_HEIGHT` rows) below which k is
    7, 5 and 3 (see the module docstring); k is capped by ``max_footprint``."""
    import torch

    if len(ranges_m) != 3 or not all(0 < a < b for a, b in zip(ranges_m, ranges_m[1:])) or ranges_m[0] <= 0:
        raise InputError(f"paper footprint: ranges_m must be three increasing positive distances, got {ranges_m!r}")
    inv = (float(height) / PAPER_HEIGHT) / ranges.clamp_min(1e-12)  # 1/d in 320-row pixels
    k = torch.ones_like(ranges, dtype=torch.long)
    for kk, d in zip((3, 5, 7), reversed(ranges_m)):  # 3 below the farthest threshold ... 7 below the nearest
        k = torch.where(inv >= 1.0 / d, torch.full_like(k, kk), k)
    return k.clamp(1, max_footprint)


def _as_torch(a, device=None, dtype=None):
    import torch

    if a is None:
        return None
    if isinstance(a, torch.Tensor):
        return a.to(device=device if device is not None else a.device, dtype=dtype or a.dtype)
    return torch.as_tensor(np.asarray(a), device=device, dtype=dtype)


@dataclass
class _Points:
    """The valid points of a splat call (torch, target frame, metres) and what travels with them."""

    xyz: Any            # [n, 3] kept points
    range: Any          # [n] |p|
    values: Any         # [n, C] float32 or None
    normals: Any        # [n, 3] or None
    pixel_base: Any     # [n] flat offset of each point's layer image, or None
    layers: int         # G images (1 without layers)
    keep: Any           # [N] bool: which input points were kept
    n_input: int


def _prepare_points(points, values, valid, layer, num_layers, normals) -> _Points:
    """Validate the inputs and keep the finite points with positive range (and ``valid``)."""
    import torch

    pts = _as_torch(points)
    if pts.ndim != 2 or pts.shape[-1] != 3:
        raise InputError(f"splat_to_erp: points must be [N, 3], got shape {tuple(pts.shape)}")
    device = pts.device
    pts = pts.to(torch.float64) if pts.dtype == torch.float64 else pts.float()
    n = pts.shape[0]
    vals = _as_torch(values, device=device, dtype=torch.float32)
    if vals is not None:
        if vals.ndim == 1:
            vals = vals[:, None]
        if vals.shape[0] != n:
            raise InputError(f"splat_to_erp: values has {vals.shape[0]} rows, points has {n}")
    rng = torch.linalg.vector_norm(pts, dim=-1)
    keep = torch.isfinite(pts).all(-1) & (rng > 0)
    if valid is not None:
        vmask = _as_torch(valid, device=device).reshape(-1).bool()
        if vmask.shape[0] != n:
            raise InputError(f"splat_to_erp: valid has {vmask.shape[0]} entries, points has {n}")
        keep &= vmask
    lay = None
    if layer is not None:
        if num_layers is None or int(num_layers) < 1:
            raise InputError("splat_to_erp: layer needs num_layers >= 1")
        lay = _as_torch(layer, device=device).reshape(-1).long()
        if lay.shape[0] != n:
            raise InputError(f"splat_to_erp: layer has {lay.shape[0]} entries, points has {n}")
        if bool(((lay < 0) | (lay >= int(num_layers))).any()):
            raise InputError(f"splat_to_erp: layer indices must lie in [0, {num_layers})")
    nrm = None
    if normals is not None:
        nrm = _as_torch(normals, device=device, dtype=pts.dtype)
        if tuple(nrm.shape) != (n, 3):
            raise InputError(f"splat_to_erp: normals must be [{n}, 3], got {tuple(nrm.shape)}")
        nrm = nrm[keep]
    return _Points(xyz=pts[keep], range=rng[keep], values=None if vals is None else vals[keep], normals=nrm,
                   pixel_base=None if lay is None else lay[keep], layers=1 if lay is None else int(num_layers),
                   keep=keep, n_input=n)


def _footprints(p: _Points, rule: str, footprint, max_footprint: int, reference_range, height: int,
                paper_ranges_m=None):
    """k [n] per kept point under ``rule`` (or the fixed ``footprint``)."""
    import torch

    if footprint != "auto":
        return torch.full_like(p.range, int(footprint), dtype=torch.long)
    if rule == "paper":
        return paper_footprint_sizes(p.range, height, PAPER_RANGES_M if paper_ranges_m is None else paper_ranges_m,
                                     max_footprint=max_footprint)
    if reference_range is None:
        ref = p.range.median() if p.range.numel() else p.range.new_tensor(1.0)
    else:
        ref = _as_torch(reference_range, device=p.range.device, dtype=p.range.dtype)
        if ref.ndim > 0:
            ref = ref.reshape(-1)
            if ref.shape[0] != p.n_input:
                raise InputError(f"splat_to_erp: reference_range has {ref.shape[0]} entries, points has "
                                 f"{p.n_input}")
            ref = ref[p.keep]
    return footprint_sizes(p.range, ref, max_footprint)


@dataclass
class _Samples:
    """Footprint samples: flat pixel index (within one layer), range, source point, weight."""

    flat: Any
    range: Any
    point: Any
    weight: Any


def _expand_footprints(p: _Points, k, height: int, width: int, weighted: bool) -> _Samples:
    """Every point over its k x k window, grouped by k (4 groups at most, so the expansion costs
    sum_k n_k * k^2 samples, not n * max_k^2). Longitude wraps; rows beyond the poles are dropped.
    ``weighted``: weight 1 / (1 + du^2 + dv^2) (the footprint rule), else 1."""
    import torch

    device = p.xyz.device
    u, v = erp.ray_to_pixel_index(p.xyz, height, width)
    su, sv, sidx, sw = [], [], [], []
    for kk in _ALLOWED_K:
        sel = torch.nonzero(k == kk).squeeze(1)
        if sel.numel() == 0:
            continue
        h = kk // 2
        off = torch.arange(-h, h + 1, device=device)
        dv, du = torch.meshgrid(off, off, indexing="ij")
        su.append(((u[sel, None] + du.reshape(1, -1)) % width).reshape(-1))
        sv.append((v[sel, None] + dv.reshape(1, -1)).reshape(-1))
        sidx.append(sel[:, None].expand(-1, kk * kk).reshape(-1))
        w = 1.0 / (1.0 + (du * du + dv * dv).to(p.range.dtype)) if weighted else torch.ones(
            kk, kk, dtype=p.range.dtype, device=device)
        sw.append(w.reshape(1, -1).expand(sel.numel(), -1).reshape(-1))
    if not su:
        empty = torch.zeros(0, dtype=torch.long, device=device)
        none = torch.zeros(0, dtype=p.range.dtype, device=device)
        return _Samples(empty, none, empty, none)
    su, sv, sidx, sw = torch.cat(su), torch.cat(sv), torch.cat(sidx), torch.cat(sw)
    inside = (sv >= 0) & (sv < height)
    su, sv, sidx, sw = su[inside], sv[inside], sidx[inside], sw[inside]
    return _Samples(flat=sv * width + su, range=p.range[sidx], point=sidx, weight=sw)


def _tangent_plane_ranges(p: _Points, s: _Samples, height: int, width: int):
    """Each sample's range along its target pixel's centre ray to its point's tangent plane; samples
    whose ray grazes the plane (|cos| < 0.2) or whose plane range is off the point's by more than 25 %
    (normals across depth edges) keep the point's range."""
    import torch

    rays = erp.ray_grid_torch(height, width, device=p.xyz.device, dtype=p.xyz.dtype).reshape(-1, 3)[s.flat]
    nn_ = p.normals[s.point]
    cos = (nn_ * rays).sum(-1)
    num = (nn_ * p.xyz[s.point]).sum(-1)
    norm = torch.linalg.vector_norm(nn_, dim=-1).clamp_min(1e-30)
    r_plane = num / torch.where(cos.abs() > 0, cos, torch.ones_like(cos))
    ok = (cos.abs() >= 0.2 * norm) & (r_plane > 0.8 * s.range) & (r_plane < 1.25 * s.range)
    return torch.where(ok, r_plane, s.range)


def _zbuffer(p: _Points, s: _Samples, npix: int, rel_tolerance: float, bare_min: bool):
    """amin z-buffer, then the samples within ``rel_tolerance`` of the winner: (range, count, values)
    flat [npix] / [npix, C]. ``bare_min``: range is the winner's (paper), else the accepted samples'
    weighted mean."""
    import torch

    device = s.range.device
    zbuf = torch.full((npix,), float("inf"), dtype=s.range.dtype, device=device)
    zbuf.scatter_reduce_(0, s.flat, s.range, reduce="amin", include_self=True)
    accept = s.range <= zbuf[s.flat] * (1.0 + rel_tolerance)
    fa, ra, wa = s.flat[accept], s.range[accept], s.weight[accept]
    count = torch.zeros(npix, dtype=torch.int32, device=device)
    count.index_add_(0, fa, torch.ones_like(fa, dtype=torch.int32))
    wsum = torch.zeros(npix, dtype=s.range.dtype, device=device)
    wsum.index_add_(0, fa, wa)
    hit = count > 0
    denom = wsum.clamp_min(1e-30)
    if bare_min:
        range_img = torch.where(hit, zbuf, torch.zeros_like(zbuf))
    else:
        rsum = torch.zeros(npix, dtype=s.range.dtype, device=device)
        rsum.index_add_(0, fa, ra * wa)
        range_img = torch.where(hit, rsum / denom, torch.zeros_like(rsum))
    val_img = None
    if p.values is not None:
        vsum = torch.zeros(npix, p.values.shape[1], dtype=torch.float32, device=device)
        vsum.index_add_(0, fa, p.values[s.point[accept]] * wa[:, None].float())
        val_img = vsum / denom[:, None].float()
    return range_img.to(torch.float32), count, val_img


def splat_to_erp(points, height: int, values=None, valid=None, footprint="auto", max_footprint: int = 7,
                 reference_range=None, rel_tolerance: float = 0.01, layer=None,
                 num_layers: int | None = None, normals=None, rule: str = "footprint",
                 paper_ranges_m=None) -> SplatResult:
    """Splat 3D points into the target camera's ERP image with a z-buffer (see module docstring).

    points: [N, 3] in the target camera frame (OpenCV), metres; numpy or torch.
    height: ERP height H of the output (W = 2H).
    values: optional [N, C] (or [N]) per-point values (e.g. colour, confidence) averaged over the
        winning surface's samples.
    valid: optional [N] bool; False points (and points with non-finite coordinates or range <= 0)
        are ignored.
    rule: ``"footprint"`` or ``"paper"`` (:data:`SPLAT_RULES`, see the module docstring).
    footprint: "auto" (k from the rule) or a fixed odd int in {1, 3, 5, 7}.
    max_footprint: largest k used by "auto" (1, 3, 5 or 7).
    reference_range: scalar or [N] metres for the footprint rule's "auto"; default the median range
        of the valid points. The paper rule ignores it (k from distance only).
    rel_tolerance: samples with range <= winner * (1 + rel_tolerance) belong to the winning surface.
    normals: optional [N, 3] surface normals at the points (target frame, any length; footprint rule
        only): each footprint sample's range is then where the target pixel's centre ray meets the
        point's tangent plane (sub-pixel exact on planar surfaces).
    paper_ranges_m: the paper rule's three distance thresholds (default :data:`PAPER_RANGES_M`).
    layer, num_layers: optional [N] int in [0, num_layers): splat G = num_layers independent images
        in one vectorized pass (e.g. the S views of a group, each with its own z-buffer); the
        outputs then get a leading [G] dimension.
    Returns a :class:`SplatResult` (numpy in -> numpy out, torch in -> torch out on the same device).
    """
    import torch

    if rule not in SPLAT_RULES:
        raise InputError(f"splat_to_erp: rule must be one of {SPLAT_RULES}, got {rule!r}")
    if max_footprint not in _ALLOWED_K:
        raise InputError(f"splat_to_erp: max_footprint must be one of {_ALLOWED_K}, got {max_footprint!r}")
    if footprint != "auto" and footprint not in _ALLOWED_K:
        raise InputError(f"splat_to_erp: footprint must be 'auto' or one of {_ALLOWED_K}, got {footprint!r}")
    if rule == "paper" and normals is not None:
        raise InputError("splat_to_erp: the paper rule takes no normals (bare amin depth); use rule='footprint'")
    is_numpy = not isinstance(points, torch.Tensor)
    height = int(height)
    width = erp.erp_width(height)

    p = _prepare_points(points, values, valid, layer, num_layers, normals)
    k = _footprints(p, rule, footprint, max_footprint, reference_range, height, paper_ranges_m)
    s = _expand_footprints(p, k, height, width, weighted=rule == "footprint")
    if p.normals is not None and s.range.numel():
        s.range = _tangent_plane_ranges(p, s, height, width)
    if p.pixel_base is not None:
        s.flat = s.flat + p.pixel_base[s.point] * (height * width)
    range_img, count, val_img = _zbuffer(p, s, p.layers * height * width, rel_tolerance, bare_min=rule == "paper")

    shape = (height, width) if p.pixel_base is None else (p.layers, height, width)
    if val_img is not None:
        val_img = val_img.reshape(*shape, val_img.shape[-1])
    res = SplatResult(range=range_img.reshape(shape), count=count.reshape(shape), values=val_img,
                      hit=(count > 0).reshape(shape))
    if is_numpy:
        res = SplatResult(range=res.range.cpu().numpy(), count=res.count.cpu().numpy(),
                          values=None if val_img is None else res.values.cpu().numpy(),
                          hit=res.hit.cpu().numpy())
    return res
