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

#: Each method's protocol size (frames, height, width), docs/design.md §7 / the paper's timing setup:
#: VGGT and LightStereo at 4 x 512 x 512 (VGGT needs multiples of its 14-pixel patch: 518),
#: OmniStereo, FastViDAR (and the classical SGBM on the same ERP views) at 4 x 640 x 320.
PROTOCOL_SIZES: dict[str, tuple[int, int, int]] = {
    "fastvidar": (4, 320, 640),
    "omnistereo": (4, 320, 640),
    "sgbm": (4, 320, 640),
    "vggt": (4, 518, 518),
    "lightstereo": (4, 512, 512),
}
#: FOV of the synthetic bench views (the 2D-3D-S rig: 4 x 220 deg) and the ring radius (m).
BENCH_FOV_DEG = 220.0
BENCH_RING_RADIUS_M = 0.02


@dataclass
class BenchConfig:
    """One ``omnibench bench`` run. ``frames/height/width`` None = the method's protocol size
    (:data:`PROTOCOL_SIZES`; ERP methods W = 2H). ``checkpoint`` None = random weights.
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
    """(frames, height, width) for ``method``: given values win, else its protocol size; a given
    height without width keeps the method's aspect (W = 2H for ERP methods, square otherwise)."""
    f0, h0, w0 = PROTOCOL_SIZES.get(method, (4, 320, 640))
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


def _fastvidar_model(cfg: BenchConfig):
    """(model, weights label, preset, variant) for FastViDAR: a checkpoint or random weights."""
    import torch

    if cfg.checkpoint:
        from omnibench.provenance import sha256_file
        from omnibench.model.checkpoint import load_model, resolve_checkpoint

        path = resolve_checkpoint(cfg.checkpoint)
        model, conf = load_model(path, device="cpu")
        return model, f"checkpoint:{sha256_file(path)[:12]}", str(conf.get("preset", "")), str(conf.get("variant", ""))
    from omnibench.model import build_model

    torch.manual_seed(cfg.seed)
    return build_model(cfg.preset, cfg.variant), "random", cfg.preset, cfg.variant


def _baseline_runner(cfg: BenchConfig, frames: int, height: int, width: int):
    """Random-weight runner for VGGT / LightStereo architectures through their adapters' hooks."""
    import torch

    from omnibench.deploy.runners import CallableRunner

    opts = cfg.method_options or {}
    g = torch.Generator().manual_seed(cfg.seed)
    if cfg.method == "vggt":
        from omnibench.methods.vggt import import_vggt

        VGGT = import_vggt(opts.get("repo"))
        if height % 14 or width % 14:
            raise InputError(f"vggt needs image sides that are multiples of 14 (its patch), got {height}x{width}")
        torch.manual_seed(cfg.seed)
        model = VGGT()
        images = torch.rand(1, frames, 3, height, width, generator=g).to(cfg.device)
        return CallableRunner(model, lambda m: m(images), cfg.device, cfg.precision,
                              notes={"model_only": f"VGGT forward on [1, {frames}, 3, {height}, {width}]",
                                     "variant": "VGGT-1B"}), "VGGT-1B"
    if cfg.method == "lightstereo":
        from omnibench.methods import lightstereo as ls
        from omnibench.methods.stereo_common import checkout_path, ring_pairs

        repo = checkout_path(opts.get("repo"), "lightstereo", "OMNIBENCH_OPENSTEREO_REPO", ls.LIGHTSTEREO_FILE,
                             ls.OPENSTEREO_URL)
        torch.manual_seed(cfg.seed)
        model, lcfg = ls.build_lightstereo_model(repo, None, opts.get("lightstereo_config"), "cpu")
        pairs = len(ring_pairs(frames))
        left = torch.rand(1, 3, height, width, generator=g).to(cfg.device)
        right = torch.rand(1, 3, height, width, generator=g).to(cfg.device)

        def call(m):
            return [m({"left": left, "right": right}) for _ in range(pairs)]

        return CallableRunner(model, call, cfg.device, cfg.precision,
                              notes={"model_only": f"{pairs} LightStereo pair forwards on [1, 3, {height}, {width}] "
                                                   f"(the ring's adjacent pairs of {frames} views)"}), \
            f"LightStereo ({lcfg.get('BACKBONE', 'MobileNetv2')})"
    raise InputError(f"no architecture hook to time {cfg.method!r} with random weights")


