"""The OBJ reader's batched, vectorized parse against an independent line-by-line reference.

Generated files mix every statement layout the reader parses differently: runs of ``v`` / ``vt`` /
``vn`` written regularly (one space: pyarrow's table at once) or not (tabs, repeated spaces, inline
comments: made regular first), faces as triangles, quads and polygons, in the ``v``, ``v/vt``, ``v/vt/vn`` and
``v//vn`` formats, with absolute and relative indices, repeated corners, and materials switched in
between. Each file must load to exactly the triangles the reference reads, whatever the batch and
block sizes, and line by line alone. Lines whose field counts differ but add up to a whole table
(a quad beside a triangle and a pentagon) must never be read as one.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scene_fixtures import write_image

from omnibench.scenes import obj as obj_reader
from omnibench.scenes.base import MeshWarning

MATERIALS = ("mat_tex", "mat_kd", "mat_n")   # textured (faces name vt) / Kd only (no vt) / Kd, faces all name vn


def _number(rng, lo=-5.0, hi=5.0) -> str:
    x = rng.uniform(lo, hi)
    style = rng.integers(5)
    if style == 0:
        return f"{x:.6f}"
    if style == 1:
        return f"{x:g}"
    if style == 2:
        return f"{x:.3e}"
    if style == 3:
        return str(int(round(x)))
    return repr(float(np.float32(x)))


def _statement(rng, word: str, fields: list[str], regular: bool) -> str:
    if regular:
        return " ".join([word] + fields)
    seps = [rng.choice([" ", "  ", "\t", " \t"]) for _ in fields]
    tail = rng.choice(["", " ", "  # inline comment", "\t"])
    return word + "".join(s + f for s, f in zip(seps, fields)) + tail


def _corner(rng, index: int, defined: int, relative: bool) -> str:
    """An OBJ index (1-based, or negative relative to ``defined``) of the 0-based ``index``."""
    return str(index - defined) if relative else str(index + 1)


def _generate(folder, seed: int, colors: bool):
    """A random OBJ + MTL + texture in ``folder``; returns the OBJ's path."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    write_image(folder / "tex.png", np.full((4, 4, 3), 90, np.uint8))
    (folder / "gen.mtl").write_text("newmtl mat_tex\nKd 1 1 1\nmap_Kd tex.png\n"
                                    "newmtl mat_kd\nKd 0.2 0.4 0.6\nnewmtl mat_n\nKd 0.5 0.5 0.5\n")
    counts = {"v": 0, "vt": 0, "vn": 0}
    lines = ["mtllib gen.mtl", "# generated"]

    def numbers(word: str, n: int) -> None:
        regular = bool(rng.integers(3))   # two runs in three are regular: pyarrow's path
        cols = {"v": 6 if colors else 3, "vt": 2, "vn": 3}[word]
        for _ in range(n):
            fields = [_number(rng) for _ in range(3 if word != "vt" else 2)]
            if word == "v" and colors:
                fields += [_number(rng, 0.0, 1.0) for _ in range(3)]
            assert len(fields) == cols
            lines.append(_statement(rng, word, fields, regular and not rng.integers(40) == 0))
        counts[word] += n

    for word in ("v", "vt", "vn"):
        numbers(word, 8)
    material = None if rng.integers(2) else "mat_tex"
    if material:
        lines.append(f"usemtl {material}")
    for _ in range(40):
        what = rng.choice(["v", "vt", "vn", "usemtl", "f", "f", "f", "other"])
        if what in ("v", "vt", "vn"):
            numbers(str(what), int(rng.integers(1, 30)))
        elif what == "usemtl":
            material = str(rng.choice(MATERIALS))
            lines.append(f"usemtl {material}")
        elif what == "other":
            lines.append(str(rng.choice(["o part", "g group", "s 1", "# comment", "", "l 1 2"])))
        else:
            key = material or "mat_kd"   # faces before any usemtl: no vt (they load grey)
            if key == "mat_tex":
                formats = ["v/vt", "v/vt/vn"]
            elif key == "mat_n":
                formats = ["v//vn"]
            else:
                formats = ["v", "v//vn"]
            uniform_format = rng.integers(3) > 0
            uniform_corners = rng.integers(3) > 0
            fmt0 = str(rng.choice(formats))
            corners0 = int(rng.choice([3, 3, 4, 5, 6]))
            relative = rng.integers(3) == 0
            regular = bool(rng.integers(4))
            for _ in range(int(rng.integers(1, 25))):
                fmt = fmt0 if uniform_format else str(rng.choice(formats))
                corners = corners0 if uniform_corners else int(rng.choice([3, 4, 5]))
                v = rng.choice(counts["v"], corners, replace=False)
                if rng.integers(25) == 0:
                    v[1] = v[0]   # a repeated corner: its triangle is skipped
                t = rng.integers(counts["vt"], size=corners)
                n = rng.integers(counts["vn"], size=corners)
                fields = []
                for j in range(corners):
                    pv = _corner(rng, int(v[j]), counts["v"], relative)
                    pt = _corner(rng, int(t[j]), counts["vt"], relative)
                    pn = _corner(rng, int(n[j]), counts["vn"], relative)
                    fields.append({"v": pv, "v/vt": f"{pv}/{pt}", "v/vt/vn": f"{pv}/{pt}/{pn}",
                                   "v//vn": f"{pv}//{pn}"}[fmt])
                lines.append(_statement(rng, "f", fields, regular))
    path = folder / "gen.obj"
    path.write_text("\n".join(lines) + "\n")
    return path


