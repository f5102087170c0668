"""Cell codecs of the shard format (docs/design.md §4): PNG for colour, single-channel OpenEXR for depth.

Every cell is a complete, standard file, so users decode it with PIL/OpenCV (PNG) or OpenEXR
without omnibench. Depth cells hold ERP *range* in metres (0 = invalid) in one channel named ``Z``.

Why these defaults (the measurements are in ``benchmarks/RESULTS.md``, "Dataset writing", made by
``benchmarks/bench_write.py`` on rendered views):

* Colour: PNG written *stored* (zlib stored blocks, filter 0 on every row) by :func:`_stored_png`,
  and the shard's ``rgb`` column zstd-compressed by Parquet (fast level -1): deflate inside the PNG
  costs several times the time of the stored file for a modest size gain over zstd of the stored
  file, and Parquet decompresses transparently, so every cell a user reads is still a standard PNG.
  The stored writer is one vectorised copy + ``zlib.compress(level=0)`` + ``zlib.crc32``, faster
  than a general PNG encoder. ``encode_png(rgb, level=N)`` with N > 0 writes a deflated PNG (OpenCV).
* Depth: OpenEXR, one channel ``Z``, ``ZIP`` compression (zlib over 16-scanline blocks, docs/design.md §4).
  When the ``deflate`` package (libdeflate) is installed, ZIP files are written by :func:`_zip_exr`
  (the OpenEXR layout, header byte-identical to the library's, libdeflate), which is faster than
  the OpenEXR binding at a slightly larger size; without it, by the binding. Both decode to the same
  pixels with OpenEXR. libdeflate, not ISA-L: its output is a function of the input and the level
  only, so a shard's bytes are the same in every process (ISA-L's deflate, through ``isal``, can give
  another, equally valid stream for the same chunk in another process).
  ``half`` is the default: its relative spacing is 2^-11, so the error is <= 0.025 % of the range
  (<= 3.9 mm at 13 m, <= 31 mm at 100 m), far below the renderer's own accuracy (one 640x320 ERP
  pixel spans 0.56 deg, so the range varies by >= 1 % across a pixel on any surface tilted more than
  ~45 deg), and half ZIP cells are far smaller and faster to write than float32 ZIP, whose noisy low
  mantissa bits barely compress. ``float32`` stays available and is lossless.
"""

from __future__ import annotations

import io
import struct
import zlib

import numpy as np

from omnibench.errors import InputError

#: zlib level of PNG colour cells in shards (0 = stored; the Parquet column is zstd-compressed).
PNG_LEVEL = 0
#: zlib level for PNG files meant to be opened loose (the default of ``encode_png``): level 3 is
#: nearly as small as level 6 and much faster on rendered views (benchmarks/RESULTS.md).
PNG_LEVEL_LOOSE = 3
#: libdeflate level inside EXR ZIP blocks (0-12): level 1 is the size/time balance measured
#: in benchmarks/RESULTS.md. The OpenEXR binding offers no level and uses its default.
EXR_ZIP_LEVEL = 1
#: Name of the single EXR channel holding range depth.
DEPTH_CHANNEL = "Z"
#: Accepted depth dtypes (CLI ``--depth-dtype``).
DEPTH_DTYPES = ("float32", "half")

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_EXR_MAGIC = b"\x76\x2f\x31\x01"


def _cv2():
    import cv2

    return cv2


def encode_png(rgb: np.ndarray, level: int = PNG_LEVEL_LOOSE) -> bytes:
    """Encode an [H, W, 3] uint8 sRGB image as PNG bytes (RGB channel order inside the file).

    ``level`` is the zlib level: the default suits loose files; shards use ``PNG_LEVEL`` (0, stored).
    """
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise InputError(f"encode_png expects an [H, W, 3] uint8 image, got {rgb.dtype} {rgb.shape}")
    if int(level) == 0:
        return _stored_png(rgb)
    cv2 = _cv2()
    params = [cv2.IMWRITE_PNG_COMPRESSION, int(level)]
    # OpenCV writes BGR-ordered arrays; flip the channel axis so the file holds RGB.
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]), params)
    if not ok:
        raise InputError(f"OpenCV failed to encode a {rgb.shape} image as PNG")
    return buf.tobytes()


