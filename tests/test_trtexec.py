"""trtexec parsing: both summary generations, --exportTimes JSON (old/new), --exportProfile, errors.

The sample inputs are written here from the documented formats (NVIDIA/TensorRT
samples/common/sampleReporting.cpp: printProlog/printEpilog/exportJSONTrace/exportJSONProfile;
NVIDIA/TensorRT samples/common/sampleReporting.cpp), with numbers chosen so the expected values are known by hand.
"""

from __future__ import annotations

import json

import pytest

from omnibench.errors import InputError
from omnibench.bench.timings_table import COLUMNS, append_timing, read_timings
from omnibench.bench.trtexec import (load_trtexec, parse_export_profile, parse_export_times, parse_trtexec_log,
                                    trtexec_to_row)

# Newer trtexec (TensorRT 10.x): every --percentile, no End-to-End line, timestamps + severity.
NEW_LOG = """\
&&&& RUNNING TensorRT.trtexec [TensorRT v100300] # /usr/src/tensorrt/bin/trtexec --loadEngine=fastvidar.fp16.engine --fp16 --shapes=images:1x4x3x320x640 --exportTimes=times.json
[12/01/2026-10:00:00] [I] === Device Information ===
[12/01/2026-10:00:00] [I] Available Devices:
[12/01/2026-10:00:00] [I]   Device 0: "Orin" UUID: GPU-0123
[12/01/2026-10:00:00] [I] Selected Device: Orin
[12/01/2026-10:00:00] [I] Compute Capability: 8.7
[12/01/2026-10:00:00] [I] TensorRT version: 10.3.0
[12/01/2026-10:00:05] [I] Warmup completed 11 queries over 200 ms
[12/01/2026-10:00:05] [I] Timing trace has 212 queries over 10.0312 s
[12/01/2026-10:00:05] [I]
[12/01/2026-10:00:05] [I] === Trace details ===
[12/01/2026-10:00:05] [I] Trace averages of 10 runs:
[12/01/2026-10:00:05] [I] Average on 10 runs - GPU latency: 46.1 ms - Host latency: 47.3 ms (enqueue 2.1 ms)
[12/01/2026-10:00:05] [I]
[12/01/2026-10:00:05] [I] === Performance summary ===
[12/01/2026-10:00:05] [I] Throughput: 21.134 qps
[12/01/2026-10:00:05] [I] Latency: min = 46.5 ms, max = 52.25 ms, mean = 47.375 ms, median = 47.25 ms, percentile(90%) = 48.5 ms, percentile(95%) = 49.0 ms, percentile(99%) = 51.75 ms
[12/01/2026-10:00:05] [I] Enqueue Time: min = 1.5 ms, max = 3.0 ms, mean = 2.125 ms, median = 2.0 ms, percentile(90%) = 2.5 ms, percentile(95%) = 2.75 ms, percentile(99%) = 3.0 ms
[12/01/2026-10:00:05] [I] H2D Latency: min = 0.75 ms, max = 1.0 ms, mean = 0.8125 ms, median = 0.8 ms, percentile(90%) = 0.9 ms, percentile(95%) = 0.95 ms, percentile(99%) = 1.0 ms
[12/01/2026-10:00:05] [I] GPU Compute Time: min = 45.25 ms, max = 51.0 ms, mean = 46.125 ms, median = 46.0 ms, percentile(90%) = 47.25 ms, percentile(95%) = 47.75 ms, percentile(99%) = 50.5 ms
[12/01/2026-10:00:05] [I] D2H Latency: min = 0.375 ms, max = 0.5 ms, mean = 0.4375 ms, median = 0.4375 ms, percentile(90%) = 0.5 ms, percentile(95%) = 0.5 ms, percentile(99%) = 0.5 ms
[12/01/2026-10:00:05] [I] Total Host Walltime: 10.0312 s
[12/01/2026-10:00:05] [I] Total GPU Compute Time: 9.7785 s
[12/01/2026-10:00:05] [W] * GPU compute time is unstable, with coefficient of variance = 2.5%.
[12/01/2026-10:00:05] [W]   If not already in use, locking GPU clock frequency or adding --useSpinWait may improve the stability.
[12/01/2026-10:00:05] [I] Explanations of the performance metrics are printed in the verbose logs.
&&&& PASSED TensorRT.trtexec [TensorRT v100300] # /usr/src/tensorrt/bin/trtexec --loadEngine=fastvidar.fp16.engine
"""

