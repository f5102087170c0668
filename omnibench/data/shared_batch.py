"""Batch buffers that DataLoader workers reuse: the hand-over of ``OmniDataset`` batches without fresh
shared memory per batch.

A worker's batch must reach the training process in shared memory. torch's own route allocates a new
shared segment per batch, which the kernel hands out zeroed, page by page, on first write: at 640x320
that costs more per view than decoding the view's PNG. Here each worker keeps a few segments
(``memfd``, one per batch in flight) and writes each batch into a free one:

* :meth:`WorkerBatchPool.buffers` gives a batch's tensors as views of one segment (one region per key);
* :func:`omnibench.data.collate_groups` returns those tensors as a :class:`SharedBatch` (a ``dict``);
* pickling a :class:`SharedBatch` (the DataLoader result queue) sends the segment's descriptor, the
  keys' offsets and the other values, and marks the segment in use;
* the receiving process maps the segment and rebuilds the same dict; when the last tensor of that
  batch is freed there (``weakref.finalize`` on its storage), the segment is marked free again.

A segment is written again only when both sides are done with it: no tensor of the worker still refers
to it (a weak reference to the worker's storage) and the receiver has freed its batch (the flag). A
caller that keeps batches only makes the worker use more segments, up to :data:`MAX_SEGMENTS`, then
fresh ones that are not reused: the values a batch holds never change after it is received.

Linux only (``os.memfd_create``); elsewhere :func:`worker_pool` is None and batches take torch's route.
"""

from __future__ import annotations

import math
import mmap
import os
import threading
import weakref
from multiprocessing.reduction import DupFd

import torch

#: Segments one process keeps for reuse (a DataLoader has ``prefetch_factor`` batches in flight per
#: worker, 2 by default, plus the one being used, plus one being written).
MAX_SEGMENTS = 4
_ALIGN = 64
_FREE, _IN_USE = 0, 1


