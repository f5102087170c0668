"""``omnibench bench``: one method, one backend, one size -> one timings row (docs/design.md §7 "Timing").

The calls are timed under :mod:`omnibench.bench.protocol`; the device and library facts of the row
come from :mod:`omnibench.provenance`. Speed needs no trained weights: architectures are timed with
random weights and labelled so. Heavy libraries (torch, onnxruntime) are imported inside functions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from omnibench.bench.protocol import PeakMemory, TimingProtocol, TimingStats, measure
from omnibench.errors import InputError
from omnibench.provenance import cpu_threads, device_facts, git_commit, timing_versions, utc_now


#: FOV of the synthetic bench views (the 2D-3D-S rig: 4 x 220 deg) and the ring radius (m).
BENCH_FOV_DEG = 220.0
BENCH_RING_RADIUS_M = 0.02


@dataclass
class BenchConfig:
    """One ``omnibench bench`` run. ``frames/height/width`` None = the method's protocol size (the
    ``protocol_size`` of its registry entry; ERP methods W = 2H). ``checkpoint`` None = random weights.
    ``method_options`` go to the method's builder (e.g. ``repo`` for VGGT/LightStereo)."""

    method: str = "fastvidar"
    preset: str = "tiny"
    variant: str = "aha"
    checkpoint: str | None = None
    frames: int | None = None
    height: int | None = None
    width: int | None = None
    device: str = "cpu"
    precision: str = "fp32"
    backend: str = "torch"
    protocol: TimingProtocol = TimingProtocol()
    end_to_end: bool = False
    fusion: str = "mean"
    threads: int | None = None
    seed: int = 0
    workdir: str | None = None
    method_options: dict | None = None


@dataclass
class BenchResult:
    """The timings row plus the raw statistics (``e2e`` None unless end-to-end was measured)."""

    row: object  # omnibench.bench.timings_table.TimingRow
    model: TimingStats
    e2e: TimingStats | None
    notes: dict
    artifact: str | None = None  # the ONNX / engine file timed, if any


def protocol_size(method: str, frames: int | None = None, height: int | None = None,
                  width: int | None = None) -> tuple[int, int, int]:
    """(frames, height, width) for ``method``: given values win, else its registry entry's
    ``protocol_size`` (4 x 320 x 640 for a name not registered); a given height without width keeps
    the method's aspect (W = 2H for ERP methods, square otherwise)."""
    from omnibench.methods.registry import DEFAULT_PROTOCOL_SIZE, available_methods

    entry = available_methods().get(method)
    f0, h0, w0 = entry.protocol_size if entry is not None else DEFAULT_PROTOCOL_SIZE
    f = int(frames if frames is not None else f0)
    h = int(height if height is not None else h0)
    w = int(width if width is not None else (w0 if height is None else (2 * h if w0 == 2 * h0 else h)))
    if f < 1 or h < 1 or w < 1:
        raise InputError(f"bench size must be positive, got frames={f}, height={h}, width={w}")
    return f, h, w


def bench_rig(frames: int, radius: float = BENCH_RING_RADIUS_M):
    """``T_ref_cam`` [S, 4, 4] float64 of a horizontal ring of S outward-looking cameras, view 0's
    camera frame as reference (OpenCV, metres): camera k sits at azimuth 360°·k/S on a circle of
    ``radius`` around the rig centre (behind view 0 at z = -radius), rotated about the camera y axis."""
    from omnibench.geometry.poses import rot_y, se3

    centre = np.array([0.0, 0.0, -radius])
    Ts = []
    for k in range(frames):
        R = rot_y(2.0 * math.pi * k / frames)
        Ts.append(se3(R, centre + R @ np.array([0.0, 0.0, radius])))
    return np.stack(Ts)


def bench_group(frames: int, height: int, width: int, seed: int = 0, fov_deg: float = BENCH_FOV_DEG):
    """A synthetic :class:`omnibench.methods.base.GroupInput`: random uint8 ERP RGB zeroed outside
    each view's ``fov_deg`` cone, the FOV masks and the :func:`bench_rig` poses. Timing does not
    depend on image content for the networks; SGBM's cost depends on sizes and disparity range."""
    from omnibench.geometry.erp import fov_mask as erp_fov_mask
    from omnibench.methods.base import GroupInput

    rng = np.random.default_rng(seed)
    mask = np.broadcast_to(erp_fov_mask(height, fov_deg, width), (frames, height, width)).copy()
    rgb = rng.integers(0, 256, size=(frames, height, width, 3), dtype=np.uint8)
    rgb[~mask] = 0
    return GroupInput(group_id="bench/0", scene_id="bench", rgb=rgb, fov_mask=mask,
                      fov_deg=[float(fov_deg)] * frames, T_ref_cam=bench_rig(frames))


