"""Timing harness (docs/design.md §7 "Timing"): batch 1, warm-up, synchronised timers, robust statistics.

Protocol, in one place:

* **Batch 1**, one group of S views per call, inputs already at the method's protocol size.
* **Warm-up**: ``warmup`` untimed calls; by default 10 calls or 2 s, whichever ends first (at least
  one), so that lazy initialisation, autotuning and allocator growth are not timed.
* **Timed runs**: an explicit ``iters`` is run exactly. Otherwise timing stops as soon as
  ``min_runs`` (default 100) calls were timed **or** ``min_seconds`` (default 10 s) have passed —
  whichever comes first, with at least :data:`MIN_TIMED_RUNS` calls. The count actually timed is
  recorded (``iters`` column).
* **Clocks**: on CUDA each model-only call is bracketed by CUDA events and synchronised on the end
  event; end-to-end calls are timed with ``time.perf_counter`` after ``torch.cuda.synchronize()``
  (they end with a device-to-host copy, which synchronises). On CPU, ``time.perf_counter``.
* **Statistics** (:func:`summarize_ms`): median, p90, mean, population std, min, max, FPS = 1000 /
  median. Percentiles use trtexec's definition (sorted sample at index n - 1 - floor((1 - p) n)) so
  rows measured here and rows imported from trtexec mean the same thing.
* **Peak memory**: CUDA: ``torch.cuda.max_memory_allocated`` over model construction + timing
  (weights + activations). CPU: growth of the process's peak resident set (Linux ``VmHWM``, reset
  through ``/proc/self/clear_refs`` before the run) over the RSS before the model was built; where
  the reset is not allowed, ``ru_maxrss`` growth (a lower bound when the process peaked earlier).
  The method used is recorded in the row's ``versions`` JSON (``peak_mem``).

Speed needs no trained weights: architectures are timed with random weights and labelled so.
Heavy libraries (torch, onnxruntime) are imported inside functions.
"""

from __future__ import annotations

import math
import os
import resource
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from omnibench.errors import InputError

#: The fewest timed calls a default (not ``iters``-fixed) measurement makes, even past ``min_seconds``.
MIN_TIMED_RUNS = 5
DEFAULT_WARMUP_RUNS = 10
DEFAULT_WARMUP_SECONDS = 2.0
DEFAULT_MIN_RUNS = 100
DEFAULT_MIN_SECONDS = 10.0


# --------------------------------------------------------------------------------------------------
# statistics
# --------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class TimingStats:
    """Statistics of ``n`` timed calls, all in milliseconds."""

    n: int
    median_ms: float
    p90_ms: float
    mean_ms: float
    std_ms: float | None
    min_ms: float
    max_ms: float

    @property
    def fps(self) -> float:
        """Calls (groups) per second at the median time."""
        return 1000.0 / self.median_ms if self.median_ms > 0 else math.inf


def percentile_trtexec(sorted_ms: Sequence[float], p: float) -> float:
    """The ``p``-th percentile (0..100) as trtexec computes it (samples/common/sampleReporting.cpp,
    ``findPercentile``): the sorted sample at index ``max(n - 1 - floor((1 - p/100) n), 0)``, the
    product evaluated in float32 as there."""
    n = len(sorted_ms)
    if n == 0:
        raise InputError("percentile of an empty sample")
    if not 0.0 <= p <= 100.0:
        raise InputError(f"percentile must be in [0, 100], got {p}")
    # in float32 like trtexec's C++ (0.1 * 10 is 1 there; in float64 it would floor to 0)
    f32 = np.float32
    exclude = int((f32(1.0) - f32(p) / f32(100.0)) * f32(n))
    return float(sorted_ms[max(n - 1 - exclude, 0)])


