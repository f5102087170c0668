"""glTF/GLB and PLY as found in the wild (docs/scenes.md): files written byte by byte here, each
exercising one feature, checked against values computed by hand from what was written."""

import io
import json
import struct

import numpy as np
import pytest
from PIL import Image

from omnibench.errors import InputError
from omnibench.geometry.poses import R_ZUP_FROM_YUP
from omnibench.scenes.mesh_loader import load_mesh_file


class GLB:
    """Minimal glTF 2.0 writer: add accessors / images, then ``write`` (GLB or .gltf + .bin)."""

    def __init__(self):
        self.bin = bytearray()
        self.doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": []}], "nodes": [], "meshes": [],
                    "accessors": [], "bufferViews": [], "buffers": []}

    def view(self, data: bytes) -> int:
        while len(self.bin) % 4:
            self.bin.append(0)
        self.doc["bufferViews"].append({"buffer": 0, "byteOffset": len(self.bin), "byteLength": len(data)})
        self.bin.extend(data)
        return len(self.doc["bufferViews"]) - 1

    def accessor(self, arr, component: int, kind: str, **extra) -> int:
        a = np.ascontiguousarray(arr)
        acc = {"bufferView": self.view(a.tobytes()), "componentType": component, "count": len(a), "type": kind}
        if component == 5126 and kind == "VEC3":
            acc["min"], acc["max"] = a.min(0).tolist(), a.max(0).tolist()
        acc.update(extra)
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def image(self, img: np.ndarray) -> int:
        buf = io.BytesIO()
        Image.fromarray(img).save(buf, format="PNG")
        self.doc.setdefault("images", []).append({"bufferView": self.view(buf.getvalue()), "mimeType": "image/png"})
        self.doc.setdefault("textures", []).append({"source": len(self.doc["images"]) - 1,
                                                    "sampler": 0})
        self.doc["samplers"] = [{"magFilter": 9728, "minFilter": 9728}]
        return len(self.doc["textures"]) - 1

    def mesh(self, primitives: list[dict]) -> int:
        self.doc["meshes"].append({"primitives": primitives})
        return len(self.doc["meshes"]) - 1

    def node(self, root: bool = True, **fields) -> int:
        self.doc["nodes"].append(fields)
        i = len(self.doc["nodes"]) - 1
        if root:
            self.doc["scenes"][0]["nodes"].append(i)
        return i

    def write(self, path):
        self.doc["buffers"] = [{"byteLength": len(self.bin)}]
        js = json.dumps(self.doc).encode()
        js += b" " * (-len(js) % 4)
        b = bytes(self.bin) + b"\0" * (-len(self.bin) % 4)
        with open(path, "wb") as f:
            f.write(struct.pack("<4sII", b"glTF", 2, 28 + len(js) + len(b)))
            f.write(struct.pack("<II", len(js), 0x4E4F534A) + js)
            f.write(struct.pack("<II", len(b), 0x004E4942) + b)
        return path


QUAD = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
QUAD_UV = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], np.float32)         # glTF v down
QUAD_IDX = np.array([0, 1, 2, 0, 2, 3])


def _zup(p):
    return np.asarray(p, np.float64) @ R_ZUP_FROM_YUP.T


@pytest.mark.parametrize("component,dtype", [(5121, np.uint8), (5123, np.uint16), (5125, np.uint32)])
def test_8_16_32_bit_indices(tmp_path, component, dtype):
    g = GLB()
    pos = g.accessor(QUAD, 5126, "VEC3")
    idx = g.accessor(QUAD_IDX.astype(dtype), component, "SCALAR")
    g.node(mesh=g.mesh([{"attributes": {"POSITION": pos}, "indices": idx}]))
    m = load_mesh_file(g.write(tmp_path / "q.glb"))[0]
    assert m.num_triangles == 2
    np.testing.assert_allclose(m.vertices[m.faces[1]], _zup(QUAD[[0, 2, 3]]), atol=1e-6)


