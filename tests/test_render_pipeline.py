"""``omnibench render`` end to end on tiny demo renders: determinism across workers and executors,
kill -9 + resume, truncated shards, failing scenes, plain-tool readability and exact depth cells."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from omnibench.cli import main as cli
from omnibench.data import codecs
from omnibench.data.manifest import load_manifest
from omnibench.generate.job import RenderJob
from omnibench.generate.pipeline import render_dataset
from omnibench.generate.plan import groups_for, plan_render
from omnibench.generate.presets import PRESETS
from omnibench.data.reader import open_dataset
from omnibench.data.schema import META_CONFIG, META_SHARD
from omnibench.generate.shard_builder import group_seed

SCENES = "demo:0,demo:1"
BASE = ["--scenes", SCENES, "--groups-per-scene", "3", "--height", "32", "--seed", "5", "--no-progress"]


def render(out, *extra):
    return cli(["render", *BASE, "--out", str(out), *extra])


def decoded(path):
    """{group_id: (rgb [S,H,W,3], depth [S,H,W], T_world_cam [S,4,4], fov, split, seed)} of a dataset."""
    out = {}
    for g in open_dataset(path):
        out[g.group_id] = (np.stack([v.rgb for v in g.views]), np.stack([v.depth for v in g.views]),
                           g.T_world_cam, g.fov_deg, g.split, g.seed)
    return out


def assert_same_data(a, b):
    assert sorted(a) == sorted(b)
    for gid in a:
        for x, y in zip(a[gid], b[gid]):
            if isinstance(x, np.ndarray):
                np.testing.assert_array_equal(x, y, err_msg=gid)
            else:
                assert x == y, gid


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "ds"
    assert render(out, "--groups-per-shard", "2") == 0
    return out


@pytest.fixture(scope="module")
def reference_data(reference):
    return decoded(reference)


def shard_hashes(path):
    return {n: s["sha256"] for n, s in load_manifest(path)["shards"].items()}


def test_reference_layout_and_manifest(reference, reference_data):
    m = load_manifest(reference)
    assert sorted(m["shards"]) == ["demo_0000-00000.parquet", "demo_0000-00001.parquet",
                                   "demo_0001-00000.parquet", "demo_0001-00001.parquet"]
    assert m["complete"] and m["counts"]["groups"] == 6 and m["failed_scenes"] == []
    assert m["config"]["height"] == 32 and m["config"]["width"] == 64 and m["config"]["seed"] == 5
    assert "omnibench" in m["versions"] and "pyarrow" in m["versions"]
    assert sorted(reference_data) == [f"demo_000{s}/{i}" for s in (0, 1) for i in range(3)]
    for gid, (rgb, depth, T, fov, split, seed) in reference_data.items():
        scene, idx = gid.split("/")
        assert rgb.shape == (4, 32, 64, 3) and depth.shape == (4, 32, 64) and T.shape == (4, 4, 4)
        assert split == "train"  # demo:0 and demo:1 are train scenes
        assert seed == group_seed(5, scene, int(idx))
        assert all(160.0 <= f <= 360.0 for f in fov)
        assert (depth > 0).mean() > 0.9  # closed rooms: nearly every ray hits


def test_two_workers_and_ray_give_identical_data(tmp_path, reference, reference_data):
    two = tmp_path / "two"
    assert render(two, "--groups-per-shard", "2", "--workers", "2") == 0
    assert_same_data(decoded(two), reference_data)
    assert shard_hashes(two) == shard_hashes(reference)  # same bytes, not only same pixels
    ray = tmp_path / "ray"
    assert render(ray, "--groups-per-shard", "2", "--executor", "ray", "--workers", "2") == 0
    assert_same_data(decoded(ray), reference_data)
    assert shard_hashes(ray) == shard_hashes(reference)


def _children(pid):
    kids = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            kids.update(int(x) for x in (task / "children").read_text().split())
        except OSError:
            pass
    return kids


def _alive(pid):
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def test_kill_minus_9_then_resume_matches_uninterrupted(tmp_path, reference_data):
    out = tmp_path / "killed"
    # one group per shard: 6 shards, so the kill lands with most of them still to do; each commit
    # waits 0.5 s (fault hook) so the run cannot finish between the poll below and the kill
    cmd = [sys.executable, "-m", "omnibench", "render", *BASE, "--out", str(out), "--groups-per-shard", "1",
           "--workers", "2"]
    env = {**os.environ, "OMNIBENCH_FAULT": "delay:shard-committed"}
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    workers = set()
    deadline = time.time() + 120
    try:
        while time.time() < deadline:
            if proc.poll() is None:
                workers |= _children(proc.pid)
            m = load_manifest(out) if (out / "manifest.json").exists() else None
            if m and m["shards"]:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "render finished before it could be killed"
        workers |= _children(proc.pid)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert workers, "the pool had no worker processes"
    t0 = time.time()
    while any(_alive(w) for w in workers) and time.time() - t0 < 15:
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers), "render workers outlived the killed main process"
    m = load_manifest(out)
    assert 1 <= len(m["shards"]) < 6 and not m["complete"]
    finished = {p.name for p in (out / "shards").iterdir() if p.name.endswith(".parquet")}
    assert set(m["shards"]) <= finished
    # a kill between a shard's rename and the manifest rewrite leaves that one shard unlisted (the
    # main process commits one shard at a time); it must be complete and this run's, and is adopted
    adopted = finished - set(m["shards"])
    assert len(adopted) <= 1
    for name in finished:  # every finished-looking file is complete
        assert pq.ParquetFile(out / "shards" / name).metadata.num_rows == 1
    for name in adopted:
        kv = pq.ParquetFile(out / "shards" / name).schema_arrow.metadata
        assert kv[META_SHARD].decode() == name and kv[META_CONFIG].decode() == m["config_sha256"]

    summary = render_dataset(RenderJob.from_options(out=str(out), scenes=SCENES, groups_per_scene=3, height=32, seed=5,
                                                    groups_per_shard=1))
    assert summary.ok and summary.shards_reused == len(m["shards"]) + len(adopted)
    assert summary.shards_reused + summary.shards_rendered == 6
    assert not [p for p in (out / "shards").iterdir() if not p.name.endswith(".parquet")]  # no stale temps
    assert load_manifest(out)["complete"]
    # identical to the uninterrupted run (which even used another shard size)
    assert_same_data(decoded(out), reference_data)


def test_kill_between_shard_rename_and_manifest_adopts_the_shard(tmp_path, reference_data):
    """Deterministic: the fault hook parks the render right after a shard's rename and before the
    manifest lists it; kill -9 there, then resume adopts exactly that shard."""
    out = tmp_path / "window"
    marker = tmp_path / "paused"
    env = {**os.environ, "OMNIBENCH_FAULT": "pause:shard-renamed", "OMNIBENCH_FAULT_MARKER": str(marker)}
    cmd = [sys.executable, "-m", "omnibench", "render", *BASE, "--out", str(out), "--groups-per-shard", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    try:
        deadline = time.time() + 120
        while not marker.exists() and proc.poll() is None and time.time() < deadline:
            time.sleep(0.05)
        assert marker.exists(), f"render never reached the fault point: {proc.stderr.read().decode()[-2000:]}"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stderr.close()
    m = load_manifest(out)
    finished = {p.name for p in (out / "shards").iterdir() if p.name.endswith(".parquet")}
    assert m["shards"] == {} and finished == {"demo_0000-00000.parquet"}  # renamed, not yet listed
    summary = render_dataset(RenderJob.from_options(out=str(out), scenes=SCENES, groups_per_scene=3, height=32, seed=5,
                                                    groups_per_shard=1))
    assert summary.ok and summary.shards_reused == 1 and summary.shards_rendered == 5
    assert summary.rerendered == []
    assert_same_data(decoded(out), reference_data)


def test_truncated_shard_is_detected_and_rerendered(tmp_path, reference, capsys):
    ds = tmp_path / "ds"
    shutil.copytree(reference, ds)
    victim = ds / "shards" / "demo_0001-00000.parquet"
    good = victim.read_bytes()
    victim.write_bytes(good[: len(good) // 2])
    capsys.readouterr()
    assert cli(["verify", "--data", str(ds)]) == 1
    out = capsys.readouterr().out
    assert "CORRUPT demo_0001-00000.parquet" in out and out.count("CORRUPT") == 1
    assert render(ds, "--groups-per-shard", "2") == 0
    assert "re-rendered 1 damaged shard(s): demo_0001-00000.parquet" in capsys.readouterr().out
    assert victim.read_bytes() == good
    assert cli(["verify", "--data", str(ds)]) == 0


def test_failing_scene_is_recorded_and_others_are_written(tmp_path, capsys):
    bad = tmp_path / "broken.ply"
    bad.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")  # truncated PLY
    out = tmp_path / "ds"
    rc = cli(["render", "--scenes", f"demo:0,mesh:{bad},demo:1", "--groups-per-scene", "1", "--height", "32",
              "--out", str(out), "--no-progress"])
    assert rc == 1
    text = capsys.readouterr().out
    assert "FAILED 1 scene(s)" in text
    m = load_manifest(out)
    assert [f["scene_id"] for f in m["failed_scenes"]] == ["broken"]
    assert m["failed_scenes"][0]["error"]
    assert sorted(m["shards"]) == ["demo_0000-00000.parquet", "demo_0001-00000.parquet"]
    assert {s["scene_id"]: s["status"] for s in m["scenes"]} == {"demo_0000": "done", "broken": "failed",
                                                                "demo_0001": "done"}
    assert len(open_dataset(out)) == 2
    assert cli(["verify", "--data", str(out)]) == 1  # the failed scene's shard is missing
    assert "MISSING broken-00000.parquet" in capsys.readouterr().out


def test_depth_cells_equal_the_renderers_arrays(tmp_path):
    """float32 cells decode (plain OpenEXR, from files) to exactly what the renderer returned;
    half cells within half precision. Shards open with plain pyarrow, pandas and DuckDB."""
    import duckdb
    import OpenEXR
    import pandas as pd

    from omnibench.render import make_renderer
    from omnibench.render.base import RenderConfig
    from omnibench.rigs import load_rig, sample_group_poses
    from omnibench.rigs.raycast import caster_for_renderer
    from omnibench.scenes.spec import parse_scene_spec

    ref = parse_scene_spec("demo:1")[0]
    scene = ref.load()
    renderer = make_renderer("mitsuba", scene)
    rig = load_rig("random")
    for dtype in ("float32", "half"):
        out = tmp_path / dtype
        assert cli(["render", "--scenes", "demo:1", "--groups-per-scene", "1", "--height", "32", "--seed", "3",
                    "--depth-dtype", dtype, "--out", str(out), "--no-progress"]) == 0
        df = pd.read_parquet(out / "shards")
        assert list(df["group_id"]) == [f"{ref.scene_id}/0"]
        tbl = pq.read_table(out / "shards")
        assert tbl.num_rows == 1 and tbl.column("depth").type.value_type == pa.large_binary()
        n = duckdb.sql(f"SELECT count(*), sum(num_views) FROM read_parquet('{out}/shards/*.parquet')").fetchall()[0]
        assert n == (1, 4)
        for _, row in df.iterrows():
            seed = group_seed(3, ref.scene_id, int(row["group_id"].split("/")[1]))
            poses = sample_group_poses(scene, rig, seed, caster=caster_for_renderer(renderer))
            np.testing.assert_array_equal(np.asarray(row["T_world_cam"]).reshape(-1, 4, 4), poses.T_world_cam)
            views = renderer.render(list(poses.T_world_cam), RenderConfig(height=32), seed=seed)
            for k, v in enumerate(views):
                p = tmp_path / f"{dtype}_{k}.exr"
                p.write_bytes(row["depth"][k])
                px = OpenEXR.File(str(p), separate_channels=True).channels()["Z"].pixels
                if dtype == "float32":
                    assert px.dtype == np.float32
                    np.testing.assert_array_equal(px, v.depth)
                else:
                    assert px.dtype == np.float16
                    err = np.abs(px.astype(np.float32) - v.depth)
                    assert np.all(err <= codecs.half_quantization_bound(v.depth) + 1e-12)
                np.testing.assert_array_equal(codecs.decode_png(row["rgb"][k]["bytes"]), v.rgb)
    renderer.close()


def test_dry_run_plans_without_writing(tmp_path, capsys):
    out = tmp_path / "dry"
    assert render(out, "--dry-run", "--groups-per-shard", "2") == 0
    text = capsys.readouterr().out
    assert "2 scenes, 6 groups, 4 shards" in text and "estimated size" in text and "CPU time" in text
    assert not out.exists()


def test_other_config_in_same_folder_is_refused(reference, capsys):
    assert render(reference, "--groups-per-shard", "2", "--seed", "6") == 2
    assert "different config" in capsys.readouterr().err


def test_presets_match_the_paper_counts(capsys):
    from omnibench.rigs import load_rig

    assert cli(["render", "--list-presets"]) == 0
    text = capsys.readouterr().out
    for name in ("hm3d-train", "hm3d-test", "s2d3ds-zeroshot", "demo-train", "demo-test"):
        assert name in text
    train = PRESETS["hm3d-train"].fields
    assert abs(800 * train["groups_per_scene"] - 421_127) / 421_127 < 0.002
    test = PRESETS["hm3d-test"].fields
    assert abs(200 * test["groups_per_scene"] - 52_484) / 52_484 < 0.002
    s2 = PRESETS["s2d3ds-zeroshot"]
    job = RenderJob.from_options(out="x", scenes="demo:0", groups_per_scene=s2.fields["groups_per_scene"],
                                 groups_by_scene_suffix=s2.groups_by_scene_suffix)
    areas = ["area_1", "area_2", "area_3", "area_4", "area_5a", "area_5b", "area_6"]
    assert sum(groups_for(job, f"s2d3ds/{a}") for a in areas) == 6000
    assert s2.fields["rig"] == "s2d3ds-ring" and train["rig"] == "random" and train["height"] == 320
    assert PRESETS["hm3d-test"].fields["rig"] == "random"  # the paper's SO(3) rig; only the demo is upright
    plan = plan_render(RenderJob.from_options(out="x", preset="demo-test"))
    assert len(plan.scenes) == 8 and plan.num_groups == 32 and {s.split for s in plan.scenes} == {"test"}
    plan = plan_render(RenderJob.from_options(out="x", preset="demo-train"))
    assert len(plan.scenes) == 128 and plan.num_groups == 1024 and {s.split for s in plan.scenes} == {"train"}
    assert not {s.scene_id for s in plan.scenes} & {s.scene_id for s in plan_render(
        RenderJob.from_options(out="x", preset="demo-test")).scenes}
    for name in ("demo-train", "demo-test"):
        f = PRESETS[name].fields
        assert f["rig"] == "random-level" and f["height"] == 64
        assert load_rig(f["rig"]).params["rotation"] == "level"


def test_shard_renamed_but_not_recorded_is_adopted_after_checking(tmp_path, reference):
    """The main process can die between renaming a shard and rewriting the manifest: the re-run
    keeps such a file only when its footer names this config and shard; a foreign file is replaced."""
    ds = tmp_path / "ds"
    shutil.copytree(reference, ds)
    m = json.loads((ds / "manifest.json").read_text())
    del m["shards"]["demo_0000-00001.parquet"]
    del m["shards"]["demo_0001-00001.parquet"]
    (ds / "manifest.json").write_text(json.dumps(m))
    foreign = ds / "shards" / "demo_0001-00001.parquet"
    foreign.write_bytes((ds / "shards" / "demo_0000-00001.parquet").read_bytes())  # right size class, wrong shard
    s = render_dataset(RenderJob.from_options(out=str(ds), scenes=SCENES, groups_per_scene=3, height=32, seed=5,
                                              groups_per_shard=2))
    assert s.ok and s.shards_rendered == 1 and s.rerendered == ["demo_0001-00001.parquet"]
    assert shard_hashes(ds) == shard_hashes(reference)


def test_cli_defaults_are_the_job_records_and_options_beat_the_preset(tmp_path, capsys):
    """The CLI declares no default of its own: a bare command plans exactly the dataclasses' job;
    a given option beats the preset's value, which beats the default."""
    import dataclasses

    from omnibench.errors import InputError
    from omnibench.render.base import RenderConfig

    out = str(tmp_path / "x")
    assert cli(["render", "--scenes", "demo:0", "--groups-per-scene", "1", "--out", out, "--dry-run", "--json"]) == 0
    planned = json.loads(capsys.readouterr().out)["job"]
    expected = json.loads(json.dumps(dataclasses.asdict(RenderJob(out=out, scenes="demo:0", groups_per_scene=1))))
    assert planned == expected and planned["render"] == dataclasses.asdict(RenderConfig())
    assert RenderJob.from_options(out, preset="demo-test").render.height == PRESETS["demo-test"].fields["height"]
    job = RenderJob.from_options(out, preset="demo-test", height=32, spp=2)
    assert job.render == RenderConfig(height=32, spp=2) and job.rig == PRESETS["demo-test"].fields["rig"]
    with pytest.raises(InputError, match="unknown render option"):
        RenderJob.from_options(out, scenes="demo:0", groups_per_scene=1, hieght=32)
