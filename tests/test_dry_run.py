"""``render --dry-run`` checks what the render would fail on and estimates what it would write.

Byte estimates are compared with the size the real render writes (shards + manifest) for demo
scenes and for small textured mesh scenes (the closed rooms of ``benchmarks/synthetic_scenes.py``)
at heights and group counts other than the ones the constants were measured at.
"""

from __future__ import annotations

import json
import shutil
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from omnibench.cli import main as cli
from omnibench.errors import InputError
from omnibench.generate import dryrun
from omnibench.generate.dryrun import DryRunPlan, dry_run
from omnibench.generate.job import RenderJob
from omnibench.generate.plan import plan_render
from omnibench.scenes.sources import scene_source
from omnibench.scenes.spec import parse_scene_spec

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import synthetic_scenes as ss  # noqa: E402


@pytest.fixture(scope="module")
def rooms(tmp_path_factory):
    d = tmp_path_factory.mktemp("dry_rooms")
    glb = ss.hm3d_like_glb(d, replace(ss.HM3D_LAYOUT, quads=5, texture_size=96))
    obj = ss.s2d3ds_like_obj(d, replace(ss.S2D3DS_LAYOUT, quads=3, texture_size=256, floor_grid=(3, 2),
                                        wall_cols=(3, 2), wall_rows=1))
    return {"glb": glb, "obj": obj, "folder": d}


def _written_bytes(out: Path) -> int:
    return sum(p.stat().st_size for p in out.rglob("*") if p.is_file())


@pytest.mark.parametrize("spec,height,groups", [("demo:3,demo:4", 48, 3), ("demo:5", 96, 2),
                                                ("glb", 40, 3), ("obj", 80, 2)])
def test_estimated_bytes_within_25_percent(rooms, tmp_path, spec, height, groups):
    spec = f"mesh:{rooms[spec]}" if spec in rooms else spec
    out = tmp_path / "ds"
    job = RenderJob.from_options(out=str(out), scenes=spec, groups_per_scene=groups, height=height)
    est = dry_run(plan_render(job))
    assert not out.exists()
    assert cli(["render", "--scenes", spec, "--groups-per-scene", str(groups), "--height", str(height),
                "--no-progress", "--out", str(out)]) == 0
    real = _written_bytes(out)
    assert abs(est.bytes - real) / real <= 0.25, (est.bytes, real)


def test_headers_match_the_loaded_scenes(rooms):
    for key in ("glb", "obj"):
        ref = parse_scene_spec(f"mesh:{rooms[key]}")[0]
        head = scene_source(ref.dataset).header_facts(ref)
        scene = ref.load()
        assert head.triangles == scene.num_triangles
        distinct = {id(m.texture): m.texture for m in scene.meshes if m.texture is not None}
        assert sorted(head.texture_sizes) == sorted(t.size for t in distinct.values())


def test_plan_is_a_dataclass_with_json(rooms, tmp_path):
    d = dry_run(plan_render(RenderJob.from_options(out=str(tmp_path / "x"), scenes=f"mesh:{rooms['glb']}",
                                                   groups_per_scene=2, height=32, texture_max_size=32)))
    assert isinstance(d, DryRunPlan)
    js = json.loads(json.dumps(d.to_dict()))
    assert js["num_groups"] == 2 and js["scenes"][0]["triangles"] == 40 * 2 * 25
    assert js["scenes"][0]["texel_bytes"] == 40 * 32 * 32 * 3   # --texture-max-size applied
    assert js["texture_max_size"] == 32


