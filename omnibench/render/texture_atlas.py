"""The colour tables of the Mitsuba renderer (docs/design.md §5): two words per vertex, one word
per face and one texel atlas holding every texture.

The scene's meshes are concatenated into one triangle list, so the renderer's ``prim_index`` alone
names the face and the Mitsuba mesh's face buffer its three vertices. What a face's colour needs
(:func:`colour_tables`) is split by what varies where: per vertex, its UV (textured meshes) or its
packed colour (vertex colours, or the base colour); per face, the index of its mesh; per mesh, the
texel offset and size of its texture (width 0 = untextured). All textures (each distinct texture
object once) are stored as 3-byte RGB texels in one Dr.Jit UInt32 buffer (:class:`TexelAtlas`,
addressed by the mesh table's offsets; 3 bytes, not 4, as the atlas is most of a paper-scale
scene's memory), each decoded straight into it. The renderer's kernels read all of them
(``MitsubaRenderer.shade``).

Textures are row-major, row 0 at the top, sRGB uint8, stored unchanged.
"""

from __future__ import annotations

import os

import numpy as np

from omnibench.errors import InputError
from omnibench.provenance import usable_cpus
from omnibench.scenes.texture_image import TextureImage

MAX_TEXELS = (2**32 - 16) // 3   # texel k is at byte 3k of the atlas: 3k must fit 32 bits


def _pack_rgb(rgb: np.ndarray) -> np.ndarray:
    """uint8 [..., 3] -> uint32 r | g << 8 | b << 16 (one gather fetches a whole texel)."""
    rgb = rgb.astype(np.uint32)
    return rgb[..., 0] | (rgb[..., 1] << 8) | (rgb[..., 2] << 16)


def _texture_hw(texture, where: str) -> tuple[int, int]:
    """(height, width) of a SceneMesh texture (array or TextureImage) without decoding it."""
    if isinstance(texture, TextureImage):
        w, h = texture.size
    else:
        t = np.asarray(texture)
        if t.ndim not in (2, 3) or t.shape[0] < 1 or t.shape[1] < 1:
            raise InputError(f"{where}: texture must be [h, w] or [h, w, 3], got shape {t.shape}")
        h, w = t.shape[:2]
    if not (0 < h < 65536 and 0 < w < 65536):
        raise InputError(f"{where}: texture {w}x{h} must be between 1 and 65535 pixels a side")
    return int(h), int(w)


_CHUNK = 1 << 18   # faces per step of the face-table fill: bounds its int64 temporaries


def _alloc_numpy(shape: tuple[int, ...], dtype) -> np.ndarray:
    return np.empty(shape, dtype)


