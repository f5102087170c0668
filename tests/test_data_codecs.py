"""PNG / EXR cell codecs: round trips checked with independent decoders (PIL, plain OpenEXR files)."""

import io

import numpy as np
import OpenEXR
import pytest
from PIL import Image

from omnibench.data import codecs
from omnibench.errors import InputError


@pytest.fixture(scope="module")
def rgb():
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (24, 48, 3), dtype=np.uint8)
    img[:4] = (255, 0, 0)  # a pure red band pins the channel order
    return img


@pytest.fixture(scope="module")
def depth():
    rng = np.random.default_rng(2)
    d = rng.uniform(0.3, 99.0, (24, 48)).astype(np.float32)
    d[3, 5] = 0.0  # invalid pixels stay exactly 0
    d[10, :7] = 0.0
    return d


@pytest.mark.parametrize("level", [0, 1, 6])
def test_png_round_trip_and_pil_agrees(rgb, level):
    data = codecs.encode_png(rgb, level)
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    np.testing.assert_array_equal(codecs.decode_png(data), rgb)
    pil = np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))  # independent decoder
    np.testing.assert_array_equal(pil, rgb)
    assert tuple(pil[0, 0]) == (255, 0, 0)


def test_shard_cells_are_stored_pngs_and_loose_files_are_deflated(rgb):
    from omnibench.data.schema import group_to_row
    from omnibench.records import Group, View

    g = Group("s/0", "demo", "s", "train", [View(np.zeros_like(rgb), np.ones(rgb.shape[:2], np.float32), None,
                                                 200.0, np.eye(4))])
    assert len(group_to_row(g)["rgb"][0]["bytes"]) >= rgb.nbytes  # PNG_LEVEL 0: Parquet compresses the column
    assert len(codecs.encode_png(np.zeros_like(rgb))) < rgb.nbytes // 10  # default: deflated
    # level 0 = stored: the file is at least the raw pixel bytes; level 6 compresses the red band
    assert len(codecs.encode_png(rgb, 0)) >= rgb.nbytes
    assert len(codecs.encode_png(np.zeros_like(rgb), 6)) < rgb.nbytes // 10


def _read_exr_file(data: bytes, tmp_path):
    """Decode through plain OpenEXR from a real file on disk (not our decoder, not a stream)."""
    p = tmp_path / "cell.exr"
    p.write_bytes(data)
    f = OpenEXR.File(str(p), separate_channels=True)
    return f.header(), f.channels()


def test_exr_float32_is_exact_single_channel_zip(depth, tmp_path):
    data = codecs.encode_exr(depth, "float32")
    header, channels = _read_exr_file(data, tmp_path)
    assert list(channels) == ["Z"]
    assert header["compression"] == OpenEXR.ZIP_COMPRESSION
    px = channels["Z"].pixels
    assert px.dtype == np.float32 and px.shape == depth.shape
    np.testing.assert_array_equal(px, depth)
    np.testing.assert_array_equal(codecs.decode_exr(data), depth)


def test_exr_half_within_half_precision(depth, tmp_path):
    data = codecs.encode_exr(depth, "half")
    _, channels = _read_exr_file(data, tmp_path)
    px = channels["Z"].pixels
    assert px.dtype == np.float16
    dec = codecs.decode_exr(data)
    assert dec.dtype == np.float32
    err = np.abs(dec - depth)
    # round-to-nearest binary16: error <= half a ulp, i.e. <= 2^-11 relative
    assert np.all(err <= codecs.half_quantization_bound(depth) + 1e-12)
    assert np.all(err[depth > 0] / depth[depth > 0] <= 2.0 ** -11)
    assert np.all(dec[depth == 0] == 0)
    assert codecs.exr_pixel_type(data) == "half"
    assert len(data) < len(codecs.encode_exr(depth, "float32"))


def test_bad_inputs_raise_clear_errors(rgb, depth):
    with pytest.raises(InputError, match="uint8"):
        codecs.encode_png(rgb.astype(np.float32))
    with pytest.raises(InputError, match=r"\[H, W\]"):
        codecs.encode_exr(np.zeros((2, 3, 4), np.float32))
    with pytest.raises(InputError, match="depth dtype"):
        codecs.encode_exr(depth, "float64")
    with pytest.raises(InputError, match="not a PNG"):
        codecs.decode_png(b"GIF89a....")
    good = codecs.encode_png(rgb)
    with pytest.raises(InputError, match="corrupt PNG"):
        codecs.decode_png(good[:60])
    exr = codecs.encode_exr(depth)
    with pytest.raises(InputError, match="not an OpenEXR"):
        codecs.decode_exr(b"\x00" * 64)
    with pytest.raises(InputError, match="corrupt EXR"):
        codecs.decode_exr(exr[: len(exr) // 3])


@pytest.mark.parametrize("dtype", [np.float16, np.float32, np.float64])
def test_depth_check_decides_as_the_float_test(dtype):
    """view_problems' depth test (on the bit pattern where it can) gives the float test's decision
    on every special value, in strided views too."""
    from omnibench.data.schema import view_problems

    specials = np.array([0.0, -0.0, 1e-4, 1.0, 60000.0, -1e-4, -1.0, np.inf, -np.inf, np.nan, -np.nan])
    rng = np.random.default_rng(3)
    cases = [np.abs(rng.normal(size=(4, 6))).astype(dtype)]
    for v in specials:
        base = np.abs(rng.normal(size=(4, 6))).astype(dtype)
        base[2, 3] = v
        cases += [base, base[:, ::2]]
    for depth in cases:
        h, w = depth.shape
        rgb = np.zeros((h, w, 3), np.uint8)
        with np.errstate(invalid="ignore"):
            bad = not (np.all(np.isfinite(depth)) and depth.min() >= 0)
        assert bool(view_problems("g", 0, h, w, rgb, depth)) == bad
