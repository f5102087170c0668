"""Parse TensorRT ``trtexec`` results (log summary, ``--exportTimes`` JSON, ``--exportProfile`` JSON)
into timings-table rows.

Formats (NVIDIA/TensorRT ``samples/common/sampleReporting.cpp``; docs/deploy.md):

* **Summary lines** after ``=== Performance summary ===``, each optionally prefixed by a timestamp
  ``[MM/DD/YYYY-HH:MM:SS]`` and a severity ``[I]``::

      Throughput: 27.6 qps
      Latency: min = 35.1 ms, max = 38.2 ms, mean = 36.0 ms, median = 35.9 ms, percentile(90%) = 36.8 ms, percentile(95%) = 37.0 ms, percentile(99%) = 37.9 ms
      Enqueue Time: ...   H2D Latency: ...   GPU Compute Time: ...   D2H Latency: ...
      Total Host Walltime: 3.01 s
      Total GPU Compute Time: 2.95 s

  Newer trtexec prints every ``--percentile`` (default 90, 95, 99); the older generation prints a
  single ``percentile(99%)`` and adds ``End-to-End Host Latency: ...``. TensorRT 7 printed
  ``Host Latency`` and ``GPU Compute`` for the same two statistics; both spellings are accepted.
  The prolog ``Warmup completed N queries over X ms`` / ``Timing trace has N queries over S s``
  gives the warm-up and timed counts; ``GPU compute time is unstable, with coefficient of variance
  = C%`` (printed when C > 1) gives the std (C/100 · mean).
* **--exportTimes JSON**: an array, one object per timed query (older versions include the
  warm-ups), with ``startEnqMs, endEnqMs, startH2dMs, endH2dMs, startComputeMs, endComputeMs,
  startD2hMs, endD2hMs, h2dMs, computeMs, d2hMs, latencyMs`` (older: also ``endToEndMs``). Enqueue
  time is ``endEnqMs - startEnqMs`` (there is no ``enqueueMs``).
* **--exportProfile JSON** (optional): ``[{"count": N}, {"name", "timeMs", "averageMs",
  "medianMs"?, "percentage"}, ...]``; summarised as the layer count and the slowest layers.

Mapping into the table: **GPU Compute Time -> model-only columns** (``median_ms``, ``p90_ms``,
``mean_ms``, ``std_ms``), **Latency (H2D + compute + D2H) -> end-to-end columns**, both in ms as
trtexec prints them. A log that lacks p90 (the older generation prints only p99) leaves p90 to be
taken from the JSON when given; otherwise the import is refused with a clear error, since p90 is a
required column and p99 is not p90.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omnibench.errors import InputError
from omnibench.bench.protocol import TimingStats, summarize_ms


@dataclass(frozen=True)
class SummaryStats:
    """One summary line's statistics (ms). ``percentiles`` maps the percentile (e.g. 90.0) to ms."""

    min_ms: float
    max_ms: float
    mean_ms: float
    median_ms: float
    percentiles: dict[float, float] = field(default_factory=dict)

    def p(self, q: float) -> float | None:
        return self.percentiles.get(float(q))


@dataclass
class TrtexecRun:
    """What a trtexec run tells about timing. Times in ms; ``None`` where the input did not say.

    ``compute``/``latency``: statistics of GPU Compute Time / Latency; ``compute_std_ms`` from the
    instability warning or the JSON; ``iterations``/``warmup``: query counts; ``trt_version`` like
    ``10.3.0``; ``command``: the trtexec command line; ``precision`` inferred from its flags.
    """

    compute: SummaryStats | None = None
    latency: SummaryStats | None = None
    end_to_end: SummaryStats | None = None
    enqueue: SummaryStats | None = None
    h2d: SummaryStats | None = None
    d2h: SummaryStats | None = None
    compute_std_ms: float | None = None
    latency_std_ms: float | None = None
    throughput_qps: float | None = None
    iterations: int | None = None
    warmup: int | None = None
    trt_version: str = ""
    command: str = ""
    device_name: str = ""
    precision: str = ""
    input_shapes: str = ""
    formats: list[str] = field(default_factory=list)
    profile: dict[str, Any] | None = None


