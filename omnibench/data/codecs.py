"""Cell codecs of the shard format (DESIGN §4): PNG for colour, single-channel OpenEXR for depth.

Every cell is a complete, standard file, so users decode it with PIL/OpenCV (PNG) or OpenEXR
without omnibench. Depth cells hold ERP *range* in metres (0 = invalid) in one channel named ``Z``.

The defaults were chosen by ``benchmarks/bench_write.py`` on rendered demo views (table in
``benchmarks/results/data.md``):

* Colour: PNG written *stored* (zlib level 0, no filter) by OpenCV, and the shard's ``rgb`` column
  zstd-compressed by Parquet (fast level -1). zlib inside PNG costs ~12x the time of the stored file
  (adaptive filters + deflate: ~20 ms per 640x320 view here) for ~20 % fewer bytes than zstd -1 of
  the stored file gives; Parquet decompresses transparently, so every cell a user reads is still
  a standard PNG. ``encode_png(rgb, level=N)`` writes a deflated PNG for loose files.
* Depth: OpenEXR, one channel ``Z``, ``ZIP`` compression (zlib over 16-scanline blocks, DESIGN §4).
  ``half`` is the default: its relative spacing is 2^-11, so the error is <= 0.025 % of the range
  (<= 3.9 mm at 13 m, <= 31 mm at 100 m), far below the renderer's own accuracy (one 640x320 ERP
  pixel spans 0.56 deg, so the range varies by >= 1 % across a pixel on any surface tilted
  more than ~45 deg; the two backends agree to 0.5 %), and half ZIP cells are ~10x smaller and
  ~3x faster to write than float32 ZIP, whose noisy low mantissa bits barely compress (-5 %).
  ``float32`` stays available and is lossless.
"""

from __future__ import annotations

import io

import numpy as np

from omnibench.errors import InputError

#: zlib level of PNG colour cells in shards (0 = stored; the Parquet column is zstd-compressed).
PNG_LEVEL = 0
#: zlib level for PNG files meant to be opened loose (the default of ``encode_png``): level 3 is
#: within 0.5 % of level 6's size at a third of its time on rendered views.
PNG_LEVEL_LOOSE = 3
#: zlib level inside EXR ZIP blocks (1-9).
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
    cv2 = _cv2()
    params = [cv2.IMWRITE_PNG_COMPRESSION, int(level)]
    if int(level) == 0:  # filters only help deflate; a stored PNG skips the per-row filter search
        params += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]
    # OpenCV writes BGR-ordered arrays; flip the channel axis so the file holds RGB.
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]), params)
    if not ok:
        raise InputError(f"OpenCV failed to encode a {rgb.shape} image as PNG")
    return buf.tobytes()


def decode_png(data: bytes) -> np.ndarray:
    """Decode PNG bytes to an [H, W, 3] uint8 RGB array (grey or RGBA files are converted)."""
    if not bytes(data[:8]) == _PNG_SIGNATURE:
        raise InputError("cell is not a PNG file (bad signature)")
    cv2 = _cv2()
    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError("corrupt PNG cell: OpenCV could not decode it")
    return np.ascontiguousarray(img[:, :, ::-1])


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
    """
    import OpenEXR

    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise InputError(f"encode_exr expects an [H, W] depth map, got shape {depth.shape}")
    if dtype == "float32":
        arr = np.ascontiguousarray(depth, dtype=np.float32)
    elif dtype in ("half", "float16"):
        arr = np.ascontiguousarray(depth, dtype=np.float16)
    else:
        raise InputError(f"unknown depth dtype {dtype!r}; choose one of {DEPTH_DTYPES}")
    header = {"compression": _exr_compression(compression), "type": OpenEXR.scanlineimage}
    if compression in ("zip", "zips"):
        header["zipCompressionLevel"] = int(level)
    # One thread: parallelism comes from the render workers; EXR's own pool would oversubscribe.
    f = OpenEXR.File(header, {DEPTH_CHANNEL: arr}, num_threads=1) if _FILE_TAKES_THREADS else \
        OpenEXR.File(header, {DEPTH_CHANNEL: arr})
    out = io.BytesIO()
    f.write(out)
    return out.getvalue()


def _file_takes_threads() -> bool:
    try:
        import OpenEXR

        return "num_threads" in (OpenEXR.File.__init__.__doc__ or "")
    except ImportError:
        return False


_FILE_TAKES_THREADS = _file_takes_threads()


def decode_exr(data: bytes) -> np.ndarray:
    """Decode a single-channel EXR cell to an [H, W] float32 range map (half is widened exactly)."""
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
    return np.ascontiguousarray(px, dtype=np.float32)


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
