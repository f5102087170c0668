"""docs/extending.md's worked example runs: a plugin found only through its entry points adds a scene
source, a renderer, a method and a metric, used through ``omnibench render`` and ``omnibench eval``.

The plugin (docs/examples/boxroom_plugin) is put on ``sys.path`` as an unpacked distribution: its
package plus ``NAME.dist-info/METADATA`` and an ``entry_points.txt`` written from its own
pyproject.toml, which is all ``importlib.metadata`` needs. Numbers are checked against hand-computed
ones: the range from a point inside an axis-aligned box to its walls, and AbsRel / SqRel of a
constant prediction computed with numpy from the rendered ground truth.
"""

from __future__ import annotations

import csv
import shutil
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from omnibench.cli import main
from omnibench.data import open_dataset
from omnibench.errors import OmnibenchError
from omnibench.geometry.erp import fov_mask, ray_grid

EXAMPLE = Path(__file__).resolve().parents[1] / "docs" / "examples" / "boxroom_plugin"
ROOM = (4.0, 3.0, 2.5)
SPEC = "boxroom:4x3x2.5"


def _install_unpacked(site: Path) -> None:
    """The example as an installed distribution in ``site``, entry points taken from its pyproject."""
    shutil.copytree(EXAMPLE / "omnibench_boxroom", site / "omnibench_boxroom")
    project = tomllib.loads((EXAMPLE / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    info = site / "omnibench_boxroom-0.1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {project['name']}\nVersion: {project['version']}\n")
    lines = []
    for group, eps in project["entry-points"].items():
        lines.append(f"[{group}]")
        lines += [f"{name} = {value}" for name, value in eps.items()]
        lines.append("")
    (info / "entry_points.txt").write_text("\n".join(lines))


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    pytest.importorskip("rtree")  # trimesh's ray queries need it (the example's dependency)
    site = tmp_path / "site"
    site.mkdir()
    _install_unpacked(site)
    monkeypatch.syspath_prepend(str(site))
    yield site
    for name in [m for m in sys.modules if m == "omnibench_boxroom" or m.startswith("omnibench_boxroom.")]:
        del sys.modules[name]


def _box_range(T_world_cam: np.ndarray, height: int) -> np.ndarray:
    """[H, W] range from the camera centre to the inside of the box [0, L] x [0, W] x [0, H] along each
    ERP ray: the smallest positive t where a coordinate reaches its bound."""
    d = ray_grid(height, 2 * height, dtype=np.float64) @ T_world_cam[:3, :3].T
    o = T_world_cam[:3, 3]
    hi = np.asarray(ROOM)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d > 0, (hi - o) / d, np.where(d < 0, (0.0 - o) / d, np.inf))
    return t.min(axis=-1)


def _depths(path: Path):
    return [(g, v) for g in open_dataset(path).iter_groups() for v in g.views]


def test_plugin_without_its_path_is_unknown():
    from omnibench.methods.registry import available_methods
    from omnibench.scenes.sources import available_scene_sources

    assert "constant" not in available_methods() and "boxroom" not in available_scene_sources()
    with pytest.raises(OmnibenchError, match=r"unknown method 'constant'; available: .*sgbm"):
        from omnibench.methods import build_method

        build_method("constant")


def test_plugin_scene_source_renderer_method_and_metric(plugin, tmp_path, capsys):
    from omnibench.eval.metrics import metric_keys
    from omnibench.methods.registry import available_methods
    from omnibench.render.registry import available_renderers
    from omnibench.scenes.sources import available_scene_sources

    # discovered at use: the registries were read before the plugin joined sys.path
    assert "boxroom" in available_scene_sources() and "raycast" in available_renderers()
    assert available_methods()["constant"].label == "Constant"  # the decorator's metadata survives
    assert metric_keys()[-1] == "sq_rel"

    assert main(["scenes", "list", f"{SPEC},demo:3"]) == 0
    assert "boxroom_4x3x2.5" in capsys.readouterr().out

    h = 16
    data = tmp_path / "mitsuba"
    assert main(["render", "--scenes", SPEC, "--groups-per-scene", "2", "--height", str(h), "--out", str(data),
                 "--depth-dtype", "float32", "--no-progress"]) == 0
    views = _depths(data)
    assert len(views) >= 2
    for _, v in views:
        want = _box_range(v.T_world_cam, h)
        assert v.valid.all()  # a closed room: every ray hits
        rel = np.abs(v.depth - want) / want
        assert np.median(rel) < 1e-3 and np.mean(rel < 1e-2) > 0.97

    # the plugin renderer on the same plan: same poses (seeds), independent ray casting
    cast = tmp_path / "raycast"
    assert main(["render", "--scenes", SPEC, "--groups-per-scene", "2", "--height", str(h), "--out", str(cast),
                 "--depth-dtype", "float32", "--renderer", "raycast", "--no-progress"]) == 0
    for (_, a), (g, b) in zip(views, _depths(cast)):
        assert g.renderer == "raycast"
        np.testing.assert_allclose(b.T_world_cam, a.T_world_cam)
        assert b.valid.all()
        np.testing.assert_allclose(b.depth, _box_range(b.T_world_cam, h), rtol=1e-4)

    out = tmp_path / "eval"
    c = 2.0
    assert main(["eval", "--method", "constant", "--option", f"range={c}", "--data", str(data), "--mode", "per-view",
                 "--out", str(out), "--leaderboard", str(tmp_path / "lb.csv")]) == 0
    with open(out / "per_group.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(views)
    by_key = {(r["group_id"], r["view"]): r for r in rows}
    for g, v in views:
        k = next(i for i, w in enumerate(g.views) if w is v)
        m = fov_mask(h, v.fov_deg, 2 * h) & (v.depth > 0)
        D = v.depth[m].astype(np.float64)
        r = by_key[(g.group_id, str(k))]
        assert float(r["abs_rel"]) == pytest.approx(np.mean(np.abs(c - D) / (D + 1e-6)), rel=1e-9)  # eps 1e-6
        assert float(r["sq_rel"]) == pytest.approx(np.mean((c - D) ** 2 / D), rel=1e-9)
    with open(tmp_path / "lb.csv", newline="") as f:
        lb = list(csv.DictReader(f))
    assert lb[0]["method"] == "constant" and lb[0]["sq_rel"] and lb[0]["variant"] == "2 m"

    # the plugin's options are declared on its registry entry: checked like a built-in's
    capsys.readouterr()
    for option, why in (("rnage=2", "its settings: range (float, > 0 m)"), ("range=-1", "> 0 m")):
        assert main(["eval", "--method", "constant", "--option", option, "--data", str(data),
                     "--out", str(tmp_path / "eval-bad"), "--no-leaderboard"]) == 2
        err = capsys.readouterr().err
        assert why in err and "Traceback" not in err


def test_broken_plugins_do_not_break_the_others(tmp_path, monkeypatch):
    from omnibench.methods import build_method
    from omnibench.methods.registry import METHODS, available_methods

    site = tmp_path / "site"
    info = site / "omnibench_broken-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: omnibench-broken\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[omnibench.methods]\nghost = omnibench_no_such_module:build\n"
                                           "sgbm = json:dumps\n")
    monkeypatch.syspath_prepend(str(site))
    assert "ghost" not in available_methods()
    assert available_methods()["sgbm"].origin == "omnibench.methods.sgbm"  # the built-in keeps its name
    with pytest.raises(OmnibenchError, match=r"method 'ghost': .*omnibench_no_such_module.* failed to load"):
        build_method("ghost")
    assert "already registered" in METHODS.problems()["sgbm"]
