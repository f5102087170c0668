"""The timing protocol (docs/design.md §7 "Timing"): batch 1, warm-up, synchronised timers, robust
statistics, peak memory.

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

What is timed for ``omnibench bench`` (methods, backends, synthetic inputs) is :mod:`omnibench.bench.runner`.
torch is imported inside functions.
"""

from __future__ import annotations

import math
import resource
import time
from dataclasses import dataclass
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