def _checksums():
    """(crc32, adler32) with zlib's signatures: libdeflate's when the ``deflate`` package is
    installed (same values, ~9-40x faster on a 600 KB cell), else zlib's."""
    libdeflate = _libdeflate()
    if libdeflate is not None:
        return libdeflate.crc32, libdeflate.adler32
    return zlib.crc32, zlib.adler32


def _png_chunk(kind: bytes, data) -> bytes:
    return b"".join(_png_chunk_parts(kind, data))


def _png_chunk_parts(kind: bytes, data) -> tuple:
    """A PNG chunk as (length + type, data, CRC-32) pieces, so a large ``data`` buffer is copied
    only once, by the final join."""
    crc32 = _checksums()[0]
    return struct.pack(">I", len(data)) + kind, data, struct.pack(">I", crc32(data, crc32(kind)))


def _stored_png(rgb: np.ndarray) -> bytes:
    """A standard PNG (RGB8, filter type 0 on every row) whose zlib stream uses stored blocks.

    Written here rather than by OpenCV (libpng walks the rows and computes the checksums in small
    pieces, ~1.7 ms per 640x320 view): each image row is one stored deflate block, so the whole
    zlib stream is ONE strided numpy copy of the pixels into rows of [5-byte block header, filter
    byte 0, row bytes], plus the Adler-32 of the rows (each row's filter byte + pixels is
    contiguous there) and the chunk's CRC-32. The bytes follow the PNG specification (IHDR, one
    IDAT, IEND) and RFC 1950/1951 (stored blocks of <= 65535 bytes), so any decoder reads them.
    """
    h, w, _ = rgb.shape
    row_len = 1 + 3 * w                                   # filter byte + pixels: one block's payload
    if row_len > 0xFFFF:                                  # a stored block holds at most 65535 bytes
        rows = np.zeros((h, row_len), dtype=np.uint8)
        rows[:, 1:] = rgb.reshape(h, 3 * w)
        idat = zlib.compress(rows, 0)
    else:
        crc32, adler32 = _checksums()
        stream = np.empty(2 + h * (5 + row_len) + 4, dtype=np.uint8)
        stream[:2] = (0x78, 0x01)                         # zlib header: deflate, 32 K window, no dict
        body = stream[2:-4].reshape(h, 5 + row_len)
        header = np.frombuffer(struct.pack("<BHHB", 0, row_len, row_len ^ 0xFFFF, 0), dtype=np.uint8)
        body[:, :6] = header                              # BFINAL=0 BTYPE=00, LEN, NLEN, filter 0
        body[-1, 0] = 1                                   # BFINAL on the last row's block
        body[:, 6:] = rgb.reshape(h, 3 * w)
        adler = 1
        for r in range(h):
            adler = adler32(body[r, 5:], adler)
        stream[-4:] = np.frombuffer(struct.pack(">I", adler), dtype=np.uint8)
        idat = stream
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)  # 8-bit truecolour, deflate, adaptive, no interlace
    return b"".join((_PNG_SIGNATURE, _png_chunk(b"IHDR", ihdr), *_png_chunk_parts(b"IDAT", idat),
                     _png_chunk(b"IEND", b"")))