# Older trtexec (TensorRT 8.x): a single percentile(99%), plus End-to-End Host Latency; no timestamps.
OLD_LOG = """\
&&&& RUNNING TensorRT.trtexec [TensorRT v8502] # trtexec --onnx=fastvidar.onnx --percentile=99
[I] === System Options ===
[I] Device: 0
[I] Warmup completed 5 queries over 200 ms
[I] Timing trace has 70 queries over 3.0123 s
[I] === Performance summary ===
[I] Throughput: 23.2 qps
[I] Latency: min = 42.5 ms, max = 44 ms, mean = 43 ms, median = 42.9 ms, percentile(99%) = 43.9 ms
[I] End-to-End Host Latency: min = 42.6 ms, max = 88.1 ms, mean = 60.2 ms, median = 45.0 ms, percentile(99%) = 88 ms
[I] Enqueue Time: min = 1.2 ms, max = 2.2 ms, mean = 1.5 ms, median = 1.4 ms, percentile(99%) = 2.1 ms
[I] H2D Latency: min = 0.8 ms, max = 0.9 ms, mean = 0.85 ms, median = 0.85 ms, percentile(99%) = 0.9 ms
[I] GPU Compute Time: min = 41.25 ms, max = 42.75 ms, mean = 41.75 ms, median = 41.5 ms, percentile(99%) = 42.5 ms
[I] D2H Latency: min = 0.3 ms, max = 0.4 ms, mean = 0.35 ms, median = 0.35 ms, percentile(99%) = 0.4 ms
[I] Total Host Walltime: 3.0123 s
[I] Total GPU Compute Time: 2.9225 s
"""


def _times_entries(compute, latency, end_to_end=None):
    """--exportTimes entries with consistent timestamps (10 ms apart), as exportJSONTrace writes them."""
    out = []
    for i, (c, l) in enumerate(zip(compute, latency)):
        t = 10.0 * i
        h2d = (l - c) / 2
        e = {"startEnqMs": t, "endEnqMs": t + 0.5, "startH2dMs": t, "endH2dMs": t + h2d,
             "startComputeMs": t + h2d, "endComputeMs": t + h2d + c, "startD2hMs": t + h2d + c,
             "endD2hMs": t + l, "h2dMs": h2d, "computeMs": c, "d2hMs": h2d, "latencyMs": l}
        if end_to_end is not None:
            e["endToEndMs"] = end_to_end[i]
        out.append(e)
    return out


def test_new_log_summary_numbers():
    run = parse_trtexec_log(NEW_LOG)
    assert run.compute.median_ms == 46.0 and run.compute.mean_ms == 46.125
    assert run.compute.min_ms == 45.25 and run.compute.max_ms == 51.0
    assert run.compute.percentiles == {90.0: 47.25, 95.0: 47.75, 99.0: 50.5}
    assert run.latency.median_ms == 47.25 and run.latency.p(90) == 48.5 and run.latency.mean_ms == 47.375
    assert run.enqueue.median_ms == 2.0 and run.h2d.mean_ms == 0.8125 and run.d2h.median_ms == 0.4375
    assert run.end_to_end is None
    assert run.throughput_qps == 21.134
    assert run.warmup == 11 and run.iterations == 212
    assert run.trt_version == "10.3.0"
    assert run.device_name == "Orin"
    assert run.precision == "fp16"
    assert run.input_shapes == "images:1x4x3x320x640"
    # coefficient of variance 2.5 % of the mean 46.125 ms
    assert run.compute_std_ms == pytest.approx(0.025 * 46.125)
    assert run.formats == ["log-new"]


def test_old_log_summary_numbers():
    run = parse_trtexec_log(OLD_LOG)
    assert run.compute.median_ms == 41.5 and run.compute.mean_ms == 41.75
    assert run.compute.percentiles == {99.0: 42.5}
    assert run.latency.median_ms == 42.9
    assert run.end_to_end.median_ms == 45.0 and run.end_to_end.max_ms == 88.1
    assert run.trt_version == "8.5.2"
    assert run.device_name == ""            # "Device: 0" is the option, not a device name
    assert run.precision == "fp32"
    assert run.iterations == 70 and run.warmup == 5
    assert run.compute_std_ms is None
    assert run.formats == ["log-old"]