def test_node_hierarchy_and_instancing_with_normals(tmp_path):
    g = GLB()
    pos = g.accessor(QUAD, 5126, "VEC3")
    nrm = g.accessor(np.tile([0, 0, 1], (4, 1)).astype(np.float32), 5126, "VEC3")
    idx = g.accessor(QUAD_IDX.astype(np.uint16), 5123, "SCALAR")
    mesh = g.mesh([{"attributes": {"POSITION": pos, "NORMAL": nrm}, "indices": idx}])
    child = g.node(root=False, mesh=mesh, translation=[0, 0, 5])
    # parent: 90 deg about +Y (quaternion x y z w) and scale 2, instancing the mesh twice
    g.node(children=[child], rotation=[0, np.sin(np.pi / 4), 0, np.cos(np.pi / 4)], scale=[2, 2, 2], mesh=mesh)
    meshes = load_mesh_file(g.write(tmp_path / "tree.glb"))
    assert sum(m.num_triangles for m in meshes) == 4
    R = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], np.float64)        # rot_y(90): x -> -z, z -> x
    parent = QUAD @ (2 * R).T
    child_v = (QUAD + [0, 0, 5]) @ (2 * R).T
    got = np.sort(np.concatenate([m.vertices for m in meshes]).round(5), axis=0)
    want = np.sort(_zup(np.concatenate([parent, child_v])).round(5), axis=0)
    np.testing.assert_allclose(got, want, atol=1e-5)
    for m in meshes:   # normal +z rotated by the node: +x in glTF, then Z-up
        np.testing.assert_allclose(m.vertex_normals, np.tile(_zup([[1, 0, 0]]), (4, 1)), atol=1e-6)


def _texture_glb(tmp_path, material: dict, uv=QUAD_UV, name="t.glb", extra_uv=None):
    img = np.zeros((2, 2, 3), np.uint8)
    img[0, 0], img[0, 1], img[1, 0], img[1, 1] = (255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 255)
    g = GLB()
    tex = g.image(img)
    attrs = {"POSITION": g.accessor(QUAD, 5126, "VEC3"), "TEXCOORD_0": g.accessor(uv, 5126, "VEC2")}
    if extra_uv is not None:
        attrs["TEXCOORD_1"] = g.accessor(extra_uv, 5126, "VEC2")
    g.doc["materials"] = [json.loads(json.dumps(material).replace('"TEX"', str(tex)))]
    g.node(mesh=g.mesh([{"attributes": attrs, "indices": g.accessor(QUAD_IDX.astype(np.uint16), 5123, "SCALAR"),
                         "material": 0}]))
    return load_mesh_file(g.write(tmp_path / name))[0]


def test_khr_texture_transform_is_baked_into_uv(tmp_path):
    t = {"offset": [0.5, 0.25], "rotation": 0.3, "scale": [2.0, 3.0]}
    m = _texture_glb(tmp_path, {"pbrMetallicRoughness": {"baseColorTexture": {
        "index": "TEX", "extensions": {"KHR_texture_transform": t}}}})
    c, s = np.cos(0.3), np.sin(0.3)
    u, v = QUAD_UV[:, 0] * 2.0, QUAD_UV[:, 1] * 3.0                     # scale, rotate, translate
    want = np.stack([c * u + s * v + 0.5, -s * u + c * v + 0.25], 1)
    want[:, 1] = 1.0 - want[:, 1]                                       # SceneMesh uv has v up
    got = {tuple(p.round(4)): tuple(q) for p, q in zip(m.vertices, m.uv)}
    for p, w in zip(_zup(QUAD), want):
        np.testing.assert_allclose(got[tuple(p.round(4))], w, atol=1e-5)


def test_texture_transform_texcoord_selects_the_second_uv_set(tmp_path):
    second = QUAD_UV[::-1].copy()
    m = _texture_glb(tmp_path, {"pbrMetallicRoughness": {"baseColorTexture": {"index": "TEX", "texCoord": 1}}},
                     extra_uv=second)
    got = {tuple(p.round(4)): tuple(q) for p, q in zip(m.vertices, m.uv)}
    for p, w in zip(_zup(QUAD), second):
        np.testing.assert_allclose(got[tuple(p.round(4))], [w[0], 1 - w[1]], atol=1e-6)


