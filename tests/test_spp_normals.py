"""``--spp N`` antialiased colour and ``--normals`` normal cells, against analytic scenes.

Scenes: a closed box room (inward faces, one colour per wall, a red box inside) and a sphere with
radial vertex normals. Expected normals are computed from the rendered range and the pose alone
(p = o + range · ray), never from the renderer's own normal code."""

import numpy as np
import pytest
import trimesh

from omnibench.cli import main as cli
from omnibench.data import OmniDataset, open_dataset
from omnibench.geometry import erp, poses
from omnibench.render import RenderConfig, make_renderer
from omnibench.render.supersample import strata
from omnibench.scenes.base import Scene, SceneMesh

HALF = np.array([2.0, 1.5, 1.25])      # box room half extents (m); centre (0, 0, 1.25)
CENTRE = np.array([0.0, 0.0, 1.25])


def _room_meshes():
    room = trimesh.creation.box(2 * HALF)
    room.invert()                        # faces point inwards
    room.apply_translation(CENTRE)
    colours = np.array([[200, 40, 40], [40, 200, 40], [40, 40, 200], [220, 220, 60], [60, 220, 220],
                        [220, 60, 220]], np.uint8)
    side = np.argmax(np.abs(room.face_normals), axis=1) * 2 + (room.face_normals.sum(1) > 0)
    fc = colours[side]
    V = room.vertices[room.faces.reshape(-1)]
    F = np.arange(len(V)).reshape(-1, 3)
    walls = SceneMesh("walls", V.astype(np.float32), F.astype(np.int32), vertex_colors=np.repeat(fc, 3, axis=0))
    box = trimesh.creation.box((0.6, 0.6, 0.6))
    box.apply_translation((1.0, 0.5, 0.8))
    inner = SceneMesh("box", box.vertices.astype(np.float32), box.faces.astype(np.int32), base_color=(250, 10, 10))
    return walls, inner


@pytest.fixture(scope="module")
def room_ply(tmp_path_factory):
    walls, inner = _room_meshes()
    m = trimesh.util.concatenate([
        trimesh.Trimesh(walls.vertices, walls.faces, vertex_colors=walls.vertex_colors, process=False),
        trimesh.Trimesh(inner.vertices, inner.faces, face_colors=np.tile([250, 10, 10, 255], (12, 1)),
                        process=False)])
    path = tmp_path_factory.mktemp("room") / "room.ply"
    m.export(path)
    return path


def _srgb_u8(lin):
    lin = np.asarray(lin, np.float64)
    s = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)
    return np.rint(s * 255).astype(int)


def test_strata_are_as_square_as_the_count_allows():
    assert [strata(n) for n in (1, 2, 4, 8, 9)] == [(1, 1), (2, 1), (2, 2), (4, 2), (3, 3)]


def test_spp_averages_in_linear_light():
    """Inside a box whose +x wall is white and the rest black, every sample is exactly black or
    white, so an spp-8 pixel is the sRGB encoding of k/8 of white light for some k = 0..8."""
    room = trimesh.creation.box((4, 4, 4))
    room.invert()
    white = room.face_normals[:, 0] < -0.5            # inward normal -x: the wall at x = +2
    V = room.vertices[room.faces.reshape(-1)]
    col = np.repeat(np.where(white[:, None], 255, 0).astype(np.uint8).repeat(3, 1), 3, axis=0)
    mesh = SceneMesh("room", V.astype(np.float32), np.arange(len(V)).reshape(-1, 3).astype(np.int32),
                     vertex_colors=col)
    r = make_renderer("mitsuba", Scene("bw", "mesh", "all", [mesh]))
    T = poses.se3(poses.rot_z(0.3), np.array([0.2, 0.1, -0.3]))
    v = r.render([T], RenderConfig(height=32, spp=8), seed=1)[0]
    allowed = set(_srgb_u8(np.arange(9) / 8).tolist())
    values = set(np.unique(v.rgb).tolist())
    assert values <= allowed, sorted(values - allowed)
    assert len(values - {0, 255}) >= 3                 # edges got blended values
    assert 128 not in values                           # the sRGB midpoint would be a gamma-space mean


