"""What researchers look at: colour bars in metres, per-panel scores, PLY headers and the ground-truth
cloud, OmniDataset's transform / world poses / unmasked colour, the runtime column and eval_config's
provenance. Checked against independent computations (metrics by hand, poses composed, PLY parsed)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from omnibench.eval.per_group import read_per_group
from omnibench.eval.runner import run_eval
from omnibench.eval.protocol import EvalConfig
from test_eval_harness import GTOracle, gt_stack, make_group, reader_of, write_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("ds"), [make_group("a", 0, radius=0.05),
                                                         make_group("b", 1, offset=(0.3, 0.1, 0), radius=0.05)])


# --------------------------------------------------------------------------- colour bars

def test_colour_bar_colours_read_back_to_metres():
    from omnibench.viz import colorize_depth, colour_bar, nice_ticks

    for log in (False, True):
        vmin, vmax = 0.7, 6.9
        bar = colour_bar(400, vmin, vmax, log=log, label="range (m)")
        label_w = 8 + 7 * len("range (m)")
        strip_w = 400 - label_w - 24
        row = bar[6, label_w:label_w + strip_w]
        ticks = nice_ticks(vmin, vmax, log)
        assert ticks[0] == vmin and ticks[-1] == vmax and ticks == sorted(ticks)
        for v in ticks:
            frac = math.log(v / vmin) / math.log(vmax / vmin) if log else (v - vmin) / (vmax - vmin)
            x = int(round(frac * (strip_w - 1)))
            expect = colorize_depth(np.array([[v]]), vmin, vmax, log)[0, 0]
            assert np.abs(row[x].astype(int) - expect.astype(int)).max() <= 12, (log, v)
    assert nice_ticks(0.7, 6.9)[1:-1] == [2, 4, 6]
    assert nice_ticks(0.39, 7.5, log=True)[1:-1] == [0.5, 1, 2, 5]


def test_figure_has_colour_bar_and_panel_scores(dataset, tmp_path):
    from omnibench.data.codecs import decode_png
    from omnibench.eval.figures import depth_range, panel_scores
    from omnibench.viz import colour_bar

    r = reader_of(dataset)
    gt = gt_stack(r[0])
    assert panel_scores(gt[0] * np.float32(1.1), gt[0]) == "AbsRel 0.100  d1 1.000"
    half = gt[0].copy()
    half[:, : half.shape[1] // 2] *= 2.0  # AbsRel 1 and delta1 miss on half of the pixels
    v = gt[0] > 0
    absrel = float(np.mean(np.abs(half[v] - gt[0][v]) / gt[0][v]))
    assert panel_scores(half, gt[0]).startswith(f"AbsRel {absrel:.3f}  d1 {np.mean((half[v] / gt[0][v]) < 1.25):.3f}")
    assert panel_scores(np.zeros_like(gt[0]), gt[0]) == "no overlap"
    res, _ = run_eval(None, dataset, tmp_path / "o", EvalConfig(), {}, methods={"m": GTOracle(r, 1.1)}, figures=1)
    img = decode_png(res.figures[0].read_bytes())
    vmin, vmax = depth_range(np.stack([np.where(x.valid, x.depth, 0) for x in r[0].views]))
    ncol = 4
    bar = colour_bar(min(150 + ncol * 260 - 8, 150 + 3 * 260), vmin, vmax)
    np.testing.assert_array_equal(img[24:24 + bar.shape[0], 4:4 + bar.shape[1]], bar)


# --------------------------------------------------------------------------- PLY

def _ply_header(path):
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    return data[:end].decode("ascii").splitlines(), data[end:]


def test_ply_headers_and_ground_truth_cloud(dataset, tmp_path):
    trimesh = pytest.importorskip("trimesh")
    from omnibench.geometry.erp import ray_grid

    r = reader_of(dataset)
    res, _ = run_eval(None, dataset, tmp_path / "o", EvalConfig(), {}, methods={"m": GTOracle(r, 1.1)},
                      figures=1, export_ply=True, ply_ground_truth=True)
    names = sorted(p.name for p in res.point_clouds)
    assert names == ["a__0_gt.ply", "a__0_m.ply"]
    for p in res.point_clouds:
        header, _ = _ply_header(p)
        comments = [h for h in header if h.startswith("comment ")]
        assert any("frame: view 0 camera frame, OpenCV" in c for c in comments)
        assert any("units: metres" in c for c in comments) and any("group: a/0" in c for c in comments)
        assert header[0] == "ply" and header[1].startswith("format binary_little_endian")
    assert any("method: m" in h for h in _ply_header(res.figures[0].parent / "a__0_m.ply")[0])
    gt_cloud = trimesh.load(res.figures[0].parent / "a__0_gt.ply")
    v0 = r[0].views[0]
    expect = (ray_grid(v0.height) * np.where(v0.valid, v0.depth, 0)[..., None])[v0.valid]
    np.testing.assert_allclose(gt_cloud.vertices, expect, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(gt_cloud.visual.vertex_colors)[:, :3], v0.rgb[v0.valid])


# --------------------------------------------------------------------------- OmniDataset

def _add_depth_one(item):
    item = dict(item)
    item["depth_plus_one"] = item["depth"] + 1
    return item


def test_omnidataset_transform_world_poses_and_unmasked_rgb(dataset):
    import torch

    from omnibench.data import OmniDataset
    from omnibench.errors import InputError

    r = reader_of(dataset)
    plain = OmniDataset(dataset)[1]
    assert "T_world_cam" not in plain and "images_unmasked" not in plain
    ds = OmniDataset(dataset, transform=_add_depth_one, world_poses=True, unmasked_rgb=True)
    item = ds[1]
    g = r[1]
    assert torch.equal(item["depth_plus_one"], item["depth"] + 1)
    assert item["T_world_cam"].dtype == torch.float64
    np.testing.assert_array_equal(item["T_world_cam"].numpy(), np.stack([v.T_world_cam for v in g.views]))
    # view-0-relative poses are the world poses composed: T_ref_cam = inv(T_world_cam0) T_world_cam
    Tw = item["T_world_cam"].numpy()
    rel = np.einsum("ij,sjk->sik", np.linalg.inv(Tw[0]), Tw)
    np.testing.assert_allclose(item["T_ref_cam"].numpy(), rel, atol=1e-5)
    full = np.stack([v.rgb for v in g.views]).transpose(0, 3, 1, 2) / 255.0
    np.testing.assert_allclose(item["images_unmasked"].numpy(), full, atol=1e-6)
    np.testing.assert_allclose(item["images"].numpy(), full * item["fov_mask"].numpy()[:, None], atol=1e-6)
    assert (item["images_unmasked"].numpy()[~np.broadcast_to(item["fov_mask"].numpy()[:, None],
                                                             full.shape)] > 0).any()
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=2)))
    assert batch["T_world_cam"].shape == (2, 4, 4, 4) and batch["images_unmasked"].shape[:2] == (2, 4)
    with pytest.raises(InputError, match="callable"):
        OmniDataset(dataset, transform="flip")


# --------------------------------------------------------------------------- per_group / eval_config

def test_runtime_column_files_without_it_and_config_provenance(dataset, tmp_path):
    import omnibench
    from omnibench.eval.per_group import legacy_per_group_columns, per_group_columns

    r = reader_of(dataset)
    out = tmp_path / "o"
    res, _ = run_eval(None, dataset, out, EvalConfig(), {}, methods={"m": GTOracle(r, 1.1)})
    rows = read_per_group(res.per_group_csv)
    assert all(x["runtime_s"] >= 0 and np.isfinite(x["runtime_s"]) for x in rows)
    header = res.per_group_csv.read_text().splitlines()[0].split(",")
    assert tuple(header) == per_group_columns() and header[-2:] == ["runtime_s", "scale"]
    cfg = json.loads((out / "eval_config.json").read_text())
    for key in ("created", "last_run"):
        assert cfg[key]["omnibench_version"] == omnibench.__version__
        assert cfg[key]["date"].endswith("+00:00") and "git_commit" in cfg[key]
    created = cfg["created"]
    # a file without the two run columns is read (runtime NaN) and resumed, not refused
    lines = res.per_group_csv.read_text().splitlines()
    n_short = len(legacy_per_group_columns())
    res.per_group_csv.write_text("\n".join(",".join(x.split(",")[:n_short]) for x in lines) + "\n")
    short = read_per_group(res.per_group_csv)
    assert len(short) == len(rows) and all(math.isnan(x["runtime_s"]) and x["scale"] == "" for x in short)
    res2, _ = run_eval(None, dataset, out, EvalConfig(), {}, methods={"m": GTOracle(r, 1.1)})
    assert res2.n_groups_computed == 0 and res2.summaries == res.summaries
    cfg2 = json.loads((out / "eval_config.json").read_text())
    assert cfg2["created"] == created and cfg2["last_run"]["date"] >= created["date"]
