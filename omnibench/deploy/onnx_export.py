"""ONNX export of FastViDAR for onnxruntime and TensorRT 10.3 (JetPack 6), with a parity check.

What the exported graph is:

* inputs ``images`` float32 [1, S, 3, H, W] (ERP, FOV-masked, values in [0, 1]) and ``fov_mask``
  bool [1, S, H, W]; outputs ``depth`` float32 [1, S, H, W] (range in metres along each ERP ray of
  the view's own camera) and ``confidence`` [1, S, H, W]. Batch 1 and **static shapes** (no
  dynamic axes): TensorRT then needs no optimisation profile and every reshape folds to a constant.
* **Attention decomposed** into MatMul -> Add(bias) -> Softmax -> MatMul. During export,
  ``torch.nn.functional.scaled_dot_product_attention`` is replaced by :func:`math_attention`, the
  same computation written with plain tensor ops, so no fused SDPA/``Attention`` operator
  (opset 23; TensorRT 10.3 predates IAttention) can appear, and attention on >4-D tensors (windows
  as a batch dimension) exports at all — the exporter's own SDPA translation accepts 4-D only.
* **Opset 18 by default** (>= 17 keeps ``LayerNormalization`` a single node, which TensorRT maps to
  its normalisation layer — the fp16 overflow advice in docs/deploy.md; <= 20 is what
  TensorRT 10.x imports). The torch.export-based exporter is used (``dynamo=True``, torch's default
  since 2.9); its native opset is 18, lower ones go through the ONNX version converter.
* ``fp16=True``: the fp32 graph is converted with onnxruntime's float16 converter, keeping the I/O
  float32 and ``LayerNormalization``/``Resize`` in float32 (LN overflow; Resize scales must stay
  float). For TensorRT the usual path is the fp32 graph built with ``trtexec --fp16``; both work.

The parity check runs the ONNX file in onnxruntime (CPU) on the same random inputs as torch (fp32)
and raises :class:`omnibench.errors.OmnibenchError` when ``|ort - torch| > atol + rtol·|torch|``
anywhere; the maximum absolute and relative errors are returned either way.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import shlex
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from omnibench.errors import DependencyError, InputError, OmnibenchError

DEFAULT_OPSET = 18
#: fp32 graph vs torch fp32: float reassociation only.
FP32_TOLERANCE = (1e-4, 1e-3)   # (atol metres, rtol)
#: fp16 graph vs torch fp32: half precision (11-bit mantissa) through the whole network.
FP16_TOLERANCE = (2e-2, 2e-2)
INPUT_NAMES = ("images", "fov_mask")
OUTPUT_NAMES = ("depth", "confidence")
#: FOV of the synthetic example views (the 2D-3D-S rig's lenses).
EXAMPLE_FOV_DEG = 220.0


def math_attention(query, key, value, attn_mask=None, dropout_p: float = 0.0, is_causal: bool = False,
                   scale: float | None = None, enable_gqa: bool = False):
    """softmax(Q K^T · scale + mask) V with plain tensor ops, for any number of leading dims.

    Same signature and semantics as ``torch.nn.functional.scaled_dot_product_attention`` (inference
    only: ``dropout_p`` must be 0). A bool ``attn_mask`` marks the allowed keys; a float one is added.
    """
    import torch

    if dropout_p:
        raise InputError("math_attention is for inference export; dropout_p must be 0")
    if enable_gqa and query.shape[-3] != key.shape[-3]:
        rep = query.shape[-3] // key.shape[-3]
        key = key.repeat_interleave(rep, dim=-3)
        value = value.repeat_interleave(rep, dim=-3)
    s = scale if scale is not None else 1.0 / math.sqrt(query.shape[-1])
    logits = torch.matmul(query * s, key.transpose(-2, -1))
    if is_causal:
        lq, lk = logits.shape[-2], logits.shape[-1]
        keep = torch.ones(lq, lk, dtype=torch.bool, device=logits.device).tril()
        logits = logits.masked_fill(~keep, float("-inf"))
    if attn_mask is not None:
        if attn_mask.dtype == torch.bool:
            logits = logits.masked_fill(~attn_mask, float("-inf"))
        else:
            logits = logits + attn_mask.to(logits.dtype)
    return torch.matmul(torch.softmax(logits, dim=-1), value)


@contextlib.contextmanager
def decomposed_attention():
    """Within the block, ``F.scaled_dot_product_attention`` is :func:`math_attention` (restored after)."""
    import torch.nn.functional as F

    original = F.scaled_dot_product_attention
    F.scaled_dot_product_attention = math_attention
    try:
        yield
    finally:
        F.scaled_dot_product_attention = original


def _wrapper(model):
    import torch

    class _TupleOutputs(torch.nn.Module):
        """FastViDAR's dict output as the (depth, confidence) tuple ONNX needs."""

        def __init__(self, net):
            super().__init__()
            self.net = net

        def forward(self, images, fov_mask):
            out = self.net(images, fov_mask)
            return out["depth"], out["confidence"]

    return _TupleOutputs(model).eval()


