"""The one splatting routine: 3D points -> an ERP image of a target camera (docs/design.md §6).

Used by ERP fusion (``omnibench.model.fusion``), the baseline adapters (point clouds -> ERP depth)
and point-cloud export. Frames and units: the points are given in the *target* camera frame
(OpenCV: +x right, +y down, +z forward), in metres; the output is that camera's ERP grid
(W = 2H, pixel centres at +0.5, ``omnibench.geometry.erp``), holding **range** (Euclidean distance
from the target camera centre, metres; 0 = empty).

Algorithm (vectorized torch, CPU or CUDA, no Python loop over points or pixels):

1. each point's pixel is ``floor(erp.ray_to_pixel(p))``; its range is ``|p|``;
2. each point covers a k x k footprint centred on its pixel, k in {1, 3, 5, 7} (capped by
   ``max_footprint``). With ``footprint="auto"`` k is monotone in 1/range (near points large, far
   points small, as in the paper): k = the smallest odd number >= ``reference_range / range``
   (with 5 % slack: k = 1 up to 1.05, 3 up to 3.05, 5 up to 5.05, else 7). ``reference_range`` may be per
   point: pass each point's range *in the view it was sampled from* and the ratio is the
   magnification of that view's pixel seen from the target (a source pixel of the same angular
   size at source range r_s covers about r_s / r target pixels), so a point seen from its own
   camera gets k = 1. Without it the median point range is used. Columns wrap around (longitude
   is periodic); rows beyond the poles are dropped;
3. z-buffer: ``scatter_reduce_(..., "amin")`` of the footprint samples' ranges per pixel decides
   the winning (nearest) surface;
4. a second pass accepts the samples within ``rel_tolerance`` of the winner's range (the same
   surface); ``range`` and ``values`` are their weighted mean (sum / count with weight
   1 / (1 + offset^2) of a footprint sample at pixel offset (du, dv), so a point's own pixel counts
   most; less biased than the bare minimum on slanted surfaces and within ``rel_tolerance`` of it),
   ``count`` their number.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from omnibench.errors import InputError
from omnibench.geometry import erp

_ALLOWED_K = (1, 3, 5, 7)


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
    """Footprint k (odd, in {1, 3, 5, 7}, <= ``max_footprint``) per point, monotone in 1/range.

    ``ranges`` [N] (metres, > 0) and ``reference_range`` (scalar or [N], metres) are torch tensors;
    k is the smallest odd integer >= ``reference_range / ranges`` - 0.05, clamped to [1, max_footprint].
    """
    import torch

    ratio = reference_range / ranges.clamp_min(1e-12)
    # the smallest odd k covering the magnified source pixel (5 % slack so a point seen from its own
    # camera, ratio 1, stays 1 x 1): <= 1.05 -> 1, (1.05, 3.05] -> 3, (3.05, 5.05] -> 5, above -> 7
    k = 2 * torch.ceil((ratio - 1.05) / 2.0).clamp_min(0).long() + 1
    return k.clamp(1, max_footprint)


def _as_torch(a, device=None, dtype=None):
    import torch

    if a is None:
        return None
    if isinstance(a, torch.Tensor):
        return a.to(device=device if device is not None else a.device, dtype=dtype or a.dtype)
    return torch.as_tensor(np.asarray(a), device=device, dtype=dtype)


def splat_to_erp(points, height: int, values=None, valid=None, footprint="auto", max_footprint: int = 7,
                 reference_range=None, rel_tolerance: float = 0.01, layer=None,
                 num_layers: int | None = None, normals=None) -> SplatResult:
    """Splat 3D points into the target camera's ERP image with a z-buffer (see module docstring).

    points: [N, 3] in the target camera frame (OpenCV), metres; numpy or torch.
    height: ERP height H of the output (W = 2H).
    values: optional [N, C] (or [N]) per-point values (e.g. colour, confidence) averaged over the
        winning surface's samples.
    valid: optional [N] bool; False points (and points with non-finite coordinates or range <= 0)
        are ignored.
    footprint: "auto" (k from range, see module docstring) or a fixed odd int in {1, 3, 5, 7}.
    max_footprint: largest k used by "auto" (1, 3, 5 or 7).
    reference_range: scalar or [N] metres for "auto"; default the median range of the valid points.
    rel_tolerance: samples with range <= winner * (1 + rel_tolerance) belong to the winning surface.
    normals: optional [N, 3] surface normals at the points (target frame, any length). With them each
        footprint sample's range is where the target pixel's centre ray meets the point's tangent
        plane (sub-pixel exact on planar surfaces) instead of the point's own range; samples whose
        ray grazes the plane (|cos| < 0.2) or whose plane range differs from the point's by more than
        25 % (normals across depth edges) keep the point's range.
    layer, num_layers: optional [N] int in [0, num_layers): splat G = num_layers independent images
        in one vectorized pass (e.g. the S views of a group, each with its own z-buffer); the
        outputs then get a leading [G] dimension.
    Returns a :class:`SplatResult` (numpy in -> numpy out, torch in -> torch out on the same device).
    """
    import torch

    is_numpy = not isinstance(points, torch.Tensor)
    height = int(height)
    width = erp.erp_width(height)
    if max_footprint not in _ALLOWED_K:
        raise InputError(f"splat_to_erp: max_footprint must be one of {_ALLOWED_K}, got {max_footprint!r}")
    if footprint != "auto" and footprint not in _ALLOWED_K:
        raise InputError(f"splat_to_erp: footprint must be 'auto' or one of {_ALLOWED_K}, got {footprint!r}")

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
    groups = 1 if lay is None else int(num_layers)

    if footprint == "auto":
        if reference_range is None:
            ref = rng[keep].median() if bool(keep.any()) else rng.new_tensor(1.0)
        else:
            ref = _as_torch(reference_range, device=device, dtype=rng.dtype)
            if ref.ndim > 0:
                ref = ref.reshape(-1)
                if ref.shape[0] != n:
                    raise InputError(f"splat_to_erp: reference_range has {ref.shape[0]} entries, points has {n}")
                ref = ref[keep]
        r_keep = rng[keep]
        k = footprint_sizes(r_keep, ref, max_footprint)
    else:
        r_keep = rng[keep]
        k = torch.full_like(r_keep, int(footprint), dtype=torch.long)

    pk = pts[keep]
    u, v = erp.ray_to_pixel_index(pk, height, width)
    base = None if lay is None else lay[keep] * (height * width)
    vk = vals[keep] if vals is not None else None
    nk = None
    if normals is not None:
        nrm = _as_torch(normals, device=device, dtype=pk.dtype)
        if tuple(nrm.shape) != (n, 3):
            raise InputError(f"splat_to_erp: normals must be [{n}, 3], got {tuple(nrm.shape)}")
        nk = nrm[keep]

    # Expand every point over its k x k footprint. Points are grouped by k (4 groups at most), so the
    # expansion costs sum_k n_k * k^2 samples rather than n * max_k^2.
    su, sv, sr, sidx, sw = [], [], [], [], []
    for kk in _ALLOWED_K:
        sel = torch.nonzero(k == kk).squeeze(1)
        if sel.numel() == 0:
            continue
        h = kk // 2
        off = torch.arange(-h, h + 1, device=device)
        dv, du = torch.meshgrid(off, off, indexing="ij")
        uu = (u[sel, None] + du.reshape(1, -1)) % width  # longitude wraps
        vv = v[sel, None] + dv.reshape(1, -1)
        su.append(uu.reshape(-1))
        sv.append(vv.reshape(-1))
        sr.append(r_keep[sel, None].expand(-1, kk * kk).reshape(-1))
        sidx.append(sel[:, None].expand(-1, kk * kk).reshape(-1))
        # the sample's own pixel counts most: weight 1 / (1 + offset^2) in the surface average
        sw.append((1.0 / (1.0 + (du * du + dv * dv).to(r_keep.dtype))).reshape(1, -1).expand(sel.numel(), -1).reshape(-1))
    out_dtype = torch.float32
    if su:
        su, sv, sr, sidx, sw = torch.cat(su), torch.cat(sv), torch.cat(sr), torch.cat(sidx), torch.cat(sw)
        inside = (sv >= 0) & (sv < height)  # beyond the poles: dropped
        su, sv, sr, sidx, sw = su[inside], sv[inside], sr[inside], sidx[inside], sw[inside]
    else:
        su = sv = sidx = torch.zeros(0, dtype=torch.long, device=device)
        sr = sw = torch.zeros(0, dtype=rng.dtype, device=device)
    flat = sv * width + su
    if nk is not None and sr.numel():
        # range along the target pixel's centre ray to the point's tangent plane
        rays = erp.ray_grid_torch(height, width, device=device, dtype=pk.dtype).reshape(-1, 3)[flat]
        nn_ = nk[sidx]
        cos = (nn_ * rays).sum(-1)
        num = (nn_ * pk[sidx]).sum(-1)
        norm = torch.linalg.vector_norm(nn_, dim=-1).clamp_min(1e-30)
        r_plane = num / torch.where(cos.abs() > 0, cos, torch.ones_like(cos))
        ok = (cos.abs() >= 0.2 * norm) & (r_plane > 0.8 * sr) & (r_plane < 1.25 * sr)
        sr = torch.where(ok, r_plane, sr)
    if base is not None:
        flat = flat + base[sidx]
    npix = groups * height * width
    zbuf = torch.full((npix,), float("inf"), dtype=sr.dtype, device=device)
    zbuf.scatter_reduce_(0, flat, sr, reduce="amin", include_self=True)
    accept = sr <= zbuf[flat] * (1.0 + rel_tolerance)
    fa, ra, wa = flat[accept], sr[accept], sw[accept]
    count = torch.zeros(npix, dtype=torch.int32, device=device)
    count.index_add_(0, fa, torch.ones_like(fa, dtype=torch.int32))
    wsum = torch.zeros(npix, dtype=sr.dtype, device=device)
    wsum.index_add_(0, fa, wa)
    rsum = torch.zeros(npix, dtype=sr.dtype, device=device)
    rsum.index_add_(0, fa, ra * wa)
    hit = count > 0
    denom = wsum.clamp_min(1e-30)
    range_img = torch.where(hit, rsum / denom, torch.zeros_like(rsum)).to(out_dtype)

    val_img = None
    if vk is not None:
        c = vk.shape[1]
        vsum = torch.zeros(npix, c, dtype=torch.float32, device=device)
        vsum.index_add_(0, fa, vk[sidx[accept]] * wa[:, None].float())
        val_img = vsum / denom[:, None].float()

    shape = (height, width) if lay is None else (groups, height, width)
    if val_img is not None:
        val_img = val_img.reshape(*shape, val_img.shape[-1])
    res = SplatResult(range=range_img.reshape(shape), count=count.reshape(shape),
                      values=val_img, hit=hit.reshape(shape))
    if is_numpy:
        res = SplatResult(range=res.range.cpu().numpy(), count=res.count.cpu().numpy(),
                          values=None if val_img is None else res.values.cpu().numpy(),
                          hit=res.hit.cpu().numpy())
    return res
