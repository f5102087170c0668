"""Textures decoded on demand into the renderer's atlas give exactly what eagerly decoded arrays give.

The scenes are small versions of the paper-scale synthetic scenes (``benchmarks/synthetic_scenes.py``):
a GLB with embedded PNGs and an OBJ + MTL with external PNGs. The independent reference decodes
every texture with PIL directly from the file and hands the renderer plain arrays (what the loaders
did before textures became lazy).
"""

from __future__ import annotations

import io
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from omnibench.cli import main as cli
from omnibench.errors import InputError
from omnibench.render import RenderConfig
from omnibench.render.mitsuba_backend import MitsubaRenderer
from omnibench.render.mitsuba_import import import_mitsuba
from omnibench.render.texture_atlas import TexelAtlas, atlas_words
from omnibench.rigs import load_rig, sample_group_poses
from omnibench.rigs.raycast import caster_for_renderer
from omnibench.scenes.spec import parse_scene_spec
from omnibench.scenes.texture_image import TextureImage, fit_size, limit_scene_textures

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import synthetic_scenes as ss  # noqa: E402

SMALL_GLB = replace(ss.HM3D_LAYOUT, quads=6, texture_size=48)
SMALL_OBJ = replace(ss.S2D3DS_LAYOUT, quads=3, texture_size=40, floor_grid=(3, 2), wall_cols=(3, 2), wall_rows=1)


@pytest.fixture(scope="module")
def scene_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("paper_small")
    return {"glb": ss.hm3d_like_glb(d, SMALL_GLB), "obj": ss.s2d3ds_like_obj(d, SMALL_OBJ)}


def _eager_reference(scene, kind: str, path: Path):
    """The scene with every texture replaced by a PIL decode of its own image bytes."""
    if kind == "obj":
        for m in scene.meshes:
            tex_file = path.parent / f"{path.stem}_textures" / f"{m.name}.png"
            m.texture = np.asarray(Image.open(tex_file).convert("RGB"))
        return scene
    doc_len = int.from_bytes(path.read_bytes()[12:16], "little")
    doc = json.loads(path.read_bytes()[20:20 + doc_len])
    binary = path.read_bytes()[20 + doc_len + 8:]
    images = []
    for img in doc["images"]:
        bv = doc["bufferViews"][img["bufferView"]]
        blob = binary[bv["byteOffset"]: bv["byteOffset"] + bv["byteLength"]]
        images.append(np.asarray(Image.open(io.BytesIO(blob)).convert("RGB")))
    for m in scene.meshes:   # one material "panelK" per panel, image K
        m.texture = images[int(m.name.removeprefix("panel").split("#")[0])]
    return scene


def _views(scene, filt: str, height: int = 24):
    rig = load_rig("random")
    renderer = MitsubaRenderer(scene, texture_filter=filt)
    out = []
    for g in range(2):
        T = np.asarray(sample_group_poses(scene, rig, 7 + g, caster=caster_for_renderer(renderer)).T_world_cam)
        out.append(renderer.render([T[i] for i in range(len(T))], RenderConfig(height=height), seed=g))
    renderer.close()
    return out


@pytest.mark.parametrize("kind", ["glb", "obj"])
@pytest.mark.parametrize("filt", ["nearest", "bilinear"])
def test_lazy_textures_render_identically(scene_files, kind, filt):
    path = scene_files[kind]
    lazy = parse_scene_spec(f"mesh:{path}")[0].load()
    assert all(isinstance(m.texture, TextureImage) for m in lazy.meshes)   # nothing decoded at load
    eager = _eager_reference(parse_scene_spec(f"mesh:{path}")[0].load(), kind, path)
    assert all(isinstance(m.texture, np.ndarray) for m in eager.meshes)
    a, b = _views(lazy, filt), _views(eager, filt)
    textured = 0
    for ga, gb in zip(a, b):
        for va, vb in zip(ga, gb):
            assert np.array_equal(va.rgb, vb.rgb)
            assert np.array_equal(va.depth, vb.depth) and np.array_equal(va.valid, vb.valid)
            textured += len(np.unique(va.rgb.reshape(-1, 3), axis=0))
    assert textured > 100   # the textures really show (not one flat colour)


def test_scenes_with_lazy_textures_pickle(scene_files):
    import pickle

    for key in ("glb", "obj"):
        scene = parse_scene_spec(f"mesh:{scene_files[key]}")[0].load()
        back = pickle.loads(pickle.dumps(scene))
        assert np.array_equal(np.asarray(back.meshes[1].texture), np.asarray(scene.meshes[1].texture))


def test_texture_image_decodes_like_pil(scene_files):
    scene = parse_scene_spec(f"mesh:{scene_files['obj']}")[0].load()
    tex = scene.meshes[0].texture
    ref = np.asarray(Image.open(tex.label.removeprefix("texture file ")).convert("RGB"))
    assert tex.shape == ref.shape and np.array_equal(np.asarray(tex), ref)


def test_staged_scatter_path_matches_direct_view(scene_files):
    """The atlas holds every texture's RGB bytes at byte 3 x its (word-aligned) texel offset, both
    through the Dr.Jit array's own memory (LLVM) and through the staging + scatter path used elsewhere."""
    mi, dr = import_mitsuba()
    scene = parse_scene_spec(f"mesh:{scene_files['glb']}")[0].load()
    texs = [m.texture for m in scene.meshes][:7]
    texs[2] = np.asarray(texs[2])[:5, :7]            # odd sizes: textures end mid-word
    texs[4] = np.asarray(texs[4])[:3, :3, 0]         # a grey array
    offs, n = [], 0
    for t in texs:
        n = (n + 3) & ~3
        offs.append(n)
        n += int(np.prod(np.asarray(t).shape[:2]))
    jobs = list(zip(offs, texs))
    direct = TexelAtlas(mi, dr, n)
    direct.fill(jobs, threads=3)
    staged = TexelAtlas(mi, dr, n)
    staged._bytes = None
    staged.fill(jobs, threads=1)
    for atlas in (direct, staged):
        words = atlas.array.numpy()
        assert len(words) == atlas_words(n)
        raw = words.view(np.uint8)
        for off, t in jobs:
            rgb = np.asarray(t)
            rgb = np.repeat(rgb[..., None], 3, axis=2) if rgb.ndim == 2 else rgb
            assert np.array_equal(raw[3 * off:3 * off + rgb.size], rgb.reshape(-1))