# --------------------------------------------------------------------------------------------------
# log summary
# --------------------------------------------------------------------------------------------------

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?inf|nan"
_PREFIX = r"^(?:\[[^\]]*\]\s*)*"   # "[05/18/2023-21:52:15] [I] " or "[I] " or nothing
_STAT_NAMES = {
    "latency": "latency", "host latency": "latency",
    "gpu compute time": "compute", "gpu compute": "compute",
    "end-to-end host latency": "end_to_end",
    "enqueue time": "enqueue",
    "h2d latency": "h2d",
    "d2h latency": "d2h",
}
_STAT_LINE = re.compile(_PREFIX + r"(?P<name>Latency|Host Latency|GPU Compute Time|GPU Compute|End-to-End Host Latency|"
                        r"Enqueue Time|H2D Latency|D2H Latency):\s*(?P<body>min\s*=.*)$", re.IGNORECASE)
_KV = re.compile(r"(?P<key>min|max|mean|median|percentile\(\s*(?P<p>" + _NUM + r")\s*%\s*\))\s*=\s*(?P<v>" + _NUM + r")\s*ms",
                 re.IGNORECASE)
_THROUGHPUT = re.compile(_PREFIX + r"Throughput:\s*(?P<v>" + _NUM + r")\s*qps", re.IGNORECASE)
_WARMUP = re.compile(r"Warmup completed\s+(?P<n>\d+)\s+queries", re.IGNORECASE)
_TRACE = re.compile(r"Timing trace has\s+(?P<n>\d+)\s+queries", re.IGNORECASE)
_UNSTABLE = re.compile(r"GPU compute time is unstable, with coefficient of variance\s*=\s*(?P<v>" + _NUM + r")\s*%",
                       re.IGNORECASE)
_RUNNING = re.compile(r"&&&&\s+RUNNING\s+TensorRT\.trtexec\s*\[TensorRT v(?P<v>\d+)\]\s*#\s*(?P<cmd>.*)$")
_TRT_VERSION = re.compile(_PREFIX + r"TensorRT version:\s*(?P<v>[\d.]+)", re.IGNORECASE)
_DEVICE = re.compile(_PREFIX + r"(?:Selected Device|Device):\s*(?P<v>.+?)\s*$")
_SHAPES = re.compile(r"--shapes=(\S+)")


def _json_problem(e: Exception) -> str:
    # the JSON decoder recurses once per nesting level: a deeply nested file is refused, not a crash
    return "nested too deeply" if isinstance(e, RecursionError) else str(e)


def _parse_stat_body(body: str, where: str) -> SummaryStats:
    values: dict[str, float] = {}
    percentiles: dict[float, float] = {}
    for m in _KV.finditer(body):
        key = m.group("key").lower()
        v = float(m.group("v"))
        if key.startswith("percentile"):
            percentiles[float(m.group("p"))] = v
        else:
            values[key] = v
    missing = [k for k in ("min", "max", "mean", "median") if k not in values]
    if missing:
        raise InputError(f"{where}: summary line lacks {', '.join(missing)}: {body.strip()[:160]!r}")
    for k, v in list(values.items()) + [(f"percentile({p}%)", v) for p, v in percentiles.items()]:
        if not math.isfinite(v) or v < 0:
            raise InputError(f"{where}: {k} = {v} is not a finite non-negative time")
    return SummaryStats(min_ms=values["min"], max_ms=values["max"], mean_ms=values["mean"],
                        median_ms=values["median"], percentiles=percentiles)


def _version_from_code(code: str) -> str:
    # "100300" -> 10.3.0, "8601" -> 8.6.1, "8205" -> 8.2.5
    n = int(code)
    if n >= 100000:
        return f"{n // 10000}.{(n // 100) % 100}.{n % 100}"
    return f"{n // 1000}.{(n // 100) % 10}.{n % 100}"


def _precision_from_command(cmd: str) -> str:
    flags = set(re.findall(r"--(\w+)", cmd))
    for flag, name in (("best", "best"), ("int8", "int8"), ("fp8", "fp8"), ("fp16", "fp16"), ("bf16", "bf16")):
        if flag in flags:
            return name
    if not cmd or "--loadEngine" in cmd:
        return ""  # a prebuilt engine: its precision is not on this command line
    return "fp32"


