"""``omnistereo``: OmniStereo (Deng et al., CVPR 2025) from a user's checkout and its committed checkpoint.

OmniStereo takes four fisheye images, four OCamCalib camera files and a rig pose file, and predicts a
360° ERP depth map (320 x 640) centred on its rig origin. Its limits are its code's: **exactly four
cameras** (``view(4, ...)`` throughout) and **a CUDA GPU** (``.cuda()`` in its constructor and a
compiled CUDA splatting extension). Three stages:

1. **input adapter** :meth:`OmniStereoMethod.prepare` — per view, an equidistant fisheye of the view's
   FOV (``fisheye_size`` pixels square, our choice; the image circle fills the image) is rendered from
   the view's ERP (:func:`omnibench.geometry.resample.erp_to_camera`, the fisheye shares the view's frame),
   an OCamCalib model is fitted to that fisheye (:func:`omnibench.geometry.ocam.fit_ocam`, sub-0.05 px)
   — with ``input=native`` (a dataset rendered with ``--native``) each camera's own image instead:
   used as rendered when OCamCalib represents its model over the FOV and the FOV cone lies inside
   the image (the native equidistant fisheye of a FOV-only rig; ``fisheye_size``, when given, must
   also equal its side), the OCamCalib model then fitted to the native camera, else the native
   image — not the ERP — resampled to the fisheye above
   (:func:`omnibench.geometry.resample.camera_to_camera`, same camera frame) —
   and the rig poses are written in OmniStereo's units: per camera one line ``rx ry rz tx ty tz`` —
   the rotation vector (radians) of R_rig_cam and the camera centre in the rig frame in **centimetres**
   (its ``utils/load_ocam.py`` divides by 100; its ``calibration.py`` example is a +-60 cm square).
   Its pose convention is camera -> rig (``points_rig = R @ points_cam + t``, read from its
   ``models/omnistereo.py``). Our rig frame: view 0's orientation, origin at the centroid of the four
   camera centres (OmniStereo's training rigs are centred on their origin; its spherical sweep is
   centred there).
2. **forward** — the network (its own ``load_ocam`` reads our files, ``OmniStereo(ocams, poses,
   max_disp=128, max_depth=1000)``, ``state_dict`` of the checkpoint into the ``DataParallel`` model,
   ImageNet-normalised images): ``pred_refine`` [320, 640] metric range from the rig origin.
3. **output adapter** :meth:`OmniStereoMethod.finish` — OmniStereo's ERP convention
   (``utils/generate_grid.py``): longitude -pi..pi over columns, latitude -pi/2 (row 0) .. pi/2,
   pixel centres at +0.5, ray (sin lon cos lat, sin lat, cos lon cos lat) in its (OpenCV, y-down) rig
   frame. With lat = -phi that is exactly omnibench's ERP ray of the same pixel (docs/design.md §3), so each
   pixel's range becomes a point in the rig frame, is moved into view 0's frame (T_ref_rig: a
   translation by the rig centroid) and splatted into view 0's ERP at the dataset's height
   (:func:`omnibench.geometry.splat.splat_to_erp`) -> ``fused_depth``.
"""

from __future__ import annotations

import hashlib
import importlib
import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from omnibench.errors import DependencyError, InputError
from omnibench.geometry import erp
from omnibench.geometry.cameras import Equidistant
from omnibench.geometry.ocam import OCamCalib, OCamFit, fit_ocam
from omnibench.geometry.poses import invert, matrix_to_rotvec, se3
from omnibench.geometry.resample import camera_to_camera, erp_to_camera
from omnibench.methods.base import GroupInput, Method, MethodOutput, NativeInput, native_inputs
from omnibench.methods.normalization import IMAGENET, IMAGENET_MEAN, IMAGENET_STD  # noqa: F401 (re-exported)
from omnibench.methods.options import INPUT_OPTION, INPUT_SOURCES, OptionType
from omnibench.methods.registry import register_method
from omnibench.methods.stereo_common import (check_weights, checkout_path, load_torch_weights,
                                             prepend_sys_path, torch_device)

OMNISTEREO_URL = "https://github.com/DengJiaxi1/OmniStereo"
OMNISTEREO_ERP_HEIGHT = 320
OMNISTEREO_NUM_CAMERAS = 4
DEFAULT_CHECKPOINT = "checkpoints/finetune/epoch29.tar"
DEFAULT_FISHEYE_SIZE = 768
CAMERA_NAMES = ("cam1", "cam2", "cam3", "cam4")