def test_spp4_keeps_depth_and_valid_bit_identical_and_changes_colour_at_edges(room_ply, tmp_path):
    out = {}
    for spp in (1, 4):
        out[spp] = tmp_path / f"spp{spp}"
        assert cli(["render", "--scenes", f"mesh:{room_ply}", "--groups-per-scene", "2", "--height", "32",
                    "--spp", str(spp), "--no-progress", "--out", str(out[spp])]) == 0
    g1, g4 = list(open_dataset(out[1])), list(open_dataset(out[4]))
    edges_changed = edges = flat_changed = pairs = pairs_blended = 0
    for a, b in zip(g1, g4):
        for va, vb in zip(a.views, b.views):
            assert np.array_equal(va.depth.view(np.uint32), vb.depth.view(np.uint32))
            assert np.array_equal(va.valid, vb.valid)
            c = va.rgb.astype(np.int16)
            # a colour edge: some 8-neighbour has another colour at spp 1
            diff = np.zeros(c.shape[:2], bool)
            for dv in (-1, 0, 1):
                for du in (-1, 0, 1):
                    diff |= (np.roll(np.roll(c, dv, 0), du, 1) != c).any(-1)
            diff[0] = diff[-1] = True         # poles: neighbours across the pole are not adjacent
            changed = (va.rgb != vb.rgb).any(-1)
            # an edge pair: a pixel and its right / lower neighbour differ at spp 1
            right = (np.roll(c, -1, 1) != c).any(-1)
            down = np.zeros_like(right)
            down[:-1] = (c[1:] != c[:-1]).any(-1)
            pairs += int(right.sum() + down.sum())
            pairs_blended += int((right & (changed | np.roll(changed, -1, 1))).sum()
                                 + (down[:-1] & (changed[:-1] | changed[1:])).sum())
            edges += int(diff.sum())
            edges_changed += int((changed & diff).sum())
            flat_changed += int((changed & ~diff).sum())
    assert pairs > 100 and pairs_blended > 0.8 * pairs   # antialiasing blends colours across edges
    assert flat_changed == 0               # a flat colour averages to itself exactly


def _expected_room_normals(depth, T):
    """Inward wall normals from the hit points alone, camera frame; mask of pixels well inside a wall."""
    H = depth.shape[0]
    d_cam = erp.ray_grid(H).astype(np.float64)
    R, o = T[:3, :3], T[:3, 3]
    p = o + depth[..., None] * (d_cam @ R.T) - CENTRE
    gap = HALF - np.abs(p)                     # distance to each wall plane
    axis = np.argmin(gap, axis=-1)
    srt = np.sort(gap, axis=-1)
    clear = (srt[..., 1] - srt[..., 0] > 0.02) & (depth > 0)   # not near a room edge
    n_world = np.zeros(depth.shape + (3,))
    np.put_along_axis(n_world, axis[..., None], -np.sign(np.take_along_axis(p, axis[..., None], -1)), -1)
    return n_world @ R, clear                   # R^T n as row vectors


def test_normals_of_a_box_room_match_the_walls_to_1e3():
    walls, _ = _room_meshes()
    scene = Scene("room", "mesh", "all", [walls], indoor=True)
    r = make_renderer("mitsuba", scene)
    T = poses.se3(poses.rot_z(0.4) @ poses.rot_x(0.3), np.array([0.5, -0.3, 1.0]))
    T2 = poses.se3(poses.rot_y(1.1), np.array([-1.0, 0.6, 0.4]))
    views = r.render([T, T2], RenderConfig(height=48, normals=True))
    plain = r.render([T, T2], RenderConfig(height=48))
    for v, p, t in zip(views, plain, (T, T2)):
        assert np.array_equal(v.depth, p.depth) and np.array_equal(v.rgb, p.rgb)
        want, clear = _expected_room_normals(v.depth.astype(np.float64), t)
        assert clear.mean() > 0.9
        assert np.abs(v.normals[clear] - want[clear]).max() < 1e-3
        assert np.abs(np.linalg.norm(v.normals[v.valid], axis=-1) - 1).max() < 1e-5