def parse_trtexec_log(text: str, where: str = "trtexec log") -> TrtexecRun:
    """Parse a trtexec console log (either summary generation). Raises InputError when it holds
    no performance summary (e.g. a failed build) or a summary line is malformed."""
    if not isinstance(text, str) or not text.strip():
        raise InputError(f"{where}: empty input")
    run = TrtexecRun()
    seen_summary = False
    for raw in text.splitlines():
        line = raw.rstrip()
        m = _RUNNING.search(line)
        if m:
            run.trt_version = run.trt_version or _version_from_code(m.group("v"))
            run.command = m.group("cmd").strip()
            continue
        m = _TRT_VERSION.search(line)
        if m and not run.trt_version:
            run.trt_version = m.group("v")
            continue
        if "=== Performance summary ===" in line:
            seen_summary = True
            continue
        m = _STAT_LINE.search(line)
        if m:
            stats = _parse_stat_body(m.group("body"), where)
            setattr(run, _STAT_NAMES[m.group("name").lower()], stats)
            continue
        m = _THROUGHPUT.search(line)
        if m:
            run.throughput_qps = float(m.group("v"))
            continue
        m = _WARMUP.search(line)
        if m:
            run.warmup = int(m.group("n"))
            continue
        m = _TRACE.search(line)
        if m:
            run.iterations = int(m.group("n"))
            continue
        m = _UNSTABLE.search(line)
        if m:
            cv = float(m.group("v"))
            run.compute_std_ms = cv  # converted to ms below, once the mean is known
            continue
        m = _DEVICE.search(line)
        if m and not run.device_name and not m.group("v").isdigit():
            # "Selected Device: Orin" (newer) / "Device: Tesla T4" (older); "Device: 0" is the option
            run.device_name = m.group("v")
    if run.compute is None and run.latency is None:
        hint = " (no '=== Performance summary ===' block)" if not seen_summary else ""
        raise InputError(f"{where}: no 'GPU Compute Time' or 'Latency' summary line found{hint}; "
                         "pass the full console output of a trtexec run that ran inference")
    if run.compute_std_ms is not None:
        run.compute_std_ms = run.compute_std_ms / 100.0 * run.compute.mean_ms if run.compute else None
    run.precision = _precision_from_command(run.command)
    s = _SHAPES.search(run.command)
    run.input_shapes = s.group(1) if s else ""
    run.formats.append("log-old" if run.end_to_end is not None else "log-new")
    return run


# --------------------------------------------------------------------------------------------------
# --exportTimes JSON
# --------------------------------------------------------------------------------------------------

_TIMES_REQUIRED = ("computeMs", "latencyMs")


def _stats_to_summary(s: TimingStats) -> SummaryStats:
    return SummaryStats(min_ms=s.min_ms, max_ms=s.max_ms, mean_ms=s.mean_ms, median_ms=s.median_ms,
                        percentiles={90.0: s.p90_ms})


def parse_export_times(data: Any, where: str = "times JSON", warmup: int | None = None) -> TrtexecRun:
    """Statistics of a ``--exportTimes`` JSON (already loaded or as text).

    ``warmup``: drop this many leading entries (older trtexec wrote the warm-up queries too; pass
    the log's warm-up count then). Statistics follow :func:`omnibench.bench.protocol.summarize_ms`
    (trtexec's median and percentile definitions), so they equal the log's summary for the same run.
    """
    if isinstance(data, (str, bytes)):
        try:
            data = json.loads(data)
        except (json.JSONDecodeError, RecursionError) as e:
            raise InputError(f"{where}: not valid JSON ({_json_problem(e)})") from None
    if not isinstance(data, list) or not data:
        raise InputError(f"{where}: expected a non-empty JSON array of per-query objects (trtexec --exportTimes)")
    entries = data[warmup:] if warmup else data
    if not entries:
        raise InputError(f"{where}: no entries left after dropping {warmup} warm-up queries")
    compute, latency, e2e, enq = [], [], [], []
    for i, e in enumerate(entries):
        if not isinstance(e, dict):
            raise InputError(f"{where}: entry {i} is {type(e).__name__}, not an object")
        missing = [k for k in _TIMES_REQUIRED if k not in e]
        if missing:
            raise InputError(f"{where}: entry {i} lacks {', '.join(missing)} (keys: {', '.join(sorted(e))[:200]})")
        try:
            compute.append(float(e["computeMs"]))
            latency.append(float(e["latencyMs"]))
            if "endToEndMs" in e:
                e2e.append(float(e["endToEndMs"]))
            if "startEnqMs" in e and "endEnqMs" in e:
                enq.append(float(e["endEnqMs"]) - float(e["startEnqMs"]))
        except (TypeError, ValueError):
            raise InputError(f"{where}: entry {i} has a non-numeric time") from None
    try:
        cs, ls = summarize_ms(compute), summarize_ms(latency)
    except InputError as err:
        raise InputError(f"{where}: {err}") from None
    run = TrtexecRun(compute=_stats_to_summary(cs), latency=_stats_to_summary(ls),
                     compute_std_ms=cs.std_ms, latency_std_ms=ls.std_ms, iterations=len(entries))
    if e2e:
        run.end_to_end = _stats_to_summary(summarize_ms(e2e))
    if enq and all(v >= 0 for v in enq):
        run.enqueue = _stats_to_summary(summarize_ms(enq))
    run.formats.append("times-json-old" if e2e else "times-json")
    return run