def omnistereo_erp_rays(height: int = OMNISTEREO_ERP_HEIGHT) -> np.ndarray:
    """Unit rays [H, 2H, 3] of OmniStereo's ERP pixels in its rig frame. Its grid (lon = -pi + (u+0.5)
    2pi/W, lat = -pi/2 + (v+0.5) pi/H, ray = (sin lon cos lat, sin lat, cos lon cos lat)) is
    omnibench's grid with lat = -phi, so the rays are :func:`omnibench.geometry.erp.ray_grid`'s."""
    return erp.ray_grid(height, dtype=np.float64)


def rig_pose_lines(T_rig_cam: np.ndarray) -> str:
    """OmniStereo's ``poses.txt``: one line per camera, rotation vector of R_rig_cam (radians) then the
    camera centre in the rig frame in centimetres."""
    lines = []
    for T in T_rig_cam:
        rv = matrix_to_rotvec(T[:3, :3])
        t_cm = T[:3, 3] * 100.0
        lines.append(" ".join(f"{x:.9f}" for x in (*rv, *t_cm)))
    return "\n".join(lines) + "\n"


def native_fits(camera, fov_deg: float) -> OCamFit | None:
    """The OCamCalib fit of a native ``camera`` (rays in its camera frame, OpenCV pixels) when
    OmniStereo can take its image as rendered: the model is radially symmetric and OCamCalib
    reproduces it within 0.05 px over the FOV cone of full angle ``fov_deg`` degrees, and that cone
    projects inside the image (checked just inside its edge); None otherwise."""
    try:
        fit = fit_ocam(camera, fov_deg=fov_deg)
    except InputError:
        return None
    edge = math.radians(min(float(fov_deg), 359.0)) / 2 * (1 - 1e-6)
    phi = np.linspace(0.0, 2 * math.pi, 64, endpoint=False)
    rays = np.stack([np.sin(edge) * np.cos(phi), np.sin(edge) * np.sin(phi), np.full_like(phi, math.cos(edge))], -1)
    px, ok = camera.project(rays)
    return fit if bool(np.all(ok & camera.in_image(px))) else None


