"""The baseline adapters against small stand-in modules laid out like the upstream code (OpenStereo v2,
timm before and after 0.6, VGGT, OmniStereo), for machines where the real code is not installed.

The stand-ins are written here, a few lines each: same module paths, class names and attributes the
adapters touch, nothing copied. The real-code runs are ``scripts/check_baselines.py`` (baselines/README.md).
"""

from __future__ import annotations

import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

from omnibench.errors import DependencyError, InputError

torch = pytest.importorskip("torch")


def _write(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(textwrap.dedent(text))
    return root


def _forget(*prefixes: str) -> None:
    for name in list(sys.modules):
        if any(name == p or name.startswith(p + ".") for p in prefixes):
            del sys.modules[name]


@pytest.fixture
def clean_modules():
    """Stand-ins leave neither modules nor their folders on sys.path (the adapters prepend checkouts)."""
    saved = list(sys.path)
    _forget("timm", "stereo", "vggt", "models", "utils")
    yield
    _forget("timm", "stereo", "vggt", "models", "utils")
    sys.path[:] = saved


# =============================================================================== LightStereo + timm

#: timm's features_only MobileNetV2 stem, both ways: < 0.6 keeps ``bn1`` (BatchNorm2d) + ``act1``;
#: >= 0.6 has ``bn1`` = BatchNormAct2d (the activation inside, attribute ``act``) and no ``act1``.
TIMM_STANDIN = """
    import torch.nn as nn

    STYLE = "{style}"


    class BatchNormAct2d(nn.BatchNorm2d):
        def __init__(self, c):
            super().__init__(c)
            self.act = nn.ReLU6()

        def forward(self, x):
            return self.act(super().forward(x))


    class EfficientNetFeatures(nn.Module):
        def __init__(self):
            super().__init__()
            self.conv_stem = nn.Conv2d(3, 8, 3, stride=2, padding=1, bias=False)
            if STYLE == "old":
                self.bn1 = nn.BatchNorm2d(8)
                self.act1 = nn.ReLU6()
            else:
                self.bn1 = BatchNormAct2d(8)
            self.blocks = nn.Sequential(nn.Conv2d(8, 8, 3, padding=1))


    def create_model(name, pretrained=False, features_only=False):
        if pretrained:
            raise RuntimeError("stand-in timm: pretrained=True would download ImageNet weights")
        return EfficientNetFeatures()
"""

OPENSTEREO_STANDIN = {
    "stereo/__init__.py": "raise ImportError('stand-in: the package __init__ must not run')\n",
    "stereo/modeling/__init__.py": "raise ValueError('stand-in: FoundationStereo import failed')\n",
    "stereo/modeling/models/lightstereo/__init__.py": "",
    "stereo/modeling/models/lightstereo/backbone.py": """
        import timm
        import torch.nn as nn


        class Backbone(nn.Module):
            def __init__(self):
                super().__init__()
                model = timm.create_model('mobilenetv2_100', pretrained=True, features_only=True)
                self.conv_stem = model.conv_stem
                self.bn1 = model.bn1
                self.act1 = model.act1
                self.block0 = model.blocks[0]

            def forward(self, x):
                return self.block0(self.act1(self.bn1(self.conv_stem(x))))
    """,
    "stereo/modeling/models/lightstereo/lightstereo.py": """
        import torch
        import torch.nn as nn
        import torch.nn.functional as F

        from .backbone import Backbone


        class LightStereo(nn.Module):
            def __init__(self, cfgs):
                super().__init__()
                self.max_disp = cfgs.MAX_DISP
                self.backbone = Backbone()
                self.head = nn.Conv2d(16, 1, 1)

            def forward(self, data):
                f = torch.cat([self.backbone(data['left']), self.backbone(data['right'])], 1)
                disp = F.interpolate(self.head(f), size=data['left'].shape[-2:], mode='bilinear')
                return {'disp_pred': disp.abs() * 4}
    """,
    "cfgs/lightstereo/lightstereo_m_sceneflow.yaml": """
        MODEL:
          NAME: LightStereo
          MAX_DISP: 192
          LEFT_ATT: true
          AGGREGATION_BLOCKS: [4, 8, 16]
          EXPANSE_RATIO: 4
    """,
}


def _lightstereo_under(tmp_path: Path, style: str, weights=None):
    """Build the stand-in LightStereo under a stand-in timm of ``style`` (old / new)."""
    from omnibench.methods.lightstereo import build_lightstereo_model

    _forget("timm", "stereo")
    timm_dir = _write(tmp_path / f"timm-{style}", {"timm/__init__.py": TIMM_STANDIN.format(style=style)})
    repo = _write(tmp_path / "OpenStereo", OPENSTEREO_STANDIN)
    sys.path.insert(0, str(timm_dir))
    try:
        torch.manual_seed(0)
        return build_lightstereo_model(repo, weights)[0]
    finally:
        sys.path.remove(str(timm_dir))


def test_lightstereo_builds_on_new_timm_and_matches_old_timm(tmp_path, clean_modules):
    old = _lightstereo_under(tmp_path, "old")
    assert type(old.backbone.act1).__name__ == "ReLU6"
    ckpt = tmp_path / "LightStereo-M-SceneFlow.ckpt"
    torch.save({"model_state": {f"module.{k}": v for k, v in old.state_dict().items()}}, ckpt)
    x = torch.randn(1, 3, 32, 64, generator=torch.Generator().manual_seed(3))
    data = {"left": x, "right": torch.roll(x, -2, dims=-1)}
    with torch.no_grad():
        ref = old(data)["disp_pred"]
    new = _lightstereo_under(tmp_path, "new", weights=ckpt)
    assert type(new.backbone.act1).__name__ == "Identity"
    assert type(new.backbone.bn1).__name__ == "BatchNormAct2d"
    with torch.no_grad():
        got = new(data)["disp_pred"]
    assert torch.equal(got, ref)  # same function, same state-dict keys: bit for bit
    # without the fix the new-style stem fails exactly as the real OpenStereo does
    from omnibench.methods import lightstereo as ls

    _forget("timm", "stereo")
    timm_dir = _write(tmp_path / "timm-new", {"timm/__init__.py": TIMM_STANDIN.format(style="new")})
    sys.path.insert(0, str(timm_dir))
    try:
        original = ls._restore_act1
        ls._restore_act1 = lambda m: m
        with pytest.raises(AttributeError, match="act1"):
            ls.build_lightstereo_model(tmp_path / "OpenStereo", None)
    finally:
        ls._restore_act1 = original
        sys.path.remove(str(timm_dir))


def test_lightstereo_import_error_names_the_torchvision_fix(tmp_path, clean_modules, monkeypatch):
    from omnibench.methods.lightstereo import import_lightstereo

    broken = _write(tmp_path / "broken", {"timm/__init__.py": (
        "raise RuntimeError('operator torchvision::nms does not exist')\n")})
    monkeypatch.syspath_prepend(str(broken))
    with pytest.raises(DependencyError) as e:
        import_lightstereo(_write(tmp_path / "OpenStereo", OPENSTEREO_STANDIN))
    msg = str(e.value)
    assert "torchvision::nms" in msg and "--index-url" in msg and "torchvision==0." in msg
    assert "baselines/README.md" in msg


@pytest.mark.parametrize("missing, named", [("torchvision", "needs the 'torchvision' package"),
                                             ("timm", "needs the 'timm' package")])
def test_lightstereo_import_error_names_the_missing_package(tmp_path, clean_modules, monkeypatch, missing, named):
    """timm imports torchvision first: a missing torchvision is reported as torchvision, not as timm."""
    from omnibench.methods.lightstereo import import_lightstereo

    standin = _write(tmp_path / "timm-needs-tv", {"timm/__init__.py": "import torchvision\n"})
    monkeypatch.syspath_prepend(str(standin))
    monkeypatch.setitem(sys.modules, missing, None)  # importing it raises ModuleNotFoundError
    with pytest.raises(DependencyError) as e:
        import_lightstereo(_write(tmp_path / "OpenStereo", OPENSTEREO_STANDIN))
    msg = str(e.value)
    assert named in msg and "torchvision==0." in msg and "baselines/README.md" in msg
    if missing == "torchvision":
        assert "'timm' package" not in msg


def test_lightstereo_weights_of_another_config_name_the_option(tmp_path, clean_modules):
    """A checkpoint that does not fit the config: the message names the real setting, --option lightstereo_config."""
    model = _lightstereo_under(tmp_path, "new")
    ckpt = tmp_path / "other.ckpt"
    torch.save({"model_state": dict(list(model.state_dict().items())[:-2])}, ckpt)
    with pytest.raises(InputError, match=r"missing keys.*--option lightstereo_config=PATH"):
        _lightstereo_under(tmp_path, "new", weights=ckpt)


def test_torchvision_fix_pairs_versions(monkeypatch):
    from omnibench.methods.lightstereo import torchvision_fix, torchvision_version

    # pairs published on pytorch.org's "previous versions" page
    published = {"2.0.0": "0.15.1", "2.0.1": "0.15.2", "2.1.2": "0.16.2", "2.2.0": "0.17.0", "2.4.1": "0.19.1",
                 "2.5.1": "0.20.1", "2.7.1": "0.22.1", "2.13.0+cpu": "0.28.0", "2.4.1+cu121": "0.19.1"}
    assert {t: torchvision_version(t) for t in published} == published
    assert torchvision_version("1.13.1") is None and torchvision_version("nightly") is None
    monkeypatch.setattr(torch, "__version__", "2.13.0+cpu")
    monkeypatch.setattr(torch.version, "cuda", None)
    assert torchvision_fix().startswith("pip install --no-deps torchvision==0.28.0 "
                                        "--index-url https://download.pytorch.org/whl/cpu ")
    monkeypatch.setattr(torch, "__version__", "2.4.1+cu121")
    monkeypatch.setattr(torch.version, "cuda", "12.1")
    assert "torchvision==0.19.1 --index-url https://download.pytorch.org/whl/cu121" in torchvision_fix()


# =============================================================================== VGGT

VGGT_STANDIN = {
    "vggt/__init__.py": "",
    "vggt/models/__init__.py": "",
    "vggt/utils/__init__.py": "",
    "vggt/models/vggt.py": """
        import torch
        import torch.nn as nn


        class VGGT(nn.Module):
            def __init__(self, img_size=518, patch_size=14, embed_dim=8, enable_track=True):
                super().__init__()
                self.embed = nn.Conv2d(3, embed_dim, 1)
                self.depth_head = nn.Conv2d(embed_dim, 2, 1)
                self.point_head = nn.Conv2d(embed_dim, 4, 1)
                nn.init.trunc_normal_(self.embed.weight, std=0.02)
                # like VGGT's ImageNet mean/std: a non-persistent buffer, absent from checkpoints
                self.register_buffer("_mean", torch.FloatTensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1),
                                     persistent=False)

            def forward(self, images):
                x = images[None] if images.dim() == 4 else images
                b, s = x.shape[:2]
                f = self.embed(x.flatten(0, 1) - self._mean)
                d = self.depth_head(f)
                p = self.point_head(f)
                h, w = x.shape[-2:]
                return {"pose_enc": torch.zeros(b, s, 9),
                        "depth": (1 + d[:, :1].exp()).view(b, s, 1, h, w).permute(0, 1, 3, 4, 2),
                        "depth_conf": (1 + d[:, 1].exp()).view(b, s, h, w),
                        "world_points": p[:, :3].view(b, s, 3, h, w).permute(0, 1, 3, 4, 2),
                        "world_points_conf": (1 + p[:, 3].exp()).view(b, s, h, w)}
    """,
    "vggt/utils/pose_enc.py": """
        import torch


        def pose_encoding_to_extri_intri(pose_enc, image_size_hw):
            b, s = pose_enc.shape[:2]
            h, w = image_size_hw
            extr = torch.zeros(b, s, 3, 4)
            extr[..., :3, :3] = torch.eye(3)
            intr = torch.zeros(b, s, 3, 3)
            intr[..., 0, 0] = intr[..., 1, 1] = w / 2
            intr[..., 0, 2], intr[..., 1, 2], intr[..., 2, 2] = w / 2, h / 2, 1
            return extr, intr
    """,
}


def test_vggt_loads_onto_meta_parameters_with_the_checkpoint_tensors(tmp_path, clean_modules):
    from omnibench.methods.vggt import import_vggt, load_vggt_model, parameters_on_meta

    repo = _write(tmp_path / "vggt-clone", VGGT_STANDIN)
    VGGT = import_vggt(str(repo))
    torch.manual_seed(0)
    ref = VGGT()
    path = tmp_path / "model.pt"
    torch.save(ref.state_dict(), path)
    with parameters_on_meta():
        empty = VGGT()
    assert all(p.is_meta for p in empty.parameters())  # construction allocated no weights
    assert not empty._mean.is_meta  # buffers stay real
    model, note = load_vggt_model(VGGT, path)
    assert "memory-mapped" in note and not any(p.is_meta for p in model.parameters())
    for (k, a), (_, b) in zip(ref.state_dict().items(), model.state_dict().items()):
        assert torch.equal(a, b), k
    assert torch.equal(model._mean, ref._mean)
    x = torch.rand(2, 3, 14, 14)
    with torch.no_grad():
        assert torch.equal(model(x)["depth"], ref(x)["depth"])
    # a checkpoint that does not fit says so instead of leaving empty parameters
    bad = tmp_path / "bad.pt"
    torch.save({k: v for k, v in ref.state_dict().items() if not k.startswith("embed")}, bad)
    with pytest.raises(InputError, match="missing keys"):
        load_vggt_model(VGGT, bad)


def test_vggt_registry_build_runs_and_uses_depth_conf(tmp_path, clean_modules):
    from omnibench.methods.registry import build_method
    from test_adapters_oracle import make_group
    from test_rectify import ring_poses

    repo = _write(tmp_path / "vggt-clone", VGGT_STANDIN)
    from omnibench.methods.vggt import import_vggt

    torch.manual_seed(1)
    w = tmp_path / "model.pt"
    torch.save(import_vggt(str(repo))().state_dict(), w)
    g = make_group(ring_poses(n=2, radius=0.1), height=16)
    seen = {}
    for points in ("points", "depth"):
        method = build_method("vggt", weights=str(w), repo=str(repo), device="cpu", vggt_size=14,
                              vggt_points=points)
        assert method.scale_free and "memory-mapped" in method.describe()["notes"]
        inp = method.prepare(g)
        pred = method.network(inp)
        assert pred.depth_conf.shape == pred.depth.shape == (4, 14, 14)
        out = method.finish(g, inp, pred)
        hit = out.fused_depth > 0
        assert hit.any()
        seen[points] = (out.fused_confidence[hit], pred)
    # each variant's fused confidence comes from its own head's confidence range
    for points, key in (("points", "world_points_conf"), ("depth", "depth_conf")):
        conf, pred = seen[points]
        src = getattr(pred, key)
        assert conf.min() >= src.min() - 1e-5 and conf.max() <= src.max() + 1e-5
    assert not np.isclose(seen["points"][1].world_points_conf, seen["points"][1].depth_conf).all()


# =============================================================================== OmniStereo

def _omnistereo_checkout(root: Path, missing: str) -> Path:
    return _write(root, {
        "models/__init__.py": "",
        "utils/__init__.py": "",
        "models/omnistereo.py": "import numpy as np\nfrom utils.iter_pixels import iter_pixels\n",
        "utils/iter_pixels.py": f"import {missing}\n\ndef iter_pixels():\n    pass\n",
    })


@pytest.mark.parametrize("missing,fix", [("iter_pixels_cuda", "utils/iter_pixels_cuda && python setup.py install"),
                                         ("scipy_absent_standin", "pip install scipy_absent_standin")])
def test_omnistereo_import_error_names_the_missing_module(tmp_path, clean_modules, missing, fix):
    from omnibench.methods.omnistereo import import_omnistereo

    repo = _omnistereo_checkout(tmp_path / "OmniStereo", missing)
    with pytest.raises(DependencyError) as e:
        import_omnistereo(repo)
    msg = str(e.value)
    assert f"imports '{missing}'" in msg and fix in msg
    assert "models.omnistereo" not in sys.modules and "utils.iter_pixels" not in sys.modules


def test_omnistereo_import_error_for_torchvision_gives_the_matching_build(tmp_path, clean_modules):
    from omnibench.methods.omnistereo import import_omnistereo

    repo = _omnistereo_checkout(tmp_path / "OmniStereo", "torchvision_standin_absent")
    (repo / "models" / "omnistereo.py").write_text("from torchvision_standin_absent import transforms\n")
    with pytest.raises(DependencyError, match="torchvision_standin_absent"):
        import_omnistereo(repo)
    from omnibench.methods.omnistereo import _module_fix

    assert "--index-url" in _module_fix("torchvision")


def test_omnistereo_passes_one_fov_for_all_cameras():
    from omnibench.methods.omnistereo import OmniStereoMethod
    from test_adapters_oracle import make_group
    from test_rectify import ring_poses

    g = make_group(ring_poses(radius=0.1), height=16)
    g.fov_deg = [230.5, 200.9, 250.0, 210.0]
    method = OmniStereoMethod(lambda i: None, fisheye_size=48)
    assert method.prepare(g).fov_deg == 200
    assert "one FOV for all cameras" in method.describe()["notes"]


# =============================================================================== scale-free rows

def test_scale_free_method_unaligned_warns_and_rows_say_so(tmp_path):
    from test_eval_harness import GTOracle, make_group as harness_group, reader_of, write_dataset

    from omnibench.errors import PredictionWarning
    from omnibench.eval.per_group import read_per_group
    from omnibench.eval.runner import run_eval
    from omnibench.eval.protocol import EvalConfig

    ds = write_dataset(tmp_path / "ds", [harness_group("s", 0), harness_group("s", 1)])
    r = reader_of(ds)

    class UpToScale(GTOracle):
        scale_free = True

    with pytest.warns(PredictionWarning, match="scale-free"):
        res, rows = run_eval(None, ds, tmp_path / "raw", EvalConfig(), {}, methods={"v": UpToScale(r, 0.4)})
    assert any("--align median" in w for w in res.warnings)
    per = read_per_group(res.per_group_csv)
    assert {p["scale"] for p in per} == {"scale-free-unaligned"}
    assert "scale-free depth scored unaligned" in rows[0]["notes"] and rows[0]["alignment"] == "none"
    with warnings.catch_warnings():
        warnings.simplefilter("error", PredictionWarning)
        res2, rows2 = run_eval(None, ds, tmp_path / "med", EvalConfig(align="median"), {},
                               methods={"v": UpToScale(r, 0.4)})
    assert {p["scale"] for p in read_per_group(res2.per_group_csv)} == {"median-aligned"}
    assert res2.summaries["v"]["abs_rel"] < 1e-5 < res.summaries["v"]["abs_rel"]
    # a metric method stays "metric" and silent
    res3, _ = run_eval(None, ds, tmp_path / "metric", EvalConfig(), {}, methods={"m": GTOracle(r, 1.0)})
    assert {p["scale"] for p in read_per_group(res3.per_group_csv)} == {"metric"}
    assert not res3.warnings
