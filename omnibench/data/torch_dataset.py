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

``OmniDataset(transform=f)`` applies ``f(item) -> item`` to each item after it is built (in the worker
process with ``num_workers > 0``), e.g. augmentation or extra targets; ``f`` must be picklable to be
sent to workers.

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
                     image_dtype: str = "float32") -> dict:
    """A decoded :class:`Group` -> the item dict documented in the module docstring (with
    ``T_world_cam`` / ``images_unmasked`` when asked; ``image_dtype`` "float32" or "uint8")."""
    if image_dtype not in IMAGE_DTYPES:
        raise InputError(f"image_dtype must be one of {IMAGE_DTYPES}, got {image_dtype!r}")
    size = _target_size(resize, group.height)
    imgs, depths, fovs, normals = [], [], [], []
    has_normals = all(v.normals is not None for v in group.views)
    for v in group.views:
        rgb, depth = v.rgb, v.depth
        if has_normals:
            normals.append(v.normals if size is None else _resize_nearest(v.normals, size))
        if size is not None:
            rgb, depth = resize_view(rgb, depth, size)
        imgs.append(rgb)
        depths.append(depth)
        fovs.append(_cached_fov_mask(rgb.shape[0], float(v.fov_deg)))
    fov = np.stack(fovs)                                        # [S, H, W]
    if image_dtype == "uint8":
        return _uint8_item(group, imgs, np.stack(depths), fov, normals, world_poses, unmasked_rgb)
    depth = np.stack(depths).astype(np.float32, copy=False)     # [S, H, W]
    # Channel-planar uint8 with the pixels outside each FOV zeroed, in one strided pass per view,
    # then one contiguous float conversion: the same values as float(rgb) / 255 * mask (x * 0 / 255
    # is +0 like x / 255 * 0), at a fraction of the cost of converting the permuted stack.
    planar = np.empty((len(imgs), 3) + imgs[0].shape[:2], dtype=np.uint8)
    for s, (im, m) in enumerate(zip(imgs, fovs)):
        np.multiply(im.transpose(2, 0, 1), m[None], out=planar[s])
    images = torch.from_numpy(planar).float().div_(255.0)     # [S, 3, H, W] float32 in [0, 1]
    fov_t = torch.from_numpy(fov)
    item = {"images": images, **_common_keys(group, depth, fov_t, normals, world_poses)}
    if unmasked_rgb:
        unmasked = np.ascontiguousarray(np.stack(imgs).transpose(0, 3, 1, 2))
        item["images_unmasked"] = torch.from_numpy(unmasked).float().div_(255.0)
    return item


def _common_keys(group: Group, depth: np.ndarray, fov_t, normals: list, world_poses: bool) -> dict:
    """The item's keys other than the images (the same for both image dtypes)."""
    T = group.T_ref_cam.astype(np.float32)
    T[0] = np.eye(4, dtype=np.float32)                          # view 0 is the reference by definition
    item = {
        "depth": torch.from_numpy(depth),
        "valid": torch.from_numpy(depth_valid(depth)),
        "fov_mask": fov_t,
        "T_ref_cam": torch.from_numpy(T),
        "fov_deg": torch.tensor(group.fov_deg, dtype=torch.float32),
        "group_id": group.group_id,
        "scene_id": group.scene_id,
        "split": group.split,
    }
    if normals:
        item["normals"] = torch.from_numpy(np.stack(normals).astype(np.float32)).permute(0, 3, 1, 2).contiguous()
    if world_poses:
        item["T_world_cam"] = torch.from_numpy(np.ascontiguousarray(group.T_world_cam, dtype=np.float64))
    return item


def _uint8_item(group: Group, imgs: list, depth: np.ndarray, fov: np.ndarray, normals: list, world_poses: bool,
                unmasked_rgb: bool) -> dict:
    """The ``image_dtype="uint8"`` item: one strided copy per view to channel-planar uint8 and the
    depth as decoded; the FOV mask and the float conversion are left to :func:`to_device`."""
    planar = np.empty((len(imgs), 3) + imgs[0].shape[:2], dtype=np.uint8)
    for s, im in enumerate(imgs):
        planar[s] = im.transpose(2, 0, 1)
    images = torch.from_numpy(planar)
    item = {"images": images, **_common_keys(group, depth, torch.from_numpy(fov), normals, world_poses)}
    if unmasked_rgb:
        item["images_unmasked"] = images
    return item


def to_device(batch: dict, device) -> dict:
    """A batch (collated items of an :class:`OmniDataset`, either image dtype) on ``device``, as float.

    Every tensor is moved (``non_blocking``, so pinned batches overlap the copy); uint8 ``images``
    become float32 in [0, 1] with the pixels outside each view's FOV mask zeroed, uint8
    ``images_unmasked`` float32 in [0, 1], and float16 ``depth`` float32 (exact), all on ``device``:
    the result equals collating the default float items, value for value. Float batches are only
    moved. Other keys (strings, lists) are passed through. Returns a new dict."""
    out = {k: (v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}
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
    Items are documented in this module's docstring; use the default collate to batch them
    (all groups of a dataset share S, H and W when rendered by one command).
    """

    def __init__(self, path: str | os.PathLike, split: str | None = None, resize=None, transform=None,
                 world_poses: bool = False, unmasked_rgb: bool = False, image_dtype: str = "float32"):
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
        if len(self.reader) == 0:
            raise InputError(f"{path}: no groups" + (f" in split {split!r} (splits: {self.reader.splits})"
                                                     if split else ""))
        # Validate the size once, up front, rather than inside a worker.
        _target_size(resize, 2)

    def __len__(self) -> int:
        return len(self.reader)

    def __getitem__(self, index: int) -> dict:
        uint8 = self.image_dtype == "uint8"
        item = group_to_tensors(self.reader.read(index, depth_as_stored=uint8), self.resize, self.world_poses,
                                self.unmasked_rgb, self.image_dtype)
        return item if self.transform is None else self.transform(item)

    @property
    def group_ids(self) -> list[str]:
        return self.reader.group_ids
