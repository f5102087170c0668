"""Backend runners the timing harness drives: torch, onnxruntime, TensorRT, and registry methods.

Every runner offers two calls on one group (batch 1, S views of H x W ERP):

* ``run_model()`` — **model-only**: the network on inputs already resident where the backend runs
  (uploaded once by ``prepare``); outputs stay there. The timer brackets exactly this call.
* ``infer(rgb, fov_mask)`` — the network part of **end-to-end**: host uint8 RGB [S, H, W, 3]
  (FOV-masked) and bool FOV masks [S, H, W] -> preprocessing (to float [0, 1], to the device) ->
  network -> per-view range depth and confidence as torch tensors [S, H, W] (metres along each
  view's ERP rays, its own camera frame) on the fusion device. The harness adds the fusion.

Precision: ``torch`` runs fp32 as is and fp16/bf16 under ``torch.autocast`` (the network casts its
input to float and keeps LayerNorm/softmax in fp32 there; pure ``.half()`` weights would clash with
that); ``onnxruntime`` runs the exported fp32 or fp16 graph; ``tensorrt`` builds an engine with the
precision's builder flag.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import numpy as np

from omnibench.errors import DependencyError, InputError

BACKENDS = ("torch", "onnxruntime", "tensorrt")
PRECISIONS = ("fp32", "fp16", "bf16")


def torch_dtype(precision: str):
    import torch

    try:
        return {"fp32": torch.float32, "fp16": torch.float16, "bf16": torch.bfloat16}[precision]
    except KeyError:
        raise InputError(f"--precision must be one of {PRECISIONS}, got {precision!r}") from None


def host_to_network(rgb: np.ndarray, fov_mask: np.ndarray, device: str = "cpu"):
    """uint8 ERP RGB [S, H, W, 3] + bool FOV masks [S, H, W] -> network inputs ``images``
    [1, S, 3, H, W] float32 in [0, 1] and ``fov_mask`` [1, S, H, W] bool on ``device``."""
    import torch

    if rgb.ndim != 4 or rgb.shape[-1] != 3 or rgb.dtype != np.uint8:
        raise InputError(f"rgb must be uint8 [S, H, W, 3], got {rgb.dtype} {rgb.shape}")
    t = torch.from_numpy(rgb)
    m = torch.from_numpy(fov_mask)
    if device != "cpu":
        t = t.pin_memory().to(device, non_blocking=True)
        m = m.to(device, non_blocking=True)
    images = t.permute(0, 3, 1, 2).float().div_(255.0)[None]
    return images, m[None]


class TorchRunner:
    """A torch ``nn.Module`` (FastViDAR interface) on ``device`` at ``precision``."""

    backend = "torch"

    def __init__(self, model, device: str = "cpu", precision: str = "fp32"):
        import torch

        if device.startswith("cuda") and not torch.cuda.is_available():
            raise DependencyError("--device cuda: torch sees no CUDA device (CPU-only torch build or no GPU)")
        self.device = device
        self.precision = precision
        self.dtype = torch_dtype(precision)
        self.model = model.to(device).eval()
        self._inputs = None
        self.notes = {"autocast": precision != "fp32"}

    def _ctx(self):
        import torch

        stack = contextlib.ExitStack()
        stack.enter_context(torch.inference_mode())
        if self.precision != "fp32":
            stack.enter_context(torch.autocast(device_type=torch.device(self.device).type, dtype=self.dtype))
        return stack

    def prepare(self, images, fov_mask) -> None:
        """Upload network inputs (torch tensors [1, S, 3, H, W] / [1, S, H, W]) once for run_model."""
        self._inputs = (images.to(self.device), fov_mask.to(self.device))

    def run_model(self):
        with self._ctx():
            return self.model(*self._inputs)

    def infer(self, rgb: np.ndarray, fov_mask: np.ndarray):
        images, mask = host_to_network(rgb, fov_mask, self.device)
        with self._ctx():
            out = self.model(images, mask)
        return out["depth"][0].float(), out["confidence"][0].float()

    def close(self) -> None:
        self._inputs = None


class OnnxRuntimeRunner:
    """An exported FastViDAR ONNX graph in onnxruntime (CPU execution provider, or CUDA's)."""

    backend = "onnxruntime"

    def __init__(self, onnx_path: str | Path, device: str = "cpu", threads: int | None = None):
        from omnibench.deploy.onnx_export import ort_session

        self.session = ort_session(onnx_path, threads=threads, device=device)
        self.device = device
        self.threads = threads
        self._feed: dict[str, np.ndarray] | None = None
        self.notes = {"providers": self.session.get_providers()}

    def _feed_for(self, images: np.ndarray, fov_mask: np.ndarray) -> dict[str, np.ndarray]:
        from omnibench.deploy.onnx_export import ort_feed

        return ort_feed(self.session, images, fov_mask)

    def prepare(self, images, fov_mask) -> None:
        self._feed = self._feed_for(np.ascontiguousarray(images.cpu().numpy()),
                                    np.ascontiguousarray(fov_mask.cpu().numpy()))

    def run_model(self):
        return self.session.run(["depth", "confidence"], self._feed)

    def infer(self, rgb: np.ndarray, fov_mask: np.ndarray):
        import torch

        images, mask = host_to_network(rgb, fov_mask, "cpu")
        depth, conf = self.session.run(["depth", "confidence"],
                                       self._feed_for(images.numpy(), np.ascontiguousarray(mask.numpy())))
        dev = self.device if self.device.startswith("cuda") else "cpu"
        return (torch.from_numpy(np.asarray(depth, dtype=np.float32)[0]).to(dev),
                torch.from_numpy(np.asarray(conf, dtype=np.float32)[0]).to(dev))

    def close(self) -> None:
        self._feed = None


class MethodRunner:
    """A registered :class:`omnibench.methods.base.Method` without a separable network (e.g. SGBM):
    model-only = its ``predict`` on the group (the whole method), end-to-end adds the fusion."""

    backend = "native"

    def __init__(self, method, group):
        self.method = method
        self.group = group
        self.device = "cpu"
        self.notes: dict[str, Any] = {"model_only": "Method.predict (no separable network)"}

    def prepare(self, images=None, fov_mask=None) -> None:
        pass

    def run_model(self):
        return self.method.predict(self.group)

    def close(self) -> None:
        self.method.close()


class CallableRunner:
    """A baseline network with random weights on fixed random inputs (model-only timing of an
    importable architecture, e.g. VGGT from a user's clone, LightStereo from an OpenStereo checkout).

    ``call(model)`` runs one group's worth of forwards (e.g. all S ring pairs for a stereo network).
    """

    backend = "torch"

    def __init__(self, model, call, device: str = "cpu", precision: str = "fp32", notes: dict | None = None):
        self.model = model.to(device).eval()
        self.call = call
        self.device = device
        self.precision = precision
        self.dtype = torch_dtype(precision)
        self.notes = dict(notes or {})
        self.notes["autocast"] = precision != "fp32"

    def prepare(self, images=None, fov_mask=None) -> None:
        pass

    def run_model(self):
        import torch

        with contextlib.ExitStack() as stack:
            stack.enter_context(torch.inference_mode())
            if self.precision != "fp32":
                stack.enter_context(torch.autocast(device_type=torch.device(self.device).type, dtype=self.dtype))
            return self.call(self.model)

    def close(self) -> None:
        pass