def _region_offsets(layout: dict, n: int) -> tuple[dict, int]:
    """key -> (byte offset, [n, *shape], dtype) of each key's region in one segment, and its size."""
    out, off = {}, 0
    for key, (shape, dtype) in layout.items():
        full = (n,) + tuple(shape)
        out[key] = (off, full, dtype)
        off += -(-math.prod(full) * dtype.itemsize // _ALIGN) * _ALIGN
    return out, max(off, _ALIGN)


def _tensors_over(buffer, regions: dict) -> dict:
    """The tensors of ``regions`` as views of ``buffer`` (one storage for all of them)."""
    whole = torch.frombuffer(buffer, dtype=torch.uint8)
    out = {}
    for key, (off, full, dtype) in regions.items():
        nbytes = math.prod(full) * dtype.itemsize
        out[key] = whole[off:off + nbytes].view(dtype).view(full)
    return out


def _memfd(nbytes: int, name: str) -> tuple[int, mmap.mmap]:
    fd = os.memfd_create(name, os.MFD_CLOEXEC)
    try:
        os.ftruncate(fd, nbytes)
        return fd, mmap.mmap(fd, nbytes)
    except BaseException:
        os.close(fd)
        raise


class _Segment:
    """One reusable shared buffer: its descriptor, the worker's mapping, its slot in the flags, and a
    weak reference to the worker's storage over it (dead when no worker tensor refers to it)."""

    __slots__ = ("fd", "map", "nbytes", "slot", "storage_ref")

    def __init__(self, fd: int, map_: mmap.mmap, nbytes: int, slot: int):
        self.fd, self.map, self.nbytes, self.slot, self.storage_ref = fd, map_, nbytes, slot, None


class WorkerBatchPool:
    """The reusable segments of one worker process (see the module docstring)."""

    def __init__(self):
        self._flags_fd, self._flags = _memfd(MAX_SEGMENTS, "omnibench-batch-flags")
        self._segments: list[_Segment] = []
        self._by_storage: dict[int, _Lease] = {}
        # threads of one process (a thread pool over dataset[i]) must not pick the same free segment
        self._lock = threading.RLock()   # re-entrant: a finalizer may run inside buffers()

    def _is_free(self, seg: _Segment) -> bool:
        return self._flags[seg.slot] == _FREE and (seg.storage_ref is None or seg.storage_ref() is None)

    def _free_segment(self, nbytes: int) -> _Segment | None:
        """The smallest free segment of at least ``nbytes``; else a new one in a free slot (a free
        segment too small is replaced); None when every slot is in use."""
        free = [seg for seg in self._segments if self._is_free(seg)]
        fitting = [seg for seg in free if seg.nbytes >= nbytes]
        if fitting:
            return min(fitting, key=lambda seg: seg.nbytes)
        if len(self._segments) < MAX_SEGMENTS:
            slot = len(self._segments)
            self._segments.append(None)
        elif free:
            old = min(free, key=lambda seg: seg.nbytes)
            slot = old.slot
            old.map.close()
            os.close(old.fd)
        else:
            return None
        fd, map_ = _memfd(nbytes, "omnibench-batch")
        self._segments[slot] = seg = _Segment(fd, map_, nbytes, slot)
        return seg

    def buffers(self, layout: dict, n: int, one_off: bool = True) -> dict | None:
        """key -> an uninitialised [n, *shape] tensor per ``layout`` entry (key -> (shape, torch
        dtype)), all views of one shared segment: a free reusable one, or a fresh one when every
        reusable one is in use (None then, without ``one_off``: a one-off segment holds two file
        descriptors for as long as its tensors live, which only a batch on its way to another
        process needs)."""
        regions, nbytes = _region_offsets(layout, n)
        with self._lock:
            seg = self._free_segment(nbytes)
            if seg is None and not one_off:
                return None
            if seg is None:
                fd, map_ = _memfd(nbytes, "omnibench-batch")
            else:
                fd, map_ = seg.fd, seg.map
            tensors = _tensors_over(map_, regions)
            storage = next(iter(tensors.values())).untyped_storage()
            lease = _Lease(self, seg, fd, map_, regions, storage.data_ptr())
            if seg is not None:
                seg.storage_ref = weakref.ref(storage)
            self._by_storage[lease.storage_ptr] = lease
        weakref.finalize(storage, self._forget, lease)
        return tensors

    def _forget(self, lease: "_Lease") -> None:
        with self._lock:
            if self._by_storage.get(lease.storage_ptr) is lease:
                del self._by_storage[lease.storage_ptr]
        if lease.segment is None:        # a one-off segment: nothing else holds its descriptor
            os.close(lease.fd)

    def shared_batch(self, values: dict) -> "SharedBatch | None":
        """``values`` (a collated batch) as a :class:`SharedBatch` when any of its tensors is a region
        of one of this pool's segments (they are then sent as the segment), else None."""
        for v in values.values():
            if isinstance(v, torch.Tensor) and v.device.type == "cpu":
                lease = self._by_storage.get(v.untyped_storage().data_ptr())
                if lease is not None:
                    return SharedBatch(values, lease)
        return None


class _Lease:
    """One batch's use of a segment (``segment`` None for a one-off): its descriptor, mapping, the
    keys' regions, and the data pointer of the worker's storage over it."""

    __slots__ = ("pool", "segment", "fd", "map", "regions", "storage_ptr")

    def __init__(self, pool: WorkerBatchPool, segment: _Segment | None, fd: int, map_: mmap.mmap,
                 regions: dict, storage_ptr: int):
        self.pool, self.segment, self.fd, self.map = pool, segment, fd, map_
        self.regions, self.storage_ptr = regions, storage_ptr

    def holds(self, key: str, value) -> bool:
        """Whether ``value`` is exactly ``key``'s region of this segment."""
        region = self.regions.get(key)
        return (region is not None and isinstance(value, torch.Tensor) and value.device.type == "cpu"
                and value.untyped_storage().data_ptr() == self.storage_ptr and value.is_contiguous()
                and tuple(value.shape) == region[1] and value.dtype == region[2]
                and value.storage_offset() * value.element_size() == region[0])


class SharedBatch(dict):
    """A collated batch (a plain ``dict`` to its users) whose tensors live in a worker's reusable
    segment; pickling it sends the segment and marks it in use until the receiver frees the batch."""

    __slots__ = ("_lease",)

    def __init__(self, values=(), lease: _Lease | None = None):
        super().__init__(values)
        self._lease = lease

    def __reduce__(self):
        lease = self._lease
        if lease is None:
            return (dict, (dict(self),))
        in_segment = {k: lease.regions[k] for k, v in self.items() if lease.holds(k, v)}
        rest = {k: v for k, v in self.items() if k not in in_segment}
        seg = lease.segment
        flags = None
        if seg is not None:
            flags = (DupFd(lease.pool._flags_fd), seg.slot)
            lease.pool._flags[seg.slot] = _IN_USE
        return (_received_batch, (DupFd(lease.fd), lease.map.size(), in_segment, rest, flags, list(self.keys())))


def _received_batch(fd_handle, nbytes: int, regions: dict, rest: dict, flags, order: list) -> dict:
    """The receiving side of :meth:`SharedBatch.__reduce__`: the batch over the mapped segment, in the
    sender's key order; the segment is marked free once its tensors are freed here."""
    fd = fd_handle.detach()
    try:
        map_ = mmap.mmap(fd, nbytes)
    finally:
        os.close(fd)
    tensors = _tensors_over(map_, regions)
    if flags is not None:
        flags_handle, slot = flags
        ffd = flags_handle.detach()
        try:
            flags_map = mmap.mmap(ffd, MAX_SEGMENTS)
        finally:
            os.close(ffd)
        if tensors:
            weakref.finalize(next(iter(tensors.values())).untyped_storage(), _mark_free, flags_map, slot)
        else:
            _mark_free(flags_map, slot)
    values = {**tensors, **rest}
    return {k: values[k] for k in order}


def _mark_free(flags: mmap.mmap, slot: int) -> None:
    flags[slot] = _FREE


_POOL: tuple[int, WorkerBatchPool] | None = None


def worker_pool() -> WorkerBatchPool | None:
    """This process's pool (made on first use; a forked child makes its own), or None where
    ``memfd_create`` is missing."""
    global _POOL
    if not hasattr(os, "memfd_create"):
        return None
    if _POOL is None or _POOL[0] != os.getpid():
        _POOL = (os.getpid(), WorkerBatchPool())
    return _POOL[1]


__all__ = ["MAX_SEGMENTS", "SharedBatch", "WorkerBatchPool", "worker_pool"]
