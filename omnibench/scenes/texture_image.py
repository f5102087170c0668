"""Texture images decoded on demand, so a loaded scene does not hold its decoded texels.

A paper-scale scene carries hundreds of MB of decoded texels (HM3D: tens of 2k-4k images). A
``SceneMesh.texture`` may therefore be a :class:`TextureImage` instead of an array: it knows its
size from the image header and decodes only when asked, each time from its source (an image file,
a byte range of a GLB, or compressed bytes in memory), keeping nothing decoded. The Mitsuba
backend decodes each one straight into its texel atlas, several at a time on threads; every other consumer calls ``np.asarray(texture)`` and gets the uint8 ``[h, w, 3]``
array it always did (``__array__``).

Pixels: sRGB uint8, row 0 at the top (the ``SceneMesh.texture`` convention), alpha dropped;
16-bit grey images are scaled to 8 bits (/256 when any value exceeds 255). A glTF
``baseColorFactor`` is multiplied in (``factor``, 0-255 scale). ``max_size`` (``--texture-max-size``)
shrinks an image whose longer side exceeds it to fit, keeping its aspect ratio, with an area
(box) filter; without it the pixels are exactly the decoded file's.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Callable

import numpy as np

from omnibench.errors import InputError

_SIXTEEN_BIT = ("I;16", "I;16B", "I;16L", "I")


def fit_size(width: int, height: int, max_size: int | None) -> tuple[int, int]:
    """(w, h) of a ``width`` x ``height`` image shrunk so that its longer side is at most
    ``max_size`` (aspect kept, each side >= 1); unchanged when it already fits or ``max_size`` is None."""
    if max_size is None or max(width, height) <= max_size:
        return int(width), int(height)
    s = max_size / max(width, height)
    return max(1, int(round(width * s))), max(1, int(round(height * s)))


class _ImageSource:
    """Where a texture's compressed bytes are: a whole file, a byte range of a file, or bytes in
    memory. Calling it opens them (``limit``: at most that many bytes, for a header). A plain object,
    so scenes holding TextureImages pickle."""

    def __init__(self, path: Path | None = None, offset: int = 0, length: int | None = None,
                 data: bytes | None = None):
        self.path, self.offset, self.length, self.data = path, int(offset), length, data

    def __call__(self, limit: int | None = None):
        if self.data is not None:
            return io.BytesIO(self.data if limit is None else self.data[:limit])
        if self.length is None and limit is None:
            return open(self.path, "rb")
        n = self.length if self.length is not None else limit
        n = n if limit is None else min(n, limit)
        with open(self.path, "rb") as fh:
            fh.seek(self.offset)
            return io.BytesIO(fh.read(n))


class TextureImage:
    """One texture image, decoded on demand (see the module docstring).

    label: what error messages call it (a file, or "image N of mesh file F").
    """

    def __init__(self, opener: Callable[[], "io.BufferedIOBase"], label: str, size: tuple[int, int],
                 factor: np.ndarray | None = None, max_size: int | None = None):
        self._opener = opener
        self.label = label
        self.source_size = (int(size[0]), int(size[1]))
        self.factor = None if factor is None else np.asarray(factor, np.float64)[:3]
        self.max_size = max_size

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def from_file(cls, path: str | Path, label: str | None = None) -> "TextureImage":
        """An image file (PNG, JPEG, ...). Its header is read now: a missing file or one that is no
        image is an InputError here, at scene load; a truncated one fails when decoded."""
        path = Path(path)
        label = label or f"texture file {path}"
        opener = _ImageSource(path)
        return cls(opener, label, _header_size(opener, label, missing=f"texture file {path} not found"))

    @classmethod
    def from_region(cls, path: str | Path, offset: int, length: int, label: str,
                    factor: np.ndarray | None = None) -> "TextureImage":
        """``length`` bytes at ``offset`` of ``path`` (an image embedded in a GLB's binary chunk)."""
        opener = _ImageSource(Path(path), offset, int(length))
        try:  # the header is near the start: read a little of the image for its size
            size = _header_size(lambda: opener(1 << 18), label)
        except InputError:
            size = _header_size(opener, label)
        return cls(opener, label, size, factor)

    @classmethod
    def from_bytes(cls, data: bytes, label: str, factor: np.ndarray | None = None) -> "TextureImage":
        """Compressed image bytes held in memory (e.g. a glTF ``data:`` URI)."""
        opener = _ImageSource(data=bytes(data))
        return cls(opener, label, _header_size(opener, label), factor)

    def with_max_size(self, max_size: int | None) -> "TextureImage":
        """The same source, decoded shrunk to fit ``max_size`` (area filter); None = full size."""
        return TextureImage(self._opener, self.label, self.source_size, self.factor, max_size)

    # -- what it decodes to -------------------------------------------------------------------
    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the decoded array."""
        return fit_size(*self.source_size, self.max_size)

    @property
    def shape(self) -> tuple[int, int, int]:
        w, h = self.size
        return (h, w, 3)

    @property
    def ndim(self) -> int:
        return 3

    @property
    def dtype(self):
        return np.dtype(np.uint8)

    @property
    def nbytes(self) -> int:
        """Bytes of the decoded RGB array (3 a texel)."""
        w, h = self.size
        return 3 * w * h

    def decode(self) -> np.ndarray:
        """The texture as a new uint8 [h, w, 3] array (row 0 at the top)."""
        from PIL import Image

        try:
            with self._opener() as fh, Image.open(fh) as im:
                im.load()
                if im.mode in _SIXTEEN_BIT:
                    arr = np.asarray(im, dtype=np.float64)
                    arr = np.clip(arr / (256.0 if arr.max() > 255 else 1.0), 0, 255).astype(np.uint8)
                    im = Image.fromarray(arr, mode="L")
                if im.mode != "RGB":
                    im = im.convert("RGB")
                w, h = self.size
                if (w, h) != im.size:
                    im = im.resize((w, h), Image.Resampling.BOX)
                arr = np.asarray(im, dtype=np.uint8)
        except FileNotFoundError:
            raise InputError(f"{self.label} not found") from None
        except InputError:
            raise
        except Exception as e:
            raise InputError(f"{self.label}: cannot decode image ({type(e).__name__}: {e})") from e
        if arr.shape != self.shape:
            raise InputError(f"{self.label}: decoded to {arr.shape[1]}x{arr.shape[0]}, but its header said "
                             f"{self.source_size[0]}x{self.source_size[1]}")
        if self.factor is not None and np.any(self.factor < 254.5):
            arr = np.clip(np.rint(arr.astype(np.float32) * (self.factor / 255.0)), 0, 255).astype(np.uint8)
        if not arr.flags.writeable or not arr.flags.c_contiguous:
            arr = np.array(arr, order="C")
        return arr

    def __array__(self, dtype=None, copy=None):
        arr = self.decode()
        return arr if dtype is None else arr.astype(dtype, copy=False)

    def __repr__(self) -> str:
        w, h = self.size
        return f"TextureImage({self.label!r}, {w}x{h})"


def _header_size(opener, label: str, missing: str | None = None) -> tuple[int, int]:
    from PIL import Image, UnidentifiedImageError

    try:
        with opener() as fh, Image.open(fh) as im:
            return im.size
    except FileNotFoundError:
        raise InputError(missing or f"{label} not found") from None
    except Image.DecompressionBombError as e:  # PIL refuses headers far above its pixel limit
        raise InputError(f"{label}: too large to decode ({e}); shrink the image") from None
    except UnidentifiedImageError:
        raise InputError(f"{label}: not an image PIL can decode") from None
    except OSError as e:
        raise InputError(f"{label}: cannot read image ({type(e).__name__}: {e})") from e


def texture_nbytes(texture) -> int:
    """Decoded RGB bytes of a SceneMesh texture (array or TextureImage) without decoding it."""
    if isinstance(texture, TextureImage):
        return texture.nbytes
    t = np.asarray(texture)
    return int(t.shape[0] * t.shape[1] * 3)


def limit_texture(texture, max_size: int | None):
    """``texture`` (array or TextureImage) shrunk to fit ``max_size`` (area filter), or unchanged."""
    if max_size is None or texture is None:
        return texture
    if isinstance(texture, TextureImage):
        return texture.with_max_size(max_size)
    arr = np.asarray(texture)
    h, w = arr.shape[:2]
    nw, nh = fit_size(w, h, max_size)
    if (nw, nh) == (w, h):
        return texture
    from PIL import Image

    im = Image.fromarray(np.ascontiguousarray(arr[..., :3].astype(np.uint8)))
    return np.asarray(im.resize((nw, nh), Image.Resampling.BOX), dtype=np.uint8).copy()


def limit_scene_textures(scene, max_size: int | None):
    """Shrink every texture of ``scene`` (in place) to fit ``max_size``; shared textures stay shared."""
    if max_size is None:
        return scene
    done: dict[int, object] = {}
    originals = []  # keeps every replaced texture alive, so no id() is reused during the loop
    for m in scene.meshes:
        if m.texture is not None:
            key = id(m.texture)
            if key not in done:
                originals.append(m.texture)
                done[key] = limit_texture(m.texture, max_size)
            m.texture = done[key]
    return scene