def example_inputs(frames: int, height: int, width: int | None = None, seed: int = 0,
                   fov_deg: float = EXAMPLE_FOV_DEG):
    """Random batch-1 network inputs: ``images`` [1, S, 3, H, W] float32 in [0, 1], zero outside each
    view's FOV cone of ``fov_deg`` (ERP grid of docs/design.md §3), and that ``fov_mask`` [1, S, H, W] bool."""
    import torch

    from omnibench.geometry.erp import fov_mask as erp_fov_mask

    if frames < 1 or height < 1:
        raise InputError(f"frames and height must be positive, got frames={frames}, height={height}")
    width = int(width if width is not None else 2 * height)
    g = torch.Generator().manual_seed(int(seed))
    images = torch.rand(1, frames, 3, height, width, generator=g)
    mask = torch.from_numpy(erp_fov_mask(height, fov_deg, width))[None, None].expand(1, frames, height, width)
    mask = mask.contiguous()
    return images * mask[:, :, None].float(), mask


@dataclass
class ParityReport:
    """onnxruntime vs torch on the same inputs: per output max |diff| and max |diff| / |torch|."""

    max_abs: dict[str, float]
    max_rel: dict[str, float]
    atol: float
    rtol: float
    ok: bool

    def summary(self) -> str:
        parts = [f"{k}: max abs {self.max_abs[k]:.3g}, max rel {self.max_rel[k]:.3g}" for k in self.max_abs]
        return (f"onnxruntime parity vs torch ({'OK' if self.ok else 'FAILED'}; tolerance |d| <= "
                f"{self.atol:g} + {self.rtol:g}·|ref|): " + "; ".join(parts))


@dataclass
class ExportResult:
    """What :func:`export_onnx` wrote and checked."""

    onnx_path: Path
    opset: int
    fp16: bool
    frames: int
    height: int
    width: int
    seconds: float
    parity: ParityReport | None
    trt: Any  # omnibench.deploy.trt_ops.TrtCompatReport
    trtexec_commands: list[str] = field(default_factory=list)
    commands_path: Path | None = None


def _require_onnx():
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
    except ImportError as e:
        raise DependencyError(f"ONNX export needs onnx and onnxruntime ({e.name} missing): "
                              "pip install 'omnibench[onnx]'") from e


def ort_session(onnx_path: str | Path, threads: int | None = None, device: str = "cpu"):
    """An onnxruntime InferenceSession (CPU, or CUDA when asked and available) with ``threads``
    intra-op threads and warnings silenced (they go to stderr from C++ otherwise)."""
    _require_onnx()
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.log_severity_level = 3
    if threads:
        so.intra_op_num_threads = int(threads)
        so.inter_op_num_threads = 1
    providers = ["CPUExecutionProvider"]
    if device.startswith("cuda"):
        if "CUDAExecutionProvider" not in ort.get_available_providers():
            raise DependencyError("onnxruntime on CUDA needs the onnxruntime-gpu package "
                                  f"(available providers: {ort.get_available_providers()})")
        providers = ["CUDAExecutionProvider", "CPUExecutionProvider"]
    try:
        return ort.InferenceSession(str(onnx_path), sess_options=so, providers=providers)
    except Exception as e:  # noqa: BLE001 - onnxruntime raises its own Fail/InvalidGraph types
        raise OmnibenchError(f"onnxruntime cannot load {onnx_path}: {e}") from None