def _reference(path):
    """Line by line, in plain Python: the file's vertex data (float64) and, per material key in
    order of first face, its triangles as 0-based (position, texcoord or -1, normal or -1)
    corner triples after fan triangulation, those with a repeated position dropped."""
    data = {"v": [], "vt": [], "vn": []}
    tris: dict[str, list] = {}
    material = ""
    for raw in path.read_text().splitlines():
        line = raw.split("#", 1)[0].split()
        if not line:
            continue
        word, rest = line[0], line[1:]
        if word in data:
            data[word].append([float(x) for x in rest])
        elif word == "usemtl":
            material = rest[0]
        elif word == "f":
            corners = []
            for c in rest:
                parts = (c.split("/") + ["", ""])[:3]
                idx = []
                for part, kind in zip(parts, ("v", "vt", "vn")):
                    if not part:
                        idx.append(-1)
                        continue
                    i = int(part)
                    idx.append(i - 1 if i > 0 else len(data[kind]) + i)
                corners.append(tuple(idx))
            for j in range(1, len(corners) - 1):
                tri = (corners[0], corners[j], corners[j + 1])
                if len({c[0] for c in tri}) == 3:
                    tris.setdefault(material, []).append(tri)
    return {k: np.asarray(v, np.float64) for k, v in data.items()}, tris


def _load(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeshWarning)
        return obj_reader.load_obj(path)


def _arrays(meshes):
    keys = ("vertices", "faces", "uv", "vertex_normals", "vertex_colors")
    return [(m.name, {k: getattr(m, k) for k in keys}) for m in meshes]