def colour_tables(meshes, scene_id: str, alloc=_alloc_numpy):
    """Concatenate ``meshes`` (world frame, metres) into one triangle list and build the colour tables.

    Returns ``(V [N,3] float32, F [M,3] uint32, vertex_words [N,2] uint32, face_mesh [M] uint32,
    mesh_textures [K,2] uint32, textures, n_texels)``. ``vertex_words``: the float32 bits of a
    textured mesh's vertex UV (u, v), else the vertex's packed colour r | g << 8 | b << 16 (vertex
    colours, else the base colour) and 0. ``face_mesh``: the index of each face's mesh.
    ``mesh_textures``: per mesh the texel offset of its texture in the atlas and width | height << 16,
    or (0, 0) for an untextured mesh. ``textures`` lists ``(texel offset, texture)`` once per
    distinct texture object, in atlas order (offsets are multiples of 4, so every texture starts on a
    32-bit word of the 3-byte atlas). Textures are row-major, row 0 at the top; a texture shared by
    several meshes is stored once. No texture is decoded here (see ``TexelAtlas``).

    ``alloc(shape, dtype)``: where the four large tables are written (uninitialised; every entry is
    written here), e.g. views of the renderer's own Dr.Jit arrays, so no staging copy exists. The
    face fill runs in steps of ``_CHUNK`` faces, so its temporaries stay small next to the tables.
    """
    n_faces = n_verts = 0
    for m in meshes:
        V, F = np.asarray(m.vertices), np.asarray(m.faces)
        if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
            raise InputError(f"mesh {m.name!r} of scene {scene_id!r}: vertices must be [N,3], faces [M,3]")
        if not np.all(np.isfinite(V)):
            raise InputError(f"mesh {m.name!r} of scene {scene_id!r} has non-finite vertices")
        if len(F) and (F.min() < 0 or F.max() >= len(V)):
            raise InputError(f"mesh {m.name!r} of scene {scene_id!r} has face indices outside its vertices")
        for what, arr, cols in (("uv", m.uv if m.texture is not None else None, 2),
                                ("vertex_colors", m.vertex_colors, 3)):
            shape = None if arr is None else np.shape(arr)
            if shape is not None and (len(shape) != 2 or shape[0] != len(V) or shape[1] < cols):
                raise InputError(f"mesh {m.name!r} of scene {scene_id!r}: {what} must be [{len(V)}, {cols}] "
                                 f"(one row per vertex), got shape {shape}")
        n_faces += len(F)
        n_verts += len(V)
    if 2 * n_verts >= 2**32:
        raise InputError(f"scene {scene_id!r} has {n_verts} vertices, more than the renderer's 32-bit "
                         "vertex tables can index (at most 2**31 - 1)")
    verts = alloc((n_verts, 3), np.float32)
    faces = alloc((n_faces, 3), np.uint32)
    vertex_words = alloc((n_verts, 2), np.uint32)
    face_mesh = alloc((n_faces,), np.uint32)
    mesh_textures = np.zeros((len(meshes), 2), np.uint32)
    textures: list[tuple[int, object]] = []
    tex_at: dict[int, tuple[int, int]] = {}   # id(texture) -> (texel offset, w | h << 16)
    n_vert = n_face = n_texels = 0
    for k, m in enumerate(meshes):
        V = np.asarray(m.vertices)
        F = np.asarray(m.faces)
        tex = None
        if m.texture is not None and m.uv is not None:
            key = id(m.texture)
            if key not in tex_at:
                h, w = _texture_hw(m.texture, f"mesh {m.name!r} of scene {scene_id!r}")
                n_texels = (n_texels + 3) & ~3     # a texture starts on a word: 4 texels = 3 words
                tex_at[key] = (n_texels, w | (h << 16))
                textures.append((n_texels, m.texture))
                n_texels += h * w
            tex = tex_at[key]
            mesh_textures[k] = tex
        _vertex_words(m, tex, vertex_words[n_vert:n_vert + len(V)])
        for lo in range(0, len(F), _CHUNK):
            f = F[lo:lo + _CHUNK].astype(np.int64)
            f += n_vert
            faces[n_face + lo:n_face + lo + len(f)] = f
        face_mesh[n_face:n_face + len(F)] = k
        verts[n_vert:n_vert + len(V)] = V
        n_vert += len(V)
        n_face += len(F)
    return verts, faces, vertex_words, face_mesh, mesh_textures, textures, n_texels


def _vertex_words(m, tex: tuple[int, int] | None, out: np.ndarray) -> None:
    """Write mesh ``m``'s rows of ``vertex_words`` (``out`` [N, 2] uint32): the float32 bits of its
    UV where it is textured (``tex``), else its packed vertex colours or base colour and 0."""
    if tex is not None:
        out[:] = np.ascontiguousarray(np.asarray(m.uv, dtype=np.float32)[:, :2]).view(np.uint32)
        return
    if m.vertex_colors is not None:
        out[:, 0] = _pack_rgb(np.asarray(m.vertex_colors)[:, :3])
    else:
        out[:, 0] = _pack_rgb(np.asarray(m.base_color, dtype=np.uint8))
    out[:, 1] = 0