def test_spec_gloss_diffuse_texture_and_factor(tmp_path):
    m = _texture_glb(tmp_path, {"extensions": {"KHR_materials_pbrSpecularGlossiness": {
        "diffuseTexture": {"index": "TEX"}, "diffuseFactor": [0.5, 1.0, 1.0, 1.0],
        "specularFactor": [1, 1, 1], "glossinessFactor": 0.2}}})
    assert m.texture is not None
    assert tuple(np.asarray(m.texture)[0, 0]) == (128, 0, 0) and tuple(np.asarray(m.texture)[1, 1]) == (128, 255, 255)
    flat = _texture_glb(tmp_path, {"extensions": {"KHR_materials_pbrSpecularGlossiness": {
        "diffuseFactor": [0.0, 0.5, 1.0, 1.0]}}}, name="flat.glb")
    assert flat.texture is None and flat.base_color == (0, 128, 255)


@pytest.mark.parametrize("component,scale", [(5126, 1.0), (5121, 255.0), (5123, 65535.0)])
def test_color_0_float_and_normalized_on_a_material(tmp_path, component, scale):
    cols = np.array([[1, 0, 0, 1], [0, 1, 0, 1], [0, 0, 1, 1], [1, 1, 1, 1]], np.float64)
    g = GLB()
    dtype = {5126: np.float32, 5121: np.uint8, 5123: np.uint16}[component]
    col = g.accessor((cols * scale).astype(dtype), component, "VEC4", **({"normalized": True} if scale > 1 else {}))
    attrs = {"POSITION": g.accessor(QUAD, 5126, "VEC3"), "COLOR_0": col}
    g.doc["materials"] = [{"pbrMetallicRoughness": {"baseColorFactor": [1.0, 0.5, 1.0, 1.0]}}]
    g.node(mesh=g.mesh([{"attributes": attrs, "indices": g.accessor(QUAD_IDX.astype(np.uint8), 5121, "SCALAR"),
                         "material": 0}]))
    m = load_mesh_file(g.write(tmp_path / "c.glb"))[0]
    by_pos = {tuple(p.round(4)): tuple(c) for p, c in zip(m.vertices, m.vertex_colors)}
    want = np.rint(cols[:, :3] * 255 * [1.0, 0.5, 1.0]).astype(int)
    for p, w in zip(_zup(QUAD), want):
        assert by_pos[tuple(p.round(4))] == tuple(w)


def test_sparse_accessor_without_a_buffer_view(tmp_path):
    g = GLB()
    idx_view = g.view(np.array([1, 3], np.uint16).tobytes())
    val_view = g.view(np.array([[1, 0, 0], [0, 1, 0]], np.float32).tobytes())
    g.doc["accessors"].append({"componentType": 5126, "count": 4, "type": "VEC3",
                               "sparse": {"count": 2, "indices": {"bufferView": idx_view, "componentType": 5123},
                                          "values": {"bufferView": val_view}}})
    pos = len(g.doc["accessors"]) - 1
    g.node(mesh=g.mesh([{"attributes": {"POSITION": pos},
                         "indices": g.accessor(np.array([0, 1, 3], np.uint16), 5123, "SCALAR")}]))
    m = load_mesh_file(g.write(tmp_path / "s.glb"))[0]
    np.testing.assert_allclose(m.vertices[m.faces[0]], _zup([[0, 0, 0], [1, 0, 0], [0, 1, 0]]), atol=1e-7)


@pytest.mark.parametrize("ext", ["KHR_draco_mesh_compression", "EXT_meshopt_compression"])
def test_compressed_geometry_is_refused_naming_the_extension(tmp_path, ext):
    g = GLB()
    g.node(mesh=g.mesh([{"attributes": {"POSITION": g.accessor(QUAD, 5126, "VEC3")}}]))
    g.doc["extensionsUsed"] = g.doc["extensionsRequired"] = [ext]
    with pytest.raises(InputError, match=ext):
        load_mesh_file(g.write(tmp_path / "z.glb"))


