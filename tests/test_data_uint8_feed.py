"""``OmniDataset(image_dtype="uint8")`` + ``to_device``: the same batch as the default float items."""

import numpy as np
import pytest
import torch
import torch.utils.data

from omnibench.data import OmniDataset, open_dataset, to_device
from omnibench.errors import InputError
from omnibench.generate.job import RenderJob
from omnibench.generate.pipeline import render_dataset


@pytest.fixture(scope="module", params=["half", "float32"])
def dataset(request, tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / request.param
    s = render_dataset(RenderJob.from_options(out=str(out), scenes="demo:0", groups_per_scene=2, height=16,
                                              seed=2, depth_dtype=request.param))
    assert s.ok and s.groups_rendered == 2
    return out, request.param


def _collate(ds):
    return next(iter(torch.utils.data.DataLoader(ds, batch_size=len(ds), shuffle=False)))


def _assert_batches_equal(got, want):
    assert got.keys() == want.keys()
    for k, w in want.items():
        g = got[k]
        if isinstance(w, torch.Tensor):
            assert g.dtype == w.dtype and torch.equal(g, w), k
        else:
            assert g == w, k


@pytest.mark.parametrize("resize", [None, 8])
def test_to_device_of_uint8_batch_equals_float_batch(dataset, resize):
    path, depth_dtype = dataset
    kw = dict(resize=resize, world_poses=True, unmasked_rgb=True)
    u8 = OmniDataset(path, image_dtype="uint8", **kw)
    item = u8[0]
    assert item["images"].dtype == torch.uint8 and item["images"].shape[1] == 3
    assert item["depth"].dtype == (torch.float16 if depth_dtype == "half" else torch.float32)
    want = _collate(OmniDataset(path, **kw))
    got = to_device(_collate(u8), "cpu")
    _assert_batches_equal(got, want)
    # the float path masks the FOV: some pixels of the masked images are 0 where unmasked ones are not
    assert bool(((got["images"] == 0) & (got["images_unmasked"] > 0)).any())


def test_uint8_item_holds_the_decoded_pixels(dataset):
    path, depth_dtype = dataset
    g = open_dataset(path)[1]
    item = OmniDataset(path, image_dtype="uint8")[1]
    for s, v in enumerate(g.views):
        assert np.array_equal(item["images"][s].permute(1, 2, 0).numpy(), v.rgb)
        stored = v.depth.astype(np.float16) if depth_dtype == "half" else v.depth
        assert np.array_equal(item["depth"][s].numpy(), stored)


def test_to_device_moves_float_batches_unchanged(dataset):
    path, _ = dataset
    batch = _collate(OmniDataset(path))
    _assert_batches_equal(to_device(batch, "cpu"), batch)


def test_bad_image_dtype_is_one_line_error(dataset):
    with pytest.raises(InputError, match="image_dtype"):
        OmniDataset(dataset[0], image_dtype="float16")


def test_depth_valid_matches_the_float_comparison_for_every_half_value():
    from omnibench.data.codecs import depth_valid

    every = np.arange(1 << 16, dtype=np.uint32).astype(np.uint16).view(np.float16)
    with np.errstate(invalid="ignore"):
        want = every.astype(np.float32) > 0
    assert np.array_equal(depth_valid(every), want)
    f32 = np.array([-1.0, -0.0, 0.0, 1e-30, 3.0, np.inf, np.nan], dtype=np.float32)
    assert np.array_equal(depth_valid(f32), f32 > 0)