def summarize_ms(samples_ms: Sequence[float]) -> TimingStats:
    """Median (mean of the two middle values for even n), p90 (trtexec definition), mean,
    population std, min and max of per-call times in milliseconds."""
    a = np.sort(np.asarray(samples_ms, dtype=np.float64).ravel())
    if a.size == 0:
        raise InputError("no timing samples to summarise")
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise InputError("timing samples must be finite, non-negative milliseconds")
    n = int(a.size)
    median = float(a[n // 2]) if n % 2 else float((a[n // 2 - 1] + a[n // 2]) / 2)
    return TimingStats(n=n, median_ms=median, p90_ms=percentile_trtexec(a, 90.0), mean_ms=float(a.mean()),
                       std_ms=float(a.std()), min_ms=float(a[0]), max_ms=float(a[-1]))


# --------------------------------------------------------------------------------------------------
# the timing loop
# --------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class TimingProtocol:
    """How many calls are warm-up and how many are timed (see the module docstring).

    warmup: exact number of warm-up calls, or None for the default (10 calls or 2 s, first of).
    iters: exact number of timed calls (wins over min_runs/min_seconds), or None.
    min_runs, min_seconds: the default stopping rule (first of the two, at least MIN_TIMED_RUNS).
    """

    warmup: int | None = None
    iters: int | None = None
    min_runs: int = DEFAULT_MIN_RUNS
    min_seconds: float = DEFAULT_MIN_SECONDS

    def __post_init__(self):
        if self.warmup is not None and self.warmup < 0:
            raise InputError(f"--warmup must be >= 0, got {self.warmup}")
        if self.iters is not None and self.iters <= 0:
            raise InputError(f"--iters must be positive, got {self.iters}")
        if self.min_runs <= 0:
            raise InputError(f"--min-runs must be positive, got {self.min_runs}")
        if not self.min_seconds > 0:
            raise InputError(f"--min-seconds must be positive, got {self.min_seconds}")


@dataclass(frozen=True)
class Measurement:
    """Per-call times of one measured function plus the warm-up count actually run."""

    samples_ms: tuple[float, ...]
    warmup: int
    timer: str

    @property
    def stats(self) -> TimingStats:
        return summarize_ms(self.samples_ms)


def _cuda_event_timer(fn: Callable[[], object]) -> Callable[[], float]:
    import torch

    start = torch.cuda.Event(enable_timing=True)
    end = torch.cuda.Event(enable_timing=True)

    def once() -> float:
        start.record()
        fn()
        end.record()
        end.synchronize()
        return float(start.elapsed_time(end))

    return once


def _wall_timer(fn: Callable[[], object], sync: Callable[[], None] | None) -> Callable[[], float]:
    def once() -> float:
        if sync is not None:
            sync()
        t0 = time.perf_counter()
        fn()
        if sync is not None:
            sync()
        return (time.perf_counter() - t0) * 1000.0

    return once


def measure(fn: Callable[[], object], protocol: TimingProtocol, *, cuda_events: bool = False,
            sync: Callable[[], None] | None = None,
            progress: Callable[[int, int | None], None] | None = None) -> Measurement:
    """Warm up and time ``fn()`` (batch-1 call) under ``protocol``.

    ``cuda_events``: time each call with CUDA events on the current stream (GPU work only);
    otherwise wall-clock ``perf_counter`` around the call with ``sync()`` (e.g.
    ``torch.cuda.synchronize``) before and after. ``progress(done, total_or_None)`` is called after
    each timed call (total is None under the default stopping rule).
    """
    once = _cuda_event_timer(fn) if cuda_events else _wall_timer(fn, sync)
    # warm-up
    n_warm = 0
    if protocol.warmup is not None:
        for _ in range(protocol.warmup):
            once()
            n_warm += 1
    else:
        t0 = time.perf_counter()
        while True:
            once()
            n_warm += 1
            if n_warm >= DEFAULT_WARMUP_RUNS or time.perf_counter() - t0 >= DEFAULT_WARMUP_SECONDS:
                break
    # timed runs
    samples: list[float] = []
    if protocol.iters is not None:
        for i in range(protocol.iters):
            samples.append(once())
            if progress:
                progress(i + 1, protocol.iters)
    else:
        t0 = time.perf_counter()
        while True:
            samples.append(once())
            if progress:
                progress(len(samples), None)
            elapsed = time.perf_counter() - t0
            if len(samples) >= protocol.min_runs:
                break
            if elapsed >= protocol.min_seconds and len(samples) >= MIN_TIMED_RUNS:
                break
    return Measurement(samples_ms=tuple(samples), warmup=n_warm,
                       timer="cuda_events" if cuda_events else "perf_counter")


# --------------------------------------------------------------------------------------------------
# peak memory
# --------------------------------------------------------------------------------------------------

def _proc_status_kb(key: str) -> int | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


class PeakMemory:
    """Peak memory of the code run between :meth:`start` and :meth:`stop`, in MiB (see module doc).

    ``method`` says what was measured: ``cuda_max_allocated``, ``cpu_vmhwm_delta`` or
    ``cpu_maxrss_delta``.
    """

    def __init__(self, device: str):
        self.device = device
        self.method = ""
        self._base_kb = 0
        self._base_maxrss_kb = 0

    def start(self) -> "PeakMemory":
        if self.device.startswith("cuda"):
            import torch

            torch.cuda.synchronize()
            torch.cuda.reset_peak_memory_stats()
            self.method = "cuda_max_allocated"
            return self
        self._base_kb = _proc_status_kb("VmRSS") or 0
        reset = False
        try:
            # "5" resets the peak RSS (VmHWM) to the current RSS (Linux >= 4.0, proc(5) clear_refs)
            with open("/proc/self/clear_refs", "w") as f:
                f.write("5")
            reset = _proc_status_kb("VmHWM") is not None
        except OSError:
            reset = False
        self.method = "cpu_vmhwm_delta" if reset else "cpu_maxrss_delta"
        self._base_maxrss_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return self

    def stop(self) -> float | None:
        """Peak MiB since :meth:`start` (None when nothing could be measured)."""
        if self.method == "cuda_max_allocated":
            import torch

            torch.cuda.synchronize()
            return torch.cuda.max_memory_allocated() / 2**20
        if self.method == "cpu_vmhwm_delta":
            peak = _proc_status_kb("VmHWM")
            if peak is None:
                return None
            return max(peak - self._base_kb, 0) / 1024.0
        if self.method == "cpu_maxrss_delta":
            # ru_maxrss is in KiB on Linux
            return max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - self._base_maxrss_kb, 0) / 1024.0
        return None


# --------------------------------------------------------------------------------------------------
# facts about the machine and the libraries
# --------------------------------------------------------------------------------------------------

def device_facts(device: str) -> dict[str, str]:
    """``{"device": name, "driver": version}`` of the device used (``cpu`` or ``cuda[:i]``).

    CPU: the CPU model and core count, driver empty. CUDA: the GPU name and the NVIDIA driver
    version (from ``nvidia-smi``; falling back to the CUDA driver API version torch reports).
    """
    from omnibench.provenance import machine_info

    if not device.startswith("cuda"):
        info = machine_info()
        return {"device": f"cpu: {info['cpu']} ({info['cores']} cores)", "driver": ""}
    import subprocess

    import torch

    index = torch.device(device).index or 0
    name = torch.cuda.get_device_name(index)
    driver = ""
    try:
        out = subprocess.run(["nvidia-smi", "--query-gpu=driver_version", "--format=csv,noheader", f"-i={index}"],
                             capture_output=True, text=True, timeout=10)
        driver = out.stdout.strip().splitlines()[0] if out.returncode == 0 and out.stdout.strip() else ""
    except (OSError, subprocess.SubprocessError, IndexError):
        driver = ""
    if not driver:
        try:
            v = int(torch._C._cuda_getDriverVersion())  # e.g. 12040 -> CUDA driver API 12.4
            driver = f"cuda-driver-api {v // 1000}.{(v % 1000) // 10}"
        except Exception:  # noqa: BLE001 - a private API; absence only loses a label
            driver = ""
    return {"device": name, "driver": driver}


def library_versions(extra: Sequence[str] = ()) -> dict[str, str]:
    """Versions that change timings: omnibench, python, numpy, torch (+CUDA/cuDNN), onnx,
    onnxruntime, tensorrt where installed, plus ``extra`` distributions."""
    from omnibench.provenance import dependency_versions, package_version

    names = ("numpy", "torch", "onnx", "onnxruntime", "onnxruntime-gpu", "opencv-python-headless") + tuple(extra)
    out = dependency_versions(names)
    for trt_dist in ("tensorrt", "tensorrt-cu12", "tensorrt_cu12"):
        v = package_version(trt_dist)
        if v:
            out["tensorrt"] = v
            break
    try:
        import torch

        if torch.version.cuda:
            out["cuda"] = str(torch.version.cuda)
            if torch.backends.cudnn.is_available():
                out["cudnn"] = str(torch.backends.cudnn.version())
    except ImportError:
        pass
    return out


def cpu_threads() -> int:
    """Intra-op threads torch uses on this process (the count recorded with CPU timings)."""
    try:
        import torch

        return int(torch.get_num_threads())
    except ImportError:
        return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


# --------------------------------------------------------------------------------------------------
# omnibench bench: one method, one backend, one size -> one timings row
# --------------------------------------------------------------------------------------------------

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
    from omnibench.provenance import git_commit, utc_now

    frames, height, width = size
    stats = model_m.stats
    e2e = e2e_m.stats if e2e_m else None
    facts = device_facts(cfg.device)
    versions = library_versions()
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
