"""``render --native`` is exact: each camera's own image and depth against independent references.

* unprojection: omnibench's camera models against ``native_reference`` (published formulas,
  OpenCV's undistortion, numpy root solves) on random pixels;
* depth: the native range of every pixel against a trimesh ray cast of the scene's mesh along the
  reference ray of that pixel from the view's pose; the invalid set against the reference's
  (outside the model's valid region, outside the FOV cone, no hit);
* colour: against the same group's ERP view resampled to the camera, away from depth edges;
* the ``native_camera`` column: reads back to the camera rendered, scaled as --native-scale says;
* FOV-only rigs, the CLI's errors, and that a render without --native is unchanged.

Renders are tiny (ERP height 16..96, native 24x24..80x60, one group) to keep the file fast.
"""

import json
import math

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from omnibench.data import open_dataset
from omnibench.data.manifest import config_sha256
from omnibench.geometry import cameras as C
from omnibench.geometry.kalibr import camera_from_camchain, camera_to_camchain
from omnibench.geometry.ocam import OCamCalib, fit_ocam
from omnibench.geometry.resample import erp_to_camera
from omnibench.scenes.export import scene_arrays
from omnibench.scenes.procedural import generate_demo_scene
from cli_helpers import one_error_line, run_cli
from native_reference import MeshCaster, angle_between, reference_grid, reference_unproject

MAX_RANGE = 100.0          # RenderConfig's default range cap (m)
EDGE_PIXELS = 3            # invalid-set disagreements allowed per view (pixels on a silhouette or rim)

# Two Double Sphere cameras back to back (Kalibr layout: T_cn_cnm1 maps cam0 points into cam1).
DS_CHAIN = {
    "cam0": {"camera_model": "ds", "intrinsics": [-0.18, 0.59, 96.0, 96.6, 192.3, 160.1],
             "distortion_model": "none", "distortion_coeffs": [], "resolution": [384, 320]},
    "cam1": {"camera_model": "ds", "intrinsics": [-0.2, 0.6, 94.8, 95.4, 190.8, 160.6],
             "distortion_model": "none", "distortion_coeffs": [], "resolution": [384, 320],
             "T_cn_cnm1": [[-1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -0.1],
                           [0.0, 0.0, 0.0, 1.0]]},
}
DS_SCALE = 0.125


def _ocam_entry() -> dict:
    """An OCamCalib camera (48x40, 220 deg) with a non-trivial affine: pol/invpol fitted to an
    equidistant fisheye (they act on the sensor plane before the affine, so stay consistent)."""
    fit = fit_ocam(C.Equidistant(12.0, 12.0, 23.5, 19.5, 48, 40), fov_deg=220.0)
    entry = camera_to_camchain(fit.model)
    entry["intrinsics"] = [19.2, 23.9, 1.01, 0.006, -0.009]     # xc (row), yc (column), c, d, e
    return entry


def _model_entries() -> dict:
    """Every model but Double Sphere at 48x40; the equidistant and EUCM cameras get a FOV cone
    narrower than their image, so the cone cuts pixels the model could unproject."""
    return {
        "radtan": ({"camera_model": "pinhole", "intrinsics": [30.0, 30.5, 23.7, 19.4], "distortion_model": "radtan",
                    "distortion_coeffs": [-0.25, 0.06, 8e-4, -5e-4], "resolution": [48, 40]}, None),
        "kb4": ({"camera_model": "pinhole", "intrinsics": [14.0, 14.2, 23.4, 19.8], "distortion_model": "equidistant",
                 "distortion_coeffs": [0.02, -0.005, 0.001, -0.0002], "resolution": [48, 40]}, None),
        "equidistant": ({"camera_model": "pinhole", "intrinsics": [10.0, 10.0, 23.5, 19.5],
                         "distortion_model": "equidistant", "distortion_coeffs": [0.0, 0.0, 0.0, 0.0],
                         "resolution": [48, 40]}, 250.0),
        "ucm": ({"camera_model": "ucm", "intrinsics": [0.6, 12.0, 12.2, 23.6, 19.3], "distortion_model": "none",
                 "distortion_coeffs": [], "resolution": [48, 40]}, None),
        "eucm": ({"camera_model": "eucm", "intrinsics": [0.62, 1.1, 13.0, 13.1, 23.2, 19.6],
                  "distortion_model": "none", "distortion_coeffs": [], "resolution": [48, 40]}, 200.0),
        "omni": ({"camera_model": "omni", "intrinsics": [0.9, 20.0, 20.3, 23.8, 19.1], "distortion_model": "radtan",
                  "distortion_coeffs": [-0.05, 0.005, 1e-4, 2e-4], "resolution": [48, 40]}, None),
        "ocam": (_ocam_entry(), None),
    }


