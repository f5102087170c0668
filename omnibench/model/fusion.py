"""ERP fusion of a group's per-view depth into view 0's ERP (paper §III-C, docs/design.md §6), and PLY export.

Frames and units: ``depth[s]`` is range (metres) along the ERP rays of view s's own camera (OpenCV
frame, ``erp.ray_grid``); ``T_ref_cam[s]`` maps view s's camera frame into the reference (view 0)
camera frame (``p_ref = T_ref_cam[s] @ p_s``; view 0 = identity). Everything fused lives on view 0's
ERP grid and is range from view 0's camera centre.

Steps (vectorized torch over views and pixels; CPU or CUDA):

1. points p = R_s (D_s d) + t_s in view 0's frame; each point carries its view's FOV-mask bit, its
   confidence and colour;
2. all views are splatted in one pass by ``omnibench.geometry.splat.splat_to_erp`` (one z-buffer per
   view) under ``splat``: ``"footprint"`` (the default; k x k footprint from each point's source
   range as reference, so k grows where a view's pixel is magnified in view 0's ERP; and, with
   ``surface_aware``, each point carries its surface normal from its view's range map, so a
   footprint sample's range is that of the local tangent plane along the target pixel's ray, not
   the point's own range) or ``"paper"`` (the paper's rule: k from the distance to view 0 only,
   bare ``amin`` depth, sum/count values, no normals);
3. light hole filling per view: an empty pixel with >= 4 of its 8 neighbours hit takes their mean
   (one pass, longitude wraps);
4. a view *covers* a target pixel where its reprojected FOV mask (the splatted mask bits, majority
   vote) is set; over the covering views: ``mean`` (the paper's default: masked mean, Eq. 14),
   ``nearest`` (the smallest range wins: the closest surface; its confidence and colour go with it),
   ``weighted`` (confidence-weighted mean). Fused confidence: mean / the nearest view's / the
   confidence-weighted mean of the confidences. Pixels covered by no view are 0 (``uncovered="drop"``,
   the paper's Eq. 14 with max(1, sum M)), or (``uncovered="all"``) fused over every view whose
   whole-sphere prediction reaches them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from omnibench.errors import InputError
from omnibench.geometry import erp
from omnibench.geometry.splat import SPLAT_RULES, splat_to_erp

STRATEGIES = ("mean", "nearest", "weighted")


@dataclass
class FusionResult:
    """Fused prediction on view 0's ERP grid ([H, W], W = 2H). numpy in -> numpy out, torch -> torch.

    depth: [H, W] float32 range from view 0's camera (metres), 0 where nothing was fused.
    confidence: [H, W] float32 fused confidence (0 where nothing was fused).
    rgb: [H, W, 3] float32 fused colour (input units) or None.
    coverage: [H, W] bool, pixels that received a fused value.
    view_depth: [S, H, W] each view's reprojected range (0 = empty); view_mask: [S, H, W] bool,
        where each view covers the pixel (its reprojected FOV, hit).
    """

    depth: Any
    confidence: Any
    rgb: Any
    coverage: Any
    view_depth: Any
    view_mask: Any


def view_points(depth, T_ref_cam):
    """Per-view points in view 0's frame. depth [S, H, W] range (m), T_ref_cam [S, 4, 4] -> [S, H, W, 3].

    Torch in, torch out (on depth's device); p = R_s (D_s d) + t_s with d from ``erp.ray_grid_torch``.
    """
    import torch

    s, h, w = depth.shape
    rays = erp.ray_grid_torch(h, w, device=depth.device, dtype=torch.float32)
    T = T_ref_cam.to(device=depth.device, dtype=torch.float32)
    local = depth[..., None].float() * rays[None]
    return torch.einsum("sij,shwj->shwi", T[:, :3, :3], local) + T[:, None, None, :3, 3]


def view_normals(points):
    """Surface normals (unnormalised) of per-view point maps [S, H, W, 3] (any frame; same frame out).

    Tangents along the ERP columns (longitude wraps) and rows are one-sided differences, the side
    with the smaller step, so a normal is not taken across a depth edge."""
    import torch

    def tangent(p, dim, wrap):
        if wrap:
            fwd = torch.roll(p, -1, dim) - p
            bwd = p - torch.roll(p, 1, dim)
        else:
            n = p.shape[dim]
            d = torch.diff(p, dim=dim)
            fwd = torch.cat([d, d.narrow(dim, n - 2, 1)], dim)  # last row: backward difference
            bwd = torch.cat([d.narrow(dim, 0, 1), d], dim)      # first row: forward difference
        use_f = fwd.norm(dim=-1, keepdim=True) <= bwd.norm(dim=-1, keepdim=True)
        return torch.where(use_f, fwd, bwd)

    tu = tangent(points, 2, True)
    tv = tangent(points, 1, False)
    return torch.linalg.cross(tu, tv, dim=-1)


def _fill_holes(values, hit, min_neighbors: int = 4):
    """One pass of neighbour-mean filling. values [S, C, H, W], hit [S, H, W] bool -> filled copies."""
    import torch
    import torch.nn.functional as F

    s, c, h, w = values.shape
    kernel = torch.ones(1, 1, 3, 3, dtype=values.dtype, device=values.device)
    kernel[..., 1, 1] = 0

    def neigh_sum(x):  # x [N, 1, H, W]; longitude wraps, rows beyond the poles are empty
        x = F.pad(x, (1, 1, 0, 0), mode="circular")
        x = F.pad(x, (0, 0, 1, 1))
        return F.conv2d(x, kernel)

    hf = hit.to(values.dtype)[:, None]
    n = neigh_sum(hf)
    sums = neigh_sum((values * hf).reshape(s * c, 1, h, w)).reshape(s, c, h, w)
    fill = (~hit) & (n[:, 0] >= min_neighbors)
    filled = torch.where(fill[:, None], sums / n.clamp_min(1), values)
    return filled, hit | fill


def fuse_views(depth, T_ref_cam, fov_mask, confidence=None, rgb=None, strategy: str = "mean",
               fill_holes: bool = True, footprint="auto", max_footprint: int = 7,
               uncovered: str = "drop", surface_aware: bool = True, splat: str = "footprint",
               paper_ranges_m=None) -> FusionResult:
    """Fuse S per-view range maps into view 0's ERP (see the module docstring for frames and steps).

    depth [S, H, W] range (m, 0 = invalid); T_ref_cam [S, 4, 4] (view s -> view 0); fov_mask
    [S, H, W] bool (each view's own FOV on its own ERP grid); confidence [S, H, W] (> 0) or None
    (= 1); rgb [S, H, W, 3] or None; strategy "mean" | "nearest" | "weighted".
    surface_aware: pass each point's surface normal (from its view's range map, ``view_normals``) to
    the splat so footprint samples get the range of the local tangent plane (sub-pixel accurate);
    footprint rule only. splat: ``"footprint"`` | ``"paper"`` (``omnibench.geometry.splat.SPLAT_RULES``);
    paper_ranges_m: the paper rule's distance thresholds (default ``splat.PAPER_RANGES_M``).
    """
    import torch

    if strategy not in STRATEGIES:
        raise InputError(f"fuse_views: unknown strategy {strategy!r}; choose one of {list(STRATEGIES)}")
    if splat not in SPLAT_RULES:
        raise InputError(f"fuse_views: unknown splat rule {splat!r}; choose one of {list(SPLAT_RULES)}")
    if uncovered not in ("drop", "all"):
        raise InputError(f"fuse_views: uncovered must be 'drop' or 'all', got {uncovered!r}")
    is_numpy = not isinstance(depth, torch.Tensor)
    D = torch.as_tensor(np.asarray(depth)) if is_numpy else depth
    dev = D.device
    D = D.float()
    if D.ndim != 3:
        raise InputError(f"fuse_views: depth must be [S, H, W], got {tuple(D.shape)}")
    s, h, w = D.shape
    T = torch.as_tensor(np.asarray(T_ref_cam) if not isinstance(T_ref_cam, torch.Tensor) else T_ref_cam,
                        device=dev, dtype=torch.float32)
    M = torch.as_tensor(np.asarray(fov_mask) if not isinstance(fov_mask, torch.Tensor) else fov_mask,
                        device=dev).bool()
    if tuple(T.shape) != (s, 4, 4) or tuple(M.shape) != (s, h, w):
        raise InputError(f"fuse_views: expected T_ref_cam [{s}, 4, 4] and fov_mask [{s}, {h}, {w}], got "
                         f"{tuple(T.shape)} and {tuple(M.shape)}")
    C = (torch.ones_like(D) if confidence is None else
         torch.as_tensor(np.asarray(confidence) if is_numpy else confidence, device=dev).float())
    cols = [C.reshape(s, -1, 1), M.float().reshape(s, -1, 1)]
    if rgb is not None:
        R = torch.as_tensor(np.asarray(rgb) if not isinstance(rgb, torch.Tensor) else rgb, device=dev).float()
        if tuple(R.shape) != (s, h, w, 3):
            raise InputError(f"fuse_views: rgb must be [{s}, {h}, {w}, 3], got {tuple(R.shape)}")
        cols.append(R.reshape(s, -1, 3))
    vals = torch.cat(cols, -1).reshape(s * h * w, -1)

    pmap = view_points(D, T)
    pts = pmap.reshape(-1, 3)
    valid = (D > 0) & torch.isfinite(D)
    normals = view_normals(pmap).reshape(-1, 3) if (surface_aware and splat == "footprint") else None
    layer = torch.arange(s, device=dev).repeat_interleave(h * w)
    sp = splat_to_erp(pts, h, values=vals, valid=valid.reshape(-1), footprint=footprint,
                      max_footprint=max_footprint, reference_range=D.reshape(-1), layer=layer, num_layers=s,
                      normals=normals, rule=splat, paper_ranges_m=paper_ranges_m)
    rng = sp.range  # [S, H, W]
    chan = torch.cat([rng[:, None], sp.values.permute(0, 3, 1, 2)], 1)  # [S, 1 + C, H, W]
    hit = sp.hit
    if fill_holes:
        chan, hit = _fill_holes(chan, hit)
    vrange, vconf, vmask_frac = chan[:, 0], chan[:, 1], chan[:, 2]
    vrgb = chan[:, 3:6] if rgb is not None else None
    vmask = hit & (vmask_frac >= 0.5) & (vrange > 0)
    use = vmask
    if uncovered == "all":
        use = torch.where(vmask.any(0, keepdim=True), vmask, hit & (vrange > 0))
    fused_d, fused_c, fused_rgb, cover = _combine(use, vrange, vconf, vrgb, strategy)
    view_depth = torch.where(hit, vrange, torch.zeros_like(vrange))
    res = FusionResult(fused_d, fused_c, fused_rgb, cover, view_depth, vmask)
    if is_numpy:
        res = FusionResult(*(None if t is None else t.cpu().numpy() for t in
                             (res.depth, res.confidence, res.rgb, res.coverage, res.view_depth, res.view_mask)))
    return res


def _combine(use, vrange, vconf, vrgb, strategy: str):
    """Per view-0 pixel, the ``strategy``-weighted average over the views that cover it (``use``
    [S, H, W] bool) of range (m), confidence and colour ([S, 3, H, W] or None); returns (depth [H, W],
    confidence [H, W], rgb [H, W, 3] | None, coverage [H, W] bool), zeros where nothing covers."""
    import torch

    uf = use.float()
    if strategy == "mean":
        wts = uf
    elif strategy == "weighted":
        wts = uf * vconf.clamp_min(0)
    else:  # nearest: one-hot on the smallest covering range
        masked = torch.where(use, vrange, torch.full_like(vrange, float("inf")))
        idx = masked.argmin(0)
        wts = torch.zeros_like(uf).scatter_(0, idx[None], 1.0) * uf
    wsum = wts.sum(0)
    cover = (use.sum(0) > 0) & (wsum > 0)
    denom = wsum.clamp_min(1e-12)
    fused_d = torch.where(cover, (wts * vrange).sum(0) / denom, torch.zeros_like(wsum))
    fused_c = torch.where(cover, (wts * vconf).sum(0) / denom, torch.zeros_like(wsum))
    fused_rgb = None
    if vrgb is not None:
        h, w = wsum.shape
        fused_rgb = torch.where(cover[..., None], (wts[:, None] * vrgb).sum(0).permute(1, 2, 0) /
                                denom[..., None], torch.zeros(h, w, 3, device=wsum.device))
    return fused_d, fused_c, fused_rgb, cover


def fused_points(fused_depth, rgb=None):
    """Points of a fused (view-0) range map: [H, W] range -> ([N, 3] view-0 frame metres, colours [N, 3] | None)."""
    d = np.asarray(fused_depth, dtype=np.float32)
    ok = d > 0
    pts = erp.ray_grid(d.shape[0], d.shape[1])[ok] * d[ok][:, None]
    cols = None if rgb is None else np.asarray(rgb)[ok]
    return pts, cols


def write_ply(path, points, colors=None, comments=()) -> Path:
    """Write a binary little-endian PLY point cloud. points [N, 3] (metres, any frame: the caller's),
    colors [N, 3] uint8, or float in [0, 1]; ``comments``: header ``comment`` lines (e.g. the frame and
    units; one line each, no newlines). Written atomically (temp file + rename)."""
    path = Path(path)
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        col = np.asarray(colors)
        if col.reshape(-1, 3).shape[0] != pts.shape[0]:
            raise InputError(f"write_ply {path}: {col.size // 3} colours for {pts.shape[0]} points")
        col = col.reshape(-1, 3)
        if col.dtype != np.uint8:
            col = np.clip(np.round(col.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    arr = np.empty(pts.shape[0], dtype=fields)
    arr["x"], arr["y"], arr["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    header = ["ply", "format binary_little_endian 1.0"]
    for c in comments:
        text = " ".join(str(c).split())  # one header line, ASCII
        header.append(f"comment {text.encode('ascii', 'replace').decode('ascii')}")
    header += [f"element vertex {pts.shape[0]}", "property float x", "property float y", "property float z"]
    if colors is not None:
        arr["red"], arr["green"], arr["blue"] = col[:, 0], col[:, 1], col[:, 2]
        header += ["property uchar red", "property uchar green", "property uchar blue"]
    header.append("end_header")
    path.parent.mkdir(parents=True, exist_ok=True)
    from omnibench.fs.atomic import atomic_write_bytes

    atomic_write_bytes(path, ("\n".join(header) + "\n").encode("ascii") + arr.tobytes())
    return path


def export_point_clouds(out_dir, depth, T_ref_cam, fov_mask, rgb=None, result: FusionResult | None = None,
                        strategy: str = "mean") -> list[Path]:
    """Write ``view_<s>.ply`` (each view's FOV-masked points in view 0's frame) and ``fused.ply``.

    Inputs as :func:`fuse_views` (numpy or torch); ``result`` reuses an existing fusion.
    """
    import torch

    D = torch.as_tensor(np.asarray(depth)).float() if not isinstance(depth, torch.Tensor) else depth.float()
    T = torch.as_tensor(np.asarray(T_ref_cam) if not isinstance(T_ref_cam, torch.Tensor) else T_ref_cam)
    M = np.asarray(fov_mask.cpu() if isinstance(fov_mask, torch.Tensor) else fov_mask).astype(bool)
    pts = view_points(D, T).cpu().numpy()
    Dn = D.cpu().numpy()
    col = None if rgb is None else np.asarray(rgb.cpu() if isinstance(rgb, torch.Tensor) else rgb)
    if col is not None and col.dtype == np.uint8:
        col = col.astype(np.float32) / 255.0  # PLY export expects [0, 1] floats or uint8 end to end
    out = []
    for s in range(Dn.shape[0]):  # one file per view
        ok = M[s] & (Dn[s] > 0)
        out.append(write_ply(Path(out_dir) / f"view_{s}.ply", pts[s][ok], None if col is None else col[s][ok]))
    if result is None:
        result = fuse_views(Dn, T.cpu().numpy(), M, rgb=col, strategy=strategy)
    fd = np.asarray(result.depth.cpu() if isinstance(result.depth, torch.Tensor) else result.depth)
    fr = result.rgb
    if fr is not None and isinstance(fr, torch.Tensor):
        fr = fr.cpu().numpy()
    fp, fc = fused_points(fd, fr)
    out.append(write_ply(Path(out_dir) / "fused.ply", fp, fc))
    return out