def test_external_image_and_missing_external_image(tmp_path):
    img = np.full((2, 2, 3), (10, 20, 30), np.uint8)
    Image.fromarray(img).save(tmp_path / "my tex.png")
    g = GLB()
    g.doc["images"] = [{"uri": "my%20tex.png"}]
    g.doc["textures"] = [{"source": 0}]
    g.doc["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
    attrs = {"POSITION": g.accessor(QUAD, 5126, "VEC3"), "TEXCOORD_0": g.accessor(QUAD_UV, 5126, "VEC2")}
    g.node(mesh=g.mesh([{"attributes": attrs, "indices": g.accessor(QUAD_IDX.astype(np.uint16), 5123, "SCALAR"),
                         "material": 0}]))
    m = load_mesh_file(g.write(tmp_path / "ext.glb"))[0]
    assert tuple(np.asarray(m.texture)[0, 0]) == (10, 20, 30)
    (tmp_path / "my tex.png").unlink()
    with pytest.raises(InputError, match="my tex.png not found"):
        load_mesh_file(tmp_path / "ext.glb")


def _ply(path, body: bytes, header: str):
    path.write_bytes(header.encode() + body)
    return path


def test_ply_ascii_float_colours_ngons_and_normals(tmp_path):
    header = ("ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\n"
              "property float nx\nproperty float ny\nproperty float nz\n"
              "property float red\nproperty float green\nproperty float blue\n"
              "element face 1\nproperty list uchar int vertex_indices\nend_header\n")
    rows = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0.5, 1.5, 0), (0, 1, 0)]
    body = "".join(f"{x} {y} {z} 0 0 1 {i / 4} 0.5 1.0\n" for i, (x, y, z) in enumerate(rows)) + "5 0 1 2 3 4\n"
    m = load_mesh_file(_ply(tmp_path / "a.ply", body.encode(), header))[0]
    assert m.num_triangles == 3                                  # a pentagon, fan-triangulated
    np.testing.assert_array_equal(m.vertex_colors[:, 1], 128)
    np.testing.assert_array_equal(m.vertex_colors[:, 0], np.rint(np.arange(5) / 4 * 255))
    np.testing.assert_allclose(m.vertex_normals, np.tile([0, 0, 1], (5, 1)))


def test_ply_binary_uchar_colours(tmp_path):
    header = ("ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
              "property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"
              "element face 1\nproperty list uchar uint vertex_indices\nend_header\n")
    vt = np.zeros(4, dtype=[("p", "<f4", 3), ("c", "u1", 3)])
    vt["p"] = QUAD
    vt["c"] = [[1, 2, 3], [4, 5, 6], [7, 8, 9], [250, 251, 252]]
    body = vt.tobytes() + struct.pack("<B4I", 4, 0, 1, 2, 3)
    m = load_mesh_file(_ply(tmp_path / "b.ply", body, header))[0]
    assert m.num_triangles == 2
    np.testing.assert_array_equal(np.sort(m.vertex_colors[:, 0]), [1, 4, 7, 250])


@pytest.mark.parametrize("bad", [{"count": -3}, {"count": 10**6}, {"bufferView": 99}])
def test_crafted_accessors_are_input_errors(tmp_path, bad):
    g = GLB()
    pos = g.accessor(QUAD, 5126, "VEC3")
    idx_view = g.view(np.array([1], np.uint16).tobytes())
    val_view = g.view(np.array([[1, 0, 0]], np.float32).tobytes())
    g.doc["accessors"][pos]["sparse"] = {"count": 1, "indices": {"bufferView": idx_view, "componentType": 5123},
                                         "values": {"bufferView": val_view}}
    g.doc["accessors"][pos].update(bad)
    g.node(mesh=g.mesh([{"attributes": {"POSITION": pos}}]))
    with pytest.raises(InputError, match="mesh file"):
        load_mesh_file(g.write(tmp_path / "bad.glb"))