def run_bench(cfg: BenchConfig, progress: Callable[[str, int, int | None], None] | None = None) -> BenchResult:
    """Time ``cfg.method`` under ``cfg.protocol`` and return the timings row (not yet written).

    FastViDAR runs on the chosen backend (torch, onnxruntime via a fresh ONNX export, TensorRT via
    an engine built from that export); VGGT and LightStereo are timed model-only with random
    weights through their adapters' construction hooks; any other registered method (e.g. SGBM)
    is timed as a whole through ``build_method`` (backend ``native``). End-to-end (``end_to_end``)
    times host uint8 images -> preprocessing -> network -> ``fuse_views`` -> fused depth on the host.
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


def _run_bench(cfg: BenchConfig, progress) -> BenchResult:
    import tempfile

    import torch

    from omnibench.bench.timings_table import TimingRow
    from omnibench.provenance import git_commit, utc_now

    threads = cpu_threads()
    frames, height, width = protocol_size(cfg.method, cfg.frames, cfg.height, cfg.width)
    cuda = cfg.device.startswith("cuda")
    if cuda:
        torch.backends.cudnn.benchmark = True
    notes: dict = {"fov_deg": BENCH_FOV_DEG,
                   "input": "random uint8 ERP, FOV-masked; ring rig radius 20 mm"}
    say = (lambda phase, done=0, total=None: progress(phase, done, total)) if progress else (lambda *a, **k: None)
    mem = PeakMemory(cfg.device).start()
    # ERP methods get a synthetic group; VGGT/LightStereo architectures take their own square inputs
    group = bench_group(frames, height, width, seed=cfg.seed) if cfg.method not in ("vggt", "lightstereo") else None
    artifact = None
    variant, preset, weights, backend, precision = cfg.variant, cfg.preset, "random", cfg.backend, cfg.precision
    tmpdir = None
    network = True
    if cfg.method == "fastvidar":
        say("building model")
        model, weights, preset, variant = _fastvidar_model(cfg)
        if cfg.backend == "torch":
            from omnibench.deploy.runners import TorchRunner

            runner = TorchRunner(model, cfg.device, cfg.precision)
        else:
            from omnibench.deploy.onnx_export import export_onnx

            if cfg.backend == "onnxruntime" and cfg.precision == "bf16":
                raise InputError("--backend onnxruntime runs fp32 or fp16 graphs; bf16 is not supported")
            workdir = cfg.workdir
            if workdir is None:
                tmpdir = tempfile.TemporaryDirectory(prefix="omnibench-bench-")
                workdir = tmpdir.name
            onnx_path = Path(workdir) / f"fastvidar-{preset}-{variant}-{frames}x{height}x{width}" \
                f"{'-fp16' if cfg.precision == 'fp16' and cfg.backend == 'onnxruntime' else ''}.onnx"
            say("exporting ONNX")
            exp = export_onnx(model, onnx_path, frames=frames, height=height, width=width,
                              fp16=cfg.precision == "fp16" and cfg.backend == "onnxruntime", check=True,
                              threads=threads)
            notes["onnx"] = {"opset": exp.opset, "parity_max_abs": exp.parity.max_abs if exp.parity else None,
                             "tensorrt_ops_ok": exp.trt.ok}
            artifact = str(onnx_path)
            # the torch model was only needed for the export: free it and measure memory from here
            del model, exp
            import gc

            gc.collect()
            mem.stop()
            mem = PeakMemory(cfg.device).start()
            if cfg.backend == "onnxruntime":
                from omnibench.deploy.runners import OnnxRuntimeRunner

                runner = OnnxRuntimeRunner(onnx_path, cfg.device, threads=threads)
            else:
                from omnibench.deploy.tensorrt_backend import TensorRTRunner

                say("building TensorRT engine")
                runner = TensorRTRunner(onnx_path, precision=cfg.precision, device=cfg.device)
                artifact = str(runner.engine_path)
        from omnibench.deploy.onnx_export import example_inputs

        images, fmask = example_inputs(frames, height, width, seed=cfg.seed)
        runner.prepare(images, fmask)
    elif cfg.method in ("vggt", "lightstereo"):
        if cfg.backend != "torch":
            raise InputError(f"{cfg.method} is timed with --backend torch (no export path for it here)")
        if cfg.end_to_end:
            raise InputError(f"--end-to-end is measured for FastViDAR and registry methods; {cfg.method} is timed "
                             "model-only (its architecture with random weights)")
        say("building model")
        runner, variant = _baseline_runner(cfg, frames, height, width)
        preset = ""
    else:
        from omnibench.deploy.runners import MethodRunner
        from omnibench.methods.registry import build_method

        if cfg.backend != "torch":
            raise InputError(f"{cfg.method} runs natively; --backend {cfg.backend} applies to FastViDAR only")
        say("building method")
        opts = dict(cfg.method_options or {})
        opts.setdefault("device", cfg.device)
        if cfg.checkpoint:
            opts.setdefault("checkpoint", cfg.checkpoint)
        method = build_method(cfg.method, **opts)
        runner = MethodRunner(method, group)
        network = False
        desc = method.describe()
        variant, preset = str(desc.get("variant", "")), ""
        weights = f"checkpoint:{desc['checkpoint_sha256'][:12]}" if desc.get("checkpoint_sha256") else "n/a"
        backend, precision = "native", "native"
    notes.update(getattr(runner, "notes", {}) or {})
    # onnxruntime runs on its own CUDA stream and returns host arrays (synchronous): wall clock there
    events = cuda and network and backend != "onnxruntime"
    notes["timer_model"] = "cuda_events" if events else ("perf_counter + cuda synchronize" if cuda else "perf_counter")
    try:
        model_m = measure(runner.run_model, cfg.protocol, cuda_events=events,
                          sync=_sync(cfg.device),
                          progress=(lambda d, t: say("model-only", d, t)) if progress else None)
        e2e_m = None
        if cfg.end_to_end:
            e2e_fn = _end_to_end_fn(runner, group, cfg, network)
            e2e_m = measure(e2e_fn, cfg.protocol, cuda_events=False, sync=_sync(cfg.device),
                            progress=(lambda d, t: say("end-to-end", d, t)) if progress else None)
            notes["e2e"] = ("host uint8 RGB -> float/device -> network -> fuse_views(" + cfg.fusion +
                            ") -> fused depth on host" if network else
                            "Method.predict (+ fuse_views when it returns per-view depth only)")
            notes["timer_e2e"] = "perf_counter" + (" + cuda synchronize" if cuda else "")
        peak = mem.stop()
    finally:
        runner.close()
        if tmpdir is not None:
            tmpdir.cleanup()
            artifact = None
    notes["peak_mem"] = mem.method
    stats = model_m.stats
    e2e = e2e_m.stats if e2e_m else None
    facts = device_facts(cfg.device)
    versions = library_versions()
    versions.update({"protocol": notes})
    import json

    row = TimingRow(
        method=cfg.method, variant=variant, preset=preset, weights=weights, backend=backend,
        device=facts["device"], precision=precision, frames=frames, height=height, width=width,
        warmup=model_m.warmup, iters=stats.n, median_ms=stats.median_ms, p90_ms=stats.p90_ms,
        mean_ms=stats.mean_ms, std_ms=stats.std_ms, fps=stats.fps,
        e2e_median_ms=e2e.median_ms if e2e else None, e2e_p90_ms=e2e.p90_ms if e2e else None,
        e2e_mean_ms=e2e.mean_ms if e2e else None, peak_mem_mb=peak, threads=threads,
        driver=facts["driver"], versions=json.dumps(versions, sort_keys=True, default=str), power_mode="",
        source="measured", date=utc_now(), git_commit=git_commit())
    return BenchResult(row=row, model=stats, e2e=e2e, notes=notes, artifact=artifact)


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