# --------------------------------------------------------------------------------------------------
# --exportProfile JSON
# --------------------------------------------------------------------------------------------------

def parse_export_profile(data: Any, where: str = "profile JSON", top: int = 5) -> dict[str, Any]:
    """Summary of a ``--exportProfile`` JSON: iteration count, layer count, summed per-iteration
    average time (ms) and the ``top`` slowest layers as ``[name, averageMs, percentage]``."""
    if isinstance(data, (str, bytes)):
        try:
            data = json.loads(data)
        except (json.JSONDecodeError, RecursionError) as e:
            raise InputError(f"{where}: not valid JSON ({_json_problem(e)})") from None
    if not isinstance(data, list) or not data or not isinstance(data[0], dict) or "count" not in data[0]:
        raise InputError(f"{where}: expected an array starting with {{\"count\": N}} (trtexec --exportProfile)")
    layers = []
    for i, e in enumerate(data[1:], start=1):
        if not isinstance(e, dict) or "name" not in e or "averageMs" not in e:
            raise InputError(f"{where}: entry {i} lacks name/averageMs")
        try:
            layers.append((str(e["name"]), float(e["averageMs"]), float(e.get("percentage", float("nan")))))
        except (TypeError, ValueError):
            raise InputError(f"{where}: entry {i} has a non-numeric time") from None
    layers.sort(key=lambda t: -t[1])
    return {"count": int(data[0]["count"]), "layers": len(layers),
            "sum_average_ms": round(sum(t[1] for t in layers), 6),
            "top": [[n, round(a, 6), round(p, 3)] for n, a, p in layers[:top]]}


# --------------------------------------------------------------------------------------------------
# loading files and combining
# --------------------------------------------------------------------------------------------------

def _read(path: str | Path, what: str) -> str:
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{what} {p}: no such file")
    try:
        return p.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise InputError(f"{what} {p}: cannot read ({e})") from None


def load_trtexec(log: str | Path | None = None, times: str | Path | None = None,
                 profile: str | Path | None = None) -> TrtexecRun:
    """Read a trtexec log and/or ``--exportTimes`` JSON (at least one) and an optional profile.

    With both, the JSON's per-query samples give the statistics (exact p90 and std) and the log
    adds the version, command, precision, warm-up count and throughput. When the JSON holds more
    entries than the log's timed count, the leading extra entries (warm-ups of older versions)
    are dropped.
    """
    if log is None and times is None:
        raise InputError("give a trtexec log (--log) or an --exportTimes JSON (--times)")
    log_run = parse_trtexec_log(_read(log, "trtexec log"), where=str(log)) if log is not None else None
    if times is None:
        run = log_run
    else:
        text = _read(times, "trtexec times JSON")
        try:
            data = json.loads(text)
        except (json.JSONDecodeError, RecursionError) as e:
            raise InputError(f"{times}: not valid JSON ({_json_problem(e)})") from None
        drop = 0
        if log_run is not None and log_run.iterations and isinstance(data, list) and len(data) > log_run.iterations:
            drop = len(data) - log_run.iterations
        run = parse_export_times(data, where=str(times), warmup=drop)
        if log_run is not None:
            run.trt_version = log_run.trt_version
            run.command = log_run.command
            run.precision = log_run.precision
            run.device_name = log_run.device_name
            run.input_shapes = log_run.input_shapes
            run.throughput_qps = log_run.throughput_qps
            run.warmup = log_run.warmup
            run.h2d, run.d2h = log_run.h2d, log_run.d2h
            run.formats = log_run.formats + run.formats
    if profile is not None:
        run.profile = parse_export_profile(_read(profile, "trtexec profile JSON"), where=str(profile))
    return run


