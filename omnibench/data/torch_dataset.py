"""``OmniDataset``: a ``torch.utils.data.Dataset`` over an omnibench dataset folder.

Each item is one group as tensors (docs/design.md §3 frames and units); by default
(``image_dtype="float32"``):

* ``images`` [S, 3, H, W] float32 in [0, 1], sRGB, zero outside each view's FOV mask (network input);
* ``depth`` [S, H, W] float32 ERP range in metres over the whole sphere, 0 = invalid;
* ``valid`` [S, H, W] bool (depth > 0); ``fov_mask`` [S, H, W] bool from each view's ``fov_deg``;
* ``T_ref_cam`` [S, 4, 4] float32 camera poses in view 0's camera frame (OpenCV), view 0 = identity;
* ``fov_deg`` [S] float32; ``group_id``, ``scene_id``, ``split`` strings;
* ``normals`` [S, 3, H, W] float32 unit surface normals in each view's camera frame (OpenCV),
  0 = invalid — only for datasets rendered with ``--normals`` (resized nearest, like depth).
* on request (``OmniDataset(world_poses=True)``): ``T_world_cam`` [S, 4, 4] float64, each camera's pose
  in the scene's world frame (Z up, metres; float64 because world coordinates can be far from 0);
* on request (``unmasked_rgb=True``): ``images_unmasked`` [S, 3, H, W] float32 in [0, 1], the whole-sphere
  colour before the FOV mask (for visualisation and losses that need it; never a network input).

With ``OmniDataset(image_dtype="uint8")`` an item is what a GPU wants to receive: the same keys, but
``images`` (and ``images_unmasked``, then the same tensor) [S, 3, H, W] uint8 channel-planar sRGB over
the whole sphere (not yet FOV-masked) and ``depth`` [S, H, W] as stored (float16 for
``--depth-dtype half`` datasets, float32 otherwise); masks, poses and normals as above.
:func:`to_device` moves a collated batch of such items to a device and makes the float batch there:
equal, value for value, to collating the default items.

With ``OmniDataset(native=True)`` (datasets rendered with ``render --native``) an item also holds each
camera's own view, one entry per view ``k`` in lists of S, at the camera's own resolution (h_k, w_k;
never resized, and the same for every group of a dataset, so a collated batch holds S tensors
[B, ...] and S lists of B strings):

* ``native_images`` [3, h_k, w_k] float32 in [0, 1] (uint8 with ``image_dtype="uint8"``), sRGB, 0
  outside the camera model's valid region and FOV;
* ``native_depth`` [h_k, w_k] float32 (as stored with ``image_dtype="uint8"``) range in metres along
  the ray of pixel (u, v) = (column, row), 0 = invalid; ``native_valid`` [h_k, w_k] bool (depth > 0);
* ``native_camera`` the camera as rendered: its JSON string of Kalibr camchain keys
  (``omnibench.geometry.kalibr.camera_from_camchain`` reads it back), pose ``T_ref_cam[k]``;
* ``native_normals`` [3, h_k, w_k] float32 in the camera frame (OpenCV), 0 = invalid, for datasets
  rendered with ``--normals`` too.

Without ``native=True`` the native cells are not decoded at all.

``OmniDataset(transform=f)`` applies ``f(item) -> item`` to each item after it is built (in the worker
process with ``num_workers > 0``), e.g. augmentation or extra targets; ``f`` must be picklable to be
sent to workers.

Batches: ``OmniDataset.__getitems__`` (what a ``DataLoader`` calls for each batch) decodes the groups
straight into one buffer per key, in shared memory inside a worker, and returns the items as views of
its rows; :func:`collate_groups` hands those buffers on as the batch without a second copy (torch's
default collate stacks the same items into the same batch).

Safe with ``num_workers > 0``: the reader opens Parquet files lazily in each worker process.
"""

from __future__ import annotations

import functools
import math
import os

import numpy as np
import torch
import torch.utils.data

from omnibench.data.codecs import depth_valid
from omnibench.data.reader import DatasetReader
from omnibench.data.shared_batch import worker_pool
from omnibench.errors import InputError
from omnibench.geometry.erp import angle_to_axis, fov_mask as _fov_mask, ray_grid
from omnibench.records import Group


@functools.lru_cache(maxsize=8)
def _axis_angles(height: int) -> np.ndarray:
    """[H, 2H] angle (radians) of each ERP pixel's centre ray to the camera's +z axis (camera frame)."""
    a = angle_to_axis(ray_grid(height))
    a.setflags(write=False)
    return a