def ort_feed(session, images: np.ndarray, fov_mask: np.ndarray) -> dict[str, np.ndarray]:
    """The input dict for ``session`` (an input the exporter dropped as unused is left out)."""
    names = {i.name for i in session.get_inputs()}
    feed = {"images": images, "fov_mask": fov_mask}
    return {k: v for k, v in feed.items() if k in names}


def parity_check(onnx_path: str | Path, model, images, fov_mask, atol: float, rtol: float,
                 threads: int | None = None) -> ParityReport:
    """Compare onnxruntime on ``onnx_path`` with torch ``model`` (fp32, CPU) on the same inputs."""
    import torch

    with torch.no_grad():
        ref = model(images, fov_mask)
    sess = ort_session(onnx_path, threads=threads)
    outs = sess.run(list(OUTPUT_NAMES), ort_feed(sess, images.numpy(), fov_mask.numpy()))
    max_abs, max_rel, ok = {}, {}, True
    for name, got in zip(OUTPUT_NAMES, outs):
        want = ref[name].detach().float().cpu().numpy()
        got = np.asarray(got, dtype=np.float32)
        if got.shape != want.shape:
            raise OmnibenchError(f"{onnx_path}: output {name} has shape {got.shape}, torch gives {want.shape}")
        if not np.all(np.isfinite(got)):
            max_abs[name], max_rel[name], ok = float("inf"), float("inf"), False
            continue
        diff = np.abs(got - want)
        max_abs[name] = float(diff.max())
        max_rel[name] = float((diff / np.maximum(np.abs(want), 1e-6)).max())
        ok &= bool(np.all(diff <= atol + rtol * np.abs(want)))
    return ParityReport(max_abs=max_abs, max_rel=max_rel, atol=atol, rtol=rtol, ok=ok)


def trtexec_commands(onnx_path: str | Path, precision: str = "fp16", trtexec: str = "trtexec") -> list[str]:
    """The trtexec command lines that build the engine from ``onnx_path`` and time it (batch 1).

    Build: ``--saveEngine`` + ``--timingCacheFile`` + ``--skipInference``. Time: warm-up 500 ms,
    at least 100 queries and 10 s, percentiles 90/95/99, spin-wait for stable timings,
    ``--exportTimes`` for per-query JSON; ``--separateProfileRun --exportProfile`` adds a per-layer
    profile without perturbing the timed run. The console output is what ``omnibench bench
    import-trtexec --log`` reads.
    """
    p = Path(Path(onnx_path).name)  # file names relative to the model's folder (the .sh cds there)
    stem = p.with_suffix("")
    flag = {"fp16": ["--fp16"], "bf16": ["--bf16"], "fp32": [], "int8": ["--int8"]}.get(precision)
    if flag is None:
        raise InputError(f"trtexec precision must be fp32, fp16, bf16 or int8, got {precision!r}")
    engine = f"{stem}.{precision}.engine"
    q = shlex.quote
    build = [trtexec, f"--onnx={q(str(p))}", f"--saveEngine={q(engine)}", *flag,
             f"--timingCacheFile={q(str(stem) + '.timing.cache')}", "--skipInference"]
    run = [trtexec, f"--loadEngine={q(engine)}", "--warmUp=500", "--iterations=100", "--duration=10",
           "--percentile=90,95,99", "--useSpinWait", f"--exportTimes={q(str(stem) + '.times.json')}",
           "--separateProfileRun", f"--exportProfile={q(str(stem) + '.profile.json')}"]
    return [" ".join(build), " ".join(run) + f" 2>&1 | tee {q(str(stem) + '.trtexec.log')}"]


