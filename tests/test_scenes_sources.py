"""Scene-file and dataset knowledge lives in the scene sources (``omnibench.scenes.sources.SceneSource``):
``mtllib`` is read in ``omnibench/scenes/obj.py`` only, no module outside ``omnibench/scenes/`` branches
on a built-in dataset name, a plugin source that defines only ``resolve``/``load`` gets every other
hook's default, and the built-ins answer the dry run, resume fingerprints, the dataset card and
the paper-table decision as written down here (paths and sizes from the fixtures that wrote the files)."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from omnibench.errors import InputError
from omnibench.scenes.sources import SCENE_SOURCES, SceneRef, SceneSource, available_scene_sources, scene_source
from omnibench.scenes.spec import parse_scene_spec
from scene_fixtures import quadrant_texture, unit_quad_glb, write_image, write_two_material_obj

PACKAGE = Path(__file__).resolve().parents[1] / "omnibench"
BUILTIN_DATASETS = ("demo", "mesh", "hm3d", "s2d3ds")


def _docstrings(tree: ast.AST) -> set[int]:
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                out.add(id(first.value))
    return out


def mtllib_literals(source: str) -> list[int]:
    """Lines of string/bytes literals (docstrings aside) that mention ``mtllib``."""
    tree = ast.parse(source)
    docs = _docstrings(tree)
    return [n.lineno for n in ast.walk(tree)
            if isinstance(n, ast.Constant) and isinstance(n.value, (str, bytes)) and id(n) not in docs
            and b"mtllib" in (n.value if isinstance(n.value, bytes) else n.value.encode()).lower()]


def _is_name(node: ast.AST) -> bool:
    return isinstance(node, ast.Constant) and node.value in BUILTIN_DATASETS


def dataset_branches(source: str) -> list[int]:
    """Lines that compare with, collect or key on a built-in dataset name: ``x == "hm3d"``,
    ``x in ("mesh", ...)``, ``kinds == {"s2d3ds"}``, a set literal holding one, a tuple/list holding
    two or more, a dict with two or more of them as keys, a ``match`` case on one."""
    hits = []
    for n in ast.walk(ast.parse(source)):
        if isinstance(n, ast.Compare):
            for side in [n.left, *n.comparators]:
                elts = side.elts if isinstance(side, (ast.Tuple, ast.List, ast.Set)) else [side]
                if any(_is_name(e) for e in elts):
                    hits.append(n.lineno)
        elif isinstance(n, ast.Set) and any(_is_name(e) for e in n.elts):
            hits.append(n.lineno)
        elif isinstance(n, (ast.Tuple, ast.List)) and sum(_is_name(e) for e in n.elts) >= 2:
            hits.append(n.lineno)
        elif isinstance(n, ast.Dict) and sum(k is not None and _is_name(k) for k in n.keys) >= 2:
            hits.append(n.lineno)
        elif isinstance(n, ast.MatchValue) and _is_name(n.value):
            hits.append(n.lineno)
    return sorted(set(hits))


def test_the_checkers_catch_what_they_look_for():
    assert dataset_branches('if r.dataset != "hm3d":\n    pass') == [1]
    assert dataset_branches('A = ("mesh", "hm3d", "s2d3ds")\nb = x in A') == [1]
    assert dataset_branches('x = set(d) - {"demo"}') == [1]
    assert dataset_branches('N = {"demo": "a", "hm3d": "b"}') == [1]
    assert dataset_branches('ok = kinds == {"s2d3ds"} and d in ("mesh",)') == [1]
    assert dataset_branches('match d:\n    case "demo":\n        pass') == [2]
    # not a dataset: a sub-command name, a Mitsuba scene dict's key, a message
    assert dataset_branches('p.add_parser("demo")\nmi.load_dict({"type": "scene", "mesh": m})\n'
                            'raise E(f"mesh {n}")') == []
    assert mtllib_literals('"""mtllib in a docstring"""\nR = re.compile(rb"^mtllib (.*)")\n'
                           'e = f"not found (mtllib in {p})"') == [2, 3]


def test_builtin_dataset_names_are_the_registered_builtins():
    assert set(BUILTIN_DATASETS) <= set(available_scene_sources())
    assert {m.rpartition(".")[2] for m in SCENE_SOURCES.builtins} == {
        "demo_source", "mesh_source", "hm3d", "s2d3ds"}


def test_mtllib_is_read_in_obj_py_only():
    offenders = {str(p.relative_to(PACKAGE.parent)): lines for p in sorted(PACKAGE.rglob("*.py"))
                 if p != PACKAGE / "scenes" / "obj.py"
                 and (lines := mtllib_literals(p.read_text(encoding="utf-8")))}
    assert offenders == {}, f"mtllib read outside omnibench/scenes/obj.py: {offenders}"


def test_no_module_outside_scenes_branches_on_a_dataset_name():
    offenders = {str(p.relative_to(PACKAGE.parent)): lines for p in sorted(PACKAGE.rglob("*.py"))
                 if PACKAGE / "scenes" not in p.parents
                 and (lines := dataset_branches(p.read_text(encoding="utf-8")))}
    assert offenders == {}, f"dataset names branched on outside omnibench/scenes/ (ask the SceneSource): {offenders}"


# -- a plugin that defines only resolve and load ----------------------------------------------

class _PlainSource:
    """A plugin source in the documented shape, not derived from SceneSource."""

    def resolve(self, args, ctx):
        return [SceneRef("plaintest", f"plain_{i}", "test", args if i == 0 else f"plaintest:{i}") for i in range(2)]

    def load(self, ref):
        raise AssertionError("the hooks under test never load a scene")


class _NoResolve(SceneSource):
    def load(self, ref):
        raise AssertionError


@pytest.fixture
def plugin_registry(monkeypatch):
    import omnibench.scenes.sources as sources

    available_scene_sources()  # the built-ins load into the registry's own table first
    monkeypatch.setattr(SCENE_SOURCES, "_entries", dict(SCENE_SOURCES._entries))
    monkeypatch.setattr(SCENE_SOURCES, "_decorated", dict(SCENE_SOURCES._decorated))
    monkeypatch.setattr(sources, "_instances", {})
    return SCENE_SOURCES


def test_a_plugin_without_the_hooks_gets_the_defaults(plugin_registry, tmp_path):
    from omnibench.data.card import card_text
    from omnibench.eval.paper_data import paper_data_of
    from omnibench.scenes.headers import procedural_header

    plugin_registry.register("plaintest", _PlainSource, syntax="plaintest:ARGS")
    fx = write_two_material_obj(tmp_path / "obj")
    file_ref, proc_ref = parse_scene_spec(f"plaintest:{fx['obj']}")
    src = scene_source("plaintest")
    assert isinstance(src, SceneSource) and src.continues("x") is False and src.list_notes([file_ref]) == []
    assert src.input_files(file_ref) == [p.absolute() for p in (fx["obj"], fx["mtl"], fx["tex_a"], fx["tex_b"])]
    assert src.input_files(proc_ref) == []
    assert src.header_facts(proc_ref) == procedural_header() and procedural_header().estimated
    facts = src.header_facts(file_ref)
    assert (facts.triangles, sorted(facts.texture_sizes), facts.estimated) == (3, [(8, 8), (8, 8)], False)
    assert src.paper_data({"test"}, "s2d3ds-ring") == ""
    assert paper_data_of({"scenes": [{"dataset": "plaintest", "split": "test"}], "config": {"rig": "s2d3ds-ring"}}) == ""
    card = card_text({"scenes": [{"dataset": "plaintest", "split": "test"}]}, tmp_path)
    assert "license: other" in card and "- `plaintest`: the licence of the source scenes applies." in card
    with pytest.raises(InputError, match="does not support --missing-textures grey"):
        file_ref.load(missing_textures="grey")   # its own load's signature is what is checked


def test_a_plugin_hook_of_its_own_wins_and_resolve_is_required(plugin_registry, tmp_path):
    from omnibench.data.card import card_text

    class Licensed(_PlainSource):
        licence, licence_id = "CC-BY 4.0 scans.", "cc-by-4.0"

        def input_files(self, ref):
            return [tmp_path / "index.json"]

    plugin_registry.register("plaintest", Licensed)
    ref = parse_scene_spec("plaintest:x")[0]
    assert scene_source("plaintest").input_files(ref) == [tmp_path / "index.json"]
    card = card_text({"scenes": [{"dataset": "plaintest", "split": "test"}]}, tmp_path)
    assert "license: cc-by-4.0" in card and "- `plaintest`: CC-BY 4.0 scans." in card
    plugin_registry.register("noresolve", _NoResolve)
    with pytest.raises(InputError, match="has no resolve"):
        scene_source("noresolve")


def test_a_plugins_procedural_scenes_dry_run_as_estimates(plugin_registry, tmp_path):
    from omnibench.generate.dryrun import dry_run
    from omnibench.generate.job import RenderJob
    from omnibench.generate.plan import plan_render

    plugin_registry.register("plaintest", _PlainSource)
    d = dry_run(plan_render(RenderJob.from_options(out=str(tmp_path / "x"), scenes="plaintest:none",
                                                   groups_per_scene=1, height=16)))
    assert d.scenes_estimated == 2 and all(c.file_bytes == 0 for c in d.scenes)


# -- the built-ins' answers --------------------------------------------------------------------

def _ref(spec: str) -> SceneRef:
    ref, = parse_scene_spec(spec)
    return ref


def test_builtin_input_files_and_header_facts(tmp_path):
    fx = write_two_material_obj(tmp_path / "obj")
    obj = _ref(f"mesh:{fx['obj']}")
    assert scene_source("mesh").input_files(obj) == [p.absolute() for p in (fx["obj"], fx["mtl"], fx["tex_a"], fx["tex_b"])]
    facts = scene_source("mesh").header_facts(obj)
    scene = obj.load()
    distinct = {id(m.texture): m.texture for m in scene.meshes if m.texture is not None}
    assert facts.triangles == 3 and facts.file_bytes == fx["obj"].stat().st_size   # a quad face counts once
    assert sorted(facts.texture_sizes) == sorted((t.shape[1], t.shape[0]) for t in distinct.values())
    glb = unit_quad_glb(tmp_path / "q.glb", quadrant_texture([(255, 0, 0), (0, 255, 0), (0, 0, 255), (9, 9, 9)]))
    g = _ref(f"mesh:{glb}")
    assert scene_source("mesh").input_files(g) == [glb.absolute()]
    gf = scene_source("mesh").header_facts(g)
    assert (gf.triangles, gf.texture_sizes, gf.estimated) == (g.load().num_triangles, [(8, 8)], False)
    demo = _ref("demo:3")
    assert scene_source("demo").input_files(demo) == []
    df = scene_source("demo").header_facts(demo)
    assert df.estimated and df.file_bytes == 0 and df.triangles >= demo.load().num_triangles
    (tmp_path / "obj" / "two.obj").unlink()   # a mesh source's missing file is the dry run's error
    with pytest.raises(InputError, match="two.obj: not found"):
        scene_source("mesh").header_facts(obj)
    assert scene_source("mesh").input_files(obj) == []


def test_one_mtllib_reader_for_loader_fingerprints_and_dry_run(tmp_path):
    """Indented ``mtllib`` naming two files, one by other letter case: the loader, the input files
    and the header facts all see both MTLs and the same textures."""
    fx = write_two_material_obj(tmp_path / "m", name="multi")
    write_image(tmp_path / "m" / "textures" / "c.png", np.full((4, 6, 3), 7, np.uint8))
    (tmp_path / "m" / "Extra.mtl").write_text("newmtl mat_c\nKd 1 0 0\nmap_Kd textures/c.png\n")
    text = fx["obj"].read_text().replace("mtllib multi.mtl\n", "  mtllib multi.mtl extra.mtl\n")
    fx["obj"].write_text(text + "usemtl mat_c\nf 1/1 2/2 3/3\n")
    ref = _ref(f"mesh:{fx['obj']}")
    with pytest.warns(UserWarning, match="by letter case only"):
        scene = ref.load()
    textures = {(m.texture.shape[1], m.texture.shape[0]) for m in scene.meshes if m.texture is not None}
    files = {p.name for p in scene_source("mesh").input_files(ref)}
    facts = scene_source("mesh").header_facts(ref)
    assert textures == {(8, 8), (6, 4)} and len(scene.meshes) == 3
    assert files == {"multi.obj", "multi.mtl", "Extra.mtl", "a.png", "b.png", "c.png"}
    assert sorted(facts.texture_sizes) == [(6, 4), (8, 8), (8, 8)] and facts.triangles == 4


def test_card_licences_and_paper_tables_from_the_sources(tmp_path):
    from omnibench.data.card import card_text
    from omnibench.eval.paper_data import paper_data_of

    def licences(*datasets):
        card = card_text({"scenes": [{"dataset": d, "split": "test"} for d in datasets]}, tmp_path)
        return [ln for ln in card.splitlines() if ln.startswith(("license:", "- `"))]

    demo = "- `demo`: procedural rooms generated by omnibench itself (MIT, like omnibench); no third-party content."
    mesh = "- `mesh`: renders of meshes you supplied: their licence is that of those meshes."
    assert licences() == ["license: mit"]
    assert licences("demo") == ["license: mit", demo]
    assert licences("mesh", "demo") == ["license: other", demo, mesh]
    hm3d, s2 = licences("hm3d", "s2d3ds")[1:]
    assert "HM3D terms of use" in hm3d and "non-commercial" in hm3d and "2D-3D-S" in s2
    assert licences("demo", "gone") == ["license: other", demo, "- `gone`: the licence of the source scenes applies."]

    def paper(scenes, rig="random"):
        return paper_data_of({"scenes": [{"dataset": d, "split": s} for d, s in scenes], "config": {"rig": rig}})

    assert paper([("hm3d", "test")] * 2) == "hm3d-test"
    assert paper([("hm3d", "test"), ("hm3d", "val")]) == "" and paper([("hm3d", "test"), ("demo", "test")]) == ""
    assert paper([("s2d3ds", "test")], "rigs/s2d3ds-ring.yaml") == "s2d3ds-zeroshot"
    assert paper([("s2d3ds", "test")], "s2d3ds-ring") == "s2d3ds-zeroshot" and paper([("s2d3ds", "test")]) == ""
    assert paper([("demo", "test")], "s2d3ds-ring") == "" and paper([("gone", "test")]) == ""


def test_data_of_a_source_not_installed_gets_defaults_and_a_clear_refusal(tmp_path):
    """A manifest may name a plugin that is not installed here: its scenes get every default, and
    loading one is a one-line error saying why (not a bare NotImplementedError)."""
    from omnibench.errors import InputError
    from omnibench.scenes.sources import SceneRef, recorded_source

    src = recorded_source("a_plugin_not_installed")
    ref = SceneRef(scene_id="x_0", dataset="a_plugin_not_installed", split="test", source="")
    assert src.input_files(ref) == [] and src.licence_id == "other" and not src.test_only
    with pytest.raises(InputError, match="scene source is not installed"):
        src.load(ref)