def test_memory_warning(rooms, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(dryrun, "machine_memory_bytes", lambda: 2 * 2 ** 30)
    args = ["render", "--scenes", f"mesh:{rooms['glb']}", "--groups-per-scene", "2", "--dry-run",
            "--out", str(tmp_path / "x")]
    assert cli([*args, "--workers", "1"]) == 0
    assert "WARNING" not in capsys.readouterr().out
    assert cli([*args, "--workers", "16"]) == 0
    text = capsys.readouterr().out
    assert "WARNING: --workers 16 x" in text and "exceeds this machine's 2.0 GB" in text
    assert not (tmp_path / "x").exists()


def _dry(spec: str, tmp_path, *extra) -> int:
    return cli(["render", "--scenes", spec, "--groups-per-scene", "1", "--dry-run", "--out",
                str(tmp_path / "x"), *extra])


def test_fails_on_what_the_render_would_fail_on(rooms, tmp_path, capsys):
    # a rig that does not load
    assert _dry("demo:0", tmp_path, "--rig", str(tmp_path / "no_such_rig.yaml")) != 0
    assert "no_such_rig" in capsys.readouterr().err
    # a missing texture of an OBJ
    bad = tmp_path / "bad_obj"
    shutil.copytree(rooms["folder"], bad, ignore=shutil.ignore_patterns("*.glb*"))
    (bad / "s2d3ds_like_textures" / "panel001.png").unlink()
    assert _dry(f"mesh:{bad / 's2d3ds_like.obj'}", tmp_path) != 0
    assert "panel001.png not found" in capsys.readouterr().err
    # a texture that is not an image
    (bad / "s2d3ds_like_textures" / "panel001.png").write_bytes(b"GIF-ish nonsense")
    assert _dry(f"mesh:{bad / 's2d3ds_like.obj'}", tmp_path) != 0
    assert "panel001.png" in capsys.readouterr().err
    # a GLB with a broken JSON chunk, a Basis texture, no triangles
    data = rooms["glb"].read_bytes()
    broken = tmp_path / "broken.glb"
    broken.write_bytes(data[:20] + b"{{{{" + data[24:])
    assert _dry(f"mesh:{broken}", tmp_path) != 0
    assert "malformed GLB JSON" in capsys.readouterr().err
    clen = int.from_bytes(data[12:16], "little")
    doc = json.loads(data[20:20 + clen])
    for name, edit, msg in [("basis.glb", lambda d: d.update(extensionsUsed=["KHR_texture_basisu"]), "Basis"),
                            ("empty.glb", lambda d: d.update(nodes=[]), "no triangles")]:
        d2 = json.loads(json.dumps(doc))
        edit(d2)
        js = json.dumps(d2).encode()
        js += b" " * ((-len(js)) % 4)
        rest = data[20 + clen:]
        f = tmp_path / name
        f.write_bytes(data[:8] + (12 + 8 + len(js) + len(rest)).to_bytes(4, "little")
                      + len(js).to_bytes(4, "little") + data[16:20] + js + rest)
        assert _dry(f"mesh:{f}", tmp_path) != 0
        assert msg in capsys.readouterr().err
        with pytest.raises(InputError):   # and loading it fails too
            parse_scene_spec(f"mesh:{f}")[0].load()
    assert not (tmp_path / "x").exists()


def test_procedural_scene_counts_are_marked_estimated(rooms, tmp_path, capsys):
    demo = plan_render(RenderJob.from_options(out=str(tmp_path / "x"), scenes="demo:2", groups_per_scene=1, height=16))
    (cost,) = dry_run(demo).scenes
    assert cost.estimated and dry_run(demo).scenes_estimated == 1
    # the estimate is the largest demo room's: not this room's count, and not below it
    real = parse_scene_spec("demo:2")[0].load().num_triangles
    assert cost.triangles != real and cost.triangles >= real
    mesh = f"mesh:{rooms['glb']}"
    args = ["render", "--groups-per-scene", "1", "--height", "16", "--dry-run", "--out", str(tmp_path / "y")]
    assert cli([*args, "--scenes", "demo:2"]) == 0
    text = capsys.readouterr().out
    assert "triangles≈11,000" in text and "(estimated)" in text and "header read" not in text
    assert cli([*args, "--scenes", mesh, "--json"]) == 0
    js = json.loads(capsys.readouterr().out)["estimate"]
    assert js["scenes_estimated"] == 0 and js["scenes"][0]["estimated"] is False
    assert cli([*args, "--scenes", mesh]) == 0
    text = capsys.readouterr().out
    assert "every scene file's header read and checked" in text and "≈" not in text.split("estimated size")[0]
