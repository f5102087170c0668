"""Timing harness, timings table and ``omnibench bench`` on CPU (no assertion on any measured time)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from omnibench.errors import DependencyError, InputError
from omnibench.bench.protocol import MIN_TIMED_RUNS, PeakMemory, TimingProtocol, measure, percentile_trtexec, summarize_ms
from omnibench.bench.runner import bench_group, bench_rig, protocol_size
from omnibench.bench.timings_table import COLUMNS, TimingRow, append_timing, read_timings

TEAM_COLUMNS = ("method, variant, preset, weights, backend, device, precision, frames, height, width, warmup, "
                "iters, median_ms, p90_ms, mean_ms, std_ms, fps, e2e_median_ms, e2e_p90_ms, e2e_mean_ms, "
                "peak_mem_mb, threads, driver, versions, power_mode, source, date, git_commit").split(", ")


def test_columns_are_the_team_contract():
    assert list(COLUMNS) == TEAM_COLUMNS


def test_summary_statistics_by_hand():
    s = summarize_ms([4.0, 1.0, 3.0, 2.0])
    assert s.n == 4 and s.median_ms == 2.5 and s.mean_ms == 2.5
    assert s.std_ms == pytest.approx(math.sqrt(1.25))       # population std of 1..4
    assert s.p90_ms == 4.0                                  # index 4-1-floor(0.4) = 3
    assert s.fps == pytest.approx(400.0) and (s.min_ms, s.max_ms) == (1.0, 4.0)
    assert summarize_ms([7.0]).median_ms == 7.0
    # p90 of 1..100 is the 90th value (index 100-1-10), as trtexec reports it
    assert percentile_trtexec(list(range(1, 101)), 90) == 90
    with pytest.raises(InputError):
        summarize_ms([])
    with pytest.raises(InputError):
        summarize_ms([1.0, float("nan")])


def test_protocol_counts_and_stopping_rules():
    calls = []
    m = measure(lambda: calls.append(1), TimingProtocol(warmup=3, iters=7))
    assert m.warmup == 3 and len(m.samples_ms) == 7 and len(calls) == 10
    # default rule: stops at min_runs when that comes first ...
    calls.clear()
    m = measure(lambda: calls.append(1), TimingProtocol(warmup=0, min_runs=12, min_seconds=60.0))
    assert len(m.samples_ms) == 12
    # ... or once min_seconds passed, but never below MIN_TIMED_RUNS
    import time

    m = measure(lambda: time.sleep(0.02), TimingProtocol(warmup=0, min_runs=10_000, min_seconds=0.01))
    assert len(m.samples_ms) == MIN_TIMED_RUNS
    # default warm-up: 10 calls when they are quick
    assert measure(lambda: None, TimingProtocol(iters=1)).warmup == 10
    for bad in (dict(iters=0), dict(warmup=-1), dict(min_runs=0), dict(min_seconds=0)):
        with pytest.raises(InputError):
            TimingProtocol(**bad)


def test_cpu_peak_memory_sees_an_allocation():
    mem = PeakMemory("cpu").start()
    block = np.ones(64 * 2**20 // 8)  # 64 MiB, touched
    peak = mem.stop()
    del block
    assert mem.method in ("cpu_vmhwm_delta", "cpu_maxrss_delta")
    if mem.method == "cpu_vmhwm_delta":  # the resettable Linux measure: the allocation is seen
        assert 56 <= peak < 4096


def test_protocol_sizes_and_bench_inputs():
    assert protocol_size("fastvidar") == (4, 320, 640)
    assert protocol_size("vggt") == (4, 518, 518)
    assert protocol_size("lightstereo") == (4, 512, 512)
    assert protocol_size("fastvidar", height=64) == (4, 64, 128)
    assert protocol_size("lightstereo", height=256) == (4, 256, 256)
    T = bench_rig(4)
    assert np.allclose(T[0], np.eye(4))
    # 2D-3D-S ring: adjacent cameras 20*sqrt(2) mm apart, opposite ones 40 mm
    assert np.linalg.norm(T[1][:3, 3] - T[0][:3, 3]) == pytest.approx(0.02 * math.sqrt(2))
    assert np.linalg.norm(T[2][:3, 3]) == pytest.approx(0.04)
    g = bench_group(4, 16, 32)
    assert g.rgb.shape == (4, 16, 32, 3) and g.rgb.dtype == np.uint8
    assert not g.rgb[~g.fov_mask].any()


def _check_row(row: TimingRow, **expected):
    for k, v in expected.items():
        assert getattr(row, k) == v, k
    assert row.source == "measured" and row.date and row.device
    assert row.median_ms > 0 and row.p90_ms >= row.median_ms and row.mean_ms > 0 and row.std_ms >= 0
    assert row.fps == pytest.approx(1000.0 / row.median_ms, rel=1e-6)
    assert row.threads >= 1 and row.peak_mem_mb is not None and row.peak_mem_mb >= 0
    v = json.loads(row.versions)
    assert "torch" in v and v["protocol"]["peak_mem"].startswith("cpu_")


def test_bench_cli_writes_a_well_formed_row(tmp_path, capsys):
    from omnibench.cli import main

    out = tmp_path / "timings.csv"
    rc = main(["bench", "--method", "fastvidar", "--model-size", "tiny", "--variant", "aha", "--frames", "4",
               "--height", "32", "--device", "cpu", "--precision", "fp32", "--backend", "torch",
               "--warmup", "1", "--iters", "3", "--end-to-end", "--threads", "1", "--timings", str(out)])
    assert rc == 0
    header = out.read_text().splitlines()[0]
    assert header == ",".join(TEAM_COLUMNS)
    rows = read_timings(out)
    assert len(rows) == 1
    row = rows[0]
    _check_row(row, method="fastvidar", variant="aha", preset="tiny", weights="random", backend="torch",
               precision="fp32", frames=4, height=32, width=64, warmup=1, iters=3)
    assert row.e2e_median_ms > 0 and row.e2e_p90_ms >= row.e2e_median_ms
    assert "model-only: median" in capsys.readouterr().out
    # the explicit action form appends a second row to the same table
    assert main(["bench", "run", "--model-size", "tiny", "--variant", "no-global", "--frames", "2", "--height", "32",
                 "--warmup", "0", "--iters", "2", "--threads", "1", "--timings", str(out)]) == 0
    rows = read_timings(out)
    assert rows[0].threads == 1
    assert [r.variant for r in rows] == ["aha", "no-global"] and rows[1].e2e_median_ms is None
    assert rows[1].iters == 2 and rows[1].frames == 2


def test_bench_onnxruntime_and_sgbm_rows(tmp_path):
    from omnibench.bench.runner import BenchConfig, run_bench

    import torch

    before = torch.get_num_threads()
    proto = TimingProtocol(warmup=1, iters=2)
    r = run_bench(BenchConfig(method="fastvidar", preset="tiny", variant="aha", frames=2, height=32,
                              backend="onnxruntime", end_to_end=True, protocol=proto, threads=1))
    _check_row(r.row, backend="onnxruntime", frames=2, height=32, width=64, iters=2, threads=1)
    assert torch.get_num_threads() == before  # the process-wide thread count is restored
    assert json.loads(r.row.versions)["protocol"]["onnx"]["tensorrt_ops_ok"] is True
    assert r.row.e2e_median_ms is not None
    s = run_bench(BenchConfig(method="sgbm", frames=4, height=32, protocol=TimingProtocol(warmup=0, iters=1),
                              threads=1))
    _check_row(s.row, method="sgbm", backend="native", weights="n/a", frames=4, height=32, iters=1)
    append_timing(s.row, tmp_path / "t.csv")
    assert read_timings(tmp_path / "t.csv")[0].method == "sgbm"


def test_bench_errors_are_clear():
    from omnibench.bench.runner import BenchConfig, run_bench

    with pytest.raises(InputError, match="--backend"):
        run_bench(BenchConfig(backend="tflite"))
    with pytest.raises(InputError, match="bf16"):
        run_bench(BenchConfig(frames=2, height=32, backend="onnxruntime", precision="bf16"))
    with pytest.raises(InputError, match="cuda"):
        import torch

        if torch.cuda.is_available():
            pytest.skip("this machine has CUDA")
        run_bench(BenchConfig(device="cuda"))
    try:
        import tensorrt  # noqa: F401
    except ImportError:
        from omnibench.deploy.tensorrt_backend import TensorRTRunner

        with pytest.raises(DependencyError, match="TensorRT"):
            TensorRTRunner("x.onnx")
    with pytest.raises(DependencyError, match="vggt"):
        run_bench(BenchConfig(method="vggt", frames=1, height=28, width=28))


def test_timings_table_refuses_a_foreign_header(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text("a,b,c\n1,2,3\n")
    row = TimingRow(method="m", variant="", preset="", weights="random", backend="torch", device="cpu",
                    precision="fp32", frames=4, height=32, width=64, warmup=0, iters=1, median_ms=1.0,
                    p90_ms=1.0, mean_ms=1.0, std_ms=0.0, fps=1000.0, e2e_median_ms=None, e2e_p90_ms=None,
                    e2e_mean_ms=None, peak_mem_mb=None, threads=1, driver="", versions="{}", power_mode="",
                    source="measured", date="2026-01-01", git_commit="")
    with pytest.raises(InputError, match="header"):
        append_timing(row, p)
    assert p.read_text() == "a,b,c\n1,2,3\n"  # untouched
    with pytest.raises(InputError, match="median_ms"):
        append_timing(TimingRow(**{**row.__dict__, "median_ms": float("nan")}), tmp_path / "u.csv")
    append_timing(row, tmp_path / "v.csv")
    append_timing(row, tmp_path / "v.csv")
    back = read_timings(tmp_path / "v.csv")
    assert len(back) == 2 and back[0] == row