def decode_png(data: bytes) -> np.ndarray:
    """Decode PNG bytes to an [H, W, 3] uint8 RGB array (grey or RGBA files are converted).

    A cell laid out exactly as :func:`_stored_png` writes it (checked byte for byte, CRCs and
    Adler-32 included) is read back by one strided copy; any other PNG, and any cell failing a
    check, goes to OpenCV (which reports the corruption)."""
    if not bytes(data[:8]) == _PNG_SIGNATURE:
        raise InputError("cell is not a PNG file (bad signature)")
    fast = _read_stored_png(data)
    if fast is not None:
        return fast
    cv2 = _cv2()
    rgb_flag = getattr(cv2, "IMREAD_COLOR_RGB", None)
    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR if rgb_flag is None else rgb_flag)
    if img is None:
        raise InputError("corrupt PNG cell: OpenCV could not decode it")
    return img if rgb_flag is not None else np.ascontiguousarray(img[:, :, ::-1])


def _read_stored_png(data) -> np.ndarray | None:
    """Pixels of a PNG in exactly :func:`_stored_png`'s layout (one stored deflate block per row,
    filter 0), or None when ``data`` is laid out any other way or fails a checksum."""
    buf = np.frombuffer(data, dtype=np.uint8)
    if len(buf) < 57 or bytes(buf[8:16]) != b"\x00\x00\x00\x0dIHDR":
        return None
    w, h = struct.unpack(">II", bytes(buf[16:24]))
    row_len = 1 + 3 * w
    if bytes(buf[24:29]) != b"\x08\x02\x00\x00\x00" or not (0 < w and row_len <= 0xFFFF and 0 < h):
        return None
    stream_len = 2 + h * (5 + row_len) + 4
    if len(buf) != 33 + 8 + stream_len + 4 + 12:
        return None
    crc32, adler32 = _checksums()
    if struct.unpack(">I", bytes(buf[29:33]))[0] != crc32(bytes(buf[12:29])):
        return None
    if struct.unpack(">I", bytes(buf[33:37]))[0] != stream_len or bytes(buf[37:41]) != b"IDAT":
        return None
    stream = buf[41:41 + stream_len]
    if struct.unpack(">I", bytes(buf[41 + stream_len:45 + stream_len]))[0] != crc32(stream, crc32(b"IDAT")):
        return None
    if bytes(buf[45 + stream_len:]) != _png_chunk(b"IEND", b"") or bytes(stream[:2]) != b"\x78\x01":
        return None
    body = stream[2:-4].reshape(h, 5 + row_len)
    header = np.frombuffer(struct.pack("<BHHB", 0, row_len, row_len ^ 0xFFFF, 0), dtype=np.uint8)
    if not (np.array_equal(body[:-1, :6], np.broadcast_to(header, (h - 1, 6)))
            and body[-1, 0] == 1 and np.array_equal(body[-1, 1:6], header[1:])):
        return None
    adler = 1
    for r in range(h):
        adler = adler32(body[r, 5:], adler)
    if struct.unpack(">I", bytes(stream[-4:]))[0] != adler:
        return None
    return body[:, 6:].reshape(h, w, 3).copy()


def _exr_compression(name: str):
    import OpenEXR

    table = {"zip": OpenEXR.ZIP_COMPRESSION, "zips": OpenEXR.ZIPS_COMPRESSION,
             "none": OpenEXR.NO_COMPRESSION, "piz": OpenEXR.PIZ_COMPRESSION}
    try:
        return table[name]
    except KeyError:
        raise InputError(f"unknown EXR compression {name!r}; choose one of {sorted(table)}") from None