def _array_texels(texture) -> np.ndarray:
    """An in-memory texture as uint8 [h, w, 3] (grey replicated, alpha dropped)."""
    tex = np.asarray(texture)
    if tex.ndim == 2:
        tex = np.repeat(tex[..., None], 3, axis=2)
    return tex[..., :3].astype(np.uint8, copy=False)


def atlas_words(n_texels: int) -> int:
    """32-bit words of an atlas of ``n_texels`` 3-byte texels (+1, so a texel's second word exists)."""
    return (3 * int(n_texels) + 3) // 4 + 1


class TexelAtlas:
    """Fills one Dr.Jit UInt32 array with the RGB bytes of every texture, 3 bytes a texel
    (texel k at bytes 3k..3k+2, r first; see ``MitsubaRenderer._fetch_texel``).

    Each texture is decoded (a TextureImage) or copied (an array) straight into its slot: on the
    LLVM backend into the Dr.Jit array's own memory through its numpy view, elsewhere through one
    texture-sized staging buffer scattered into it (textures start on a word, see
    ``colour_tables``). Decoding runs on up to ``threads`` threads (PIL and numpy release the GIL),
    at most ``threads`` textures in flight, so the transient memory is a few textures, never a
    second copy of the atlas.
    """

    def __init__(self, mi, dr, n_texels: int):
        from omnibench.render.mitsuba_import import host_writable

        self._mi, self._dr = mi, dr
        # every texture's bytes are written below
        self.array, view = host_writable(mi, dr, mi.UInt32, atlas_words(n_texels))
        self._bytes = view.view(np.uint8) if view is not None else None

    @staticmethod
    def _write(texture, out: np.ndarray) -> None:
        """The texture's RGB bytes into uint8 ``out`` [3·h·w]."""
        rgb = texture.decode() if isinstance(texture, TextureImage) else _array_texels(texture)
        np.copyto(out, rgb.reshape(-1))

    def _fill_one(self, offset: int, texture, n: int):
        if self._bytes is not None:
            self._write(texture, self._bytes[3 * offset:3 * (offset + n)])
            return None
        buf = np.zeros((3 * n + 3) // 4, np.uint32)
        self._write(texture, buf.view(np.uint8)[:3 * n])
        return buf

    def _store(self, offset: int, buf: np.ndarray) -> None:
        mi, dr = self._mi, self._dr
        idx = dr.arange(mi.UInt32, len(buf)) + dr.opaque(mi.UInt32, 3 * offset // 4)
        dr.scatter(self.array, mi.UInt32(buf), idx)
        dr.eval(self.array)

    def fill(self, textures, threads: int) -> None:
        """Write every ``(offset, texture)`` of ``textures`` into the atlas."""
        jobs = [(off, tex, int(np.prod(_texture_hw(tex, "texture")))) for off, tex in textures]
        lazy = any(isinstance(t, TextureImage) for _, t, _ in jobs)
        if threads <= 1 or len(jobs) <= 1 or not lazy:
            for off, tex, n in jobs:
                buf = self._fill_one(off, tex, n)
                if buf is not None:
                    self._store(off, buf)
            return
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="omnibench-texture") as pool:
            pending: list = []
            it = iter(jobs)
            for off, tex, n in it:
                pending.append((off, pool.submit(self._fill_one, off, tex, n)))
                if len(pending) >= threads:
                    break
            try:
                while pending:
                    off, fut = pending.pop(0)
                    buf = fut.result()
                    if buf is not None:
                        self._store(off, buf)
                    del buf
                    nxt = next(it, None)
                    if nxt is not None:
                        pending.append((nxt[0], pool.submit(self._fill_one, *nxt)))
            finally:
                for _, fut in pending:
                    fut.cancel()


def texture_threads() -> int:
    """Threads that decode textures (``OMNIBENCH_TEXTURE_THREADS``, default: the usable CPUs, at most 8)."""
    env = os.environ.get("OMNIBENCH_TEXTURE_THREADS")
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            raise InputError(f"OMNIBENCH_TEXTURE_THREADS must be an integer, got {env!r}") from None
    return max(1, min(8, usable_cpus()))