def test_tensorrt7_spelling_and_bare_lines():
    text = ("=== Performance summary ===\n"
            "Host Latency: min = 2 ms, max = 4 ms, mean = 3 ms, median = 3 ms, percentile(90%) = 3.5 ms\n"
            "GPU Compute: min = 1e0 ms, max = 3.0E0 ms, mean = 2 ms, median = 2 ms, percentile(90%) = 2.5 ms\n"
            "Timing trace has 10 queries over 1 s\n")
    run = parse_trtexec_log(text)
    assert run.latency.median_ms == 3.0 and run.compute.min_ms == 1.0 and run.compute.max_ms == 3.0
    assert run.compute.p(90) == 2.5


def test_export_times_new_and_old():
    # compute 1..10 ms: median 5.5 (mean of the 5th and 6th), p90 = sorted[10-1-floor(0.1*10)] = sorted[8] = 9
    compute = [3, 1, 4, 10, 5, 9, 2, 6, 8, 7]
    latency = [c + 1.0 for c in compute]
    run = parse_export_times(json.dumps(_times_entries(compute, latency)))
    assert run.compute.median_ms == 5.5 and run.compute.p(90) == 9.0 and run.compute.mean_ms == 5.5
    assert run.compute.min_ms == 1 and run.compute.max_ms == 10
    assert run.compute_std_ms == pytest.approx((sum((c - 5.5) ** 2 for c in compute) / 10) ** 0.5)
    assert run.latency.median_ms == 6.5 and run.latency.p(90) == 10.0
    assert run.enqueue.median_ms == 0.5
    assert run.iterations == 10 and run.end_to_end is None
    assert run.formats == ["times-json"]
    # older generation: endToEndMs present and warm-ups written too (dropped by warmup=)
    old = _times_entries([50.0, 50.0] + compute, [60.0, 60.0] + latency, end_to_end=[70.0] * 12)
    run_old = parse_export_times(old, warmup=2)
    assert run_old.compute.median_ms == 5.5 and run_old.iterations == 10
    assert run_old.end_to_end.median_ms == 70.0
    assert run_old.formats == ["times-json-old"]


def test_log_plus_times_combines(tmp_path):
    compute = [40.0 + 0.5 * i for i in range(212)]
    latency = [c + 1.25 for c in compute]
    # an older-style JSON that also holds the 11 warm-up queries: the log's timed count trims them
    entries = _times_entries([99.0] * 11 + compute, [99.0] * 11 + latency)
    (tmp_path / "run.log").write_text(NEW_LOG)
    (tmp_path / "times.json").write_text(json.dumps(entries))
    run = load_trtexec(log=tmp_path / "run.log", times=tmp_path / "times.json")
    assert run.iterations == 212
    assert run.compute.median_ms == pytest.approx((compute[105] + compute[106]) / 2)
    assert run.compute.p(90) == compute[212 - 1 - 21]
    assert run.trt_version == "10.3.0" and run.precision == "fp16" and run.throughput_qps == 21.134


def test_row_mapping_and_table_roundtrip(tmp_path):
    run = parse_trtexec_log(NEW_LOG)
    row = trtexec_to_row(run, method="fastvidar", device="Jetson Orin NX 16GB", power_mode="MAXN",
                         variant="aha", preset="base", weights="random", nvpmodel="NV Power Mode: MAXN\n0",
                         clocks="GPU MinFreq=918000000 MaxFreq=918000000")
    assert (row.median_ms, row.p90_ms, row.mean_ms) == (46.0, 47.25, 46.125)            # GPU compute
    assert (row.e2e_median_ms, row.e2e_p90_ms, row.e2e_mean_ms) == (47.25, 48.5, 47.375)  # latency
    assert row.fps == pytest.approx(1000 / 46.0)
    assert row.source == "trtexec" and row.backend == "tensorrt" and row.precision == "fp16"
    assert row.iters == 212 and row.warmup == 11 and row.width == 640
    v = json.loads(row.versions)
    assert v["tensorrt"] == "10.3.0" and v["nvpmodel"].startswith("NV Power Mode: MAXN")
    assert "MaxFreq" in v["jetson_clocks"]
    path = append_timing(row, tmp_path / "timings.csv")
    back = read_timings(path)
    assert len(back) == 1 and back[0].median_ms == 46.0 and back[0].power_mode == "MAXN"
    assert path.read_text().splitlines()[0] == ",".join(COLUMNS)