def _toposort(graph) -> None:
    """Reorder ``graph.node`` so every node comes after the producers of its inputs (ONNX requires
    it; onnxruntime's float16 converter appends the I/O casts at the end)."""
    available = {i.name for i in graph.input} | {t.name for t in graph.initializer} | {""}
    pending = list(graph.node)
    ordered = []
    while pending:
        rest = []
        for node in pending:
            if all(i in available for i in node.input):
                ordered.append(node)
                available.update(node.output)
            else:
                rest.append(node)
        if len(rest) == len(pending):
            missing = sorted({i for n in rest for i in n.input if i not in available})[:5]
            raise OmnibenchError(f"ONNX graph has a cycle or undefined inputs: {missing}")
        pending = rest
    del graph.node[:]
    graph.node.extend(ordered)


def convert_to_fp16(src: str | Path, dst: str | Path):
    """Convert the fp32 ONNX graph ``src`` to fp16 at ``dst`` (returns the checked ModelProto):
    onnxruntime's float16 converter, float32 graph I/O kept, ``LayerNormalization`` (overflow) and
    ``Resize``/``Range``/``CumSum``/``TopK`` (float-only inputs) left in float32, nodes re-sorted."""
    _require_onnx()
    import onnx
    from onnxruntime.transformers.float16 import convert_float_to_float16

    proto = convert_float_to_float16(onnx.load(str(src)), keep_io_types=True,
                                     op_block_list=["LayerNormalization", "Resize", "Range", "CumSum", "TopK"])
    _toposort(proto.graph)
    onnx.checker.check_model(proto)
    from omnibench.fs.atomic import atomic_path

    with atomic_path(dst) as tmp:
        onnx.save(proto, str(tmp))
    return proto


def _write_commands(onnx_path: Path, commands: list[str], fp16: bool, frames: int, height: int, width: int,
                    precision: str) -> Path:
    path = onnx_path.with_suffix(".trtexec.sh")
    text = ("#!/bin/sh\n"
            f"# TensorRT engine for {onnx_path.name}: batch 1, {frames} x {height}x{width} ERP views, "
            f"{'fp16 graph' if fp16 else 'fp32 graph'}.\n"
            "# Build on the target (engines are specific to the GPU and the TensorRT version); on JetPack\n"
            "# trtexec is /usr/src/tensorrt/bin/trtexec. Then import the timings with\n"
            f"#   omnibench bench import-trtexec --log {onnx_path.with_suffix('.trtexec.log').name} "
            f"--times {onnx_path.with_suffix('.times.json').name} --device \"Jetson Orin NX 16GB\" "
            f"--power-mode MAXN --nvpmodel \"$(nvpmodel -q)\" --method fastvidar --precision {precision} "
            f"--frames {frames} --height {height} --width {width}\n"
            "set -e\n"
            "cd \"$(dirname \"$0\")\"\n"
            "TRTEXEC=${TRTEXEC:-trtexec}\n" + "\n".join(c.replace("trtexec ", "$TRTEXEC ", 1) for c in commands) + "\n")
    from omnibench.fs.atomic import atomic_write_text

    atomic_write_text(path, text)
    return path


def check_onnx_output(onnx_path: str | Path, flag: str = "--onnx") -> Path:
    """``onnx_path`` as the export's output: an ``.onnx`` file path whose folder takes new files (or
    can be made; it is made by the export), refused now rather than after the minutes of an export."""
    from omnibench.fs.guard import check_writable, output_file

    path = output_file(onnx_path, flag)
    if path.suffix != ".onnx":
        raise InputError(f"{flag} {path}: the output file must end in .onnx")
    check_writable(path.parent)
    return path