def test_sphere_shading_normals_are_radial_to_1e3():
    sph = trimesh.creation.icosphere(subdivisions=3, radius=2.0)
    c = np.array([0.2, -0.1, 1.5])
    V = sph.vertices + c
    # vertex normals point outwards; the renderer turns them to face the camera (inside)
    mesh = SceneMesh("sphere", V.astype(np.float32), sph.faces.astype(np.int32),
                     vertex_normals=(sph.vertices / 2.0).astype(np.float32))
    r = make_renderer("mitsuba", Scene("sphere", "mesh", "all", [mesh], indoor=True))
    T = poses.se3(poses.rot_z(-0.7) @ poses.rot_y(0.2), np.array([0.5, 0.3, 1.2]))
    v = r.render([T], RenderConfig(height=32, normals=True))[0]
    assert v.valid.all()
    d_world = erp.ray_grid(32).astype(np.float64) @ T[:3, :3].T
    p = T[:3, 3] + v.depth[..., None].astype(np.float64) * d_world
    # barycentric interpolation of radial vertex normals is radial at the hit point on the facet
    want = -(p - c) / np.linalg.norm(p - c, axis=-1, keepdims=True)
    want_cam = want @ T[:3, :3]
    assert np.abs(v.normals - want_cam).max() < 1e-3
    # without vertex normals the geometric (facet) normal is used: trimesh's face normal
    flat = make_renderer("mitsuba", Scene("s", "mesh", "all", [SceneMesh("s", mesh.vertices, mesh.faces)]))
    vf = flat.render([T], RenderConfig(height=32, normals=True))[0]
    tm = trimesh.Trimesh(V, sph.faces, process=False)
    tri, ray_idx = tm.ray.intersects_id(np.repeat(T[:3, 3][None], d_world.size // 3, 0),
                                        d_world.reshape(-1, 3), multiple_hits=False)
    fn = np.zeros((d_world.size // 3, 3))
    fn[ray_idx] = -tm.face_normals[tri]
    fn = fn.reshape(32, 64, 3) @ T[:3, :3]
    ok = np.zeros(32 * 64, bool)
    ok[ray_idx] = True
    agree = np.abs(vf.normals - fn).max(-1) < 1e-3
    assert agree[ok.reshape(32, 64)].mean() > 0.99    # all but rays grazing a shared edge


def test_normals_cell_through_the_cli_and_readers(room_ply, tmp_path):
    out = tmp_path / "ds"
    assert cli(["render", "--scenes", f"mesh:{room_ply}", "--groups-per-scene", "1", "--height", "24",
                "--normals", "--no-progress", "--out", str(out)]) == 0
    g = open_dataset(out)[0]
    item = OmniDataset(out)[0]
    assert item["normals"].shape == (g.num_views, 3, 24, 48)
    for s, v in enumerate(g.views):
        want, clear = _expected_room_normals(v.depth.astype(np.float64), v.T_world_cam)
        clear &= np.linalg.norm(want, axis=-1) > 0
        # the inner box is not a wall: compare wall pixels only (their expected normal is a wall's)
        wall = clear & (np.abs(v.normals - want).max(-1) < 1e-3)
        assert wall.sum() > 0.8 * clear.sum()
        assert np.abs(item["normals"][s].permute(1, 2, 0).numpy() - v.normals).max() == 0
        assert (v.normals[~v.valid] == 0).all()
    plain = tmp_path / "plain"
    assert cli(["render", "--scenes", f"mesh:{room_ply}", "--groups-per-scene", "1", "--height", "24",
                "--no-progress", "--out", str(plain)]) == 0
    assert open_dataset(plain)[0].views[0].normals is None and "normals" not in OmniDataset(plain)[0]