def encode_exr(depth: np.ndarray, dtype: str = "float32", compression: str = "zip",
               level: int = EXR_ZIP_LEVEL) -> bytes:
    """Encode an [H, W] range map (metres, 0 = invalid) as a single-channel (``Z``) OpenEXR file.

    ``dtype`` is ``float32`` (lossless, the default here) or ``half`` (IEEE binary16: relative
    spacing 2^-11, max 65504 m; the renderer's 100 m range cap keeps values finite). Shards use the
    render job's ``depth_dtype`` (default ``half``, see the module docstring).

    ZIP files are written by :func:`_zip_exr` (libdeflate at ``level``) when the ``deflate``
    package is installed, otherwise by the OpenEXR binding; both decode to the same pixels.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise InputError(f"encode_exr expects an [H, W] depth map, got shape {depth.shape}")
    if dtype == "float32":
        arr = np.ascontiguousarray(depth, dtype=np.float32)
    elif dtype in ("half", "float16"):
        arr = np.ascontiguousarray(depth, dtype=np.float16)
    else:
        raise InputError(f"unknown depth dtype {dtype!r}; choose one of {DEPTH_DTYPES}")
    if compression == "zip" and _libdeflate() is not None and arr.size > 0:
        return _zip_exr(arr, int(level))
    return _binding_exr(arr, compression)


def _binding_exr(arr: np.ndarray, compression: str) -> bytes:
    """The same file written by the OpenEXR binding (any compression; its default ZIP level)."""
    import OpenEXR

    # The binding has no ZIP-level setting (a "zipCompressionLevel" key only adds a custom
    # attribute); OpenEXR uses its default level.
    header = {"compression": _exr_compression(compression), "type": OpenEXR.scanlineimage}
    # One thread: parallelism comes from the render workers; EXR's own pool would oversubscribe.
    f = OpenEXR.File(header, {DEPTH_CHANNEL: arr}, num_threads=1) if _FILE_TAKES_THREADS else \
        OpenEXR.File(header, {DEPTH_CHANNEL: arr})
    out = io.BytesIO()
    f.write(out)
    return out.getvalue()


_LIBDEFLATE = []


def _libdeflate():
    """The ``deflate`` module (libdeflate: zlib-format streams, crc32, adler32) or None."""
    if not _LIBDEFLATE:
        try:
            import deflate
        except ImportError:
            deflate = None
        _LIBDEFLATE.append(deflate)
    return _LIBDEFLATE[0]


#: Scanlines per chunk of a ZIP-compressed EXR (fixed by the format; ZIPS is 1).
_EXR_ZIP_LINES = 16
_EXR_PIXEL_TYPE = {np.dtype(np.float16): 1, np.dtype(np.float32): 2}  # HALF, FLOAT


def _exr_attr(name: str, kind: str, value: bytes) -> bytes:
    return name.encode() + b"\0" + kind.encode() + b"\0" + struct.pack("<i", len(value)) + value


def _zip_exr_header(w: int, h: int, dtype) -> bytes:
    """The header :func:`_zip_exr` writes for a w x h image of ``dtype`` (float16 / float32)."""
    box = struct.pack("<iiii", 0, 0, w - 1, h - 1)
    chlist = DEPTH_CHANNEL.encode() + b"\0" + struct.pack("<iB3xii", _EXR_PIXEL_TYPE[np.dtype(dtype)], 0, 1, 1) + b"\0"
    return b"".join((_EXR_MAGIC, struct.pack("<i", 2),
                     _exr_attr("channels", "chlist", chlist),
                     _exr_attr("compression", "compression", b"\x03"),  # ZIP_COMPRESSION
                     _exr_attr("dataWindow", "box2i", box), _exr_attr("displayWindow", "box2i", box),
                     _exr_attr("lineOrder", "lineOrder", b"\x00"),  # INCREASING_Y
                     _exr_attr("pixelAspectRatio", "float", struct.pack("<f", 1.0)),
                     _exr_attr("screenWindowCenter", "v2f", struct.pack("<ff", 0.0, 0.0)),
                     _exr_attr("screenWindowWidth", "float", struct.pack("<f", 1.0)),
                     _exr_attr("type", "string", b"scanlineimage"), b"\0"))


def _zip_exr(arr: np.ndarray, level: int) -> bytes:
    """A single-part scanline OpenEXR file, one channel ``Z`` (half or float), ZIP compression.

    Follows the OpenEXR file layout: magic + version 2, the required header attributes (the
    same ones the OpenEXR library writes), a table of absolute chunk offsets, then one chunk per
    16 scanlines: (first y, byte count, data). ZIP chunk data is the pixel bytes split into even-
    then odd-indexed bytes, delta-coded (d = b[i] - b[i-1] + 128 mod 256), zlib-compressed, or
    raw when that is not smaller. The split and the deltas run vectorised over all chunks; the
    deflate is libdeflate (``level`` 0-12; faster than OpenEXR's own zlib on rendered ranges).
    """
    libdeflate = _libdeflate()
    h, w = arr.shape
    header = _zip_exr_header(w, h, arr.dtype)
    raw = np.ascontiguousarray(arr, dtype=arr.dtype.newbyteorder("<")).view(np.uint8).reshape(h, -1)
    lv = min(max(int(level), 0), 12)
    full = h // _EXR_ZIP_LINES * _EXR_ZIP_LINES
    blocks = [raw[:full].reshape(full // _EXR_ZIP_LINES, -1)] if full else []
    if full < h:
        blocks.append(raw[full:].reshape(1, -1))
    chunks = []
    y = 0
    for b in blocks:  # at most two batches: all full 16-line chunks at once, then the remainder
        split = b.reshape(b.shape[0], -1, 2).transpose(0, 2, 1).reshape(b.shape[0], -1)  # even, odd bytes
        coded = np.empty_like(split)
        coded[:, 0] = split[:, 0]
        np.subtract(split[:, 1:], split[:, :-1], out=coded[:, 1:])  # uint8 wraps mod 256
        coded[:, 1:] += 128
        for k in range(b.shape[0]):
            packed = libdeflate.zlib_compress(coded[k], lv)
            if len(packed) >= b.shape[1]:
                packed = b[k].tobytes()
            chunks.append(struct.pack("<ii", y, len(packed)) + packed)
            y += _EXR_ZIP_LINES
    offset = len(header) + 8 * len(chunks)
    table = []
    for c in chunks:
        table.append(offset)
        offset += len(c)
    return header + struct.pack(f"<{len(table)}Q", *table) + b"".join(chunks)


def _file_takes_threads() -> bool:
    try:
        import OpenEXR

        return "num_threads" in (OpenEXR.File.__init__.__doc__ or "")
    except ImportError:
        return False


_FILE_TAKES_THREADS = _file_takes_threads()


def decode_exr(data: bytes, as_stored: bool = False) -> np.ndarray:
    """Decode a single-channel EXR cell to an [H, W] float32 range map (half is widened exactly), or
    with ``as_stored`` in its stored pixel type (float16 for half cells, float32 otherwise)."""
    import OpenEXR

    if bytes(data[:4]) != _EXR_MAGIC:
        raise InputError("cell is not an OpenEXR file (bad magic number)")
    try:
        f = OpenEXR.File(io.BytesIO(bytes(data)), separate_channels=True)
        channels = f.channels()
    except Exception as e:  # the binding raises plain RuntimeError / ValueError on corrupt data
        raise InputError(f"corrupt EXR cell: {e}") from e
    if DEPTH_CHANNEL in channels:
        px = channels[DEPTH_CHANNEL].pixels
    elif len(channels) == 1:
        px = next(iter(channels.values())).pixels
    else:
        raise InputError(f"EXR cell has channels {sorted(channels)}; expected one channel "
                         f"{DEPTH_CHANNEL!r}")
    if as_stored and px.dtype in (np.float16, np.float32):
        return np.ascontiguousarray(px)
    return np.ascontiguousarray(px, dtype=np.float32)


def depth_valid(depth: np.ndarray) -> np.ndarray:
    """``depth > 0`` (bool, same shape) for float16 or float32 range maps.

    numpy compares float16 without vector instructions (about 10x slower than the rest of decoding a
    half cell); on the bit pattern, a float16 is > 0 exactly when it is +subnormal..+inf, i.e. its
    bits minus 1 (wrapping at 0) are < 0x7C00: +0, every negative (sign bit set) and NaN fall outside."""
    if depth.dtype == np.float16:
        return (depth.view(np.uint16) - np.uint16(1)) < np.uint16(0x7C00)
    return depth > 0


# IEEE bit patterns below +inf are exactly the finite values with a clear sign bit.
_POSITIVE_FINITE_BELOW = {np.dtype(np.float16): (np.uint16, 0x7C00), np.dtype(np.float32): (np.uint32, 0x7F800000)}


def depth_finite_non_negative(depth: np.ndarray) -> bool:
    """Every value of a range map finite and >= 0 (``schema.view_problems``). The integer test on
    the bit pattern decides the common case (numpy's float16 ``isfinite``/``min`` have no vector
    loops); anything it rejects (say -0.0) falls back to the float test, so the decision is the
    float test's."""
    if depth.size == 0:
        return True
    bits = _POSITIVE_FINITE_BELOW.get(depth.dtype)
    if bits is not None and depth.flags.c_contiguous and depth.view(bits[0]).max() < bits[1]:
        return True
    return bool(np.all(np.isfinite(depth)) and depth.min() >= 0)


def exr_pixel_type(data: bytes) -> str:
    """``float32`` or ``half``: the stored pixel type of an EXR cell (for verify / inspect)."""
    import OpenEXR

    f = OpenEXR.File(io.BytesIO(bytes(data)), separate_channels=True)
    px = next(iter(f.channels().values())).pixels
    return "half" if px.dtype == np.float16 else "float32"


def half_quantization_bound(depth: np.ndarray) -> np.ndarray:
    """Largest error (metres) round-to-nearest binary16 makes for each value: half a ulp."""
    d = np.abs(np.asarray(depth, dtype=np.float32)).astype(np.float16)
    return (np.spacing(d).astype(np.float32) / 2.0)


#: Channel names of a normal-map cell (camera-frame x, y, z of a unit normal).
NORMAL_CHANNELS = ("X", "Y", "Z")


def encode_normals_exr(normals: np.ndarray) -> bytes:
    """Encode [H, W, 3] unit normals (camera frame, 0 = invalid) as a half-float OpenEXR file with
    channels X, Y, Z (ZIP). Half keeps a unit vector's components to 2^-12 (<= 2.5e-4)."""
    import OpenEXR

    n = np.asarray(normals)
    if n.ndim != 3 or n.shape[2] != 3:
        raise InputError(f"encode_normals_exr expects [H, W, 3] normals, got shape {n.shape}")
    half = n.astype(np.float16)
    header = {"compression": _exr_compression("zip"), "type": OpenEXR.scanlineimage}
    chans = {c: np.ascontiguousarray(half[..., i]) for i, c in enumerate(NORMAL_CHANNELS)}
    f = OpenEXR.File(header, chans, num_threads=1) if _FILE_TAKES_THREADS else OpenEXR.File(header, chans)
    out = io.BytesIO()
    f.write(out)
    return out.getvalue()


def decode_normals_exr(data: bytes) -> np.ndarray:
    """Decode a normal-map cell to [H, W, 3] float32 (camera-frame X, Y, Z)."""
    import OpenEXR

    if bytes(data[:4]) != _EXR_MAGIC:
        raise InputError("normals cell is not an OpenEXR file (bad magic number)")
    try:
        f = OpenEXR.File(io.BytesIO(bytes(data)), separate_channels=True)
        channels = f.channels()
    except Exception as e:
        raise InputError(f"corrupt EXR normals cell: {e}") from e
    if not all(c in channels for c in NORMAL_CHANNELS):
        raise InputError(f"EXR normals cell has channels {sorted(channels)}; expected X, Y, Z")
    return np.ascontiguousarray(np.stack([channels[c].pixels for c in NORMAL_CHANNELS], axis=-1), dtype=np.float32)
