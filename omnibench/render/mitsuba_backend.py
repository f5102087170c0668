"""Mitsuba 3 used as an ERP ray caster (the default backend, DESIGN §5).

Frames and units: poses ``T_world_cam`` map the OpenCV camera frame to the Z-up world (metres).
Each view's rays are ``omnibench.geometry.erp.ray_grid`` (camera frame, unit length) rotated by
R_world_cam, starting at the camera centre. ``si.t`` of a unit ray is the range (metres).

How it is fast (benchmarks/bench_render.py): per group there is exactly one
``ray_intersect_preliminary(coherent=True)`` over all S views, fed by rays that Dr.Jit builds
itself from the cached ERP grid and the S poses (no numpy ray arrays); the colour is computed
from ``prim_index`` + ``prim_uv`` with our own per-shape record, per-face UV / colour tables and a
packed RGBA texel buffer (nearest texel by default, bilinear as an option; repeat wrap), fused
into one kernel, instead of the costlier full ``ray_intersect`` + BSDF ``eval_diffuse_reflectance``. The Mitsuba scene and the
tables are built once per scene, so later groups hit Dr.Jit's kernel cache.

Colour conventions: ``SceneMesh.uv`` has v up with texture row 0 at the top, so texel row
y = (1 - v)·h; textures are sRGB uint8 and are returned unchanged (no linearisation: the
equivalent of Mitsuba's ``raw=True``). Meshes without texture use their vertex colours
(barycentric blend) or their base colour. Misses are black with depth 0.

Embree edge misses (mitsuba3 #1149): a pixel that missed while its four neighbours hit is re-cast
with its ray nudged by 1e-4 pixel (see ``_fill_edge_misses``); if it misses again it stays invalid.
"""

from __future__ import annotations

import ctypes.util
import os
from typing import Sequence

import numpy as np

from omnibench.errors import DependencyError, InputError
from omnibench.geometry import erp
from omnibench.render.base import RenderConfig, RenderedView
from omnibench.render.postprocess import finish_views, isolated_misses, validate_config, validate_poses
from omnibench.scenes.base import Scene

_MI = None  # (mitsuba, drjit) once imported with a variant


def _cuda_driver_present() -> bool:
    return ctypes.util.find_library("cuda") is not None


def import_mitsuba(variant: str | None = None):
    """Import mitsuba + drjit with ``variant`` (default: ``OMNIBENCH_MITSUBA_VARIANT``, else
    ``cuda_ad_rgb`` when a CUDA device is usable, else ``llvm_ad_rgb`` after :func:`check_llvm`).

    Mitsuba's variant is process-wide: the first call decides it.
    """
    global _MI
    if _MI is not None:
        return _MI
    variant = variant or os.environ.get("OMNIBENCH_MITSUBA_VARIANT") or None
    if variant is None and _cuda_driver_present():
        try:
            import drjit as dr

            if dr.has_backend(dr.JitBackend.CUDA):
                variant = "cuda_ad_rgb"
        except Exception:  # a broken CUDA install falls back to the CPU variant
            variant = None
    variant = variant or "llvm_ad_rgb"
    if variant.startswith("llvm"):
        from omnibench.render.llvm import check_llvm

        check_llvm()
    try:
        import drjit as dr
        import mitsuba as mi
    except ImportError as e:
        raise DependencyError(f"the mitsuba renderer needs `pip install mitsuba==3.9.1 drjit==1.5.0` ({e})") from e
    try:
        mi.set_variant(variant)
    except Exception as e:
        raise DependencyError(f"Mitsuba variant {variant!r} is unavailable ({e}); available: {mi.variants()}") from e
    _MI = (mi, dr)
    return _MI


_HAS_VERTEX_COLOURS = 1 << 24  # flag bit in the per-shape colour table


def _pack_rgb(rgb: np.ndarray) -> np.ndarray:
    """uint8 [..., 3] -> uint32 r | g << 8 | b << 16 (one gather fetches a whole texel)."""
    rgb = rgb.astype(np.uint32)
    return rgb[..., 0] | (rgb[..., 1] << 8) | (rgb[..., 2] << 16)