def _sync(device: str):
    if device.startswith("cuda"):
        import torch

        return torch.cuda.synchronize
    return None


def run_bench(cfg: BenchConfig, progress: Callable[[str, int, int | None], None] | None = None) -> BenchResult:
    """Time ``cfg.method`` under ``cfg.protocol`` and return the timings row (not yet written).

    What is timed follows the method's registry entry (``omnibench.methods.registry``): a method
    whose ``timing_model`` hook returns the FastViDAR network contract (``exportable``) runs on the
    chosen backend (torch, onnxruntime via a fresh ONNX export, TensorRT via an engine built from
    that export); a hook with its own call (VGGT, LightStereo) is timed model-only with the weights
    it builds (random); a method without a hook (e.g. SGBM) is timed as a whole through
    ``build_method`` (backend ``native``). End-to-end (``end_to_end``) times host uint8 images ->
    preprocessing -> network -> ``fuse_views`` -> fused depth on the host.
    """
    import torch

    from omnibench.deploy.runners import BACKENDS, PRECISIONS

    if cfg.backend not in BACKENDS:
        raise InputError(f"--backend must be one of {BACKENDS}, got {cfg.backend!r}")
    if cfg.precision not in PRECISIONS:
        raise InputError(f"--precision must be one of {PRECISIONS}, got {cfg.precision!r}")
    if not (cfg.device == "cpu" or cfg.device.startswith("cuda")):
        raise InputError(f"--device must be cpu or cuda[:N], got {cfg.device!r}")
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        raise InputError("--device cuda: torch sees no CUDA device here (CPU-only torch build or no GPU)")
    previous_threads = torch.get_num_threads()
    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    try:
        return _run_bench(cfg, progress)
    finally:
        torch.set_num_threads(previous_threads)  # a process-wide setting: leave it as found


@dataclass
class _Timed:
    """What one bench run times (a runner of ``omnibench.deploy.runners``) and the facts of its row.

    network: the runner is a network (model-only forward timed with CUDA events where possible), not
    a whole ``Method.predict``. mem: the peak-memory probe, restarted when an export freed the model.
    """

    runner: object
    variant: str
    preset: str
    weights: str
    backend: str
    precision: str
    network: bool
    mem: PeakMemory
    group: object = None  # the synthetic GroupInput end-to-end runs use
    artifact: str | None = None
    tmpdir: object = None  # a TemporaryDirectory holding the export, removed after timing


def _check_backend(cfg: BenchConfig, entry) -> None:
    """Refuse backend / end-to-end combinations the method's entry cannot time, before building it."""
    if entry.timing_model is None:
        if cfg.backend != "torch":
            raise InputError(f"{cfg.method} runs natively; --backend {cfg.backend} applies to FastViDAR only")
        return
    if entry.exportable:
        if cfg.backend == "onnxruntime" and cfg.precision == "bf16":
            raise InputError("--backend onnxruntime runs fp32 or fp16 graphs; bf16 is not supported")
        return
    if cfg.backend != "torch":
        raise InputError(f"{cfg.method} is timed with --backend torch (no export path for it here)")
    if cfg.end_to_end:
        raise InputError(f"--end-to-end is measured for FastViDAR and registry methods; {cfg.method} is timed "
                         "model-only (its architecture with random weights)")


def _whole_method(cfg: BenchConfig, group, mem: PeakMemory, say) -> _Timed:
    """A registered method without a separable network, timed as ``predict`` on the synthetic group."""
    from omnibench.deploy.runners import MethodRunner
    from omnibench.methods.registry import build_method

    say("building method")
    opts = dict(cfg.method_options or {})
    opts.setdefault("device", cfg.device)
    if cfg.checkpoint:
        opts.setdefault("checkpoint", cfg.checkpoint)
    method = build_method(cfg.method, **opts)
    desc = method.describe()
    weights = f"checkpoint:{desc['checkpoint_sha256'][:12]}" if desc.get("checkpoint_sha256") else "n/a"
    return _Timed(MethodRunner(method, group), str(desc.get("variant", "")), "", weights, "native", "native",
                  network=False, mem=mem, group=group)