def _scaled(entry: dict, s: float) -> dict:
    """The camchain entry of ``entry`` resampled by ``s``, written from the corner-convention rule
    (f' = f s, c' = (c + 0.5) s - 0.5, resolution s times) for the models with fu fv pu pv."""
    out = json.loads(json.dumps(entry))
    first = {"pinhole": 0, "omni": 1, "ucm": 1, "ds": 2, "eucm": 2}[entry["camera_model"]]
    fu, fv, pu, pv = entry["intrinsics"][first:first + 4]
    out["intrinsics"][first:first + 4] = [fu * s, fv * s, (pu + 0.5) * s - 0.5, (pv + 0.5) * s - 0.5]
    out["resolution"] = [round(entry["resolution"][0] * s), round(entry["resolution"][1] * s)]
    return out


def _render(capsys, out, *args):
    rc, _, err = run_cli(capsys, "render", "--scenes", "demo:0", "--groups-per-scene", "1", "--out", out, *args)
    assert rc == 0, err
    return open_dataset(out)


def _rows(out) -> list[dict]:
    return [r for p in sorted((out / "shards").glob("*.parquet")) for r in pq.read_table(p).to_pylist()]


@pytest.fixture(scope="module")
def caster():
    V, F, _ = scene_arrays(generate_demo_scene(0, "train"))
    return MeshCaster(V, F)


@pytest.fixture(scope="module")
def ds_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds")
    chain = root / "camchain.yaml"
    chain.write_text(yaml.safe_dump(DS_CHAIN))
    out = root / "out"
    from omnibench.cli import main as cli
    assert cli(["render", "--scenes", "demo:0", "--groups-per-scene", "1", "--height", "32", "--rig", str(chain),
                "--native", "--native-scale", str(DS_SCALE), "--out", str(out)]) == 0
    entries = [_scaled(DS_CHAIN[k], DS_SCALE) for k in ("cam0", "cam1")]
    return open_dataset(out)[0], _rows(out)[0], entries


def _models_rig(root):
    """A fixed rig YAML whose cameras carry the models of :func:`_model_entries` (``camera:``)."""
    models = _model_entries()
    cams = []
    for i, (name, (entry, fov)) in enumerate(models.items()):
        cam = {"name": name, "position": [0.01 * i, 0.0, 0.0], "yaw_deg": 360.0 * i / len(models),
               "pitch_deg": 10.0 * (i % 3 - 1), "camera": entry}
        if fov is not None:
            cam["fov_deg"] = fov
        cams.append(cam)
    rig = root / "rig.yaml"
    rig.write_text(yaml.safe_dump({"type": "fixed", "cameras": cams}))
    return rig, [e for e, _ in models.values()], [f for _, f in models.values()]