@pytest.mark.parametrize("seed", range(8))
def test_generated_obj_loads_the_reference_triangles_on_every_parse_path(tmp_path, monkeypatch, seed):
    path = _generate(tmp_path, seed, colors=seed % 3 == 0)
    data, tris = _reference(path)
    tables = []
    real_table = obj_reader._table

    def counting_table(*args):
        out = real_table(*args)
        tables.append(out is not None)
        return out

    with monkeypatch.context() as mp:
        mp.setattr(obj_reader, "_table", counting_table)
        meshes = _load(path)
    assert any(tables), "no block took pyarrow's table path"

    names = [("default" if k == "" else k) for k in tris]
    assert [m.name for m in meshes] == names
    for mesh, (key, soup) in zip(meshes, tris.items()):
        corners = np.asarray(soup, np.int64)           # [T, 3 corners, (v, vt, vn)]
        F = np.asarray(mesh.faces, np.int64)
        assert mesh.vertices.dtype == np.float32 and mesh.faces.dtype == np.int32
        textured = key == "mat_tex"
        with_normals = bool((corners[..., 2] >= 0).all())
        with_colors = data["v"].shape[1] == 6 and not textured
        got = [mesh.vertices[F]]
        want = [data["v"][corners[..., 0], :3].astype(np.float32)]
        assert (mesh.uv is not None) == textured
        if textured:
            got.append(mesh.uv[F])
            want.append(data["vt"][corners[..., 1]].astype(np.float32))
        assert (mesh.vertex_normals is not None) == with_normals
        if with_normals:
            got.append(mesh.vertex_normals[F])
            want.append(data["vn"][corners[..., 2]].astype(np.float32))
        assert (mesh.vertex_colors is not None) == with_colors
        if with_colors:
            got.append(mesh.vertex_colors[F])
            want.append(np.clip(np.rint(data["v"][corners[..., 0], 3:] * 255), 0, 255).astype(np.uint8))
        # the same triangles in file order (a polygon's fan one after the other), same corner data
        assert len(F) == len(corners)
        for a, b in zip(got, want):
            assert a.dtype == b.dtype and np.array_equal(a, b)
        # a vertex is a distinct (position[, texcoord][, normal]): no duplicates, none unused
        parts = [0] + ([1] if textured else []) + ([2] if with_normals else [])
        assert len(mesh.vertices) == len({tuple(c[parts]) for c in corners.reshape(-1, 3)})

    variants = {
        "run by run": {"_BATCH_BYTES": 1},
        "line by line only": {"_table": lambda *a: None},
        "many pyarrow blocks": {"_TABLE_BLOCK": 256},
        "many scan chunks and threads": {"_SCAN_CHUNK": 64, "_FEW": 0},
        "pieces of 2 lines": {"_RUN_LINES": 2},
    }
    expected = _arrays(meshes)
    for name, patches in variants.items():
        with monkeypatch.context() as mp:
            for attr, value in patches.items():
                mp.setattr(obj_reader, attr, value)
            got = _arrays(_load(path))
        assert [n for n, _ in got] == [n for n, _ in expected], name
        for (_, x), (_, y) in zip(got, expected):
            for k in x:
                assert (x[k] is None) == (y[k] is None), (name, k)
                if x[k] is not None:
                    assert x[k].dtype == y[k].dtype and np.array_equal(x[k], y[k]), (name, k)


@pytest.mark.parametrize("keys", [
    np.array([5, 3, 3, 9, 4, 5, 3]),                 # a narrow range: marked
    np.array([10**9, 7, 7, 10**9, 3 * 10**8]),       # a wide range: sorted
    np.arange(1000)[::-1].repeat(3),
    np.zeros(0, np.int64),
])
def test_compact_is_numpy_unique(keys):
    uniq, inv = obj_reader._compact(keys)
    ref_uniq, ref_inv = np.unique(keys, return_inverse=True)
    assert np.array_equal(uniq, ref_uniq) and np.array_equal(inv, ref_inv.reshape(-1))
    assert uniq.dtype == np.int64 and inv.dtype == np.int32


@pytest.mark.parametrize("seam", [False, True])
def test_compact_pairs_is_numpy_unique_of_the_pair_keys(seam):
    rng = np.random.default_rng(3)
    a = rng.integers(0, 500, 3000)
    nb = 700
    b = (a * 7 + 1) % nb                    # one texcoord per position
    if seam:
        b[::5] = rng.integers(0, nb, len(b[::5]))   # positions with several texcoords (uv seams)
    keys, inv = obj_reader._compact_pairs(a, b, nb)
    ref_keys, ref_inv = np.unique(a * nb + b, return_inverse=True)
    assert np.array_equal(keys, ref_keys) and np.array_equal(inv, ref_inv.reshape(-1))


def test_continuation_with_trailing_spaces_joins_the_lines(tmp_path):
    path = tmp_path / "cont.obj"
    path.write_bytes(b"v 0 0 0\nv 1 0 \\  \n 0\nv 0 1 0\n# a\\b is not a continuation\nf 1 2 \\\t\n3\n")
    (mesh,) = _load(path)
    assert np.array_equal(mesh.vertices[mesh.faces[0]], np.float32([[0, 0, 0], [1, 0, 0], [0, 1, 0]]))
