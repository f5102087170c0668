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


@pytest.mark.parametrize("image_dtype", ["float32", "uint8"])
def test_batched_items_equal_single_items_and_collate_without_a_copy(dataset, image_dtype):
    from torch.utils.data import default_collate

    from omnibench.data import collate_groups

    path, _ = dataset
    ds = OmniDataset(path, image_dtype=image_dtype, world_poses=True, unmasked_rgb=True)
    order = [1, 0, 1]
    items = ds.__getitems__(order)
    singles = [ds[i] for i in order]                  # each item in its own buffers
    for got, want in zip(items, singles):
        _assert_batches_equal(got, want)
    reader = open_dataset(path)
    for got, i in zip(items, order):                  # against the decoded views, not the dataset
        for s, v in enumerate(reader[i].views):
            img = got["images_unmasked"][s].permute(1, 2, 0).numpy()
            assert np.array_equal(img, v.rgb) if image_dtype == "uint8" else np.allclose(img * 255.0, v.rgb)
    batch = collate_groups(items)
    _assert_batches_equal(batch, default_collate(singles))
    # the batch is the buffer the items were decoded into, not a stacked copy of it
    assert batch["images"].data_ptr() == items[0]["images"].data_ptr()
    assert batch["depth"].data_ptr() == items[0]["depth"].data_ptr()
    # items built one by one (separate buffers) are stacked, as the default collate does
    _assert_batches_equal(collate_groups(singles), default_collate(singles))
    assert collate_groups(singles)["images"].data_ptr() != singles[0]["images"].data_ptr()


def test_collate_groups_stacks_tensors_a_transform_replaced(dataset):
    from torch.utils.data import default_collate

    from omnibench.data import collate_groups

    path, _ = dataset
    ds = OmniDataset(path, image_dtype="uint8", transform=lambda it: {**it, "depth": it["depth"] * 2})
    items = ds.__getitems__([0, 1])
    batch = collate_groups(items)
    _assert_batches_equal(batch, default_collate(items))
    assert torch.equal(batch["depth"], 2 * torch.stack([OmniDataset(path, image_dtype="uint8")[i]["depth"]
                                                        for i in (0, 1)]))


def test_worker_batches_through_collate_groups_equal_the_float_path(dataset):
    from omnibench.data import collate_groups

    path, _ = dataset
    u8 = OmniDataset(path, image_dtype="uint8")
    loader = torch.utils.data.DataLoader(u8, batch_size=2, num_workers=2, collate_fn=collate_groups)
    got = [to_device(b, "cpu") for b in loader]
    assert len(got) == 1
    _assert_batches_equal(got[0], _collate(OmniDataset(path)))
