"""Training: a 2-step run on a tiny dataset folder (written through the data module's own schema
and codecs from analytic box rooms) saves a checkpoint that reloads to identical outputs, ``resume``
continues the schedule exactly, checkpoints resolve from run dirs, bad checkpoints fail clearly,
and 2 gloo processes give the loss curve of 1 process at the same global batch."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from omnibench.errors import InputError
from omnibench.geometry import erp, poses


@pytest.fixture(autouse=True)
def _one_thread():
    """One torch thread: much faster than two on the shared 2-core test machine; restored after."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)



def box_range(height, T_world_cam, lo, hi):
    """Closed-form ERP range from a camera inside an axis-aligned box room (world frame, metres)."""
    d = erp.ray_grid(height).astype(np.float64) @ T_world_cam[:3, :3].T
    c = T_world_cam[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d > 0, (hi - c) / d, np.where(d < 0, (lo - c) / d, np.inf))
    return t.min(-1).astype(np.float32)


def make_groups(n_scenes=2, groups_per_scene=2, height=32, views=2, seed=0):
    from omnibench.records import Group, View

    rng = np.random.default_rng(seed)
    out = []
    for sc in range(n_scenes):
        lo = -rng.uniform(1.5, 3.0, 3)
        hi = rng.uniform(1.5, 3.0, 3)
        for g in range(groups_per_scene):
            vs = []
            base = poses.se3(t=rng.uniform(-0.3, 0.3, 3))
            for s in range(views):
                R = poses.camera_rotation(rng.uniform(-np.pi, np.pi), rng.uniform(-0.3, 0.3))
                T = base @ poses.se3(R, rng.uniform(-0.05, 0.05, 3))
                depth = box_range(height, T, lo, hi)
                # colour: a function of the world point, so views agree
                p = erp.ray_grid(height) @ T[:3, :3].T * depth[..., None] + T[:3, 3]
                rgb = (np.stack([np.sin(p[..., 0] * 2), np.cos(p[..., 1] * 3), np.sin(p[..., 2])], -1) * 0.5 + 0.5)
                vs.append(View(rgb=(rgb * 255).astype(np.uint8), depth=depth, valid=depth > 0,
                               fov_deg=float(rng.uniform(160, 360)), T_world_cam=T))
            out.append(Group(group_id=f"box{sc}/{g}", dataset="box", scene_id=f"box{sc}", split="train",
                             views=vs, rig={"name": "test"}, seed=g, renderer="analytic"))
    return out


def write_dataset(root: Path, groups) -> Path:
    """A dataset folder (manifest + one shard) via omnibench.data's schema/writer functions."""
    from omnibench.data import manifest as mf
    from omnibench.data import schema, writer

    root = Path(root)
    (root / mf.SHARDS_DIR).mkdir(parents=True, exist_ok=True)
    table = schema.rows_to_table([schema.group_to_row(g) for g in groups])
    data = writer.table_to_parquet_bytes(table, "test", "box-000.parquet")
    writer.atomic_write_bytes(root / mf.SHARDS_DIR / "box-000.parquet", data)
    mf.save_manifest(root, {"format": mf.FORMAT_NAME, "config_sha256": "test",
                            "shards": {"box-000.parquet": {"sha256": writer.sha256_bytes(data),
                                                           "rows": len(groups)}}})
    return root


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("boxdata"), make_groups())


def _cfg(data, out, **kw):
    from omnibench.train.config import TrainConfig

    base = dict(data=str(data), out=str(out), preset="tiny", epochs=2, batch_size=2, lr=1e-3, seed=3,
                val_fraction=0.5, model_overrides={"channels": 8, "heads": 2})
    base.update(kw)
    return TrainConfig(**base)


def _images(groups_root):
    from omnibench.data import OmniDataset

    ds = OmniDataset(groups_root)
    item = ds[0]
    return item["images"][None], item["fov_mask"][None]