def test_old_log_without_p90_needs_times(tmp_path):
    run = parse_trtexec_log(OLD_LOG)
    with pytest.raises(InputError, match="90th percentile"):
        trtexec_to_row(run, method="fastvidar", device="Orin NX", power_mode="MAXN")
    compute = [41.0 + 0.01 * i for i in range(70)]
    (tmp_path / "old.log").write_text(OLD_LOG)
    (tmp_path / "t.json").write_text(json.dumps(_times_entries(compute, [c + 1 for c in compute])))
    row = trtexec_to_row(load_trtexec(log=tmp_path / "old.log", times=tmp_path / "t.json"),
                         method="fastvidar", device="Orin NX", power_mode="MAXN")
    assert row.p90_ms == pytest.approx(compute[70 - 1 - 7])


def test_profile_summary():
    prof = [{"count": 100},
            {"name": "conv1", "timeMs": 120.0, "averageMs": 1.2, "medianMs": 1.1, "percentage": 30.0},
            {"name": "attn", "timeMs": 280.0, "averageMs": 2.8, "percentage": 70.0}]
    s = parse_export_profile(json.dumps(prof))
    assert s["count"] == 100 and s["layers"] == 2 and s["sum_average_ms"] == pytest.approx(4.0)
    assert s["top"][0][0] == "attn"


@pytest.mark.parametrize("text, message", [
    ("", "empty"),
    ("[I] Building engine...\n[E] Error[4]: parse failed\n&&&& FAILED TensorRT.trtexec", "no 'GPU Compute Time'"),
    ("=== Performance summary ===\n[I] GPU Compute Time: min = 1 ms, max = 2 ms, median = 1.5 ms\n", "lacks mean"),
])
def test_malformed_logs(text, message):
    with pytest.raises(InputError, match=message):
        parse_trtexec_log(text)


@pytest.mark.parametrize("data, message", [
    ("{not json", "not valid JSON"),
    ("{}", "non-empty JSON array"),
    ("[]", "non-empty JSON array"),
    ('[{"computeMs": 1.0}]', "lacks latencyMs"),
    ('[{"computeMs": "fast", "latencyMs": 2}]', "non-numeric"),
    ('[{"computeMs": -1, "latencyMs": 2}]', "non-negative"),
    ('[3, 4]', "not an object"),
])
def test_malformed_times(data, message):
    with pytest.raises(InputError, match=message):
        parse_export_times(data)


def test_missing_files_and_profile_errors(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        load_trtexec(log=tmp_path / "missing.log")
    with pytest.raises(InputError, match="--log"):
        load_trtexec()
    with pytest.raises(InputError, match="count"):
        parse_export_profile('[{"name": "x", "averageMs": 1}]')


def test_cli_import_trtexec(tmp_path, capsys):
    from omnibench.cli import main

    (tmp_path / "run.log").write_text(NEW_LOG)
    out = tmp_path / "timings.csv"
    rc = main(["bench", "import-trtexec", "--log", str(tmp_path / "run.log"), "--device", "Jetson Orin NX 16GB",
               "--power-mode", "MAXN", "--nvpmodel", "NV Power Mode: MAXN", "--method", "fastvidar",
               "--variant", "aha", "--model-size", "base", "--timings", str(out)])
    assert rc == 0
    rows = read_timings(out)
    assert rows[0].device == "Jetson Orin NX 16GB" and rows[0].median_ms == 46.0 and rows[0].source == "trtexec"
    assert "46.00 ms" in capsys.readouterr().out
    bad = tmp_path / "bad.log"
    bad.write_text("nothing useful\n")
    assert main(["bench", "import-trtexec", "--log", str(bad), "--device", "Orin", "--power-mode", "MAXN",
                 "--timings", str(out)]) == 2
    assert len(read_timings(out)) == 1  # nothing appended on error


def test_prebuilt_engine_needs_explicit_precision():
    log = NEW_LOG.replace(" --fp16", "")  # timing run of a prebuilt engine: no precision flag
    run = parse_trtexec_log(log)
    assert run.precision == ""
    with pytest.raises(InputError, match="--precision"):
        trtexec_to_row(run, method="fastvidar", device="Orin NX", power_mode="MAXN")
    row = trtexec_to_row(run, method="fastvidar", device="Orin NX", power_mode="MAXN", precision="fp16")
    assert row.precision == "fp16"
