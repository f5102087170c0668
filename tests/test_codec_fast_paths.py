"""The fast paths of the cell codecs give exactly what the general decoders give: stored PNG cells
(one deflate block per row) read back by a strided copy, checked against PIL, OpenCV and zlib;
corrupt or foreign PNGs fall through to OpenCV; the renderer's half depth equals numpy's cast."""

import io
import struct
import zlib

import cv2
import numpy as np
import pytest
from PIL import Image

from omnibench.data import codecs
from omnibench.errors import InputError


@pytest.mark.parametrize("shape", [(1, 1), (7, 5), (24, 48), (2, 21845), (3, 21900)])
def test_stored_png_is_standard_and_reads_back_exactly(shape):
    rgb = np.random.default_rng(shape[1]).integers(0, 256, shape + (3,), dtype=np.uint8)
    data = codecs.encode_png(rgb, 0)
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(data)).convert("RGB")), rgb)          # PIL
    assert np.array_equal(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1], rgb)
    n = struct.unpack(">I", data[33:37])[0]
    assert data[37:41] == b"IDAT"
    assert zlib.decompress(data[41:41 + n]) == b"".join(b"\0" + row.tobytes() for row in rgb.reshape(shape[0], -1))
    # one stored block per row as long as a row fits one (1 + 3 w <= 65535); wider rows: zlib
    assert (codecs._read_stored_png(data) is not None) == (1 + 3 * shape[1] <= 0xFFFF)
    assert np.array_equal(codecs.decode_png(data), rgb)


def test_corrupt_or_foreign_pngs_leave_the_fast_path():
    rgb = np.random.default_rng(0).integers(0, 256, (16, 32, 3), dtype=np.uint8)
    data = codecs.encode_png(rgb, 0)
    for at in (20, 50, len(data) // 2, len(data) - 20):          # IHDR, block header, pixels, Adler-32
        bad = bytearray(data)
        bad[at] ^= 0x01
        assert codecs._read_stored_png(bytes(bad)) is None
        with pytest.raises(InputError):
            codecs.decode_png(bytes(bad))
    assert codecs._read_stored_png(data[:-1]) is None
    deflated = codecs.encode_png(rgb, 3)                          # an ordinary PNG: OpenCV decodes it
    assert codecs._read_stored_png(deflated) is None
    assert np.array_equal(codecs.decode_png(deflated), rgb)


def test_renderer_half_depth_is_numpys_cast_and_is_what_the_cell_holds():
    from omnibench.data.schema import group_to_row
    from omnibench.records import Group, View
    from omnibench.render import RenderConfig, make_renderer
    from omnibench.rigs import load_rig, sample_group_poses
    from omnibench.rigs.raycast import caster_for_renderer
    from omnibench.scenes.procedural import generate_demo_scene

    scene = generate_demo_scene(1)
    renderer = make_renderer("mitsuba", scene)
    poses = sample_group_poses(scene, load_rig("random"), 4, caster=caster_for_renderer(renderer))
    views = renderer.render(list(poses.T_world_cam), RenderConfig(height=24, max_range=4.0))
    for v in views:
        assert v.depth_half is not None and v.depth_half.dtype == np.float16
        assert np.array_equal(v.depth_half.view(np.uint16), v.depth.astype(np.float16).view(np.uint16))
    noisy = renderer.render(list(poses.T_world_cam), RenderConfig(height=24, depth_noise=0.01), seed=1)
    assert all(v.depth_half is None for v in noisy)               # noise is added after the kernel
    g = Group("s/0", "demo", "s", "train", [View(v.rgb, v.depth, v.valid, 200.0, T, v.depth_half)
                                            for v, T in zip(views, poses.T_world_cam)])
    plain = Group("s/0", "demo", "s", "train", [View(v.rgb, v.depth, v.valid, 200.0, T)
                                                for v, T in zip(views, poses.T_world_cam)])
    assert group_to_row(g)["depth"] == group_to_row(plain)["depth"]
    renderer.close()


def test_dataset_images_equal_the_plain_formula():
    """OmniDataset's planar uint8 path gives exactly float(rgb) / 255 * FOV mask (and the unmasked
    images exactly float(rgb) / 255)."""
    import torch

    from omnibench.data.torch_dataset import _cached_fov_mask, group_to_tensors
    from omnibench.records import Group, View

    rng = np.random.default_rng(5)
    views = [View(rng.integers(0, 256, (16, 32, 3), dtype=np.uint8), rng.uniform(0, 5, (16, 32)).astype(np.float32),
                  None, fov, np.eye(4)) for fov in (90.0, 185.0, 360.0)]
    item = group_to_tensors(Group("s/0", "demo", "s", "train", views), unmasked_rgb=True)
    full = torch.from_numpy(np.stack([v.rgb for v in views])).permute(0, 3, 1, 2).float().div_(255.0)
    mask = torch.from_numpy(np.stack([_cached_fov_mask(16, v.fov_deg) for v in views]))
    expected = full * mask[:, None].to(full.dtype)
    assert item["images"].is_contiguous() and torch.equal(item["images"], expected)
    assert torch.equal(item["images_unmasked"], full)