@dataclass
class OmniStereoInput:
    """OmniStereo's inputs built from one group.

    images: four [h, w, 3] uint8 fisheye images (equidistant, ``cameras``), view order.
    ocams: the four fitted OCamCalib models; ocam_errors_px: their fit errors.
    T_ref_rig: [4, 4] our rig frame in the reference (view 0) frame; T_rig_cam: [4, 4, 4].
    poses_txt: the ``poses.txt`` text (rotation vectors, centimetres); fov_deg: FOV given to its loader.
    sources: per view where its image came from: ``resampled`` (from the ERP view), ``native`` (the
    camera's own image as rendered) or ``native-resampled`` (the own image resampled to the fisheye).
    """

    images: list[np.ndarray]
    cameras: list[Equidistant]
    ocams: list[OCamCalib]
    ocam_errors_px: list[float]
    T_ref_rig: np.ndarray
    T_rig_cam: np.ndarray
    poses_txt: str
    fov_deg: int
    sources: list[str] = field(default_factory=list)

    def write(self, folder: str | Path) -> Path:
        """Write ``ocam1..4.txt`` and ``poses.txt`` into ``folder`` (OmniStereo's ``--ocam-path`` layout)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        for name, oc in zip(CAMERA_NAMES, self.ocams):
            oc.write(folder / f"o{name}.txt")
        (folder / "poses.txt").write_text(self.poses_txt)
        return folder


class OmniStereoMethod(Method):
    """OmniStereo (see the module docstring). ``network(OmniStereoInput) -> range [320, 640]`` in its
    rig frame and ERP convention (metres, 0 = none)."""

    name = "omnistereo"

    def __init__(self, network: Callable[[OmniStereoInput], np.ndarray], fisheye_size: int | None = None,
                 description: dict[str, Any] | None = None, input: str = "resampled"):
        if input not in INPUT_SOURCES:
            raise InputError(f"omnistereo: input must be one of {', '.join(INPUT_SOURCES)}, got {input!r}")
        self.network = network
        self.input = input
        # resampled: the fisheye side (768 unless given); native: None keeps each camera's own size
        self.fisheye_size = int(fisheye_size) if fisheye_size else (
            None if input == "native" else DEFAULT_FISHEYE_SIZE)
        self._description = description or {"variant": "OmniStereo", "checkpoint_sha256": "", "notes": ""}

    def describe(self) -> dict[str, Any]:
        d = dict(self._description)
        if self.input == "native":
            size = f"{self.fisheye_size}x{self.fisheye_size}" if self.fisheye_size else "native-size"
            images = (f"the cameras' native images as rendered where OCamCalib represents their model over the FOV "
                      f"(else resampled from the native image to {size} equidistant fisheyes)")
        else:
            images = f"equidistant fisheyes {self.fisheye_size}x{self.fisheye_size} rendered from the ERP views"
        geo = (f"{images}, OCamCalib fitted, one FOV for all cameras (floor of the smallest; wider cameras cropped), "
               f"rig origin at the camera centroid; pred_refine splatted to view 0's ERP")
        d["notes"] = "; ".join(x for x in (d.get("notes", ""), geo) if x)
        return d

    # ------------------------------------------------------------------ input adapter
    @staticmethod
    def fisheye_camera(size: int, fov_deg: float) -> Equidistant:
        """The ``size`` x ``size`` equidistant fisheye the method renders for a camera of ``fov_deg``
        degrees (capped at 359): centred, the FOV edge 1 px inside the image border."""
        half = math.radians(min(float(fov_deg), 359.0)) / 2
        f = (size / 2.0 - 1.0) / half
        return Equidistant(f, f, (size - 1) / 2.0, (size - 1) / 2.0, size, size)

    def fisheye_from_erp(self, group: GroupInput, s: int) -> tuple[np.ndarray, Any, OCamFit]:
        """View ``s``'s fisheye [n, n, 3] uint8 resampled from its FOV-masked ERP (the fisheye shares
        the view's camera frame), its camera and the OCamCalib fit."""
        fov = min(float(group.fov_deg[s]), 359.0)
        cam = self.fisheye_camera(self.fisheye_size, fov)
        img, ok = erp_to_camera(group.rgb[s], cam)
        inside, _ = erp_to_camera(group.fov_mask[s], cam, mode="nearest")
        img = np.where((np.asarray(ok, bool) & np.asarray(inside, bool))[..., None], img, 0).astype(np.uint8)
        return img, cam, fit_ocam(cam, fov_deg=fov)

    def fisheye_from_native(self, nat: NativeInput, fov_deg: float) -> tuple[np.ndarray, Any, OCamFit, str]:
        """A camera's own image, used as rendered when it fits OmniStereo (:func:`native_fits`), else
        resampled to the method's equidistant fisheye (fisheye -> fisheye, same camera frame).
        Returns (image, its camera, the OCamCalib fit, ``native`` or ``native-resampled``)."""
        fov = min(float(fov_deg), 359.0)
        cam = nat.camera
        if self.fisheye_size is None or cam.width == cam.height == self.fisheye_size:
            fit = native_fits(cam, fov)
            if fit is not None:
                return np.asarray(nat.rgb, dtype=np.uint8), cam, fit, "native"
        n = self.fisheye_size or max(cam.width, cam.height)
        fish = self.fisheye_camera(n, fov)
        img, ok = camera_to_camera(nat.rgb, cam, fish, src_valid=nat.valid)
        img = np.where(ok[..., None], img, 0).astype(np.uint8)
        return img, fish, fit_ocam(fish, fov_deg=fov), "native-resampled"

    def prepare(self, group: GroupInput) -> OmniStereoInput:
        S = group.num_views
        if S != OMNISTEREO_NUM_CAMERAS:
            raise InputError(f"omnistereo handles exactly {OMNISTEREO_NUM_CAMERAS} cameras (its code is written "
                             f"for 4), but group {group.group_id} has {S} views")
        native = native_inputs(group, self.name) if self.input == "native" else None
        fov = min(float(f) for f in group.fov_deg)
        fov_int = int(math.floor(min(fov, 359.0)))
        images, cams, ocams, errs, sources = [], [], [], [], []
        for s in range(S):
            if native is None:
                img, cam, fit = self.fisheye_from_erp(group, s)
                source = "resampled"
            else:
                img, cam, fit, source = self.fisheye_from_native(native[s], float(group.fov_deg[s]))
            images.append(img)
            cams.append(cam)
            ocams.append(fit.model)
            errs.append(fit.max_reprojection_px)
            sources.append(source)
        centres = group.T_ref_cam[:, :3, 3]
        T_ref_rig = se3(np.eye(3), centres.mean(axis=0))
        T_rig_cam = np.einsum("ij,sjk->sik", invert(T_ref_rig), group.T_ref_cam)
        return OmniStereoInput(images, cams, ocams, errs, T_ref_rig, T_rig_cam, rig_pose_lines(T_rig_cam), fov_int,
                               sources)

    # ------------------------------------------------------------------ output adapter
    def finish(self, group: GroupInput, inp: OmniStereoInput, depth_rig: np.ndarray) -> MethodOutput:
        d = np.asarray(depth_rig, dtype=np.float64)
        h = d.shape[0]
        if d.ndim != 2 or d.shape[1] != 2 * h:
            raise InputError(f"omnistereo: expected an ERP depth [H, 2H], got shape {d.shape}")
        ok = np.isfinite(d) & (d > 0)
        P_rig = omnistereo_erp_rays(h)[ok] * d[ok][:, None]
        P_ref = P_rig @ inp.T_ref_rig[:3, :3].T + inp.T_ref_rig[:3, 3]
        from omnibench.geometry.splat import splat_to_erp

        H = group.height
        # an OmniStereo pixel spans H / h of ours: scale the footprint's reference range by that
        res = splat_to_erp(P_ref, H, footprint="auto", reference_range=d[ok] * (H / h))
        return MethodOutput(fused_depth=np.asarray(res.range, dtype=np.float32),
                            info={"frame": "view0", "omnistereo_erp": [h, 2 * h], "fov_deg": inp.fov_deg,
                                  "ocam_fit_px": [float(e) for e in inp.ocam_errors_px]})

    def predict(self, group: GroupInput) -> MethodOutput:
        inp = self.prepare(group)
        return self.finish(group, inp, self.network(inp))


