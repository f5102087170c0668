"""Mitsuba 3 used as an ERP ray caster (the default backend, docs/design.md §5).

Frames and units: poses ``T_world_cam`` map the OpenCV camera frame to the Z-up world (metres).
Each view's rays are ``omnibench.geometry.erp.ray_grid`` (camera frame, unit length) rotated by
R_world_cam, starting at the camera centre. ``si.t`` of a unit ray is the range (metres).

How it is fast (benchmarks/bench_render.py, benchmarks/RESULTS.md (Rendering)):
* The scene's meshes are concatenated into ONE ``mi.Mesh``, so ``prim_index`` alone names the
  face and the mesh's face buffer its vertices; two words per vertex (UV or colour), one word per
  face (its mesh), a per-mesh texture table and one 3-byte-per-texel atlas of all textures hold what
  colour needs (``omnibench.render.texture_atlas``): 12 bytes a face on a typical mesh, not the 32
  of a per-face record of corner UVs, for the same colours.
* Per group there is ONE ray batch of S·H·W rays in view-major order and two kernels. Kernel 1:
  ``ray_intersect_preliminary(coherent=True)`` (Embree is called inside the kernel), the gathers
  of the face's vertices, their words and the mesh's texture, the UV interpolation and texel address (or the blended
  vertex/base colour), the range cap, the valid mask. Kernel 2 fetches the texels (nearest
  filter, the default; see ``shade`` for why that is cheaper than fetching them in kernel 1) and
  writes the colours directly as the bytes of a contiguous [S, H, W, 3] uint8 image
  (``rgb_words``). Rays are made in kernel 1 from the cached ERP grid and the pose entries,
  passed as opaque scalars (a new pose or range cap recompiles nothing). One lane per ray, not
  one lane per pixel casting its S rays, because the latter is slower (benchmarks/RESULTS.md).
* Results come back zero-copy (``.numpy()`` of a Dr.Jit LLVM array is a view); the edge-miss scan
  runs only when some pixel is invalid. Every numpy pass after the kernels is serial time during
  which Dr.Jit's idle worker threads still burn CPU, so the colours leave the kernel already in
  the final RGB layout instead of being sliced out of RGBA words in numpy.
The Mitsuba scene and the tables are built once per scene, so later groups hit Dr.Jit's kernel
cache (one kernel set per ERP height, number of views S and texture filter).

Colour conventions: ``SceneMesh.uv`` has v up with texture row 0 at the top, so texel row
y = (1 - v)·h; textures are sRGB uint8 and are returned unchanged (no linearisation: the
equivalent of Mitsuba's ``raw=True``). Meshes without texture use their vertex colours
(barycentric blend) or their base colour. Misses are black with depth 0.

Embree edge misses (mitsuba3 #1149): a pixel that missed while its four neighbours hit is re-cast
with its ray nudged by 1e-4 pixel (see ``_recast``); if it misses again it stays invalid.
"""

from __future__ import annotations

import ctypes.util
from typing import Sequence

import numpy as np

from omnibench.errors import InputError
from omnibench.geometry import erp
from omnibench.render.base import RenderConfig, RenderedView
from omnibench.render.mitsuba_import import import_mitsuba
from omnibench.render.postprocess import finish_views, isolated_among, validate_config, validate_poses
from omnibench.render.texture_atlas import MAX_TEXELS, TexelAtlas, colour_tables, texture_threads
from omnibench.scenes.base import Scene

_HIT = 0xFF000000  # alpha byte of a packed colour: "the ray hit something" (before the range cap)


def _release_freed_memory(dr=None) -> None:
    """Collect garbage cycles and hand freed heap pages back to the OS (glibc ``malloc_trim``, and
    Dr.Jit's cache of freed arrays when ``dr`` is given), so that a scene's load and build
    transients do not add to the renderer's peak RSS."""
    import gc

    gc.collect()
    if dr is not None:
        dr.flush_malloc_cache()
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.malloc_trim(0)
    except (OSError, AttributeError):
        pass