def _flat_room(path):
    """A 5 x 4 x 2.6 m box room (faces inward) with a box inside, one flat colour per face pair
    (unshared vertices, so colours never blend across faces): colour is constant away from edges."""
    import trimesh

    room = trimesh.creation.box((5.0, 4.0, 2.6))
    room.invert()
    room.apply_translation((0.0, 0.0, 1.3))
    box = trimesh.creation.box((0.8, 0.8, 0.8))
    box.apply_translation((1.2, 0.7, 0.9))
    mesh = trimesh.util.concatenate([room, box])
    palette = np.array([[200, 40, 40], [40, 190, 60], [50, 60, 210], [220, 210, 70], [60, 210, 220],
                        [210, 70, 200], [250, 250, 250], [20, 20, 20], [240, 140, 30]], np.uint8)
    face_colour = palette[(np.arange(len(mesh.faces)) // 2) % len(palette)]
    V = mesh.vertices[mesh.faces.reshape(-1)]
    F = np.arange(len(V)).reshape(-1, 3)
    rgba = np.concatenate([np.repeat(face_colour, 3, axis=0), np.full((len(V), 1), 255, np.uint8)], axis=1)
    trimesh.Trimesh(V, F, vertex_colors=rgba, process=False).export(path)
    return path


def _render_rig(scenes, out, rig, height, *extra):
    from omnibench.cli import main as cli
    assert cli(["render", "--scenes", scenes, "--groups-per-scene", "1", "--height", str(height), "--rig", str(rig),
                "--native", "--out", str(out), *extra]) == 0
    return open_dataset(out)[0], _rows(out)[0]


@pytest.fixture(scope="module")
def models_run(tmp_path_factory):
    """Every model but DS in demo:0 (ERP height 32): (group, raw row, camchain entries, FOV or None)."""
    root = tmp_path_factory.mktemp("models")
    rig, entries, fovs = _models_rig(root)
    return (*_render_rig("demo:0", root / "out", rig, 32), entries, fovs)


ROOM_RANGE = 3.0          # m: the room run's --max-range, so that far walls fall beyond it


@pytest.fixture(scope="module")
def room_run(tmp_path_factory):
    """Every model but DS in the flat-coloured room, ERP height 96 (π/96 rad per ERP pixel, as fine
    as the narrowest native camera's 1/30 rad, so that a flat native 3x3 patch samples a flat ERP
    region), range capped at ROOM_RANGE: (group, the room's MeshCaster)."""
    import trimesh

    root = tmp_path_factory.mktemp("room")
    rig, _, _ = _models_rig(root)
    ply = _flat_room(root / "room.ply")
    group = _render_rig(f"mesh:{ply}", root / "out", rig, 96, "--max-range", str(ROOM_RANGE))[0]
    mesh = trimesh.load(ply, process=False)
    return group, MeshCaster(mesh.vertices, mesh.faces)


# ----------------------------------------------------------------------------- 1. unprojection
def _all_entries() -> dict:
    out = {f"ds_{k}": v for k, v in DS_CHAIN.items()}
    out.update({k: e for k, (e, _) in _model_entries().items()})
    return out


@pytest.mark.parametrize("name", list(_all_entries()))
def test_unproject_matches_the_published_formulas(name):
    """Random pixels over the image and 25 % beyond it: where both call a pixel valid, the rays
    agree within 1e-6 rad; the validity decisions agree except within 0.05 px of the boundary."""
    entry = _all_entries()[name]
    cam = camera_from_camchain(entry)
    w, h = entry["resolution"]
    rng = np.random.default_rng(7)
    px = np.stack([rng.uniform(-0.25 * w, 1.25 * w, 3000) - 0.5, rng.uniform(-0.25 * h, 1.25 * h, 3000) - 0.5], -1)
    ref, ref_ok = reference_unproject(entry, px)
    got, ok = cam.unproject(px)
    both = ok & ref_ok
    assert both.sum() > 600
    err = angle_between(got[both], ref[both])
    assert err.max() < 1e-6, (name, err.max())
    differ = np.flatnonzero(ok != ref_ok)
    for i in differ:   # a disagreement must sit on the valid region's boundary
        nudged = px[i] + np.array([[0.05, 0], [-0.05, 0], [0, 0.05], [0, -0.05]])
        assert len(set(reference_unproject(entry, nudged)[1].tolist())) == 2, (name, px[i], ok[i], ref_ok[i])
    assert len(differ) <= 3, (name, len(differ))


# ----------------------------------------------------------------------------- 2. depth
def _reference_depth(caster, entry, view, max_range=MAX_RANGE) -> tuple[np.ndarray, np.ndarray]:
    """(reference range [h, w] m, 0 = invalid; reference rays [h, w, 3]) of one native view."""
    rays, ok = reference_grid(entry)
    ok = ok & (rays[..., 2] >= math.cos(math.radians(view.fov_deg) / 2))
    depth = np.zeros(ok.shape)
    depth[ok] = caster.ranges(view.T_world_cam, rays[ok], max_range)
    return depth, rays


def _depth_agreement(caster, entry, view, stats, name, max_range=MAX_RANGE):
    ref, _ = _reference_depth(caster, entry, view, max_range)
    got = view.native.depth.astype(np.float64)
    assert got.shape == ref.shape
    both = (got > 0) & (ref > 0)
    rel = np.abs(got[both] - ref[both]) / ref[both]
    within = float(np.mean(rel <= 0.01))
    mismatch = int(np.sum((got > 0) != (ref > 0)))
    stats[name] = (within, mismatch, int(both.sum()), ref.size)
    assert both.sum() > 0.3 * ref.size, (name, both.sum())
    assert within >= 0.99, (name, within)
    assert mismatch <= EDGE_PIXELS, (name, mismatch)


def test_double_sphere_depth_matches_a_mesh_ray_cast(ds_run, caster):
    group, _, entries = ds_run
    stats = {}
    for i, (view, entry) in enumerate(zip(group.views, entries)):
        assert view.native.depth.shape == (40, 48)
        _depth_agreement(caster, entry, view, stats, f"ds cam{i}")
        # the corners lie beyond DS's unprojection domain (alpha > 0.5): invalid there
        assert not view.native.valid[0, 0] and not view.native.valid[-1, -1]
    print(stats)


def test_every_model_depth_matches_a_mesh_ray_cast(models_run, caster):
    group, _, entries, fovs = models_run
    stats = {}
    names = list(_model_entries())
    for view, entry, fov, name in zip(group.views, entries, fovs, names):
        if fov is not None:
            assert view.fov_deg == fov
            # the cone cuts pixels the model itself could unproject
            rays, ok = reference_grid(entry)
            assert np.sum(ok & (rays[..., 2] < math.cos(math.radians(fov) / 2))) > 50, name
        _depth_agreement(caster, entry, view, stats, name)
    print(stats)


def test_range_cap_is_part_of_the_invalid_set(room_run):
    """In the room with --max-range 3 m, hits beyond 3 m are invalid exactly where the reference
    ray cast (capped alike) finds them beyond; the rest agree within 1 %."""
    group, room = room_run
    stats, far = {}, {}
    for view, (name, (entry, _)) in zip(group.views, _model_entries().items()):
        rays, ok = reference_grid(entry)
        ok = ok & (rays[..., 2] >= math.cos(math.radians(view.fov_deg) / 2))
        far[name] = int(np.sum(room.ranges(view.T_world_cam, rays[ok], MAX_RANGE) > ROOM_RANGE))
        _depth_agreement(room, entry, view, stats, name, ROOM_RANGE)
    assert sum(v > 50 for v in far.values()) >= 3, far     # the cap does cut several views
    print(stats, far)


def test_invalid_pixels_are_zero_in_every_native_channel(models_run):
    group = models_run[0]
    for view in group.views:
        n = view.native
        assert np.all(n.rgb[~n.valid] == 0)
        assert np.all(np.isfinite(n.depth)) and np.all(n.depth >= 0)


# ----------------------------------------------------------------------------- 3. colour
def test_native_colour_matches_the_resampled_erp_view(room_run):
    """Away from edges (a valid 3x3 neighbourhood of one colour) the native colour is the ERP view's
    colour sampled along the same ray (``erp_to_camera``, bilinear): within 1 level per channel.
    Over all valid pixels (edges included) the mean difference stays small."""
    diffs = {}
    for view, name in zip(room_run[0].views, _model_entries()):
        n = view.native
        resampled, ok = erp_to_camera(view.rgb, n.camera)
        rgb = np.pad(n.rgb.astype(int), [(1, 1), (1, 1), (0, 0)])
        valid = np.pad(n.valid, 1)
        h, w = n.valid.shape
        near = [(rgb[i:i + h, j:j + w], valid[i:i + h, j:j + w]) for i in range(3) for j in range(3)]
        flat = ok & np.all([v & np.all(c == n.rgb, axis=-1) for c, v in near], axis=0)
        assert flat.sum() > 0.3 * flat.size, (name, flat.sum())
        d = np.abs(n.rgb.astype(int) - resampled.astype(int))
        assert d[flat].max() <= 1, (name, d[flat].max())
        both = ok & n.valid
        diffs[name] = (float(d[flat].mean()), int(flat.sum()), float(d[both].mean()))
        assert d[both].mean() < 8.0, (name, d[both].mean())
    print(diffs)


# ----------------------------------------------------------------------------- 4. native_camera
def test_native_camera_column_reads_back_scaled(ds_run, models_run):
    _, row, entries = ds_run
    for i, entry in enumerate(entries):
        cam = camera_from_camchain(json.loads(row["native_camera"][i]))
        want = camera_from_camchain(entry)
        assert (cam.width, cam.height) == (48, 40)
        assert type(cam) is C.DoubleSphere and (cam.xi, cam.alpha) == (want.xi, want.alpha)
        src = DS_CHAIN[f"cam{i}"]["intrinsics"]
        for got, f in ((cam.fx, src[2]), (cam.fy, src[3])):
            assert got == pytest.approx(f * DS_SCALE, abs=1e-12)
        for got, c in ((cam.cx, src[4]), (cam.cy, src[5])):
            assert got == pytest.approx((c + 0.5) * DS_SCALE - 0.5, abs=1e-12)
    _, row, entries, _ = models_run
    for i, entry in enumerate(entries):   # --native-scale 1: the camera exactly as given
        assert camera_from_camchain(json.loads(row["native_camera"][i])) == camera_from_camchain(entry)


def _one_of_each():
    return [C.Pinhole(300.0, 301.0, 319.5, 239.5, 640, 480, -0.2, 0.04, 1e-4, 2e-4),
            C.Pinhole(300.0, 301.0, 319.5, 239.5, 640, 480),
            C.KannalaBrandt(190.0, 191.0, 319.0, 241.0, 640, 480, 0.01, -0.004, 0.0008, -0.0001),
            C.Equidistant(120.0, 120.0, 319.5, 239.5, 640, 480),
            C.DoubleSphere(160.0, 161.0, 320.5, 240.2, 640, 480, -0.18, 0.59),
            C.EUCM(170.0, 171.0, 321.0, 239.0, 640, 480, 0.6, 1.05),
            C.UCM(170.0, 171.0, 321.0, 239.0, 640, 480, 0.63),
            C.Omni(420.0, 421.0, 322.0, 238.0, 640, 480, 1.1, -0.05, 0.005, 1e-4, 2e-4),
            OCamCalib([-100.0, 0.0, 1e-3, 2e-6], [150.0, 60.0, -4.0, 1.5], 239.2, 320.7, 640, 480,
                      1.001, 0.0004, -0.0003, fov_deg=200.0)]


@pytest.mark.parametrize("cam", _one_of_each(), ids=lambda c: type(c).__name__)
def test_camchain_round_trip_is_exact_for_every_model(cam):
    entry = camera_to_camchain(cam)
    for back in (camera_from_camchain(entry), camera_from_camchain(json.loads(json.dumps(entry))),
                 camera_from_camchain(yaml.safe_load(yaml.safe_dump(entry)))):
        assert type(back) is type(cam) and back == cam


# ----------------------------------------------------------------------------- 5. FOV-only rigs
@pytest.fixture(scope="module")
def random_pair(tmp_path_factory):
    """The same random-rig render with and without --native (ERP height 16, native 24x24)."""
    from omnibench.cli import main as cli
    root = tmp_path_factory.mktemp("random")
    base = ["render", "--scenes", "demo:0", "--groups-per-scene", "1", "--height", "16", "--rig", "random"]
    assert cli(base + ["--out", str(root / "plain")]) == 0
    assert cli(base + ["--native", "--native-size", "24", "--out", str(root / "native")]) == 0
    return root / "plain", root / "native"


def test_fov_only_rig_renders_equidistant_views_of_its_fov(random_pair, caster):
    native = random_pair[1]
    group, row = open_dataset(native)[0], _rows(native)[0]
    stats = {}
    xs, ys = np.meshgrid(np.arange(24.0), np.arange(24.0))
    for i, view in enumerate(group.views):
        entry = json.loads(row["native_camera"][i])
        theta_max = math.radians(view.fov_deg) / 2
        f = 12.0 / theta_max
        assert entry["camera_model"] == "pinhole" and entry["distortion_model"] == "equidistant"
        assert entry["distortion_coeffs"] == [0.0, 0.0, 0.0, 0.0] and entry["resolution"] == [24, 24]
        assert entry["intrinsics"] == pytest.approx([f, f, 11.5, 11.5], rel=1e-12)
        # beyond the cone (|m| = θ > θ_max, never a tie: centres sit at half-integer offsets)
        outside = np.hypot(xs - 11.5, ys - 11.5) / f > theta_max
        assert np.all(view.native.depth[outside] == 0) and np.all(view.native.rgb[outside] == 0)
        _depth_agreement(caster, entry, view, stats, f"random view {i} ({view.fov_deg:.0f} deg)")
    print(stats)


# ----------------------------------------------------------------------------- 6. CLI
def test_native_without_a_ray_casting_renderer_is_one_error_line(capsys, tmp_path):
    out = tmp_path / "out"
    rc, _, err = run_cli(capsys, "render", "--scenes", "demo:0", "--groups-per-scene", "1", "--height", "16",
                         "--native", "--renderer", "pyrender", "--out", out)
    line = one_error_line(err)
    assert rc != 0 and "--native" in line and "pyrender" in line and "mitsuba" in line
    assert not out.exists()


@pytest.mark.parametrize("flag,value", [("--native-size", "0"), ("--native-size", "9000"),
                                        ("--native-scale", "-1"), ("--native-scale", "0")])
def test_bad_native_sizes_are_one_error_line(capsys, tmp_path, flag, value):
    out = tmp_path / "out"
    rc, _, err = run_cli(capsys, "render", "--scenes", "demo:0", "--groups-per-scene", "1", "--height", "16",
                         "--native", flag, value, "--out", out)
    assert rc != 0 and flag in one_error_line(err)
    assert not out.exists()


def test_native_with_spp_and_normals(capsys, tmp_path, random_pair):
    """--spp 4 --normals: native_normals present, unit where valid, 0 elsewhere, facing the camera;
    depth and validity stay the centre ray's (equal to the spp 1 render's)."""
    reader = _render(capsys, tmp_path / "out", "--height", "16", "--rig", "random", "--native",
                     "--native-size", "24", "--spp", "4", "--normals")
    assert "native_normals" in pq.read_schema(next((tmp_path / "out" / "shards").glob("*.parquet"))).names
    plain = open_dataset(random_pair[1])[0]
    changed = 0
    for view, ref in zip(reader[0].views, plain.views):
        n = view.native
        assert n.normals is not None and n.normals.shape == (24, 24, 3)
        np.testing.assert_array_equal(n.depth, ref.native.depth)
        norm = np.linalg.norm(n.normals[n.valid], axis=-1)
        assert np.all(np.abs(norm - 1) < 2e-3)
        assert np.all(n.normals[~n.valid] == 0)
        rays, _ = n.camera.unproject(n.camera.pixel_grid())
        assert np.all(np.sum(n.normals[n.valid] * rays[n.valid], axis=-1) < 1e-3)
        assert np.abs(n.rgb.astype(int) - ref.native.rgb.astype(int)).mean() < 20
        changed += int(np.sum(np.any(n.rgb != ref.native.rgb, axis=-1)))
    assert changed > 0   # the sub-pixel samples did blend colours (at edges and in textures)


PRE_NATIVE_COLUMNS = ["group_id", "dataset", "scene_id", "split", "num_views", "height", "width", "fov_deg",
                      "T_world_cam", "rgb", "depth", "rig", "seed", "renderer"]


def test_without_native_the_shards_are_unchanged(random_pair):
    """A render without --native has the pre-native columns only, and its ERP cells and config hash
    are those of the same render with --native (whose config differs only by its "native" entry)."""
    plain, native = random_pair
    shards = sorted(p.name for p in (plain / "shards").glob("*.parquet"))
    assert shards == sorted(p.name for p in (native / "shards").glob("*.parquet"))
    for name in shards:
        a, b = pq.read_table(plain / "shards" / name), pq.read_table(native / "shards" / name)
        assert a.schema.names == PRE_NATIVE_COLUMNS
        assert b.schema.names == PRE_NATIVE_COLUMNS + ["native_rgb", "native_depth", "native_camera"]
        assert json.loads(a.schema.metadata[b"huggingface"])["info"]["features"].keys() == {"rgb", "depth"}
        for col in PRE_NATIVE_COLUMNS:
            assert a.column(col).to_pylist() == b.column(col).to_pylist(), col
    ma, mb = (json.loads((p / "manifest.json").read_text()) for p in (plain, native))
    assert "native" not in ma["config"] and "native" in mb["config"]
    rest = {k: v for k, v in mb["config"].items() if k != "native"}
    assert config_sha256(ma["config"]) == ma["config_sha256"] == config_sha256(rest)
    assert ma["content_sha256"] != mb["content_sha256"]


def test_depth_noise_perturbs_valid_native_pixels_on_their_own_stream():
    """depth_noise: native depth = clean depth x (1 + noise x N(0, 1)) with N drawn from the view's
    own stream (seed, NATIVE_NOISE_STREAM, view), invalid pixels staying 0; checked against a draw
    made here with numpy."""
    from omnibench.render import RenderConfig, make_renderer
    from omnibench.render.native import NATIVE_NOISE_STREAM, equidistant_for_fov, render_native

    renderer = make_renderer("mitsuba", generate_demo_scene(0, "train"))
    T = np.eye(4)[None].copy()
    T[0, :3, 3] = [2.0, 2.0, 1.5]
    cam = equidistant_for_fov(200.0, 40)
    clean = render_native(renderer, T, [cam], [200.0], RenderConfig(height=8))[0].depth
    noisy = render_native(renderer, T, [cam], [200.0], RenderConfig(height=8, depth_noise=0.01), seed=7)[0].depth
    n = np.random.default_rng((7, NATIVE_NOISE_STREAM, 0)).standard_normal((40, 40)).astype(np.float32)
    want = clean * (1 + np.float32(0.01) * n)
    ok = clean > 0
    assert ok.mean() > 0.5 and np.all(noisy[~ok] == 0)
    np.testing.assert_allclose(noisy[ok], want[ok], rtol=1e-6)
    renderer.close()