def export_onnx(model, onnx_path: str | Path, frames: int = 4, height: int = 320, width: int | None = None,
                fp16: bool = False, opset: int = DEFAULT_OPSET, check: bool = True,
                atol: float | None = None, rtol: float | None = None, seed: int = 0,
                threads: int | None = None, engine_precision: str = "fp16") -> ExportResult:
    """Export ``model`` (FastViDAR, any weights) to ``onnx_path`` for batch 1 × ``frames`` ERP views
    of ``height`` × ``width`` (W = 2H by default), check it against TensorRT 10.3's operator list,
    run the onnxruntime parity check (``check``) and write the trtexec commands beside it
    (``<name>.trtexec.sh``) for an engine of ``engine_precision`` (fp16: the paper's Orin setting).

    Raises OmnibenchError when the parity check fails (the file is kept for inspection) and
    InputError on bad sizes or an opset outside 17..20.
    """
    _require_onnx()
    import onnx

    from omnibench.deploy.trt_ops import TRT_MAX_OPSET, check_tensorrt_compat
    from omnibench.fs.atomic import commit_temp, temp_path_for
    from omnibench.fs.guard import output_folder

    if not 17 <= int(opset) <= TRT_MAX_OPSET:
        raise InputError(f"--opset must be in 17..{TRT_MAX_OPSET} (LayerNormalization needs >= 17, "
                         f"TensorRT 10.x imports <= {TRT_MAX_OPSET}), got {opset}")
    onnx_path = check_onnx_output(onnx_path)
    width = int(width if width is not None else 2 * height)
    t0 = time.perf_counter()
    model = model.float().cpu().eval()
    net = _wrapper(model)
    images, fov_mask = example_inputs(frames, height, width, seed=seed)
    output_folder(onnx_path.parent, "--onnx folder")
    # the exporter writes a temp file (omnibench's naming) that becomes onnx_path only when complete
    fp32_path = temp_path_for(onnx_path)
    try:
        _export_fp32(net, images, fov_mask, fp32_path, onnx_path, opset)
        if fp16:
            proto = convert_to_fp16(fp32_path, onnx_path)
        else:
            proto = onnx.load(str(fp32_path))
            onnx.checker.check_model(proto)
            commit_temp(fp32_path, onnx_path)
    finally:
        fp32_path.unlink(missing_ok=True)
    trt = check_tensorrt_compat(proto)
    parity = None
    if check:
        d_atol, d_rtol = FP16_TOLERANCE if fp16 else FP32_TOLERANCE
        parity = parity_check(onnx_path, model, images, fov_mask, atol if atol is not None else d_atol,
                              rtol if rtol is not None else d_rtol, threads=threads)
    commands = trtexec_commands(onnx_path, engine_precision)
    cmd_path = _write_commands(onnx_path, commands, fp16, frames, height, width, engine_precision)
    result = ExportResult(onnx_path=onnx_path, opset=int(next(i.version for i in proto.opset_import
                                                               if i.domain in ("", "ai.onnx"))),
                          fp16=fp16, frames=frames, height=height, width=width,
                          seconds=time.perf_counter() - t0, parity=parity, trt=trt,
                          trtexec_commands=commands, commands_path=cmd_path)
    if parity is not None and not parity.ok:
        raise OmnibenchError(f"{onnx_path}: {parity.summary()}")
    return result


def _export_fp32(net, images, fov_mask, fp32_path: Path, onnx_path: Path, opset: int) -> None:
    """torch.onnx.export of ``net`` to ``fp32_path``; the exporter's failure as one OmnibenchError."""
    import torch

    log = io.StringIO()
    onnx_logger = logging.getLogger("torch.onnx")
    level = onnx_logger.level
    try:
        # the exporter reports progress on stdout and notes through warnings/logging: keep them
        # (for the error message) instead of printing from library code
        onnx_logger.setLevel(logging.ERROR)
        with torch.no_grad(), decomposed_attention(), contextlib.redirect_stdout(log), \
                warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(net, (images, fov_mask), str(fp32_path), input_names=list(INPUT_NAMES),
                              output_names=list(OUTPUT_NAMES), opset_version=int(opset), dynamo=True,
                              external_data=False, verbose=False)
    except Exception as e:  # noqa: BLE001 - the exporter raises many types; keep its message
        tail = log.getvalue().strip().splitlines()[-5:]
        raise OmnibenchError(f"ONNX export to {onnx_path} failed: {type(e).__name__}: {str(e)[:800]}"
                             + (("\n" + "\n".join(tail)) if tail else "")) from None
    finally:
        onnx_logger.setLevel(level)