class _DrTables:
    """Allocator for ``colour_tables``: each table is a writable numpy view of a new Dr.Jit array
    (LLVM), which :meth:`take` then hands over without a copy; where numpy cannot write Dr.Jit's
    memory (GPU variants) a plain numpy array, copied by :meth:`take`."""

    def __init__(self, mi, dr):
        self._mi, self._dr = mi, dr
        self._owned: list[tuple[np.ndarray, object]] = []

    def alloc(self, shape: tuple[int, ...], dtype) -> np.ndarray:
        from omnibench.render.mitsuba_import import host_writable

        mi = self._mi
        kind = mi.Float if np.dtype(dtype) == np.float32 else mi.UInt32
        arr, view = host_writable(mi, self._dr, kind, int(np.prod(shape)))
        if view is None:
            return np.empty(shape, dtype)
        view = view.reshape(shape)
        self._owned.append((view, arr))
        return view

    def take(self, table: np.ndarray, kind):
        """The Dr.Jit array (of type ``kind``) behind ``table``, evaluated."""
        for view, arr in self._owned:
            if view is table:
                return arr
        arr = kind(np.ascontiguousarray(table).ravel())
        self._dr.eval(arr)
        return arr


class _ShadingNormals:
    """What the renderer's normal table needs from the scene's meshes besides the Mitsuba mesh's
    own vertices and faces: the vertex normals of the meshes that have them (``SceneMesh.vertex_normals``,
    world frame) with where their faces and vertices start in the concatenated mesh. Holding only
    these (not the meshes) lets the scene's vertex, face and uv arrays go once the caller drops them."""

    def __init__(self, meshes):
        self._parts = []
        n_face = n_vert = 0
        for m in meshes:
            if getattr(m, "vertex_normals", None) is not None:
                self._parts.append((n_face, m.num_triangles, n_vert, m.vertex_normals))
            n_face += m.num_triangles
            n_vert += len(m.vertices)

    def table(self, V: np.ndarray, F: np.ndarray) -> np.ndarray:
        """[M, 9] float32 corner normals of the faces ``F`` [M, 3] (indices into ``V`` [N, 3], the
        concatenated mesh; world frame, unit): the vertex normals where a mesh has them, else the
        face's geometric normal (counter-clockwise winding) three times, computed in steps of
        ``_NORMAL_CHUNK`` faces so the float64 temporaries stay small."""
        out = np.empty((len(F), 9), np.float32)
        for lo in range(0, len(F), _NORMAL_CHUNK):
            f = F[lo:lo + _NORMAL_CHUNK].astype(np.int64)
            a = V[f[:, 0]].astype(np.float64)
            g = np.cross(V[f[:, 1]].astype(np.float64) - a, V[f[:, 2]].astype(np.float64) - a)
            g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-30)
            out[lo:lo + len(f)] = np.tile(g, (1, 3))
        for start, count, vstart, vn in self._parts:
            n = np.asarray(vn, np.float64)
            n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
            f = F[start:start + count].astype(np.int64) - vstart
            out[start:start + count] = n[f].reshape(-1, 9)
        return out


_NORMAL_CHUNK = 1 << 18   # faces per step of the normal table: bounds its float64 temporaries