def _exported_runner(cfg: BenchConfig, model, label: str, size: tuple[int, int, int], threads: int,
                     notes: dict, say):
    """Export ``model`` (FastViDAR contract) to ONNX and open it on onnxruntime or TensorRT.
    Returns (runner, artifact path, TemporaryDirectory or None)."""
    import tempfile

    from omnibench.deploy.onnx_export import export_onnx

    frames, height, width = size
    tmpdir = None
    workdir = cfg.workdir
    if workdir is None:
        tmpdir = tempfile.TemporaryDirectory(prefix="omnibench-bench-")
        workdir = tmpdir.name
    fp16 = cfg.precision == "fp16" and cfg.backend == "onnxruntime"
    onnx_path = Path(workdir) / f"{label}-{frames}x{height}x{width}{'-fp16' if fp16 else ''}.onnx"
    say("exporting ONNX")
    exp = export_onnx(model, onnx_path, frames=frames, height=height, width=width, fp16=fp16, check=True,
                      threads=threads)
    notes["onnx"] = {"opset": exp.opset, "parity_max_abs": exp.parity.max_abs if exp.parity else None,
                     "tensorrt_ops_ok": exp.trt.ok}
    if cfg.backend == "onnxruntime":
        from omnibench.deploy.runners import OnnxRuntimeRunner

        return OnnxRuntimeRunner(onnx_path, cfg.device, threads=threads), str(onnx_path), tmpdir
    from omnibench.deploy.tensorrt_backend import TensorRTRunner

    say("building TensorRT engine")
    runner = TensorRTRunner(onnx_path, precision=cfg.precision, device=cfg.device)
    return runner, str(runner.engine_path), tmpdir


def _network(cfg: BenchConfig, entry, size: tuple[int, int, int], threads: int, notes: dict,
             mem: PeakMemory, say) -> _Timed:
    """The method's network from its ``timing_model`` hook, on the chosen backend."""
    from omnibench.deploy.runners import CallableRunner, TorchRunner

    frames, height, width = size
    say("building model")
    options = {**(cfg.method_options or {}), "checkpoint": cfg.checkpoint, "preset": cfg.preset,
               "variant": cfg.variant}
    tm = entry.timing_model(options, frames=frames, height=height, width=width, seed=cfg.seed, device=cfg.device)
    if tm.call is not None:
        if entry.exportable:
            raise InputError(f"method {cfg.method!r}: its registry entry says exportable, but its timing_model "
                             "returns its own call instead of the network contract")
        runner = CallableRunner(tm.module, tm.call, cfg.device, cfg.precision, notes=tm.notes)
        return _Timed(runner, tm.variant, "", tm.weights, cfg.backend, cfg.precision, network=True, mem=mem)
    notes.update(tm.notes)
    group = bench_group(frames, height, width, seed=cfg.seed)
    artifact = tmpdir = None
    if cfg.backend == "torch":
        runner = TorchRunner(tm.module, cfg.device, cfg.precision)
    else:
        label = f"{cfg.method}-{tm.preset}-{tm.variant}" if tm.preset or tm.variant else cfg.method
        runner, artifact, tmpdir = _exported_runner(cfg, tm.module, label, size, threads, notes, say)
        # the torch model was only needed for the export: free it and measure memory from here
        del tm.module
        import gc

        gc.collect()
        mem.stop()
        mem = PeakMemory(cfg.device).start()
    from omnibench.deploy.onnx_export import example_inputs

    images, fmask = example_inputs(frames, height, width, seed=cfg.seed)
    runner.prepare(images, fmask)
    return _Timed(runner, tm.variant, tm.preset, tm.weights, cfg.backend, cfg.precision, network=True, mem=mem,
                  group=group, artifact=artifact, tmpdir=tmpdir)


def _time_runner(cfg: BenchConfig, timed: _Timed, notes: dict, progress):
    """Model-only and (optionally) end-to-end measurements of ``timed``; closes its runner.
    Returns (model Measurement, end-to-end Measurement or None, peak memory MB)."""
    cuda = cfg.device.startswith("cuda")
    notes.update(getattr(timed.runner, "notes", {}) or {})
    # onnxruntime runs on its own CUDA stream and returns host arrays (synchronous): wall clock there
    events = cuda and timed.network and timed.backend != "onnxruntime"
    notes["timer_model"] = "cuda_events" if events else ("perf_counter + cuda synchronize" if cuda else "perf_counter")
    try:
        model_m = measure(timed.runner.run_model, cfg.protocol, cuda_events=events, sync=_sync(cfg.device),
                          progress=(lambda d, t: progress("model-only", d, t)) if progress else None)
        e2e_m = None
        if cfg.end_to_end:
            e2e_fn = _end_to_end_fn(timed.runner, timed.group, cfg, timed.network)
            e2e_m = measure(e2e_fn, cfg.protocol, cuda_events=False, sync=_sync(cfg.device),
                            progress=(lambda d, t: progress("end-to-end", d, t)) if progress else None)
            notes["e2e"] = ("host uint8 RGB -> float/device -> network -> fuse_views(" + cfg.fusion +
                            ") -> fused depth on host" if timed.network else
                            "Method.predict (+ fuse_views when it returns per-view depth only)")
            notes["timer_e2e"] = "perf_counter" + (" + cuda synchronize" if cuda else "")
        peak = timed.mem.stop()
    finally:
        timed.runner.close()
        if timed.tmpdir is not None:
            timed.tmpdir.cleanup()
            timed.artifact = None
    notes["peak_mem"] = timed.mem.method
    return model_m, e2e_m, peak