class MitsubaRenderer:
    """Renders ERP RGB + range for any number of camera poses in one loaded scene."""

    name = "mitsuba"

    def __init__(self, scene: Scene, variant: str | None = None, texture_filter: str = "nearest"):
        mi, dr = import_mitsuba(variant)
        self._mi, self._dr = mi, dr
        self.scene_id = scene.scene_id
        self.variant = mi.variant()
        meshes = [m for m in scene.meshes if m.num_triangles > 0]
        if not meshes:
            raise InputError(f"scene {scene.scene_id!r} ({scene.source or scene.dataset}) has no triangles to render")

        if texture_filter not in ("bilinear", "nearest"):
            raise InputError(f"texture_filter must be 'bilinear' or 'nearest', got {texture_filter!r}")
        self.texture_filter = texture_filter

        shapes, corner_uv, corner_col, texels = {}, [], [], []
        face_offset, tex_offset, tex_info, colour = [], [], [], []
        n_faces = n_texels = 0
        for k, m in enumerate(meshes):
            V = np.asarray(m.vertices, dtype=np.float32)
            F = np.asarray(m.faces)
            if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
                raise InputError(f"mesh {m.name!r} of scene {scene.scene_id!r}: vertices must be [N,3], faces [M,3]")
            if not np.all(np.isfinite(V)):
                raise InputError(f"mesh {m.name!r} of scene {scene.scene_id!r} has non-finite vertices")
            if F.min() < 0 or F.max() >= len(V):
                raise InputError(f"mesh {m.name!r} of scene {scene.scene_id!r} has face indices outside its vertices")
            F = F.astype(np.uint32)
            mesh = mi.Mesh(f"m{k}", len(V), len(F), has_vertex_normals=False, has_vertex_texcoords=False)
            params = mi.traverse(mesh)
            params["vertex_positions"] = mi.Float(V.ravel())
            params["faces"] = mi.UInt32(F.ravel())
            params.update()
            shapes[f"m{k}"] = mesh

            face_offset.append(n_faces)
            textured = m.texture is not None and m.uv is not None
            base = int(_pack_rgb(np.asarray(m.base_color, dtype=np.uint8)))
            if textured:
                tex = np.asarray(m.texture)
                if tex.ndim == 2:
                    tex = np.repeat(tex[..., None], 3, axis=2)
                tex = tex[..., :3].astype(np.uint8)
                if not (0 < tex.shape[0] < 65536 and 0 < tex.shape[1] < 65536):
                    raise InputError(f"mesh {m.name!r} of scene {scene.scene_id!r}: texture {tex.shape[1]}x"
                                     f"{tex.shape[0]} must be between 1 and 65535 pixels a side")
                tex_offset.append(n_texels)
                tex_info.append(tex.shape[1] | (tex.shape[0] << 16))
                texels.append(_pack_rgb(tex).ravel())
                n_texels += tex.shape[0] * tex.shape[1]
                cuv = np.zeros((len(F), 8), dtype=np.float32)   # 6 used + 2 pad: one 32-byte record per face
                cuv[:, :6] = np.asarray(m.uv, dtype=np.float32)[F].reshape(-1, 6)
                corner_uv.append(cuv.reshape(-1))
                corner_col.append(np.zeros(3 * len(F), dtype=np.uint32))
                colour.append(base)
            else:
                tex_offset.append(0)
                tex_info.append(0)
                corner_uv.append(np.zeros(8 * len(F), dtype=np.float32))
                if m.vertex_colors is not None:
                    vc = _pack_rgb(np.asarray(m.vertex_colors)[:, :3])
                    corner_col.append(vc[F].reshape(-1))
                    colour.append(base | _HAS_VERTEX_COLOURS)
                else:
                    corner_col.append(np.zeros(3 * len(F), dtype=np.uint32))
                    colour.append(base)
            n_faces += len(F)

        self.num_triangles = n_faces
        self._scene = mi.load_dict({"type": "scene", **shapes})
        # Lookup tables indexed by the shape registry id (what a ShapePtr array holds), so each hit
        # needs one independent gather per table.
        reg = np.array([int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(shapes[f"m{k}"])).numpy()[0])
                        for k in range(len(meshes))])

        # One 4-word record per shape registry id (what a ShapePtr array holds): face offset,
        # texture width | height << 16, texel offset, packed base colour (+ vertex-colour flag),
        # fetched with a single packet gather per hit.
        table = np.zeros((reg.max() + 1, 4), dtype=np.uint32)
        table[reg] = np.stack([face_offset, tex_info, tex_offset, colour], axis=1).astype(np.uint32)
        self._lut = mi.UInt32(table.ravel())
        backend = getattr(dr, mi.variant().split("_")[0]).ad
        self._Array4u, self._Array4f = backend.Array4u, backend.Array4f
        self._corner_uv = mi.Float(np.concatenate(corner_uv))
        self._corner_col = mi.UInt32(np.concatenate(corner_col))
        self._texels = mi.UInt32(np.concatenate(texels) if texels else np.zeros(1, dtype=np.uint32))
        self._grids: dict[int, tuple] = {}
        dr.eval(self._lut, self._corner_uv, self._corner_col, self._texels)

    # -- building blocks ------------------------------------------------------------------------
    def _grid(self, height: int):
        """Cached ERP grid (camera frame unit rays) as three Dr.Jit Float arrays of H*W."""
        if height not in self._grids:
            g = erp.ray_grid(height).reshape(-1, 3)
            mi, dr = self._mi, self._dr
            arrs = tuple(mi.Float(np.ascontiguousarray(g[:, i])) for i in range(3))
            dr.eval(*arrs)
            self._grids[height] = arrs
        return self._grids[height]

    def erp_rays(self, T: np.ndarray, height: int):
        """Dr.Jit rays for all S views: index i = s·H·W + v·W + u; world frame, unit directions."""
        mi, dr = self._mi, self._dr
        gx, gy, gz = self._grid(height)
        hw = 2 * height * height
        n = T.shape[0] * hw
        idx = dr.arange(mi.UInt32, n)
        view = idx // hw
        pix = idx - view * hw
        x, y, z = (dr.gather(mi.Float, g, pix) for g in (gx, gy, gz))
        Rt = mi.Float(np.ascontiguousarray(T[:, :3, :4].astype(np.float32).reshape(-1)))  # 12 per view
        e = [dr.gather(mi.Float, Rt, view * 12 + j) for j in range(12)]
        d = mi.Vector3f(e[0] * x + e[1] * y + e[2] * z,
                        e[4] * x + e[5] * y + e[6] * z,
                        e[8] * x + e[9] * y + e[10] * z)
        o = mi.Point3f(e[3], e[7], e[11])
        return mi.Ray3f(o, d)

    def _unpack(self, c):
        mi = self._mi
        return (mi.Float(c & 0xFF), mi.Float((c >> 8) & 0xFF), mi.Float((c >> 16) & 0xFF))

    def _texel(self, off, w, ix, iy, active):
        mi, dr = self._mi, self._dr
        return self._unpack(dr.gather(mi.UInt32, self._texels, off + mi.UInt32(iy) * w + mi.UInt32(ix), active))

    def trace(self, ray, max_range: float = float("inf")):
        """Cast ``ray`` (world frame, unit directions). Returns Dr.Jit arrays: range in metres (0 = no
        hit or beyond ``max_range``) and packed colour r | g << 8 | b << 16 | a << 24 with a = 255
        where the ray hit anything (before the range cap), 0 for a miss."""
        mi, dr = self._mi, self._dr
        pi = self._scene.ray_intersect_preliminary(ray, coherent=True)
        hit = pi.is_valid()
        sid = dr.reinterpret_array(mi.UInt32, pi.shape)
        rec = dr.gather(self._Array4u, self._lut, sid, hit)
        f = rec[0] + pi.prim_index
        info, off, col = rec[1], rec[2], rec[3]
        w, h = info & 0xFFFF, info >> 16
        textured = hit & (w > 0)
        vcol = hit & (w == 0) & ((col & _HAS_VERTEX_COLOURS) != 0)
        b1, b2 = pi.prim_uv.x, pi.prim_uv.y
        b0 = 1.0 - b1 - b2

        # Textured: interpolate the corner UVs; v is up and row 0 the top, so the texel row is (1 - v)·h.
        uv_a = dr.gather(self._Array4f, self._corner_uv, f * 2, textured)       # u0 v0 u1 v1
        uv_b = dr.gather(self._Array4f, self._corner_uv, f * 2 + 1, textured)   # u2 v2 (pad)
        u = b0 * uv_a[0] + b1 * uv_a[2] + b2 * uv_b[0]
        v = b0 * uv_a[1] + b1 * uv_a[3] + b2 * uv_b[1]
        wf, hf = mi.Float(w), mi.Float(h)
        if self.texture_filter == "nearest":
            px, py = u * wf, (1.0 - v) * hf
            x0 = px - wf * dr.floor(px / wf)             # repeat wrap into [0, w)
            y0 = py - hf * dr.floor(py / hf)
            x0 = dr.minimum(dr.floor(x0), wf - 1.0)
            y0 = dr.minimum(dr.floor(y0), hf - 1.0)
            tex = list(self._texel(off, w, x0, y0, textured))
        else:                                             # bilinear between texel centres
            px, py = u * wf - 0.5, (1.0 - v) * hf - 0.5
            x0, y0 = dr.floor(px), dr.floor(py)
            fx, fy = px - x0, py - y0
            x0 = x0 - wf * dr.floor(x0 / wf)             # repeat wrap into [0, w)
            y0 = y0 - hf * dr.floor(y0 / hf)
            x1 = dr.select(x0 + 1.0 >= wf, 0.0, x0 + 1.0)
            y1 = dr.select(y0 + 1.0 >= hf, 0.0, y0 + 1.0)
            x0 = dr.minimum(x0, wf - 1.0)                # float rounding guard
            y0 = dr.minimum(y0, hf - 1.0)
            c00 = self._texel(off, w, x0, y0, textured)
            c10 = self._texel(off, w, x1, y0, textured)
            c01 = self._texel(off, w, x0, y1, textured)
            c11 = self._texel(off, w, x1, y1, textured)
            tex = [dr.lerp(dr.lerp(a, b, fx), dr.lerp(c, d, fx), fy) for a, b, c, d in zip(c00, c10, c01, c11)]

        # Vertex colours: barycentric blend of the three corners; else the mesh's base colour.
        k0, k1, k2 = (self._unpack(dr.gather(mi.UInt32, self._corner_col, f * 3 + j, vcol)) for j in range(3))
        base = self._unpack(col)
        packed = dr.select(hit, mi.UInt32(0xFF000000), mi.UInt32(0))   # alpha byte = "ray hit something"
        for ch in range(3):
            val = dr.select(textured, tex[ch], dr.select(vcol, b0 * k0[ch] + b1 * k1[ch] + b2 * k2[ch], base[ch]))
            val = dr.select(hit, dr.clip(dr.round(val), 0.0, 255.0), 0.0)
            packed = packed | (mi.UInt32(val) << (8 * ch))
        cap = dr.opaque(mi.Float, float(max_range))      # opaque: a new cap does not recompile the kernel
        rng = dr.select(hit & (pi.t <= cap), pi.t, 0.0)
        dr.eval(rng, packed)
        return rng, packed

    # -- protocol ---------------------------------------------------------------------------------
    def render(self, T_world_cam: Sequence[np.ndarray], config: RenderConfig = RenderConfig(),
               seed: int = 0) -> list[RenderedView]:
        """Render one whole-sphere ERP view per pose (``T_world_cam``: 4x4, camera OpenCV -> world Z-up).

        All views go through one ray batch. Returns RGB uint8 sRGB, range float32 (m, 0 = invalid),
        valid mask; ``seed`` drives only the optional depth noise.
        """
        validate_config(config)
        T = validate_poses(T_world_cam)
        S, H = T.shape[0], int(config.height)
        if S == 0:
            return []
        W = 2 * H
        rng, packed = self.trace(self.erp_rays(T, H), config.max_range)
        depth = rng.numpy().reshape(S, H, W)
        rgba = packed.numpy().view(np.uint8).reshape(S, H, W, 4)
        hit = rgba[..., 3] != 0
        rgb = np.ascontiguousarray(rgba[..., :3])
        self._fill_edge_misses(T, H, hit, depth, rgb, config.max_range)
        return finish_views(depth, rgb, config, seed, capped=True)

    def _fill_edge_misses(self, T: np.ndarray, H: int, hit: np.ndarray, depth: np.ndarray, rgb: np.ndarray,
                          max_range: float) -> None:
        """Re-cast isolated single-pixel misses (Embree edge misses) with a ray nudged by 1e-4 px.

        Modifies ``depth``/``rgb`` in place; a pixel that misses again stays invalid.
        """
        s, v, u = isolated_misses(hit)
        if len(s) == 0:
            return
        mi = self._mi
        eps = 1e-4  # pixels: moves the ray off the edge, far below the range accuracy that matters
        d_cam = erp.pixel_to_ray(u + 0.5 + eps, v + 0.5 + eps, H).astype(np.float64)
        R = T[s, :3, :3]
        d = np.einsum("nij,nj->ni", R, d_cam)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        o = T[s, :3, 3]
        ray = mi.Ray3f(mi.Point3f(np.ascontiguousarray(o.T.astype(np.float32))),
                       mi.Vector3f(np.ascontiguousarray(d.T.astype(np.float32))))
        r, p = self.trace(ray, max_range)
        r = r.numpy()
        p = p.numpy().view(np.uint8).reshape(-1, 4)[:, :3]
        depth[s, v, u] = r
        rgb[s, v, u] = p

    def close(self) -> None:
        self._scene = None
        self._grids.clear()