def _cached_fov_mask(height: int, fov_deg: float) -> np.ndarray:
    """``omnibench.geometry.erp.fov_mask(height, fov_deg)``, from the angle map cached per height: views
    rendered with random FOVs would miss any cache keyed by the FOV, and the angle map is most of the
    cost (the same comparison, so the same mask)."""
    if not 0 < fov_deg < 360.0:
        return _fov_mask(height, fov_deg)
    return _axis_angles(height) <= math.radians(fov_deg) / 2.0


def _target_size(resize, height: int) -> tuple[int, int] | None:
    """``resize`` (None, an ERP height, or (H, W) with W = 2H) -> (H, W) or None."""
    if resize is None:
        return None
    if np.ndim(resize) == 0:
        h = int(resize)
        return (h, 2 * h)
    h, w = (int(x) for x in resize)
    if w != 2 * h:
        raise InputError(f"OmniDataset resize={resize!r}: ERP images need W = 2H")
    return (h, w)


def resize_view(rgb: np.ndarray, depth: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Resize one ERP view to ``size`` (H, W): colour area/bilinear, depth nearest (no mixed ranges
    across depth edges, 0 stays invalid). Pixel centres keep the +0.5 ERP convention."""
    import cv2

    h, w = size
    if rgb.shape[:2] == (h, w):
        return rgb, depth
    interp = cv2.INTER_AREA if h < rgb.shape[0] else cv2.INTER_LINEAR
    rgb_r = cv2.resize(rgb, (w, h), interpolation=interp)
    depth_r = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
    return rgb_r, depth_r


IMAGE_DTYPES = ("float32", "uint8")


def group_to_tensors(group: Group, resize=None, world_poses: bool = False, unmasked_rgb: bool = False,
                     image_dtype: str = "float32", native: bool = False) -> dict:
    """A decoded :class:`Group` -> the item dict documented in the module docstring (with
    ``T_world_cam`` / ``images_unmasked`` / the native keys when asked; ``image_dtype`` "float32" or
    "uint8")."""
    if image_dtype not in IMAGE_DTYPES:
        raise InputError(f"image_dtype must be one of {IMAGE_DTYPES}, got {image_dtype!r}")
    opts = _ItemOptions(_target_size(resize, group.height), world_poses, unmasked_rgb, image_dtype, native)
    views = _sized_views(group, opts.size)
    item = {k: b[0] for k, b in _allocate(_layout(views, opts), 1).items()}
    _fill_item(item, group, views, opts)
    return item


class _ItemOptions:
    """What an item holds: target (H, W) or None, extra keys, image dtype."""

    __slots__ = ("size", "world_poses", "unmasked_rgb", "image_dtype", "native")

    def __init__(self, size, world_poses: bool, unmasked_rgb: bool, image_dtype: str, native: bool = False):
        self.size, self.world_poses, self.unmasked_rgb, self.image_dtype = size, world_poses, unmasked_rgb, image_dtype
        self.native = native


def _sized_views(group: Group, size) -> list[tuple]:
    """Each view's (rgb [H, W, 3] uint8, depth [H, W], normals [H, W, 3] | None, FOV mask [H, W] bool),
    resized to ``size`` (colour area/bilinear, depth and normals nearest) when given."""
    has_normals = all(v.normals is not None for v in group.views)
    out = []
    for v in group.views:
        rgb, depth = v.rgb, v.depth
        normals = v.normals if has_normals else None
        if size is not None:
            rgb, depth = resize_view(rgb, depth, size)
            normals = None if normals is None else _resize_nearest(normals, size)
        out.append((rgb, depth, normals, _cached_fov_mask(rgb.shape[0], float(v.fov_deg))))
    return out


def _layout(views: list[tuple], opts: _ItemOptions) -> dict:
    """key -> (shape, torch dtype) of an item's tensors (``images_unmasked`` of a uint8 item is the
    ``images`` tensor itself and not listed)."""
    s = len(views)
    h, w = views[0][0].shape[:2]
    uint8 = opts.image_dtype == "uint8"
    depth_dtype = np.result_type(*(d.dtype for _, d, _, _ in views)) if uint8 else np.float32
    lay = {"images": ((s, 3, h, w), torch.uint8 if uint8 else torch.float32),
           "depth": ((s, h, w), torch.from_numpy(np.empty(0, dtype=depth_dtype)).dtype),
           "valid": ((s, h, w), torch.bool), "fov_mask": ((s, h, w), torch.bool),
           "T_ref_cam": ((s, 4, 4), torch.float32), "fov_deg": ((s,), torch.float32)}
    if views[0][2] is not None:
        lay["normals"] = ((s, 3, h, w), torch.float32)
    if opts.world_poses:
        lay["T_world_cam"] = ((s, 4, 4), torch.float64)
    if opts.unmasked_rgb and not uint8:
        lay["images_unmasked"] = ((s, 3, h, w), torch.float32)
    return lay


def _allocate(layout: dict, n: int) -> dict:
    """key -> an uninitialised [n, *shape] tensor per :func:`_layout` entry, in shared memory (inside a
    DataLoader worker the batch then reaches the training process without a copy): views of one
    segment that this process reuses once the tensors written there before are freed
    (``omnibench.data.shared_batch``; fresh pages cost more to write than the decoding does). When
    every reusable segment is still in use: a fresh segment in a worker, private memory outside one
    (items a caller keeps then hold no file descriptors); torch's shared memory in a worker where
    the platform has no segments."""
    in_worker = torch.utils.data.get_worker_info() is not None
    pool = worker_pool()
    reused = None if pool is None else pool.buffers(layout, n, one_off=in_worker)
    if reused is not None:
        return reused
    out = {}
    for key, (shape, dtype) in layout.items():
        full = (n,) + tuple(shape)
        if in_worker:
            storage = torch.UntypedStorage._new_shared(math.prod(full) * dtype.itemsize)
            out[key] = torch.empty(0, dtype=dtype).set_(storage, 0, full)
        else:
            out[key] = torch.empty(full, dtype=dtype)
    return out


def _fill_item(item: dict, group: Group, views: list[tuple], opts: _ItemOptions) -> None:
    """Write one group into ``item``, whose tensors are the preallocated slots of :func:`_layout`
    (values as documented in the module docstring), and add the non-tensor keys."""
    uint8 = opts.image_dtype == "uint8"
    # uint8 -> channel-planar in one strided copy per view; the float item zeroes the pixels outside
    # the FOV in the same pass (x * 0 / 255 is +0 like x / 255 * 0), then converts the planar bytes
    # in one contiguous pass, at a fraction of the cost of converting the permuted stack
    planar = item["images"].numpy() if uint8 else np.empty(tuple(item["images"].shape), dtype=np.uint8)
    depth_out, valid, fov_out = item["depth"].numpy(), item["valid"].numpy(), item["fov_mask"].numpy()
    for s, (rgb, depth, normals, fov) in enumerate(views):
        if uint8:
            np.copyto(planar[s], rgb.transpose(2, 0, 1))
        else:
            np.multiply(rgb.transpose(2, 0, 1), fov[None], out=planar[s])
        np.copyto(depth_out[s], depth)
        valid[s] = depth_valid(depth_out[s])
        fov_out[s] = fov
        if normals is not None:
            np.copyto(item["normals"].numpy()[s], normals.transpose(2, 0, 1))
    if not uint8:
        item["images"].copy_(torch.from_numpy(planar)).div_(255.0)  # float32 in [0, 1]
    T = item["T_ref_cam"].numpy()
    T[...] = group.T_ref_cam
    T[0] = np.eye(4, dtype=np.float32)                          # view 0 is the reference by definition
    item["fov_deg"].numpy()[...] = np.asarray(group.fov_deg, dtype=np.float32)
    item.update(group_id=group.group_id, scene_id=group.scene_id, split=group.split)
    if opts.world_poses:
        item["T_world_cam"].numpy()[...] = group.T_world_cam
    if opts.unmasked_rgb and uint8:
        item["images_unmasked"] = item["images"]
    elif opts.unmasked_rgb:
        for s, (rgb, _, _, _) in enumerate(views):
            np.copyto(planar[s], rgb.transpose(2, 0, 1))
        item["images_unmasked"].copy_(torch.from_numpy(planar)).div_(255.0)
    if opts.native:
        item.update(_native_entries(group, uint8))


def _native_entries(group: Group, uint8: bool) -> dict:
    """The native keys of an item (module docstring), one list entry per view, at each camera's own
    resolution (pixel (u, v) = column u, row v of its model); InputError naming the group if a view
    has no native view."""
    from omnibench.data.schema import native_camera_json

    out = {"native_images": [], "native_depth": [], "native_valid": [], "native_camera": []}
    natives = [v.native for v in group.views]
    for k, n in enumerate(natives):
        if n is None:
            raise InputError(f"group {group.group_id!r} view {k}: no native view (the dataset was rendered "
                             f"without --native)")
        planar = torch.from_numpy(np.array(n.rgb.transpose(2, 0, 1), dtype=np.uint8, order="C"))
        depth = np.asarray(n.depth, dtype=None if uint8 else np.float32)   # decoded for this item: no copy
        out["native_images"].append(planar if uint8 else planar.float().div_(255.0))
        out["native_depth"].append(torch.from_numpy(depth))
        out["native_valid"].append(torch.from_numpy(depth_valid(depth)))
        out["native_camera"].append(native_camera_json(n.camera))
    if all(n.normals is not None for n in natives):
        out["native_normals"] = [torch.from_numpy(np.array(n.normals.transpose(2, 0, 1), dtype=np.float32, order="C"))
                                 for n in natives]
    return out


def _stacked(values: list):
    """The [n, ...] tensor whose rows are ``values`` when they are consecutive, equally shaped,
    contiguous views of one storage (one :meth:`OmniDataset.__getitems__` batch), else None."""
    t0 = values[0]
    if not all(isinstance(v, torch.Tensor) for v in values) or not t0.is_contiguous():
        return None
    ptr, off, n = t0.untyped_storage().data_ptr(), t0.storage_offset(), t0.numel()
    for k, v in enumerate(values):
        if (v.dtype != t0.dtype or v.shape != t0.shape or v.device != t0.device or not v.is_contiguous()
                or v.untyped_storage().data_ptr() != ptr or v.storage_offset() != off + k * n):
            return None
    return torch.empty(0, dtype=t0.dtype, device=t0.device).set_(
        t0.untyped_storage(), off, (len(values),) + tuple(t0.shape))


def collate_groups(items: list):
    """Collate :class:`OmniDataset` items (the ``collate_fn`` for a ``DataLoader`` over one): the same
    batch as torch's ``default_collate``, but the tensors of items that one ``__getitems__`` call built
    side by side in one buffer are returned as that buffer, without copying them again. Anything else
    (other datasets' items, tensors a ``transform`` replaced) is collated by ``default_collate``. In a
    DataLoader worker the batch is a ``shared_batch.SharedBatch`` (a ``dict``) that reaches the
    training process as its segment and frees the segment for the worker's next batch once the
    training process has freed it; it arrives as a plain ``dict``."""
    from torch.utils.data import default_collate

    if not items or not all(isinstance(it, dict) and it.keys() == items[0].keys() for it in items):
        return default_collate(items)
    out = {}
    for key in items[0]:
        values = [it[key] for it in items]
        whole = _stacked(values)
        out[key] = whole if whole is not None else default_collate(values)
    pool = worker_pool() if torch.utils.data.get_worker_info() is not None else None
    shared = pool.shared_batch(out) if pool is not None else None
    return out if shared is None else shared


def to_device(batch: dict, device) -> dict:
    """A batch (collated items of an :class:`OmniDataset`, either image dtype) on ``device``, as float.

    Every tensor is moved (``non_blocking``, so pinned batches overlap the copy); uint8 ``images``
    become float32 in [0, 1] with the pixels outside each view's FOV mask zeroed, uint8
    ``images_unmasked`` float32 in [0, 1], and float16 ``depth`` float32 (exact), all on ``device``
    (the native lists alike: each ``native_images`` tensor float32 in [0, 1], ``native_depth`` float32):
    the result equals collating the default float items, value for value. Float batches are only
    moved. Other keys (strings, lists) are passed through. Returns a new dict."""
    out = {k: _moved(v, device) for k, v in batch.items()}
    native = out.get("native_images")
    if isinstance(native, list):
        out["native_images"] = [x.float().div_(255.0) if isinstance(x, torch.Tensor) and x.dtype == torch.uint8
                                else x for x in native]
    native_depth = out.get("native_depth")
    if isinstance(native_depth, list):
        out["native_depth"] = [x.float() if isinstance(x, torch.Tensor) and x.is_floating_point() else x
                               for x in native_depth]
    img = out.get("images")
    if isinstance(img, torch.Tensor) and img.dtype == torch.uint8:
        # uint8 x {0, 1} then / 255: the float item's exact values (its mask is applied in uint8 too)
        out["images"] = (img * out["fov_mask"].unsqueeze(-3)).float().div_(255.0)
    un = out.get("images_unmasked")
    if isinstance(un, torch.Tensor) and un.dtype == torch.uint8:
        out["images_unmasked"] = un.float().div_(255.0)
    depth = out.get("depth")
    if isinstance(depth, torch.Tensor) and depth.dtype != torch.float32 and depth.is_floating_point():
        out["depth"] = depth.float()
    return out


def _moved(value, device):
    """A tensor, or a list of tensors (the native keys), on ``device``; anything else as it is."""
    if isinstance(value, torch.Tensor):
        return value.to(device, non_blocking=True)
    if isinstance(value, list) and value and all(isinstance(x, torch.Tensor) for x in value):
        return [x.to(device, non_blocking=True) for x in value]
    return value


def _resize_nearest(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    import cv2

    h, w = size
    return img if img.shape[:2] == (h, w) else cv2.resize(img, (w, h), interpolation=cv2.INTER_NEAREST)


class OmniDataset(torch.utils.data.Dataset):
    """Torch Dataset over ``path`` (a dataset folder), optionally one ``split`` and resized.

    ``resize``: None (as stored), an ERP height ``h`` (-> h x 2h), or ``(H, W)`` with W = 2H.
    ``transform``: a callable ``item -> item`` applied to every item; ``world_poses`` /
    ``unmasked_rgb``: add ``T_world_cam`` / ``images_unmasked`` to the items. ``image_dtype``:
    "float32" (the default item) or "uint8" (images uint8 and depth as stored, for :func:`to_device`).
    ``native``: add each camera's own view (``render --native`` datasets; an InputError otherwise).
    Items are documented in this module's docstring; batch them with :func:`collate_groups` (no second
    copy of a batch that ``__getitems__`` built) or torch's default collate (the same batch); all groups
    of a dataset share S, H and W when rendered by one command.
    """

    def __init__(self, path: str | os.PathLike, split: str | None = None, resize=None, transform=None,
                 world_poses: bool = False, unmasked_rgb: bool = False, image_dtype: str = "float32",
                 native: bool = False):
        if image_dtype not in IMAGE_DTYPES:
            raise InputError(f"OmniDataset image_dtype must be one of {IMAGE_DTYPES}, got {image_dtype!r}")
        if transform is not None and not callable(transform):
            raise InputError(f"OmniDataset transform must be callable (item -> item), got {type(transform).__name__}")
        self.reader = DatasetReader(path, split=split)
        self.resize = resize
        self.transform = transform
        self.world_poses = bool(world_poses)
        self.unmasked_rgb = bool(unmasked_rgb)
        self.image_dtype = image_dtype
        self.native = bool(native)
        if len(self.reader) == 0:
            raise InputError(f"{path}: no groups" + (f" in split {split!r} (splits: {self.reader.splits})"
                                                     if split else ""))
        if self.native and not self.reader.has_native:
            raise InputError(f"{path}: OmniDataset(native=True) needs native views, and this dataset has none "
                             f"(render it with 'omnibench render --native')")
        # Validate the size once, up front, rather than inside a worker.
        _target_size(resize, 2)

    def __len__(self) -> int:
        return len(self.reader)

    def __getitem__(self, index: int) -> dict:
        return self.__getitems__([index])[0]

    def __getitems__(self, indices) -> list[dict]:
        """The items of ``indices`` (what a ``DataLoader`` asks its dataset for, one batch at a time):
        each group is decoded straight into its row of one buffer per key (in shared memory inside a
        DataLoader worker), so :func:`collate_groups` hands the batch on without copying it again;
        torch's default collate stacks the same items into equal batches."""
        uint8 = self.image_dtype == "uint8"
        opts = _ItemOptions(_target_size(self.resize, 2), self.world_poses, self.unmasked_rgb, self.image_dtype,
                            self.native)
        items, layout, buffers, first = [], None, None, 0
        for k, index in enumerate(indices):
            group = self.reader.read(index, depth_as_stored=uint8, native=self.native)
            views = _sized_views(group, opts.size)
            lay = _layout(views, opts)
            if lay != layout:      # the first group, or one of another size: new buffers for the rest
                layout, buffers, first = lay, _allocate(lay, len(indices) - k), k
            item = {key: b[k - first] for key, b in buffers.items()}
            _fill_item(item, group, views, opts)
            items.append(item if self.transform is None else self.transform(item))
        return items

    @property
    def group_ids(self) -> list[str]:
        return self.reader.group_ids