def trtexec_to_row(run: TrtexecRun, *, method: str, device: str, power_mode: str, variant: str = "",
                   preset: str = "", weights: str = "", frames: int = 4, height: int = 320,
                   width: int | None = None, precision: str | None = None, nvpmodel: str = "",
                   clocks: str = "", driver: str = "", iterations: int | None = None,
                   extra_versions: dict[str, Any] | None = None):
    """A :class:`omnibench.bench.timings_table.TimingRow` (source ``trtexec``) from a parsed run.

    GPU Compute Time statistics fill ``median_ms/p90_ms/mean_ms/std_ms`` (model-only) and
    ``fps = 1000 / median``; Latency fills ``e2e_*``. ``nvpmodel``/``clocks`` (``nvpmodel -q`` and
    ``jetson_clocks --show`` output) and trtexec facts go into the ``versions`` JSON. ``iterations``
    gives the timed query count when the input does not (a summary block pasted without its prolog).
    """
    from omnibench.bench.timings_table import TimingRow
    from omnibench.provenance import git_commit, utc_now

    if run.compute is None:
        raise InputError("trtexec input has no GPU Compute Time statistics (needed for the model-only columns)")
    p90 = run.compute.p(90.0)
    if p90 is None:
        have = ", ".join(f"{p:g}%" for p in sorted(run.compute.percentiles)) or "none"
        raise InputError(f"trtexec log gives no 90th percentile of GPU Compute Time (percentiles: {have}); "
                         "re-run trtexec with --percentile=90,95,99 or also pass its --exportTimes JSON (--times)")
    e2e_p90 = run.latency.p(90.0) if run.latency else None
    iters = run.iterations or iterations
    if not iters:
        raise InputError("trtexec input does not say how many queries were timed (no 'Timing trace has N queries' "
                         "line and no --exportTimes JSON); pass the full log, the JSON, or the count (--iters)")
    precision = precision or run.precision
    if not precision:
        raise InputError("the trtexec input does not say the engine's precision (no command line, or a prebuilt "
                         "engine run with --loadEngine); pass --precision fp16|fp32|...")
    if not device.strip():
        raise InputError("--device must name the machine, e.g. \"Jetson Orin NX 16GB\"")
    versions: dict[str, Any] = {"tensorrt": run.trt_version, "trtexec_command": run.command,
                                "formats": run.formats, "model_only": "trtexec GPU Compute Time",
                                "e2e": "trtexec Latency (H2D + GPU compute + D2H)"}
    if run.throughput_qps is not None:
        versions["throughput_qps"] = run.throughput_qps
    if run.device_name:
        versions["trtexec_device"] = run.device_name
    if run.input_shapes:
        versions["shapes"] = run.input_shapes
    if nvpmodel:
        versions["nvpmodel"] = nvpmodel.strip()
    if clocks:
        versions["jetson_clocks"] = clocks.strip()
    if run.profile is not None:
        versions["profile"] = run.profile
    versions.update(extra_versions or {})
    return TimingRow(
        method=method, variant=variant, preset=preset, weights=weights, backend="tensorrt", device=device.strip(),
        precision=precision, frames=int(frames), height=int(height),
        width=int(width if width is not None else 2 * height), warmup=int(run.warmup or 0),
        iters=int(iters),
        median_ms=run.compute.median_ms, p90_ms=p90, mean_ms=run.compute.mean_ms, std_ms=run.compute_std_ms,
        fps=1000.0 / run.compute.median_ms if run.compute.median_ms > 0 else float("nan"),
        e2e_median_ms=run.latency.median_ms if run.latency else None, e2e_p90_ms=e2e_p90,
        e2e_mean_ms=run.latency.mean_ms if run.latency else None, peak_mem_mb=None, threads=None,
        driver=driver, versions=json.dumps(versions, sort_keys=True), power_mode=power_mode.strip(),
        source="trtexec", date=utc_now(), git_commit=git_commit())