def test_texture_max_size_area_filter(scene_files):
    scene = parse_scene_spec(f"mesh:{scene_files['glb']}")[0].load()
    full = np.asarray(scene.meshes[0].texture)
    limit_scene_textures(scene, 20)
    small = scene.meshes[0].texture
    assert small.shape == (20, 20, 3) and fit_size(48, 30, 20) == (20, 12) and fit_size(10, 8, 20) == (10, 8)
    box = np.asarray(Image.fromarray(full).resize((20, 20), Image.Resampling.BOX))
    assert np.array_equal(np.asarray(small), box)
    # arrays (procedural scenes) shrink the same way and stay shared between meshes
    demo = parse_scene_spec("demo:0")[0].load()
    before = {id(m.texture) for m in demo.meshes if m.texture is not None}
    limit_scene_textures(demo, 8)
    after = [m.texture for m in demo.meshes if m.texture is not None]
    assert all(max(t.shape[:2]) <= 8 for t in after) and len({id(t) for t in after}) <= len(before)


def test_texture_max_size_cli_records_it(scene_files, tmp_path, capsys):
    base = ["render", "--scenes", f"mesh:{scene_files['glb']}", "--groups-per-scene", "1", "--height", "16",
            "--no-progress"]
    assert cli([*base, "--out", str(tmp_path / "small"), "--texture-max-size", "8"]) == 0
    assert cli([*base, "--out", str(tmp_path / "full")]) == 0
    small = json.loads((tmp_path / "small" / "manifest.json").read_text())
    full = json.loads((tmp_path / "full" / "manifest.json").read_text())
    assert small["config"]["texture_max_size"] == 8 and "texture_max_size" not in full["config"]
    assert cli([*base, "--out", str(tmp_path / "bad"), "--texture-max-size", "0"]) != 0
    assert "--texture-max-size must be an integer >= 1" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_broken_texture_is_an_error_naming_it(scene_files, tmp_path):
    import shutil

    folder = tmp_path / "broken"
    shutil.copytree(scene_files["obj"].parent, folder, ignore=shutil.ignore_patterns("*.glb*"))
    tex = folder / "s2d3ds_like_textures" / "panel002.png"
    tex.write_bytes(tex.read_bytes()[:200])              # truncated: header fine, pixel data missing
    scene = parse_scene_spec(f"mesh:{folder / 's2d3ds_like.obj'}")[0].load()
    with pytest.raises(InputError, match="panel002.png"):
        MitsubaRenderer(scene)
    tex.write_bytes(b"not an image")
    with pytest.raises(InputError, match="panel002.png"):
        parse_scene_spec(f"mesh:{folder / 's2d3ds_like.obj'}")[0].load()


def test_colour_tables_give_each_face_its_corner_uvs_colours_and_texture():
    """Gathered the way the renderer's kernel gathers them (the face's vertices, their words, the
    face's mesh), the tables hold each face's corner UVs and texture, or its corner colours: checked
    against the meshes' own arrays, face by face."""
    from omnibench.render.texture_atlas import colour_tables
    from omnibench.scenes.base import SceneMesh

    rng = np.random.default_rng(4)

    def mesh(name, n, **kw):
        return SceneMesh(name=name, vertices=rng.normal(size=(n, 3)).astype(np.float32),
                         faces=rng.integers(0, n, (2 * n, 3)).astype(np.int32), **kw)

    tex = np.zeros((5, 7, 3), np.uint8)
    meshes = [mesh("textured", 6, uv=rng.random((6, 2)).astype(np.float32), texture=tex),
              mesh("coloured", 5, vertex_colors=rng.integers(0, 256, (5, 3)).astype(np.uint8)),
              mesh("plain", 4, base_color=np.array([10, 20, 30], np.uint8)),
              mesh("same texture", 3, uv=rng.random((3, 2)).astype(np.float32), texture=tex)]
    V, F, words, face_mesh, mesh_tex, textures, n_texels = colour_tables(meshes, "t")
    assert [off for off, _ in textures] == [0] and n_texels == 35   # the shared texture is stored once
    face = 0
    for k, m in enumerate(meshes):
        for f in np.asarray(m.faces):
            corners = words[F[face]]                                  # [3, 2] words of the face's vertices
            assert face_mesh[face] == k
            if m.texture is not None:
                assert np.array_equal(corners.view(np.float32), m.uv[f])
                assert tuple(mesh_tex[k]) == (0, 7 | (5 << 16))
            else:
                want = m.vertex_colors[f] if m.vertex_colors is not None else np.tile(m.base_color, (3, 1))
                got = np.stack([corners[:, 0] & 0xFF, (corners[:, 0] >> 8) & 0xFF, corners[:, 0] >> 16], 1)
                assert np.array_equal(got, want) and not corners[:, 1].any() and not mesh_tex[k].any()
            face += 1
    assert face == len(F)
    bad = mesh("short uv", 4, uv=np.zeros((3, 2), np.float32), texture=tex)
    with pytest.raises(InputError, match=r"'short uv'.*uv must be \[4, 2\]"):
        colour_tables([bad], "t")
