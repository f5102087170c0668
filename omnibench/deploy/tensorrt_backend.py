"""TensorRT backend for ``omnibench bench --backend tensorrt``: build (or load) an engine from the
exported ONNX graph and run it on CUDA tensors that torch owns.

Needs NVIDIA TensorRT's Python bindings (``import tensorrt``; JetPack ships them for Jetson, ``pip
install tensorrt`` on x86 CUDA machines) and a CUDA build of torch. Without them every entry point
raises :class:`omnibench.errors.DependencyError` saying so — this machine has neither, so here the
path to Orin timings is ``omnibench export`` + ``trtexec`` on the device + ``bench import-trtexec``.

Engines are specific to the GPU and the TensorRT version; the cached file name carries the
precision and the TensorRT version, and a stale cache is rebuilt when deserialisation fails.
Inputs/outputs (names, shapes, dtypes) are taken from the engine, so fp16-I/O graphs work too.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from omnibench.errors import DependencyError, InputError, OmnibenchError

_HINT = ("the tensorrt backend needs NVIDIA TensorRT's Python bindings ('import tensorrt' failed): on a "
         "Jetson they come with JetPack (python3-libnvinfer), on an x86 CUDA machine 'pip install tensorrt'. "
         "Here, time with --backend torch or onnxruntime, or export with 'omnibench export', build with "
         "trtexec on the target and import its log with 'omnibench bench import-trtexec'.")


def require_tensorrt():
    """The ``tensorrt`` module, or DependencyError with the fix."""
    try:
        import tensorrt as trt
    except ImportError as e:
        raise DependencyError(_HINT) from e
    return trt


def tensorrt_version() -> str | None:
    try:
        import tensorrt as trt
    except ImportError:
        return None
    return str(trt.__version__)


def _logger(trt):
    return trt.Logger(trt.Logger.WARNING)


def build_engine(onnx_path: str | Path, engine_path: str | Path, precision: str = "fp16",
                 workspace_mb: int = 4096) -> Path:
    """Parse ``onnx_path`` and build a serialized engine at ``engine_path`` (batch 1, static shapes).

    ``precision``: fp32, fp16 (``BuilderFlag.FP16``) or bf16 (``BuilderFlag.BF16``, TensorRT >= 9).
    Parser errors are raised as OmnibenchError naming the node.
    """
    trt = require_tensorrt()
    onnx_path, engine_path = Path(onnx_path), Path(engine_path)
    if not onnx_path.is_file():
        raise InputError(f"ONNX model {onnx_path}: no such file")
    logger = _logger(trt)
    builder = trt.Builder(logger)
    flags = 0
    major = int(str(trt.__version__).split(".")[0])
    if major < 10 and hasattr(trt.NetworkDefinitionCreationFlag, "EXPLICIT_BATCH"):
        flags = 1 << int(trt.NetworkDefinitionCreationFlag.EXPLICIT_BATCH)
    network = builder.create_network(flags)
    parser = trt.OnnxParser(network, logger)
    if not parser.parse_from_file(str(onnx_path)):
        errors = "; ".join(str(parser.get_error(i)) for i in range(parser.num_errors))
        raise OmnibenchError(f"TensorRT {trt.__version__} cannot parse {onnx_path}: {errors}")
    config = builder.create_builder_config()
    config.set_memory_pool_limit(trt.MemoryPoolType.WORKSPACE, int(workspace_mb) << 20)
    if precision == "fp16":
        config.set_flag(trt.BuilderFlag.FP16)
    elif precision == "bf16":
        if not hasattr(trt.BuilderFlag, "BF16"):
            raise InputError(f"TensorRT {trt.__version__} has no bf16 builder flag; use fp16 or fp32")
        config.set_flag(trt.BuilderFlag.BF16)
    elif precision != "fp32":
        raise InputError(f"TensorRT precision must be fp32, fp16 or bf16, got {precision!r}")
    serialized = builder.build_serialized_network(network, config)
    if serialized is None:
        raise OmnibenchError(f"TensorRT {trt.__version__} failed to build an engine from {onnx_path} "
                             "(see the TensorRT warnings above)")
    engine_path.parent.mkdir(parents=True, exist_ok=True)
    from omnibench.fs.atomic import atomic_write_bytes

    atomic_write_bytes(engine_path, bytes(serialized))
    return engine_path


def default_engine_path(onnx_path: str | Path, precision: str) -> Path:
    p = Path(onnx_path)
    version = (tensorrt_version() or "unknown").replace(".", "_")
    return p.with_name(f"{p.stem}.{precision}.trt{version}.engine")


class TensorRTRunner:
    """A TensorRT engine with torch-allocated CUDA I/O buffers (runner interface of
    :mod:`omnibench.deploy.runners`)."""

    backend = "tensorrt"

    def __init__(self, onnx_path: str | Path, precision: str = "fp16", device: str = "cuda",
                 engine_path: str | Path | None = None):
        trt = require_tensorrt()
        import torch

        if not device.startswith("cuda") or not torch.cuda.is_available():
            raise DependencyError("the tensorrt backend runs on CUDA: pass --device cuda on a machine with an "
                                  "NVIDIA GPU and a CUDA build of torch")
        self.trt = trt
        self.device = device
        self.precision = precision
        engine_path = Path(engine_path) if engine_path else default_engine_path(onnx_path, precision)
        if not engine_path.is_file():
            build_engine(onnx_path, engine_path, precision)
        runtime = trt.Runtime(_logger(trt))
        engine = runtime.deserialize_cuda_engine(engine_path.read_bytes())
        if engine is None:  # stale cache (other GPU / TensorRT): rebuild once
            build_engine(onnx_path, engine_path, precision)
            engine = runtime.deserialize_cuda_engine(engine_path.read_bytes())
            if engine is None:
                raise OmnibenchError(f"TensorRT cannot deserialize the engine it just built: {engine_path}")
        self.engine_path = engine_path
        self.engine = engine
        self.context = engine.create_execution_context()
        self.buffers: dict[str, torch.Tensor] = {}
        self.inputs: list[str] = []
        self.outputs: list[str] = []
        for i in range(engine.num_io_tensors):
            name = engine.get_tensor_name(i)
            shape = tuple(engine.get_tensor_shape(name))
            if any(d < 0 for d in shape):
                raise InputError(f"{onnx_path}: tensor {name} has a dynamic shape {shape}; export with static shapes")
            np_dtype = np.dtype(trt.nptype(engine.get_tensor_dtype(name)))
            t_dtype = torch.from_numpy(np.zeros(1, dtype=np_dtype)).dtype
            buf = torch.empty(shape, dtype=t_dtype, device=device)
            self.buffers[name] = buf
            self.context.set_tensor_address(name, buf.data_ptr())
            (self.inputs if engine.get_tensor_mode(name) == trt.TensorIOMode.INPUT else self.outputs).append(name)
        for needed in ("depth", "confidence"):
            if needed not in self.outputs:
                raise InputError(f"{onnx_path}: engine has no output {needed!r} (outputs: {self.outputs})")
        self.notes = {"engine": self.engine_path.name, "tensorrt": str(trt.__version__)}

    def _load(self, images, fov_mask) -> None:
        for name, src in (("images", images), ("fov_mask", fov_mask)):
            if name in self.buffers:
                dst = self.buffers[name]
                if tuple(src.shape) != tuple(dst.shape):
                    raise InputError(f"tensorrt: input {name} is {tuple(src.shape)}, the engine expects "
                                     f"{tuple(dst.shape)}; rebuild for this size")
                dst.copy_(src.to(dst.dtype), non_blocking=True)

    def _execute(self) -> None:
        import torch

        stream = torch.cuda.current_stream(torch.device(self.device))
        if not self.context.execute_async_v3(stream.cuda_stream):
            raise OmnibenchError("TensorRT execute_async_v3 failed")

    def prepare(self, images, fov_mask) -> None:
        self._load(images.to(self.device), fov_mask.to(self.device))

    def run_model(self):
        self._execute()
        return self.buffers["depth"]

    def infer(self, rgb: np.ndarray, fov_mask: np.ndarray):
        from omnibench.deploy.runners import host_to_network

        images, mask = host_to_network(rgb, fov_mask, self.device)
        self._load(images, mask)
        self._execute()
        return self.buffers["depth"][0].float().clone(), self.buffers["confidence"][0].float().clone()

    def close(self) -> None:
        self.buffers.clear()
        self.context = None
        self.engine = None