# =============================================================================== the real network


class OmniStereoNetwork:
    """OmniStereo from its checkout: builds its model for a rig (cached per rig files) and runs it on CUDA."""

    def __init__(self, repo: Path, checkpoint: Path, device: str = "cuda", max_disp: int = 128,
                 max_depth: float = 1000.0):
        self.repo, self.checkpoint, self.device = repo, checkpoint, device
        self.max_disp, self.max_depth = max_disp, max_depth
        self._models: dict[str, Any] = {}
        self._state = None
        self._tmp = tempfile.TemporaryDirectory(prefix="omnibench-omnistereo-")

    def _model_for(self, inp: OmniStereoInput):
        import torch

        key = hashlib.sha256((inp.poses_txt + "".join(o.to_text() for o in inp.ocams)
                              + str(inp.fov_deg)).encode()).hexdigest()[:16]
        if key in self._models:
            return self._models[key]
        folder = inp.write(Path(self._tmp.name) / key)
        load_ocam = importlib.import_module("utils.load_ocam").load_ocam
        OmniStereo = importlib.import_module("models.omnistereo").OmniStereo
        ocams, poses = load_ocam(str(folder), list(CAMERA_NAMES), inp.fov_deg)
        model = torch.nn.DataParallel(OmniStereo(ocams, poses, self.max_disp, self.max_depth))
        model.cuda()
        if self._state is None:
            ckpt = load_torch_weights(self.checkpoint, "omnistereo")
            self._state = ckpt["state_dict"] if isinstance(ckpt, dict) and "state_dict" in ckpt else ckpt
        model.load_state_dict(self._state)
        model.eval()
        self._models = {key: model}  # one rig at a time (a fixed rig reuses it; random rigs rebuild)
        return model

    def __call__(self, inp: OmniStereoInput) -> np.ndarray:
        import torch

        model = self._model_for(inp)
        imgs = [torch.from_numpy(IMAGENET.apply(im)
                                 .transpose(2, 0, 1).copy())[None].cuda() for im in inp.images]
        with torch.no_grad():
            pred_refine = model(imgs)[0]
        return pred_refine[0].float().cpu().numpy()


def _check_checkpoint(path: Path) -> None:
    if not path.is_file():
        raise DependencyError(f"omnistereo: checkpoint {path} not found (the repository commits it as a plain "
                              f"git file, {DEFAULT_CHECKPOINT}: a full 'git clone' has it; or pass --weights "
                              f"PATH). See baselines/README.md.")
    if path.stat().st_size < 1 << 20:
        head = path.read_bytes()[:200]
        what = "a Git LFS pointer" if b"git-lfs" in head else f"only {path.stat().st_size} bytes"
        raise DependencyError(f"omnistereo: {path} is {what}, not the checkpoint (the repository commits it "
                              f"as a plain git file, no Git LFS): clone the repository again without "
                              f"--filter/sparse options, or pass --weights PATH. See baselines/README.md.")


