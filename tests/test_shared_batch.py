"""Reused batch segments (``omnibench.data.shared_batch``): a worker writes a batch into a segment again
only once both it and the receiving process are done with the batch written there before, so batches a
caller keeps never change; the values equal items read one by one (an independent path: no DataLoader,
no segment hand-over)."""

import io
import pickle
from multiprocessing.reduction import ForkingPickler

import pytest
import torch
import torch.utils.data

from omnibench.data import OmniDataset, collate_groups
from omnibench.data import shared_batch
from omnibench.generate.job import RenderJob
from omnibench.generate.pipeline import render_dataset

pytestmark = pytest.mark.skipif(shared_batch.worker_pool() is None, reason="needs os.memfd_create")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("sb") / "ds"
    s = render_dataset(RenderJob.from_options(out=str(out), scenes="demo:0-1", groups_per_scene=6, height=16,
                                              seed=4))
    assert s.ok and s.groups_rendered == 12
    return out


def _same(batch: dict, items: list[dict]) -> bool:
    return all(torch.equal(batch[k][j], it[k]) for j, it in enumerate(items)
               for k in ("images", "depth", "valid", "fov_mask", "T_ref_cam", "fov_deg"))


@pytest.mark.parametrize("image_dtype", ["uint8", "float32"])
def test_kept_batches_never_change_while_the_worker_reuses_segments(dataset, image_dtype):
    ds = OmniDataset(dataset, image_dtype=image_dtype)
    items = [OmniDataset(dataset, image_dtype=image_dtype)[i] for i in range(len(ds))]
    loader = torch.utils.data.DataLoader(ds, batch_size=2, num_workers=1, collate_fn=collate_groups,
                                         persistent_workers=True)
    kept = []
    for epoch in range(3):
        for b, batch in enumerate(loader):
            assert type(batch) is dict
            assert _same(batch, items[2 * b:2 * b + 2])
            assert batch["group_id"] == [it["group_id"] for it in items[2 * b:2 * b + 2]]
            if epoch == 1:   # keep more batches than a worker has reusable segments
                kept.append((b, batch))
    assert len(kept) > shared_batch.MAX_SEGMENTS
    for b, batch in kept:
        assert _same(batch, items[2 * b:2 * b + 2])


def test_a_freed_segment_is_reused_and_a_held_one_is_not():
    pool = shared_batch.WorkerBatchPool()
    layout = {"a": ((3, 5), torch.float32), "b": ((7,), torch.bool)}
    first = pool.buffers(layout, 2)
    ptr = first["a"].data_ptr()
    held = pool.buffers(layout, 2)
    assert held["a"].data_ptr() != ptr
    del first
    again = pool.buffers(layout, 2)
    assert again["a"].data_ptr() == ptr            # the same memory, written again
    assert again["a"].shape == (2, 3, 5) and again["b"].dtype == torch.bool
    assert again["b"].data_ptr() - again["a"].data_ptr() >= 2 * 3 * 5 * 4


def test_a_sent_batch_holds_its_segment_until_the_receiver_frees_it():
    pool = shared_batch.WorkerBatchPool()
    layout = {"x": ((4,), torch.int64)}
    buf = pool.buffers(layout, 3)
    buf["x"].copy_(torch.arange(12).view(3, 4))
    ptr = buf["x"].data_ptr()
    batch = pool.shared_batch({"x": buf["x"], "name": ["a", "b", "c"], "extra": torch.ones(2)})
    assert isinstance(batch, shared_batch.SharedBatch)
    raw = io.BytesIO()
    ForkingPickler(raw, pickle.HIGHEST_PROTOCOL).dump(batch)
    del batch, buf                                 # the worker is done with it; the receiver is not
    assert pool.buffers(layout, 3)["x"].data_ptr() != ptr
    received = pickle.loads(raw.getvalue())
    assert type(received) is dict and list(received) == ["x", "name", "extra"]
    assert torch.equal(received["x"], torch.arange(12).view(3, 4)) and received["name"] == ["a", "b", "c"]
    assert torch.equal(received["extra"], torch.ones(2))
    reused = pool.buffers(layout, 3)
    assert reused["x"].data_ptr() != ptr           # still held by the receiver
    del reused, received
    assert pool.buffers(layout, 3)["x"].data_ptr() == ptr


def test_a_transform_that_replaces_tensors_is_collated_by_value(dataset):
    def brighten(item):
        return {**item, "images": item["images"] + 1.0}

    items = [OmniDataset(dataset)[i] for i in range(4)]
    loader = torch.utils.data.DataLoader(OmniDataset(dataset, transform=brighten), batch_size=2, num_workers=1,
                                         collate_fn=collate_groups)
    for b, batch in enumerate(loader):
        for j in range(2):
            it = items[2 * b + j]
            assert torch.equal(batch["images"][j], it["images"] + 1.0)
            assert torch.equal(batch["depth"][j], it["depth"])
        if b == 1:
            break


def test_threads_of_one_process_never_share_a_segment():
    from concurrent.futures import ThreadPoolExecutor

    pool = shared_batch.WorkerBatchPool()
    layout = {"x": ((256,), torch.int64)}

    def fill(k):
        buf = pool.buffers(layout, 1)["x"]
        buf.fill_(k)
        return buf

    with ThreadPoolExecutor(4) as ex:
        held = list(ex.map(fill, range(64)))
    assert all(bool((b == k).all()) for k, b in enumerate(held))


def test_items_kept_outside_a_worker_hold_no_file_descriptors(dataset):
    import os

    ds = OmniDataset(dataset)
    before = len(os.listdir("/proc/self/fd"))
    kept = [ds[i % len(ds)] for i in range(40)]
    assert len(os.listdir("/proc/self/fd")) - before <= 2 * (shared_batch.MAX_SEGMENTS + 1)   # + the flags
    assert _same({k: torch.stack([it[k] for it in kept[:4]]) for k in kept[0] if k in ("images", "depth", "valid",
                  "fov_mask", "T_ref_cam", "fov_deg")}, [ds[i] for i in range(4)])
