"""The torch Dataset over a real tiny render: documented shapes, FOV masking, T_ref_cam, workers."""

import numpy as np
import pytest
import torch

from omnibench.data import OmniDataset, open_dataset
from omnibench.generate.job import RenderJob
from omnibench.generate.pipeline import render_dataset
from omnibench.geometry.erp import angle_to_axis, ray_grid
from omnibench.geometry.poses import invert


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "d"
    # demo:0 is a train scene, demo:1000 a test scene: two splits in one dataset
    s = render_dataset(RenderJob.from_options(out=str(out), scenes="demo:0,demo:1000", groups_per_scene=2, height=32,
                                              seed=1, groups_per_shard=1))
    assert s.ok and s.groups_rendered == 4
    return out


def test_items_have_documented_shapes_and_types(dataset):
    ds = OmniDataset(dataset)
    assert len(ds) == 4
    item = ds[3]
    S, H, W = 4, 32, 64
    assert item["images"].shape == (S, 3, H, W) and item["images"].dtype == torch.float32
    assert item["depth"].shape == (S, H, W) and item["depth"].dtype == torch.float32
    assert item["valid"].shape == (S, H, W) and item["valid"].dtype == torch.bool
    assert item["fov_mask"].shape == (S, H, W) and item["fov_mask"].dtype == torch.bool
    assert item["T_ref_cam"].shape == (S, 4, 4) and item["T_ref_cam"].dtype == torch.float32
    assert item["group_id"] == "demo_1000/1" and item["scene_id"] == "demo_1000" and item["split"] == "test"
    assert float(item["images"].min()) >= 0 and float(item["images"].max()) <= 1
    torch.testing.assert_close(item["valid"], item["depth"] > 0)


def test_rgb_is_zero_outside_fov_and_unchanged_inside(dataset):
    ds = OmniDataset(dataset)
    reader = open_dataset(dataset)
    for i in range(len(ds)):
        item, group = ds[i], reader[i]
        for k, v in enumerate(group.views):
            # independent FOV test: angle between each pixel ray and +z vs fov/2
            inside = angle_to_axis(ray_grid(32)) <= np.radians(v.fov_deg) / 2
            np.testing.assert_array_equal(item["fov_mask"][k].numpy(), inside)
            img = item["images"][k].permute(1, 2, 0).numpy()
            assert np.all(img[~inside] == 0)
            np.testing.assert_allclose(img[inside], v.rgb[inside] / 255.0, rtol=0, atol=1e-6)
    # the random rig's FOVs are < 360 deg for some view, so masking really happened somewhere
    assert any(not ds[i]["fov_mask"].all() for i in range(len(ds)))


def test_T_ref_cam_is_relative_to_view_0(dataset):
    ds = OmniDataset(dataset)
    reader = open_dataset(dataset)
    for i in range(len(ds)):
        T = ds[i]["T_ref_cam"].double().numpy()
        np.testing.assert_array_equal(T[0], np.eye(4))
        Tw = reader[i].T_world_cam
        for k in range(1, len(Tw)):  # p_ref = inv(T_world_ref) @ T_world_cam @ p_cam
            np.testing.assert_allclose(T[k], invert(Tw[0]) @ Tw[k], atol=1e-6)


def test_split_filter_and_resize(dataset):
    train = OmniDataset(dataset, split="train")
    assert len(train) == 2 and all(train[i]["split"] == "train" for i in range(2))
    small = OmniDataset(dataset, resize=16)[0]
    assert small["images"].shape == (4, 3, 16, 32) and small["depth"].shape == (4, 16, 32)
    full = OmniDataset(dataset)[0]
    # nearest resize: every resized range value is one of the original ranges
    assert set(np.unique(small["depth"].numpy())) <= set(np.unique(full["depth"].numpy()))
    assert np.all(small["images"].numpy()[~np.broadcast_to(small["fov_mask"].numpy()[:, None], (4, 3, 16, 32))] == 0)
    with pytest.raises(Exception, match="W = 2H"):
        OmniDataset(dataset, resize=(16, 16))


def test_dataloader_with_workers_matches_direct_access(dataset):
    ds = OmniDataset(dataset)
    loader = torch.utils.data.DataLoader(ds, batch_size=2, num_workers=2, shuffle=False)
    batches = list(loader)
    assert [g for b in batches for g in b["group_id"]] == ds.group_ids
    images = torch.cat([b["images"] for b in batches])
    assert images.shape == (4, 4, 3, 32, 64)
    for i in range(len(ds)):
        torch.testing.assert_close(images[i], ds[i]["images"], rtol=0, atol=0)
        torch.testing.assert_close(torch.cat([b["depth"] for b in batches])[i], ds[i]["depth"], rtol=0, atol=0)