def test_two_step_run_writes_checkpoint_that_reloads_identically(dataset, tmp_path):
    from omnibench.model.checkpoint import load_model
    from omnibench.train.loop import train

    run = tmp_path / "run"
    res = train(_cfg(dataset, run, epochs=1, val_fraction=0.5))  # 2 scenes -> 1 held out, 2 groups train
    assert res.steps == 1 == res.total_steps
    res = None
    run2 = tmp_path / "run2"
    res = train(_cfg(dataset, run2, epochs=1, val_fraction=0.0))  # 4 groups, batch 2 -> 2 steps
    assert res.steps == 2 and "skipped" in res.validation
    for name in ("last.safetensors", "config.json", "log.csv", "train_state.pt"):
        assert (run2 / name).is_file(), name
    cfg = json.loads((run2 / "config.json").read_text())
    assert cfg["preset"] == "tiny" and cfg["variant"] == "aha" and len(cfg["data_manifest_sha256"]) == 64
    rows = list(csv.DictReader(open(run2 / "log.csv")))
    assert [int(r["epoch"]) for r in rows] == [1] and int(rows[0]["step"]) == 2
    from omnibench.train.config import LOG_FIELDS
    assert list(rows[0]) == LOG_FIELDS and 0.0 <= float(rows[0]["data_wait_share"]) <= 1.0
    images, fov = _images(dataset)
    loaded, lcfg = load_model(run2)  # no best (not validated) -> last
    assert lcfg["checkpoint"].endswith("last.safetensors")
    with torch.no_grad():
        a = res.model(images, fov)
        b = loaded(images, fov)
    assert torch.equal(a["depth"], b["depth"]) and torch.equal(a["confidence"], b["confidence"])
    # the weights did move away from initialisation
    from omnibench.model import build_model

    fresh = build_model("tiny", "aha", channels=8, heads=2)
    assert any(not torch.equal(p, q) for p, q in zip(fresh.state_dict().values(), loaded.state_dict().values()))
    # validated run: best.safetensors exists and a run dir resolves to it
    assert (run / "best.safetensors").is_file()
    _, bcfg = load_model(run)
    assert bcfg["checkpoint"].endswith("best.safetensors")


def test_resume_continues_the_schedule_exactly(dataset, tmp_path):
    from omnibench.train.loop import train

    full = train(_cfg(dataset, tmp_path / "full", epochs=2, val_fraction=0.0))
    part = train(_cfg(dataset, tmp_path / "part", epochs=2, val_fraction=0.0, max_steps=1))
    assert part.stopped_early and part.steps == 1 and part.stopped_by == "max_steps"
    # a step cap already reached trains nothing more on resume (and leaves the checkpoint as it was)
    before = (tmp_path / "part" / "last.safetensors").read_bytes()
    again = train(_cfg(dataset, tmp_path / "part", epochs=2, val_fraction=0.0, max_steps=1, resume=True))
    assert (again.steps, again.stopped_by) == (1, "max_steps")
    assert (tmp_path / "part" / "last.safetensors").read_bytes() == before
    rest = train(_cfg(dataset, tmp_path / "part", epochs=2, val_fraction=0.0, resume=True))
    assert rest.steps == 4 == full.steps == rest.total_steps  # 2 epochs x 2 steps
    assert [r["lr"] for r in rest.history] == [r["lr"] for r in full.history]
    assert rest.history[-1]["train_loss"] == pytest.approx(full.history[-1]["train_loss"], rel=1e-5)
    for p, q in zip(full.model.state_dict().values(), rest.model.state_dict().values()):
        assert torch.allclose(p.float(), q.float(), atol=1e-6)
    # the schedule length is fixed: asking for more epochs on resume is a clear error
    with pytest.raises(InputError, match="schedule"):
        train(_cfg(dataset, tmp_path / "part", epochs=3, val_fraction=0.0, resume=True))
    # and a finished run is not silently overwritten
    with pytest.raises(InputError, match="resume"):
        train(_cfg(dataset, tmp_path / "full", epochs=2, val_fraction=0.0))


def test_time_cap_cuts_the_run_short_and_the_summary_says_so(dataset, tmp_path, capsys):
    """A wall-clock cap that fires at once (1e-6 min) stops after the first step; the CLI summary names
    the cap, the step reached and the schedule's length, and a run without a cap says finished."""
    from omnibench.cli import main

    base = ["train", "--data", str(dataset), "--override", "channels=8", "--override", "heads=2",
            "--batch-size", "2", "--epochs", "2", "--threads", "1", "--no-progress"]
    assert main(base + ["--out", str(tmp_path / "cut"), "--max-minutes", "1e-6"]) == 0
    text = capsys.readouterr().out
    assert "cut short by --max-minutes 1e-06 at step 1 of 4" in text and "finished:" not in text
    from omnibench.model.checkpoint import read_checkpoint

    extra = read_checkpoint(tmp_path / "cut" / "last.safetensors")[2]
    assert (extra["step"], extra["total_steps"]) == (1, 4)
    assert main(base + ["--out", str(tmp_path / "cut"), "--resume"]) == 0
    text = capsys.readouterr().out
    assert "finished: 4/4 steps" in text and "cut short" not in text