class MitsubaRenderer:
    """Renders ERP RGB + range for any number of camera poses in one loaded scene."""

    name = "mitsuba"

    def __init__(self, scene: Scene, variant: str | None = None, texture_filter: str = "nearest"):
        mi, dr = import_mitsuba(variant)
        self._mi, self._dr = mi, dr
        self.scene_id = scene.scene_id
        self.variant = mi.variant()
        if not any(m.num_triangles > 0 for m in scene.meshes):
            raise InputError(f"scene {scene.scene_id!r} ({scene.source or scene.dataset}) has no triangles to render")
        if texture_filter not in ("bilinear", "nearest"):
            raise InputError(f"texture_filter must be 'bilinear' or 'nearest', got {texture_filter!r}")
        self.texture_filter = texture_filter

        self._build_scene(scene)
        self._grids: dict[int, tuple] = {}

    def _build_scene(self, scene: Scene) -> None:
        """The Mitsuba mesh + BVH, the colour tables and the texel atlas (textures decoded into it
        one by one, see ``TexelAtlas``) of ``scene`` (world frame, metres).

        Memory: the vertex, face and colour tables are written straight into the Dr.Jit arrays the
        renderer keeps (``_DrTables``; no numpy staging copy on LLVM), the BVH is built before the
        atlas is allocated (so Embree's build memory and the texels never coexist), and the
        renderer keeps no reference to the scene's mesh arrays (``_ShadingNormals`` holds only
        the meshes' optional vertex normals). A scene marked ``geometry_disposable`` drops its mesh
        arrays (``Scene.release_mesh_arrays``) as soon as the tables hold their copy, before the
        BVH and the atlas exist."""
        mi, dr = self._mi, self._dr
        scene_id = scene.scene_id
        _release_freed_memory()   # what the loader dropped (e.g. trimesh's parse of a GLB) goes first
        tables = _DrTables(mi, dr)
        meshes = [m for m in scene.meshes if m.num_triangles > 0]
        V, F, vertex_words, face_mesh, mesh_textures, textures, n_texels = colour_tables(meshes, scene_id,
                                                                                          tables.alloc)
        if n_texels > MAX_TEXELS or 3 * len(F) >= 2**32:
            raise InputError(f"scene {scene_id!r}: {len(F)} faces / {n_texels} texels exceed the 32-bit "
                             f"indices of the colour tables (at most {(2**32 - 1) // 3} faces and {MAX_TEXELS} "
                             "texels; --texture-max-size shrinks the textures)")
        self._shading_normals = _ShadingNormals(meshes)   # for the normal table, built on first use
        self._normal_table = None
        del meshes
        if scene.geometry_disposable:
            scene.release_mesh_arrays()   # ``textures`` keeps the (lazy) texture images the atlas needs
            _release_freed_memory()
        self.num_triangles = len(F)
        self.texel_count = int(n_texels)
        self._vertex_words = tables.take(vertex_words, mi.UInt32)
        self._face_mesh = tables.take(face_mesh, mi.UInt32)
        self._mesh_textures = mi.UInt32(mesh_textures.ravel())
        del vertex_words, face_mesh
        mesh = mi.Mesh("scene", len(V), len(F), has_vertex_normals=False, has_vertex_texcoords=False)
        params = mi.traverse(mesh)
        params["vertex_positions"] = tables.take(V, mi.Float)
        del V
        params["faces"] = tables.take(F, mi.UInt32)
        del F, tables
        params.update()
        self._scene = mi.load_dict({"type": "scene", "mesh": mesh})
        self._mesh = mesh
        self._faces = mi.traverse(mesh)["faces"]   # the mesh's own face buffer, not a copy
        atlas = TexelAtlas(mi, dr, n_texels)
        atlas.fill(textures, texture_threads())
        self._texels = atlas.array
        del atlas, textures
        backend = getattr(dr, mi.variant().split("_")[0]).ad
        self._Array2u, self._Array3u = backend.Array2u, backend.Array3u
        self._Float16 = backend.Float16
        dr.eval(self._texels)
        _release_freed_memory(dr)   # the build's temporaries (e.g. the Mitsuba mesh's initial buffers)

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

    def erp_rays(self, T: np.ndarray, height: int, grid=None):
        """Dr.Jit rays for all S views of ``T`` [S,4,4] (camera OpenCV -> world Z-up) as one batch:
        index i = s·H·W + v·W + u; world frame, unit directions R_world_cam·ray_grid, origin the
        camera centre. ``grid``: three Dr.Jit Float arrays of H·W camera-frame directions to use
        instead of the pixel-centre grid (sub-pixel colour samples).

        The grid comes from the cached ERP grid (one gather per axis); the pose entries are opaque
        scalars picked per lane by the view index (S - 1 selects per entry, no gathers), so a new
        pose does not recompile the kernel (a new S does, once)."""
        mi, dr = self._mi, self._dr
        gx, gy, gz = self._grid(height) if grid is None else grid
        hw = 2 * height * height
        S = T.shape[0]
        idx = dr.arange(mi.UInt32, S * hw)
        view = idx // hw
        pix = idx - view * hw
        x, y, z = (dr.gather(mi.Float, g, pix) for g in (gx, gy, gz))
        e = self._pose_entries(T, hw)
        d = mi.Vector3f(e[0] * x + e[1] * y + e[2] * z,
                        e[4] * x + e[5] * y + e[6] * z,
                        e[8] * x + e[9] * y + e[10] * z)
        return mi.Ray3f(mi.Point3f(e[3], e[7], e[11]), d)

    def _pose_entries(self, T: np.ndarray, hw: int) -> list:
        """The 12 entries of ``T[s, :3, :4]`` (row-major) per lane of an S·hw batch in view-major
        order: opaque scalars selected by the view index (no gathers; a new pose recompiles
        nothing)."""
        mi, dr = self._mi, self._dr
        S = T.shape[0]
        view = dr.arange(mi.UInt32, S * hw) // hw
        Rt = np.asarray(T, dtype=np.float32)[:, :3, :4].reshape(S, 12)
        e = []
        for j in range(12):
            val = dr.opaque(mi.Float, float(Rt[0, j]))
            for s in range(1, S):
                val = dr.select(view >= s, dr.opaque(mi.Float, float(Rt[s, j])), val)
            e.append(val)
        return e

    def _unpack(self, c):
        mi = self._mi
        return (mi.Float(c & 0xFF), mi.Float((c >> 8) & 0xFF), mi.Float((c >> 16) & 0xFF))

    def _fetch_texel(self, k, active):
        """Packed colour r | g << 8 | b << 16 of texel ``k`` (UInt32) of the 3-byte atlas: bytes
        3k..3k+2, from word 3k/4 and, when they straddle it, the next word (fetched only then)."""
        mi, dr = self._mi, self._dr
        b = k * 3
        w = b >> 2
        s = (b & 3) << 3                                  # 0, 8, 16 or 24: where the texel starts
        lo = dr.gather(mi.UInt32, self._texels, w, active)
        hi = dr.gather(mi.UInt32, self._texels, w + 1, active & (s >= 16))   # 0 where not fetched
        return ((lo >> s) | (hi << ((32 - s) & 31))) & 0xFFFFFF

    def _texel(self, off, w, ix, iy, active):
        mi = self._mi
        return self._unpack(self._fetch_texel(off + mi.UInt32(iy) * w + mi.UInt32(ix), active))

    def shade(self, ray, max_range: float = float("inf")):
        """Cast ``ray`` (world frame, unit directions); lazy Dr.Jit arrays ``(range, code)``.

        range: metres, 0 = no hit or beyond ``max_range``. code: the packed colour
        r | g << 8 | b << 16 | a << 24 with a = 255 where the ray hit anything (before the range
        cap) and 0 for a miss, except that with nearest filtering a textured hit holds its texel's
        index + 1 (< 2**31) instead: the texel fetch is deferred to :meth:`resolve`, a second,
        small kernel. Why: after the ray cast a texel gather is a cache miss (the textures do not
        fit in L2) that nothing overlaps; in a loop doing only gathers the CPU keeps many misses in
        flight (measured on demo:0: the fetch cost fell from ≈ 0.35x to 0.1-0.2x of the bare cast).
        """
        mi, dr = self._mi, self._dr
        pi = self._scene.ray_intersect_preliminary(ray, coherent=True)
        hit = pi.is_valid()
        corner = dr.gather(self._Array3u, self._faces, pi.prim_index, hit)          # the face's vertices
        ra, rb, rc = (dr.gather(self._Array2u, self._vertex_words, corner[j], hit) for j in range(3))
        tex_info = dr.gather(self._Array2u, self._mesh_textures,
                             dr.gather(mi.UInt32, self._face_mesh, pi.prim_index, hit), hit)
        off, info = tex_info[0], tex_info[1]
        w, h = info & 0xFFFF, info >> 16
        textured = hit & (w > 0)
        b1, b2 = pi.prim_uv.x, pi.prim_uv.y
        b0 = 1.0 - b1 - b2

        # Textured: interpolate the corner UVs; v is up and row 0 the top, so the texel row is (1 - v)·h.
        fl = [dr.reinterpret_array(mi.Float, c) for c in (ra[0], ra[1], rb[0], rb[1], rc[0], rc[1])]
        u = b0 * fl[0] + b1 * fl[2] + b2 * fl[4]
        v = b0 * fl[1] + b1 * fl[3] + b2 * fl[5]
        wf, hf = mi.Float(w), mi.Float(h)
        nearest = self.texture_filter == "nearest"
        if nearest:
            px, py = u * wf, (1.0 - v) * hf
            x0 = px - wf * dr.floor(px / wf)             # repeat wrap into [0, w)
            y0 = py - hf * dr.floor(py / hf)
            x0 = dr.minimum(dr.floor(x0), wf - 1.0)
            y0 = dr.minimum(dr.floor(y0), hf - 1.0)
            texel_code = off + mi.UInt32(y0) * w + mi.UInt32(x0) + 1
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

        # Untextured: barycentric blend of the corner colours (three equal ones for a base colour,
        # which the rounding below returns exactly: the weights sum to 1 within 1e-6).
        k0, k1, k2 = (self._unpack(r[0]) for r in (ra, rb, rc))
        packed = dr.select(hit, mi.UInt32(_HIT), mi.UInt32(0))
        for ch in range(3):
            val = b0 * k0[ch] + b1 * k1[ch] + b2 * k2[ch]
            if not nearest:
                val = dr.select(textured, tex[ch], val)
            val = dr.select(hit, dr.clip(dr.round(val), 0.0, 255.0), 0.0)
            packed = packed | (mi.UInt32(val) << (8 * ch))
        code = dr.select(textured, texel_code, packed) if nearest else packed
        cap = dr.opaque(mi.Float, float(max_range))      # opaque: a new cap does not recompile the kernel
        rng = dr.select(hit & (pi.t <= cap), pi.t, 0.0)
        return rng, code

    def resolve(self, code):
        """Packed colours (see :meth:`shade`) from evaluated ``code``: fetch the deferred texels."""
        if self.texture_filter != "nearest":
            return code
        mi, dr = self._mi, self._dr
        textured = (code - 1) < 0x7FFFFFFF                # 1 <= code < 2**31 (a miss, 0, wraps around)
        tex = self._fetch_texel(code - 1, textured)
        return dr.select(textured, tex | _HIT, code)

    def rgb_words(self, code):
        """The colours of evaluated ``code`` (N pixels, see :meth:`shade`) as the bytes of a
        contiguous uint8 RGB image: lazy UInt32 of ceil(3N/4) little-endian words, word j holding
        bytes 4j..4j+3 of the r, g, b, r, g, b, ... stream (a word spans two pixels).

        Building the RGB layout in Dr.Jit (both threads) instead of converting RGBA words in numpy
        afterwards keeps the serial tail of a render short."""
        mi, dr = self._mi, self._dr
        n = dr.width(code)
        j = dr.arange(mi.UInt32, (3 * n + 3) // 4)
        p0 = (4 * j) // 3
        shift = 8 * (4 * j - 3 * p0)                      # 0, 8 or 16: where word j starts in pixel p0
        c0 = dr.gather(mi.UInt32, code, p0)
        c1 = dr.gather(mi.UInt32, code, p0 + 1, p0 + 1 < n)
        c0 = self.resolve(c0) & 0xFFFFFF
        c1 = self.resolve(c1) & 0xFFFFFF
        return (c0 >> shift) | (c1 << (24 - shift))

    def trace(self, ray, max_range: float = float("inf")):
        """Cast ``ray``: evaluated Dr.Jit arrays (range Float in metres, 0 = invalid; packed colour
        UInt32 r | g << 8 | b << 16 | a << 24, a = 255 where the ray hit), see :meth:`shade`."""
        dr = self._dr
        rng, code = self.shade(ray, max_range)
        dr.eval(rng, code)
        packed = self.resolve(code)
        dr.eval(packed)
        return rng, packed

    def cast_camera_rays(self, T_world_cam: np.ndarray, directions: np.ndarray, max_range: float,
                         normals: bool = False):
        """``CameraRayCaster``: cast from the camera centre of ``T_world_cam`` [4, 4] (camera OpenCV
        -> world Z-up, metres) along ``directions`` [N, 3] (unit, camera frame) in one batch, the
        rays rotated into the world in the kernel (pose entries as opaque scalars, as ``erp_rays``).
        Returns range [N] float32 (m, 0 = no hit within ``max_range``), colour [N, 3] uint8 (shaded
        as ERP views are, black for a miss) and, with ``normals``, camera-frame unit normals [N, 3]
        facing the camera (0 for a miss), else None."""
        mi, dr = self._mi, self._dr
        T = np.asarray(T_world_cam, dtype=np.float64).reshape(1, 4, 4)
        d = np.asarray(directions, dtype=np.float32).reshape(-1, 3)
        n = d.shape[0]
        if n == 0:
            return np.zeros(0, np.float32), np.zeros((0, 3), np.uint8), (np.zeros((0, 3), np.float32)
                                                                        if normals else None)
        x, y, z = (mi.Float(np.ascontiguousarray(d[:, i])) for i in range(3))
        e = self._pose_entries(T, n)
        ray = mi.Ray3f(mi.Point3f(e[3], e[7], e[11]),
                       mi.Vector3f(e[0] * x + e[1] * y + e[2] * z, e[4] * x + e[5] * y + e[6] * z,
                                   e[8] * x + e[9] * y + e[10] * z))
        rng, code = self.shade(ray, max_range)
        dr.eval(rng, code)
        words = self.rgb_words(code)
        dr.eval(words)
        depth = np.array(rng.numpy(), dtype=np.float32)
        rgb = words.numpy().view(np.uint8)[:n * 3].reshape(n, 3).copy()
        cam_normals = None
        if normals:
            world, _ = self._world_normals(ray)
            cam_normals = np.ascontiguousarray((world.astype(np.float64) @ T[0, :3, :3]).astype(np.float32))
            cam_normals[depth <= 0] = 0.0
        return depth, rgb, cam_normals

    def intersection_scene(self):
        """``(mitsuba, drjit, mi.Scene, V [N, 3] float32, F [M, 3] uint32)``: the loaded one-mesh
        scene (world frame, metres; ``prim_index`` is the face index) and its mesh arrays (views of
        Dr.Jit memory), lent to free-space placement (``omnibench.rigs.raycast.caster_for_renderer``)
        so that it casts in this BVH instead of building a second one."""
        params = self._mi.traverse(self._mesh)
        V = params["vertex_positions"].numpy().reshape(-1, 3)
        F = params["faces"].numpy().reshape(-1, 3)
        return self._mi, self._dr, self._scene, V, F

    # -- protocol ---------------------------------------------------------------------------------
    def render(self, T_world_cam: Sequence[np.ndarray], config: RenderConfig = RenderConfig(),
               seed: int = 0) -> list[RenderedView]:
        """Render one whole-sphere ERP view per pose (``T_world_cam``: 4x4, camera OpenCV -> world Z-up).

        All views go through one ray batch. Returns RGB uint8 sRGB, range float32 (m, 0 = invalid),
        valid mask; ``seed`` drives only the optional depth noise. The arrays may be views of
        Dr.Jit memory (kept alive by them).
        """
        validate_config(config)
        T = validate_poses(T_world_cam)
        S, H = T.shape[0], int(config.height)
        if S == 0:
            return []
        W = 2 * H
        dr = self._dr
        rng, code = self.shade(self.erp_rays(T, H), config.max_range)    # all S views in one batch
        valid = rng > 0.0
        dr.eval(rng, code, valid)
        words = self.rgb_words(code)
        # the half copy of the range for half depth cells: Dr.Jit's float32 -> float16 conversion
        # rounds to nearest even like numpy's cast (bit-identical), on both threads
        half = self._Float16(rng) if config.depth_noise == 0 else None
        dr.eval(words, half)
        depth = rng.numpy().reshape(S, H, W)                      # zero-copy views of Dr.Jit memory
        valid = valid.numpy().reshape(S, H, W)
        rgb = words.numpy().view(np.uint8)[:S * H * W * 3].reshape(S, H, W, 3)
        depth_half = half.numpy().reshape(S, H, W) if half is not None else None
        if np.count_nonzero(valid) < valid.size:                  # a closed scene skips the miss scan
            c = code.numpy()                                      # 0 exactly where the ray missed
            s, v, u = isolated_among(np.flatnonzero(c == 0), lambda i: c[i] != 0, (S, H, W))
            self._recast(T, H, (s, v, u), depth, rgb, config.max_range)
            valid[s, v, u] = depth[s, v, u] > 0
            if depth_half is not None:
                depth_half[s, v, u] = depth[s, v, u].astype(np.float16)
        views = finish_views(depth, rgb, config, seed, capped=True, valid=valid)
        if depth_half is not None:
            for k, view in enumerate(views):
                view.depth_half = depth_half[k]
        if config.spp > 1:
            self._antialias(T, H, views, config, seed)
        if config.normals:
            self._attach_normals(T, H, views)
        return views

    def _antialias(self, T: np.ndarray, H: int, views: list[RenderedView], config: RenderConfig, seed: int) -> None:
        """Replace each view's colour by the linear-light mean of ``config.spp`` stratified
        sub-pixel samples (``omnibench.render.supersample``); depth and valid are untouched.

        Per sample one ray batch like the centre render's; the jitter (Dr.Jit PCG32, one stream
        per pixel, seeded by ``seed``), the ERP directions, the sRGB decode and the running sum
        stay in Dr.Jit, so only the final bytes come back to numpy."""
        from omnibench.render.supersample import SAMPLE_STREAM, edge_interior, srgb_to_linear_table, strata

        mi, dr = self._mi, self._dr
        S, W = T.shape[0], 2 * H
        a, b = strata(config.spp)
        hw = H * W
        centre = np.stack([v.rgb for v in views]).astype(np.uint32)
        inner = edge_interior(np.stack([v.valid for v in views]))
        # centre colour where a sample miss is an Embree edge miss (see edge_interior), else 0
        fill = np.where(inner, centre[..., 0] | (centre[..., 1] << 8) | (centre[..., 2] << 16) | _HIT, 0)
        fill = mi.UInt32(np.ascontiguousarray(fill.reshape(-1), dtype=np.uint32))
        pix = dr.arange(mi.UInt32, hw)
        u0, v0 = mi.Float(pix % W), mi.Float(pix // W)
        rng = mi.PCG32(size=hw, initstate=mi.UInt64(int(seed) & 0xFFFFFFFFFFFFFFFF),
                       initseq=mi.UInt64(SAMPLE_STREAM))
        acc = [dr.zeros(mi.Float, S * hw) for _ in range(3)]
        to_linear = mi.Float(srgb_to_linear_table())   # 256 entries: a cached gather beats pow()
        for k in range(config.spp):
            i, j = k % a, k // a
            u = u0 + (i + rng.next_float32()) / a
            v = v0 + (j + rng.next_float32()) / b
            lon = (2.0 * np.pi) * (u / W - 0.5)
            lat = np.pi * (0.5 - v / H)
            cl = dr.cos(lat)
            grid = (dr.sin(lon) * cl, -dr.sin(lat), dr.cos(lon) * cl)   # erp.angles_to_ray
            dr.eval(*grid)
            _, code = self.shade(self.erp_rays(T, H, grid), config.max_range)
            dr.eval(code)
            packed = self.resolve(code)
            packed = dr.select((packed >> 24) == 0, fill, packed)       # edge misses take the centre colour
            for ch in range(3):
                acc[ch] += dr.gather(mi.Float, to_linear, (packed >> (8 * ch)) & 0xFF)
            dr.eval(*acc)
        out = mi.UInt32(_HIT)
        for ch in range(3):
            x = dr.clip(acc[ch] / config.spp, 0.0, 1.0)
            s = dr.select(x <= 0.0031308, 12.92 * x, 1.055 * dr.power(x, 1.0 / 2.4) - 0.055)
            out = out | (mi.UInt32(dr.clip(dr.round(s * 255.0), 0.0, 255.0)) << (8 * ch))
        dr.eval(out)
        words = self.rgb_words(out)
        dr.eval(words)
        rgb = words.numpy().view(np.uint8)[:S * hw * 3].reshape(S, H, W, 3)
        for s_, view in enumerate(views):
            view.rgb = rgb[s_]

    def _attach_normals(self, T: np.ndarray, H: int, views: list[RenderedView]) -> None:
        """Set each view's ``normals`` from its pixel-centre rays (the same rays as its depth; the
        pixels the render re-cast with nudged rays are re-cast the same way here)."""
        from omnibench.render.supersample import world_to_camera_normals

        S, W = T.shape[0], 2 * H
        n, hit = self._world_normals(self.erp_rays(T, H), T, H)
        n, hit = n.reshape(S, H, W, 3), hit.reshape(S, H, W)
        valid = np.stack([v.valid for v in views])
        holes = np.nonzero(valid & ~hit)
        if holes[0].size:
            world, _ = self._world_normals(self._nudged_rays(T, H, holes))
            n[holes] = world_to_camera_normals(world[:, None, None, :], T[holes[0]], np.ones((len(world), 1, 1), bool))[:, 0, 0]
        n[~valid] = 0.0
        for s, v in enumerate(views):
            v.normals = n[s]

    def _world_normals(self, ray, T: np.ndarray | None = None, H: int | None = None):
        """(normals [N, 3] float32, hit [N] bool) of ``ray``: the barycentric blend of the hit
        face's corner normals (``_ShadingNormals.table``), unit length, turned to face the
        ray origin; world frame, or each view's camera frame (n_cam = R_world_cam^T n) when ``T``
        [S,4,4] and ``H`` say the rays are an ``erp_rays`` batch."""
        mi, dr = self._mi, self._dr
        if self._normal_table is None:
            _, _, _, V, F = self.intersection_scene()
            self._normal_table = mi.Float(self._shading_normals.table(V, F).ravel())
            dr.eval(self._normal_table)
        pi = self._scene.ray_intersect_preliminary(ray, coherent=True)
        hit = pi.is_valid()
        base = pi.prim_index * 9
        c = [dr.gather(mi.Float, self._normal_table, base + k, hit) for k in range(9)]
        b1, b2 = pi.prim_uv.x, pi.prim_uv.y
        b0 = 1.0 - b1 - b2
        n = [b0 * c[k] + b1 * c[3 + k] + b2 * c[6 + k] for k in range(3)]
        facing = n[0] * ray.d.x + n[1] * ray.d.y + n[2] * ray.d.z
        scale = dr.select(facing > 0, -1.0, 1.0) * dr.rsqrt(dr.maximum(n[0] * n[0] + n[1] * n[1] + n[2] * n[2], 1e-30))
        n = [dr.select(hit, x * scale, 0.0) for x in n]
        if T is not None:
            e = self._pose_entries(T, 2 * H * H)
            n = [e[0 + r] * n[0] + e[4 + r] * n[1] + e[8 + r] * n[2] for r in range(3)]   # R^T n
        dr.eval(*n, hit)
        return np.stack([x.numpy() for x in n], axis=-1), hit.numpy().astype(bool)

    def _recast(self, T: np.ndarray, H: int, holes, depth: np.ndarray, rgb: np.ndarray, max_range: float) -> None:
        """Re-cast the pixels ``holes`` = (s, v, u) index arrays (Embree edge misses) with rays
        nudged by 1e-4 px, writing their range and colour into ``depth``/``rgb`` in place; a pixel
        that misses again stays invalid."""
        s, v, u = holes
        if len(s) == 0:
            return
        r, p = self.trace(self._nudged_rays(T, H, holes), max_range)
        depth[s, v, u] = r.numpy()
        rgb[s, v, u] = p.numpy().view(np.uint8).reshape(-1, 4)[:, :3]

    def _nudged_rays(self, T: np.ndarray, H: int, holes):
        """World rays of the pixels ``holes`` = (s, v, u), nudged by 1e-4 px off the pixel centre."""
        mi = self._mi
        s, v, u = holes
        eps = 1e-4  # pixels: moves the ray off the edge, far below the range accuracy that matters
        d_cam = erp.pixel_to_ray(u + 0.5 + eps, v + 0.5 + eps, H).astype(np.float64)
        R = T[s, :3, :3]
        d = np.einsum("nij,nj->ni", R, d_cam)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        o = T[s, :3, 3]
        return mi.Ray3f(mi.Point3f(np.ascontiguousarray(o.T.astype(np.float32))),
                        mi.Vector3f(np.ascontiguousarray(d.T.astype(np.float32))))

    def close(self) -> None:
        self._scene = None
        self._mesh = None
        self._faces = None
        self._placement_caster = None
        self._grids.clear()