#: What to do when a module OmniStereo's code imports is missing (the module's name as Python reports it).
MODULE_FIXES = {
    "iter_pixels_cuda": "build its CUDA z-buffer extension (needs nvcc): cd utils/iter_pixels_cuda && "
                        "python setup.py install",
    "ocamcamera": "clone https://github.com/matsuren/ocamcalib_undistort and 'pip install -e .' it",
    "scipy": "pip install scipy",
    "cv2": "pip install opencv-python-headless",
}


def _module_fix(name: str) -> str:
    if name == "torchvision":
        from omnibench.methods.lightstereo import torchvision_fix

        return torchvision_fix()
    return MODULE_FIXES.get(name, f"pip install {name}")


def import_omnistereo(repo: Path):
    """OmniStereo's ``models.omnistereo`` module from the checkout ``repo``. A missing module is named
    with its fix (torchvision, scipy, ocamcamera or the compiled ``iter_pixels_cuda`` — whichever is
    actually missing); the checkout's half-imported modules are dropped again."""
    import sys

    repo = Path(repo).resolve()
    prepend_sys_path(repo)
    try:
        return importlib.import_module("models.omnistereo")
    except ImportError as e:
        inside = str(repo) + "/"
        for mod_name, mod in list(sys.modules.items()):
            path = getattr(mod, "__path__", None)
            places = [str(getattr(mod, "__file__", None) or "")]
            if isinstance(path, list) or type(path).__name__ == "_NamespacePath":
                places += [str(x) for x in path]
            if any(x.startswith(inside) for x in places):
                sys.modules.pop(mod_name, None)
        missing = getattr(e, "name", None)
        if isinstance(e, ModuleNotFoundError) and missing:
            top = missing.split(".")[0]
            raise DependencyError(f"omnistereo: its code at {repo} imports '{missing}', which is not installed "
                                  f"here: {_module_fix(top)}. See baselines/README.md.") from None
        raise DependencyError(f"omnistereo: importing models.omnistereo from {repo} failed: {e}. "
                              f"See baselines/README.md.") from None
    except RuntimeError as e:  # a torchvision built for another torch fails while registering its ops
        if "torchvision" not in str(e):
            raise
        raise DependencyError(f"omnistereo: torchvision failed to import ({e}): {_module_fix('torchvision')}. "
                              f"See baselines/README.md.") from None


@register_method("omnistereo", help="OmniStereo (checkout + checkpoint, CUDA, exactly 4 cameras)",
                 label="OmniStereo", protocol_size=(4, 320, 640), input_norm=IMAGENET, fuses_itself=True,
                 options={"fisheye_size": OptionType("int", "fisheye image size in pixels", min=64, max=4096),
                          "input": INPUT_OPTION})
def build_omnistereo(**options) -> OmniStereoMethod:
    """Options: ``repo`` (OmniStereo checkout, or $OMNIBENCH_OMNISTEREO_REPO), ``weights`` (default the
    committed checkpoints/finetune/epoch29.tar), ``device`` (must be CUDA), ``fisheye_size`` (768; with
    ``input=native`` unset keeps each camera's own image size), ``input`` (resampled|native: fisheyes
    from the ERP views or from the cameras' own images). The checkpoint is read as plain data only."""
    problems = []
    repo = None
    try:
        repo = checkout_path(options.get("repo"), "omnistereo", "OMNIBENCH_OMNISTEREO_REPO", "models/omnistereo.py",
                             OMNISTEREO_URL)
    except DependencyError as e:
        problems.append(str(e))
    ckpt = None
    if repo is not None:
        ckpt = Path(options.get("weights") or repo / DEFAULT_CHECKPOINT).expanduser()
        try:
            _check_checkpoint(ckpt)
        except DependencyError as e:
            problems.append(str(e))
    try:
        device = torch_device(options.get("device") or "cuda", "omnistereo", need_cuda=True)
    except DependencyError as e:
        problems.append(str(e))
        device = "cuda"
    if repo is not None:
        try:
            import_omnistereo(repo)
        except DependencyError as e:
            problems.append(str(e))
    if problems:
        raise DependencyError(" | ".join(problems))
    checked = check_weights(ckpt, "omnistereo")
    desc = {"variant": "OmniStereo", "checkpoint_sha256": checked.sha256,
            "notes": f"checkpoint {ckpt.name} (pre-trained, no adaptation); {checked.note()}"}
    net = OmniStereoNetwork(repo, ckpt, device)
    return OmniStereoMethod(net, options.get("fisheye_size"), desc, input=options.get("input") or "resampled")


__all__ = ["OmniStereoMethod", "OmniStereoInput", "OmniStereoNetwork", "omnistereo_erp_rays", "rig_pose_lines",
           "native_fits", "build_omnistereo"]