def _timing_row(cfg: BenchConfig, timed: _Timed, size: tuple[int, int, int], threads: int, model_m, e2e_m,
                peak, notes: dict):
    """The ``timings.csv`` row of one measured run."""
    import json

    from omnibench.bench.timings_table import TimingRow

    frames, height, width = size
    stats = model_m.stats
    e2e = e2e_m.stats if e2e_m else None
    facts = device_facts(cfg.device)
    versions = timing_versions()
    versions.update({"protocol": notes})
    return TimingRow(
        method=cfg.method, variant=timed.variant, preset=timed.preset, weights=timed.weights,
        backend=timed.backend, device=facts["device"], precision=timed.precision, frames=frames, height=height,
        width=width, warmup=model_m.warmup, iters=stats.n, median_ms=stats.median_ms, p90_ms=stats.p90_ms,
        mean_ms=stats.mean_ms, std_ms=stats.std_ms, fps=stats.fps,
        e2e_median_ms=e2e.median_ms if e2e else None, e2e_p90_ms=e2e.p90_ms if e2e else None,
        e2e_mean_ms=e2e.mean_ms if e2e else None, peak_mem_mb=peak, threads=threads,
        driver=facts["driver"], versions=json.dumps(versions, sort_keys=True, default=str), power_mode="",
        source="measured", date=utc_now(), git_commit=git_commit())


def _run_bench(cfg: BenchConfig, progress) -> BenchResult:
    import torch

    from omnibench.methods.registry import method_entry

    entry = method_entry(cfg.method)
    _check_backend(cfg, entry)
    threads = cpu_threads()
    size = protocol_size(cfg.method, cfg.frames, cfg.height, cfg.width)
    if cfg.device.startswith("cuda"):
        torch.backends.cudnn.benchmark = True
    notes: dict = {"fov_deg": BENCH_FOV_DEG, "input": "random uint8 ERP, FOV-masked; ring rig radius 20 mm"}
    if entry.input_norm is not None:
        notes["input_norm"] = entry.input_norm.name
    say = (lambda phase, done=0, total=None: progress(phase, done, total)) if progress else (lambda *a, **k: None)
    mem = PeakMemory(cfg.device).start()
    if entry.timing_model is None:
        timed = _whole_method(cfg, bench_group(*size, seed=cfg.seed), mem, say)
    else:
        timed = _network(cfg, entry, size, threads, notes, mem, say)
    model_m, e2e_m, peak = _time_runner(cfg, timed, notes, progress)
    row = _timing_row(cfg, timed, size, threads, model_m, e2e_m, peak, notes)
    return BenchResult(row=row, model=model_m.stats, e2e=e2e_m.stats if e2e_m else None, notes=notes,
                       artifact=timed.artifact)


def _end_to_end_fn(runner, group, cfg: BenchConfig, network: bool) -> Callable[[], object]:
    """One end-to-end call for ``runner`` on the host ``group`` (see :func:`run_bench`)."""
    import torch

    from omnibench.model.fusion import fuse_views

    if not network:
        def once_method():
            out = runner.method.predict(group)
            if out.fused_depth is None and out.depth is not None:
                return fuse_views(out.depth, group.T_ref_cam, group.fov_mask, confidence=out.confidence,
                                  strategy=cfg.fusion).depth
            return out.fused_depth

        return once_method
    dev = runner.device if str(runner.device).startswith("cuda") else "cpu"
    # rig poses and FOV masks are fixed per rig: resident on the fusion device, not re-sent per frame
    T = torch.as_tensor(group.T_ref_cam, dtype=torch.float32, device=dev)
    M = torch.as_tensor(group.fov_mask, device=dev)

    def once():
        depth, conf = runner.infer(group.rgb, group.fov_mask)
        fused = fuse_views(depth, T, M, confidence=conf, strategy=cfg.fusion)
        return fused.depth.cpu().numpy()

    return once