def test_checkpoint_errors_are_clear(tmp_path):
    from omnibench.model import build_model
    from omnibench.model.checkpoint import load_model, save_checkpoint

    m = build_model("tiny", "no-global")
    path = save_checkpoint(tmp_path / "a.safetensors", m, {"note": 1})
    model, cfg = load_model(path, preset="tiny", variant="no-global")
    assert cfg["variant"] == "no-global" and cfg["extra"] == {"note": 1}
    with pytest.raises(InputError, match="preset"):
        load_model(path, preset="base")
    with pytest.raises(InputError, match="variant"):
        load_model(path, variant="aha")
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(InputError, match="corrupt"):
        load_model(bad)
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="neither"):
        load_model(tmp_path / "empty")
    with pytest.raises(InputError, match="does not exist"):
        load_model(tmp_path / "nope.safetensors")


def _run_cli(args, nproc, env_extra=None, cwd=None):
    env = dict(os.environ, OMP_NUM_THREADS="1", **(env_extra or {}))
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={nproc}",
           "-m", "omnibench", "train", *args] if nproc > 1 else \
          [sys.executable, "-m", "omnibench", "train", *args]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=cwd, timeout=300)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-4000:]
    return out


def test_ddp_gloo_two_processes_match_one_process(dataset, tmp_path):
    common = ["--data", str(dataset), "--epochs", "2", "--batch-size", "4", "--lr", "1e-3", "--seed", "1",
              "--val-fraction", "0", "--override", "channels=8", "--override", "heads=2"]
    _run_cli([*common, "--out", str(tmp_path / "one")], 1)
    _run_cli([*common, "--out", str(tmp_path / "two")], 2)
    one = list(csv.DictReader(open(tmp_path / "one" / "log.csv")))
    two = list(csv.DictReader(open(tmp_path / "two" / "log.csv")))
    assert len(one) == len(two) == 2
    for a, b in zip(one, two):
        assert float(a["lr"]) == pytest.approx(float(b["lr"]), rel=1e-9)
        assert float(a["train_loss"]) == pytest.approx(float(b["train_loss"]), rel=1e-4)
    assert json.loads((tmp_path / "two" / "config.json").read_text())["world_size"] == 2


# ---------------------------------------------------------------------------------------------- augmentation
def _level_box_group(height=32, views=3, seed=5):
    """A box room and a level rig whose view 0 looks along world +X (camera_rotation yaw 0), so
    view 0's x axis is world -Y: the mirror x -> -x of view 0's frame is the world reflection
    through the plane Y = c_y (view 0's centre)."""
    rng = np.random.default_rng(seed)
    lo, hi = -rng.uniform(1.5, 3.0, 3), rng.uniform(1.5, 3.0, 3)
    c = rng.uniform(-0.3, 0.3, 3)
    Ts = [poses.se3(poses.camera_rotation(0.0), c)]
    for _ in range(views - 1):
        R = poses.camera_rotation(rng.uniform(-np.pi, np.pi), rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2))
        Ts.append(poses.se3(R, c + rng.uniform(-0.08, 0.08, 3)))
    fov = [360.0] + [float(rng.uniform(160, 300)) for _ in range(views - 1)]
    return lo, hi, c, Ts, fov


def _batch_of(height, Ts, lo, hi, fov):
    depth = np.stack([box_range(height, T, lo, hi) for T in Ts])
    fm = np.stack([erp.fov_mask(height, f) for f in fov])
    T0inv = np.linalg.inv(Ts[0])
    T_ref = np.stack([T0inv @ T for T in Ts]).astype(np.float32)
    rgb = np.stack([np.linspace(0, 1, 3 * height * 2 * height).reshape(3, height, 2 * height)] * len(Ts))
    return {"images": torch.from_numpy(rgb).float()[None] * torch.from_numpy(fm)[None, :, None],
            "depth": torch.from_numpy(depth)[None], "valid": torch.from_numpy(depth > 0)[None],
            "fov_mask": torch.from_numpy(fm)[None], "T_ref_cam": torch.from_numpy(T_ref)[None]}


