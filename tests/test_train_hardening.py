"""Training under hostile conditions: no code runs from a training state or a third-party checkpoint,
``--out`` holding someone's files (or empty) is refused, two runs into one folder are refused, a run
killed (SIGKILL) at every write of a save or stopped by a full disk resumes to the weights, best
checkpoint and log of an uninterrupted run, ``--resume`` refuses changed data, settings or recipe
unless ``--force``, and bad settings / environment / files are one-line errors.

Tiny sizes: 4 analytic box-room scenes x 2 groups at 16 rows (one scene held out: 6 training groups),
batch 2, 2 epochs = 6 steps, an 8-channel network; the killed runs are ``python -m omnibench train``
subprocesses, the reference and the resumed runs are in-process, all on one torch thread."""

from __future__ import annotations

import csv
import errno
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from omnibench.errors import FileOperationError, InputError
from test_train import make_groups, write_dataset

OVERRIDES = {"channels": 8, "heads": 2}
RUN = dict(epochs=2, batch_size=2, lr=1e-3, seed=3, val_fraction=0.25)
CLI_RUN = ["--epochs", "2", "--batch-size", "2", "--lr", "1e-3", "--seed", "3", "--val-fraction", "0.25",
           "--override", "channels=8", "--override", "heads=2", "--threads", "1", "--no-progress"]
#: every fault point of a save, in the order a save reaches them
SAVE_POINTS = ["train-best-written", "train-state-written", "train-state-committed", "train-last-written",
               "train-log-written"]


pytestmark = pytest.mark.usefixtures("one_torch_thread")   # conftest.py: one torch thread, restored after


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("boxes"), make_groups(n_scenes=4, groups_per_scene=2, height=16))


def _cfg(data, out, **kw):
    from omnibench.train.config import TrainConfig

    base = dict(data=str(data), out=str(out), preset="tiny", model_overrides=dict(OVERRIDES), num_threads=1, **RUN)
    base.update(kw)
    return TrainConfig(**base)


@pytest.fixture(scope="module")
def reference(data, tmp_path_factory):
    """An uninterrupted run, and one cut at step 2 (mid-epoch 1) to resume from."""
    from omnibench.train.loop import train

    root = tmp_path_factory.mktemp("ref")
    res = train(_cfg(data, root / "full"))
    assert res.steps == 6 == res.total_steps and res.epochs_done == 2
    part = train(_cfg(data, root / "part", max_steps=2))
    assert part.steps == 2 and part.stopped_by == "max_steps"
    return root / "full", root / "part"


def _weights(path):
    from omnibench.model.checkpoint import read_checkpoint

    return read_checkpoint(path)[0]


def _log_rows(run):
    with open(Path(run) / "log.csv", newline="") as f:
        return [{k: v for k, v in r.items() if k not in ("seconds", "data_wait_share")} for r in csv.DictReader(f)]


def assert_same_run(run, ref):
    """Final and best weights within float noise, and the log's rows (wall-clock seconds aside) equal."""
    for name in ("last.safetensors", "best.safetensors"):
        a, b = _weights(Path(run) / name), _weights(Path(ref) / name)
        assert a.keys() == b.keys()
        for k in a:
            assert torch.allclose(a[k].float(), b[k].float(), atol=1e-6), (name, k)
    got, want = _log_rows(run), _log_rows(ref)
    assert [(r["epoch"], r["step"], r["lr"]) for r in got] == [(r["epoch"], r["step"], r["lr"]) for r in want]
    for g, w in zip(got, want):
        for k in ("train_loss", "train_data", "train_grad", "val_abs_rel", "val_rmse", "val_delta1"):
            assert float(g[k]) == pytest.approx(float(w[k]), rel=1e-6, abs=1e-9), k
    assert not [p.name for p in Path(run).iterdir() if p.name.endswith(".tmp")]


def _cli(argv, capsys):
    from omnibench.cli import main

    capsys.readouterr()
    code = main(["train", *argv])
    return code, capsys.readouterr()


