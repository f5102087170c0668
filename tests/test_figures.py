"""Figures: error-map colours, panel PNGs and the fused PLY (read back with trimesh)."""

import numpy as np
import pytest
from test_eval_harness import GTOracle, gt_stack, make_group, reader_of, write_dataset

from omnibench.eval.figures import DARK_BLUE, NO_PRED_GREY, colorize_depth, error_map
from omnibench.eval.runner import run_eval
from omnibench.eval.protocol import EvalConfig
from omnibench.geometry.erp import ray_grid


def test_error_map_colours():
    gt = np.array([[1.0, 1.0, 1.0, 0.0]])
    pred = np.array([[1.2, 3.0, 0.0, 1.0]])
    e = error_map(pred, gt)
    assert (e[0, 0] == DARK_BLUE).all()  # δ < 1.25
    assert not (e[0, 1] == DARK_BLUE).all() and e[0, 1, 0] > 200  # large error: red
    assert (e[0, 2] == NO_PRED_GREY).all()  # GT valid, not predicted
    assert (e[0, 3] == 0).all()  # no GT


def test_colorize_depth_marks_invalid_black():
    d = np.array([[0.0, 1.0, 5.0, np.nan]])
    c = colorize_depth(d, 1.0, 5.0)
    assert (c[0, 0] == 0).all() and (c[0, 3] == 0).all()
    assert not (c[0, 1] == c[0, 2]).all()


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("ds"), [make_group("a", 0), make_group("a", 1, offset=(0.3, 0, 0))])


def test_eval_figures_and_ply(dataset, tmp_path):
    trimesh = pytest.importorskip("trimesh")
    from omnibench.data.codecs import decode_png

    r = reader_of(dataset)
    res, _ = run_eval(None, dataset, tmp_path / "o", EvalConfig(), {}, methods={"m": GTOracle(r, 1.1)},
                      figures=1, export_ply=True)
    assert len(res.figures) == 1 and len(res.point_clouds) == 1
    img = decode_png(res.figures[0].read_bytes())
    assert img.shape[0] > 200 and img.shape[1] > 4 * 256
    # the error panels of a 1.1x prediction are all δ<1.25 -> a lot of pure dark blue
    assert (img == DARK_BLUE).all(-1).sum() > 4 * 100
    cloud = trimesh.load(res.point_clouds[0])
    gt0 = gt_stack(r[0])[0]
    H, W = gt0.shape
    assert len(cloud.vertices) == H * W  # the fused ring covers every pixel
    # the points are the fused range along view 0's rays: their norms match 1.1 x GT range
    norms = np.sort(np.linalg.norm(cloud.vertices, axis=1))
    assert np.allclose(norms, np.sort((gt0 * 1.1).ravel()), rtol=1e-5)
    expect = (ray_grid(H) * (gt0 * 1.1)[..., None]).reshape(-1, 3)
    assert np.allclose(np.sort(cloud.vertices[:, 2]), np.sort(expect[:, 2]), atol=1e-5)
    # a second run reuses everything and keeps the figure
    res2, _ = run_eval(None, dataset, tmp_path / "o", EvalConfig(), {}, methods={"m": GTOracle(r, 1.1)}, figures=1)
    assert res2.n_groups_computed == 0 and res.figures[0].exists()


def test_figures_cli(dataset, tmp_path):
    from omnibench.cli import main
    from omnibench.methods.base import MethodOutput
    from omnibench.methods.predictions import save_method_output

    r = reader_of(dataset)
    for g in r.iter_groups():
        save_method_output(tmp_path / "p", g.group_id, MethodOutput(depth=gt_stack(g) * np.float32(0.7)))
    assert main(["figures", "--method", "predictions", "--pred-dir", str(tmp_path / "p"), "--data", str(dataset),
                 "--figures", "2", "--out", str(tmp_path / "figs")]) == 0
    pngs = sorted((tmp_path / "figs" / "figures").glob("*.png"))
    assert [p.name for p in pngs] == ["a__0.png", "a__1.png"]