def test_mirror_equals_rendering_the_mirrored_world():
    """Independent check: mirror_group's views are the analytic box renders of the reflected room
    seen by the reflected rig (world reflection P through Y = c_y, camera frames P T D)."""
    from omnibench.train.augment import mirror_group

    h = 32
    lo, hi, c, Ts, fov = _level_box_group(h)
    m = mirror_group(_batch_of(h, Ts, lo, hi, fov))
    P = np.diag([1.0, -1.0, 1.0, 1.0])
    P[1, 3] = 2 * c[1]                                  # y -> 2 c_y - y
    D = np.diag([-1.0, 1.0, 1.0, 1.0])
    lo_m = lo.copy(); hi_m = hi.copy()
    lo_m[1], hi_m[1] = 2 * c[1] - hi[1], 2 * c[1] - lo[1]
    for s, T in enumerate(Ts):
        Tm = P @ T @ D
        assert np.isclose(np.linalg.det(Tm[:3, :3]), 1.0)
        np.testing.assert_allclose(m["depth"][0, s].numpy(), box_range(h, Tm, lo_m, hi_m), rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(m["fov_mask"][0, s].numpy(), erp.fov_mask(h, fov[s]))  # cones are symmetric
        # the mirrored rig pose is the pose of the mirrored camera in the mirrored view 0
        np.testing.assert_allclose(m["T_ref_cam"][0, s].numpy(), np.linalg.inv(P @ Ts[0] @ D) @ Tm, atol=1e-5)
    assert torch.equal(m["images"][0, :, :, :, 0], _batch_of(h, Ts, lo, hi, fov)["images"][0, :, :, :, -1])


def test_fused_gt_of_a_mirrored_group_is_the_mirrored_fused_gt():
    from omnibench.model.fusion import fuse_views
    from omnibench.train.augment import mirror_group

    h = 32
    lo, hi, c, Ts, fov = _level_box_group(h, views=4, seed=9)
    fov[0] = 220.0
    b = _batch_of(h, Ts, lo, hi, fov)
    m = mirror_group(b)
    f = fuse_views(b["depth"][0], b["T_ref_cam"][0], b["fov_mask"][0], strategy="mean")
    fm = fuse_views(m["depth"][0], m["T_ref_cam"][0], m["fov_mask"][0], strategy="mean")
    both = f.coverage.flip(-1) & fm.coverage
    # the same surface points land on mirrored pixels; only float ties at pixel borders may differ
    assert both.sum() >= 0.99 * max(int(f.coverage.sum()), int(fm.coverage.sum())) > 0.5 * h * 2 * h
    rel = (fm.depth - f.depth.flip(-1)).abs()[both] / f.depth.flip(-1)[both]
    assert float((rel < 1e-4).float().mean()) > 0.99
    # and a wrong pose treatment (T left as is) breaks it: the check can fail
    wrong = fuse_views(m["depth"][0], b["T_ref_cam"][0], m["fov_mask"][0], strategy="mean")
    relw = (wrong.depth - f.depth.flip(-1)).abs()[both & wrong.coverage] / f.depth.flip(-1)[both & wrong.coverage]
    assert float((relw < 1e-4).float().mean()) < 0.9


def test_augment_batch_is_seeded_selective_and_keeps_the_fov_zero():
    from omnibench.train.config import TrainConfig
    from omnibench.train.augment import augment_batch
    from omnibench.train.loop import train

    h = 16
    lo, hi, c, Ts, fov = _level_box_group(h, views=2)
    one = _batch_of(h, Ts, lo, hi, fov)
    batch = {k: v.repeat((8,) + (1,) * (v.ndim - 1)) for k, v in one.items()}
    a1 = augment_batch(batch, ("mirror", "color"), seed=1, step=4)
    a2 = augment_batch(batch, ("mirror", "color"), seed=1, step=4)
    a3 = augment_batch(batch, ("mirror", "color"), seed=1, step=5)
    assert all(torch.equal(a1[k], a2[k]) for k in a1)                     # replayable (resume)
    assert not torch.equal(a1["images"], a3["images"])
    flipped = torch.tensor([torch.equal(a1["depth"][i], batch["depth"][i].flip(-1)) for i in range(8)])
    kept = torch.tensor([torch.equal(a1["depth"][i], batch["depth"][i]) for i in range(8)])
    assert torch.all(flipped | kept) and 0 < int(flipped.sum()) < 8       # whole groups, some of them
    assert float(a1["images"].min()) >= 0 and float(a1["images"].max()) <= 1
    assert torch.all(a1["images"][~a1["fov_mask"][:, :, None].expand_as(a1["images"])] == 0)
    ratio = a1["images"].sum((1, 2, 3, 4)) / a1["images"].new_tensor(
        [float(batch["images"][i].sum()) for i in range(8)])
    assert float(ratio.std()) > 0.01                                      # colours really jittered
    assert augment_batch(batch, (), seed=1, step=4) is batch
    assert TrainConfig(data="x", out="y").augment == ("mirror", "color")  # on by default
    with pytest.raises(InputError, match="unknown augmentation"):
        train(TrainConfig(data="x", out="y", augment=("rotate",)))


# ---------------------------------------------------------------------------------------------- recipes
def test_recipe_paper_sets_the_papers_settings_and_prints_what_it_leaves_open(dataset, tmp_path, capsys):
    from omnibench.cli import main

    out = tmp_path / "paper"
    assert main(["train", "--data", str(dataset), "--out", str(out), "--recipe", "paper", "--model-size", "tiny",
                 "--override", "channels=8", "--override", "heads=2", "--batch-size", "2", "--epochs", "1",
                 "--threads", "1"]) == 0
    text = capsys.readouterr().out
    assert "recipe paper" in text and "left open by the paper, chosen here:" in text
    for item in ("AdamW", "1e-4", "OneCycleLR, 10 % warm-up, cosine", "width / depth / heads", "weight decay",
                 "augmentation", "validation: skipped (val_fraction = 0)"):
        assert item in text, item
    assert "overridden on the command line: batch_size=2, epochs=1, preset='tiny'" in text
    args = json.loads((out / "config.json").read_text())["args"]
    assert args["lr"] == 1e-4 and args["warmup_pct"] == 0.1 and args["loss_space"] == "metric"
    assert args["augment"] == [] and args["confidence_loss"] is True and args["val_fraction"] == 0.0
    assert args["huber_delta"] == 1.0 and args["variant"] == "aha"


def test_no_validation_hold_out_unless_asked(dataset, tmp_path):
    import argparse

    from omnibench.cli import train as train_cli
    from omnibench.cli.train import config_from_args
    from omnibench.errors import InputError
    from omnibench.train.loop import train

    res = train(_cfg(dataset, tmp_path / "a", epochs=1, val_fraction=0.0))
    assert res.validation.startswith("skipped") and res.steps == 2  # all 4 groups of both scenes trained on
    ap = argparse.ArgumentParser()
    train_cli.register(ap.add_subparsers())
    cfg = config_from_args(ap.parse_args(["train", "--data", str(dataset), "--out", "x"]))
    assert cfg.val_fraction == 0.0 and cfg.augment == ("mirror", "color") and cfg.preset == "tiny"
    cfg = config_from_args(ap.parse_args(["train", "--data", str(dataset), "--out", "x", "--val-fraction", "0.5"]))
    assert cfg.val_fraction == 0.5
    with pytest.raises(InputError, match="val_fraction"):
        train(_cfg(dataset, tmp_path / "b", val_fraction=1.0))


class _OneByOne(torch.utils.data.Dataset):
    """The training items one ``__getitem__`` at a time (no batched reads): the loader stacks them."""

    def __init__(self, path):
        from omnibench.data import OmniDataset

        self.ds = OmniDataset(path, image_dtype="uint8")

    def __len__(self):
        return len(self.ds)

    def __getitem__(self, i):
        return self.ds[i]


@pytest.mark.parametrize("workers", [0, 1])
def test_batched_reads_train_the_weights_of_item_by_item_reads(dataset, tmp_path, workers, one_torch_thread):
    from safetensors.torch import load_file

    from omnibench.train.loop import train

    kw = dict(epochs=1, val_fraction=0.0, num_workers=workers)
    train(_cfg(dataset, tmp_path / "batched", **kw))
    train(_cfg(dataset, tmp_path / "single", **kw), datasets=(_OneByOne(dataset), None))
    a, b = load_file(tmp_path / "batched" / "last.safetensors"), load_file(tmp_path / "single" / "last.safetensors")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