def assert_one_line_error(code, cap, *words):
    err = cap.err.strip()
    assert code != 0 and "Traceback" not in err and len(err.splitlines()) == 1, err
    for w in words:
        assert w in err, (w, err)


# ---------------------------------------------------------------------------------------------- no code from a file
class _Payload:
    def __init__(self, victim):
        self.victim = str(victim)

    def __reduce__(self):
        return exec, (f"open({self.victim!r}, 'w').write('payload ran')",)


def test_a_pickle_payload_in_train_state_never_runs(data, reference, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(reference[1], run)
    victim = tmp_path / "victim.txt"
    torch.save({"optimizer": _Payload(victim)}, run / "train_state.pt")
    code, cap = _cli(["--data", str(data), "--out", str(run), "--resume", *CLI_RUN], capsys)
    assert_one_line_error(code, cap, "train_state.pt", "not a training state")
    assert not victim.exists()
    # the payload is live (what an unpickle would call writes the file), so the check above can fail
    control = tmp_path / "control.txt"
    fn, args = _Payload(control).__reduce__()
    fn(*args)
    assert control.read_text() == "payload ran"


def test_third_party_checkpoints_load_only_as_plain_data(tmp_path):
    from omnibench.methods.lightstereo import load_state
    from omnibench.methods.registry import METHODS

    victim = tmp_path / "victim.txt"
    ckpt = tmp_path / "weights.pth"
    torch.save({"model_state": {"w": torch.zeros(2)}, "optimizer": _Payload(victim)}, ckpt)
    with pytest.raises(InputError, match=r"not loaded.*weights_only=False\)\['STATE_KEY'\]"):
        load_state(ckpt)
    assert not victim.exists()
    plain = tmp_path / "plain.pth"
    torch.save({"model_state": {"module.w": torch.ones(3)}}, plain)
    assert torch.equal(load_state(plain)["w"], torch.ones(3))
    for method in ("lightstereo", "omnistereo"):  # no opt-in to unpickle exists
        assert not any("pickle" in k for k in (METHODS.get(method).options or {}))


# ---------------------------------------------------------------------------------------------- the run folder
def test_out_holding_the_users_files_or_empty_is_refused(data, reference, tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "config.json").write_text('{"my": "settings"}\n')
    code, cap = _cli(["--data", str(data), "--out", str(mine), *CLI_RUN], capsys)
    assert_one_line_error(code, cap, "not an omnibench training run", "config.json")
    assert (mine / "config.json").read_text() == '{"my": "settings"}\n'
    assert sorted(p.name for p in mine.iterdir()) == ["config.json"]  # not even a lock file
    code, cap = _cli(["--data", str(data), "--out", str(mine), "--resume", *CLI_RUN], capsys)
    assert_one_line_error(code, cap, "not an omnibench training run")
    code, cap = _cli(["--data", str(data), "--out", "", *CLI_RUN], capsys)
    assert_one_line_error(code, cap, "--out is empty")
    # an empty folder is fine; a run folder of ours is recognised (and needs --resume)
    (tmp_path / "empty").mkdir()
    assert _cli(["--data", str(data), "--out", str(tmp_path / "empty"), "--max-steps", "1", *CLI_RUN],
                capsys)[0] == 0
    code, cap = _cli(["--data", str(data), "--out", str(tmp_path / "empty"), *CLI_RUN], capsys)
    assert_one_line_error(code, cap, "already holds a run", "--resume")


def _start_paused(argv, point, tmp_path):
    marker = tmp_path / f"paused-{point}"
    env = {**os.environ, "OMNIBENCH_FAULT": f"pause:{point}", "OMNIBENCH_FAULT_MARKER": str(marker),
           "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "omnibench", "train", *argv], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, env=env)
    deadline = time.time() + 240
    while not marker.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    if not marker.exists():
        proc.kill()
        err = proc.communicate()[1].decode()[-2000:]
        raise AssertionError(f"train never reached {point}: {err}")
    return proc


def _kill(proc):
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    proc.stderr.close()


def test_a_second_train_into_the_same_out_is_refused(data, tmp_path, capsys):
    out = tmp_path / "run"
    first = _start_paused(["--data", str(data), "--out", str(out), *CLI_RUN], "train-config-written", tmp_path)
    try:
        code, cap = _cli(["--data", str(data), "--out", str(out), "--seed", "1", *CLI_RUN[:6], *CLI_RUN[8:]], capsys)
        assert_one_line_error(code, cap, "in use by another omnibench train", f"process {first.pid}")
        code, cap = _cli(["--data", str(data), "--out", str(out), "--resume", *CLI_RUN], capsys)
        assert_one_line_error(code, cap, "in use by another omnibench train")
    finally:
        _kill(first)


# ---------------------------------------------------------------------------------------------- resume = uninterrupted
@pytest.mark.parametrize("point", ["train-config-written", *SAVE_POINTS])
def test_kill_minus_9_at_every_write_then_resume_equals_uninterrupted(data, reference, tmp_path, point):
    """SIGKILL where the fault hook parks the run: a fresh run right after config.json; a run resumed
    from step 2 at each write of the save that ends epoch 1 (best, state temp, state commit, last, log).
    Resuming then gives the uninterrupted run's weights, best checkpoint and log."""
    from omnibench.train.loop import train

    run = tmp_path / "run"
    argv = ["--data", str(data), "--out", str(run), *CLI_RUN]
    if point != "train-config-written":
        shutil.copytree(reference[1], run)
        argv.append("--resume")
    _kill(_start_paused(argv, point, tmp_path))
    res = train(_cfg(data, run, resume=True))
    assert res.steps == 6 and not res.stopped_early
    assert_same_run(run, reference[0])


def test_max_steps_then_resume_continues_the_log_exactly(data, reference, tmp_path):
    from omnibench.train.loop import train

    run = tmp_path / "run"
    for cap in (2, 4, 5):  # mid-epoch 1, mid-epoch 2 (twice)
        assert train(_cfg(data, run, max_steps=cap, resume=cap != 2)).steps == cap
    train(_cfg(data, run, resume=True))
    assert_same_run(run, reference[0])


def test_a_full_disk_leaves_a_resumable_run(data, reference, tmp_path, monkeypatch):
    """ENOSPC at the first save: the folder holds only config.json (no position), and both a plain
    re-run and --resume start it again; ENOSPC at the second save: --resume continues from the first."""
    from omnibench.train.loop import train

    real_save = torch.save

    def failing_at(n):
        calls = {"n": 0}

        def save(obj, f, *a, **kw):
            calls["n"] += 1
            if calls["n"] == n:
                raise OSError(errno.ENOSPC, "No space left on device")
            return real_save(obj, f, *a, **kw)
        return save

    for n, again in ((1, {}), (1, {"resume": True}), (2, {"resume": True})):
        run = tmp_path / f"run-{n}-{bool(again)}"
        monkeypatch.setattr(torch, "save", failing_at(n))
        with pytest.raises(FileOperationError, match="No space left"):
            train(_cfg(data, run))
        monkeypatch.setattr(torch, "save", real_save)
        assert not [p.name for p in run.iterdir() if p.name.endswith(".tmp")]
        if n == 2:
            with pytest.raises(InputError, match="already holds a run"):
                train(_cfg(data, run))
        assert train(_cfg(data, run, **again)).steps == 6
        assert_same_run(run, reference[0])


# ---------------------------------------------------------------------------------------------- resume checks
def test_resume_refuses_changed_data_settings_or_recipe_unless_forced(data, reference, tmp_path):
    from omnibench.train.loop import train

    run = tmp_path / "run"
    shutil.copytree(reference[1], run)
    config = (run / "config.json").read_bytes()
    other = write_dataset(tmp_path / "other", make_groups(n_scenes=4, groups_per_scene=2, height=16, seed=7))
    for change, words in (({"data": other}, "data content"), ({"lr": 5.0}, "lr 0.001 -> 5.0"),
                          ({"grad_weight": 9.0, "loss_space": "log"}, "loss_space 'metric' -> 'log'"),
                          ({"recipe": "paper"}, "recipe None -> 'paper'")):
        with pytest.raises(InputError, match="--force") as e:
            train(_cfg(change.pop("data", data), run, resume=True, **change))
        assert words in str(e.value)
        assert (run / "config.json").read_bytes() == config  # never rewritten by a refused resume
    with pytest.raises(InputError, match="new --out"):  # the network can never change
        train(_cfg(data, run, resume=True, force=True, model_overrides={"channels": 16, "heads": 2}))
    # a moved dataset of the same content is the same data
    moved = tmp_path / "moved"
    shutil.copytree(data, moved)
    # forced: the new lr takes effect (the one-cycle schedule scales with its peak) and is recorded
    res = train(_cfg(moved, run, resume=True, force=True, lr=2e-3))
    ref = {int(r["epoch"]): float(r["lr"]) for r in _log_rows(reference[0])}
    assert res.steps == 6 and float(_log_rows(run)[1]["lr"]) == pytest.approx(2 * ref[2], rel=1e-9)
    import json

    info = json.loads((run / "config.json").read_text())
    assert info["args"]["lr"] == 2e-3 and info["forced_changes"][0]["at_step"] == 2
    assert info["forced_changes"][0]["changed"] == {"lr": [1e-3, 2e-3]}


# ---------------------------------------------------------------------------------------------- one-line errors
def test_broken_state_files_are_one_line_errors(data, reference, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(reference[1], run)
    for content in (os.urandom(4096), None):
        if content is None:
            torch.save({"a": 1}, run / "train_state.pt")
        else:
            (run / "train_state.pt").write_bytes(content)
        code, cap = _cli(["--data", str(data), "--out", str(run), "--resume", *CLI_RUN], capsys)
        assert_one_line_error(code, cap, "train_state.pt", "not a training state")


def test_checkpoint_configs_that_lie_are_refused(tmp_path):
    from safetensors.torch import save_file

    from omnibench.model import build_model
    from omnibench.model.checkpoint import CONFIG_KEY, EXTRA_KEY, load_model

    state = {k: v.contiguous() for k, v in build_model("tiny", "aha", **OVERRIDES).state_dict().items()}
    for config, words in (("[1, 2]", "must be JSON objects"),
                          ('{"preset": "tiny", "variant": "aha", "channels": 10000000, "heads": 2}',
                           "does not match its config")):
        path = tmp_path / "bad.safetensors"
        save_file(state, str(path), metadata={CONFIG_KEY: config, EXTRA_KEY: "{}"})
        with pytest.raises(InputError, match=words):
            load_model(path)


@pytest.mark.parametrize("env, argv, words", [
    ({"RANK": "x"}, [], "RANK='x' is not a whole number"),
    ({"WORLD_SIZE": "abc"}, [], "WORLD_SIZE='abc' is not a whole number"),
    ({}, ["--device", "bogus"], "--device 'bogus' is not a device"),
    ({}, ["--lr", "nan"], "lr (nan)"),
    ({}, ["--seed", str(2 ** 70)], "--seed must be an integer in [0, 4294967295]"),
])
def test_bad_environment_and_settings_are_one_line_errors(data, tmp_path, capsys, monkeypatch, env, argv, words):
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    out = tmp_path / "run"
    code, cap = _cli(["--data", str(data), "--out", str(out), *CLI_RUN, *argv], capsys)
    assert_one_line_error(code, cap, words)
    assert not out.exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_cuda_without_cuda_is_a_one_line_error(data, tmp_path, capsys):
    code, cap = _cli(["--data", str(data), "--out", str(tmp_path / "run"), *CLI_RUN, "--device", "cuda"], capsys)
    assert_one_line_error(code, cap, "CUDA is not available")
