"""FastViDAR network: shapes for any S and odd sizes, positivity, the cross-frame paths of the
variants (no-global / window have none, aha / full do), padding invariance, attention counting."""

from __future__ import annotations

import pytest
import torch

from omnibench.errors import InputError
from omnibench.model import build_model
from omnibench.model.attention import count_attention


pytestmark = pytest.mark.usefixtures("one_torch_thread")



@pytest.fixture(scope="module")
def models():
    torch.manual_seed(0)
    return {v: build_model("tiny", v).eval() for v in ("aha", "no-global", "window", "full")}


@pytest.mark.parametrize("views", [1, 2, 4, 6])
@pytest.mark.parametrize("size", [(100, 200), (320, 640)])
def test_shapes_any_views_and_odd_sizes(models, views, size):
    h, w = size
    x = torch.rand(1, views, 3, h, w)
    with torch.no_grad():
        out = models["aha"](x)
    assert out["depth"].shape == (1, views, h, w) and out["confidence"].shape == (1, views, h, w)
    assert torch.isfinite(out["depth"]).all() and (out["depth"] > 0).all()
    assert (out["confidence"] >= 1).all()


@pytest.mark.parametrize("variant", ["no-global", "window", "full"])
def test_other_variants_shapes(models, variant):
    x = torch.rand(2, 3, 3, 90, 150)  # not W = 2H, not multiples of 32: adaptive padding
    with torch.no_grad():
        out = models[variant](x, torch.rand(2, 3, 90, 150) > 0.3)
    assert out["depth"].shape == (2, 3, 90, 150) and (out["depth"] > 0).all()


def _view0_change(model, views=4):
    g = torch.Generator().manual_seed(1)
    x = torch.rand(1, views, 3, 64, 128, generator=g)
    y = x.clone()
    y[:, 2] = torch.rand(3, 64, 128, generator=g)
    with torch.no_grad():
        a, b = model(x)["depth"], model(y)["depth"]
    assert not torch.allclose(a[:, 2], b[:, 2])  # view 2 itself did change
    return float((a[:, 0] - b[:, 0]).abs().max())


def test_no_global_has_no_cross_frame_path(models):
    assert _view0_change(models["no-global"]) == 0.0
    assert _view0_change(models["window"]) == 0.0


def test_aha_and_full_have_a_cross_frame_path(models):
    assert _view0_change(models["aha"]) > 1e-6
    assert _view0_change(models["full"]) > 1e-6


def test_batch_items_are_independent_in_eval(models):
    x = torch.rand(2, 2, 3, 64, 128)
    with torch.no_grad():
        both = models["aha"](x)["depth"]
        one = models["aha"](x[:1])["depth"]
    assert torch.allclose(both[:1], one, atol=1e-5)


def test_fov_channel_defaults_to_all_ones(models):
    x = torch.rand(1, 2, 3, 64, 128)
    with torch.no_grad():
        a = models["aha"](x)["depth"]
        b = models["aha"](x, torch.ones(1, 2, 64, 128, dtype=torch.bool))["depth"]
        c = models["aha"](x, torch.zeros(1, 2, 64, 128, dtype=torch.bool))["depth"]
    assert torch.equal(a, b) and not torch.allclose(a, c)


def test_more_views_than_camera_embeddings_still_runs():
    m = build_model("tiny", "aha", max_views=2).eval()
    with torch.no_grad():
        out = m(torch.rand(1, 3, 3, 64, 128))
    assert out["depth"].shape == (1, 3, 64, 128)


def test_attention_is_counted_and_window_tokens_padded(models):
    m = models["aha"]
    with count_attention() as c, torch.no_grad():
        m(torch.rand(1, 4, 3, 320, 640))
    kinds = {r.kind for r in c.records}
    assert kinds == {"window", "frame", "global", "refine"}
    glob = [r for r in c.records if r.kind == "global"][0]
    win = [r for r in c.records if r.kind == "window"][0]
    # 640 x 320 -> 20 x 10 tokens at 1/32, padded to 21 x 14 = 6 windows of 49 (docs/design.md §6)
    assert (win.batch, win.length) == (4 * 6, 49) and (glob.batch, glob.length) == (1, 24)
    assert c.total("flops") > 0 and c.total("elements") > 0
    assert m.token_grid(320, 640) == {"grid": (10, 20), "padded_grid": (14, 21), "tokens": 200,
                                      "padded_tokens": 294, "windows": 6, "window_tokens": 49}


def test_build_model_errors():
    with pytest.raises(InputError, match="preset"):
        build_model("huge")
    with pytest.raises(InputError, match="variant"):
        build_model("tiny", "sparse")
    with pytest.raises(InputError, match="setting"):
        build_model("tiny", "aha", colour=3)
    m = build_model("small", "full")
    assert m.config["preset"] == "small" and m.config["variant"] == "full" and m.config["channels"] == 32


@pytest.mark.parametrize("size", [(32, 64), (64, 128), (96, 192), (320, 640), (100, 150)])
def test_learned_positional_bias_resizes_to_every_token_grid(size):
    """pos_bias=learned: one [D, 10, 20] table (the paper's 640 x 320 grid) resized to each 1/32 grid."""
    torch.manual_seed(0)
    m = build_model("tiny", pos_bias="learned", channels=8, heads=2).eval()
    h, w = size
    assert tuple(m.pos_table.shape) == (1, 64, 10, 20)
    grid = (-(-h // 32), -(-w // 32))
    f4 = torch.zeros(2, 64, *grid)
    bias = m.positional_bias(f4)
    assert tuple(bias.shape) == (1, 64, *grid)
    if grid == (10, 20):  # the table's own grid: used as is
        assert torch.equal(bias, m.pos_table)
    else:  # a resize keeps the table's mean per channel (bilinear / antialiased averaging)
        assert torch.allclose(bias.mean((-1, -2)), m.pos_table.mean((-1, -2)), atol=0.02)
    with torch.no_grad():
        out = m(torch.rand(1, 2, 3, h, w))
    assert tuple(out["depth"].shape) == (1, 2, h, w) and bool(torch.isfinite(out["depth"]).all())


def test_learned_bias_encodes_absolute_position_and_trains():
    m = build_model("tiny", pos_bias="learned", channels=8, heads=2)
    f4 = torch.zeros(1, 64, 2, 4)
    bias = m.positional_bias(f4)
    assert not torch.allclose(bias[..., 0, :], bias[..., 1, :])  # rows (latitudes) differ: absolute
    bias.sum().backward()
    assert m.pos_table.grad is not None and bool((m.pos_table.grad != 0).all())  # antialiased: every entry
    assert build_model("tiny", channels=8, heads=2).config["pos_bias"] == "learned"  # the paper's, the default
    conv = build_model("tiny", pos_bias="conv", channels=8, heads=2)
    assert conv.config["pos_bias"] == "conv" and not hasattr(conv, "pos_table")
    assert torch.equal(conv.positional_bias(f4), conv.pos(f4))
    with pytest.raises(Exception, match="pos_bias"):
        build_model("tiny", pos_bias="sinusoidal")
    with pytest.raises(Exception, match="pos_grid"):
        build_model("tiny", pos_bias="learned", pos_grid=(0, 4))


@pytest.mark.parametrize("size", [(2, 4), (3, 5), (4, 8), (13, 25), (20, 40), (1, 1)])
def test_positional_table_resize_matches_torch_interpolate(size):
    """The constant separable resize equals F.interpolate (bilinear, half-pixel, antialiased when shrinking)."""
    import torch.nn.functional as F

    m = build_model("tiny", pos_bias="learned", channels=8, heads=2)
    ref = F.interpolate(m.pos_table, size=size, mode="bilinear", align_corners=False,
                        antialias=size[0] < 10 or size[1] < 20)
    assert torch.allclose(m.positional_bias(torch.zeros(1, 64, *size)), ref, atol=1e-5)


def test_checkpoint_without_pos_bias_loads_as_conv(tmp_path):
    import json

    from safetensors.torch import load_file, save_file

    from omnibench.model.checkpoint import load_model, save_checkpoint

    old = build_model("tiny", pos_bias="conv", channels=8, heads=2).eval()
    save_checkpoint(tmp_path / "old.safetensors", old, {})
    # strip pos_bias / pos_grid from the stored config, as in checkpoints written before the option
    from safetensors import safe_open

    with safe_open(str(tmp_path / "old.safetensors"), "pt") as f:
        meta = dict(f.metadata())
    key = next(k for k, v in meta.items() if '"pos_bias"' in v)
    cfg = json.loads(meta[key])
    holder = cfg.get("model", cfg) if isinstance(cfg, dict) else cfg
    holder.pop("pos_bias", None)
    holder.pop("pos_grid", None)
    meta[key] = json.dumps(cfg)
    save_file(load_file(str(tmp_path / "old.safetensors")), str(tmp_path / "stripped.safetensors"), metadata=meta)
    back, c = load_model(tmp_path / "stripped.safetensors")
    assert c["pos_bias"] == "conv" and torch.equal(back.pos.weight, old.pos.weight)


def test_checkpoint_round_trip_keeps_the_positional_bias(tmp_path):
    from omnibench.model.checkpoint import load_model, save_checkpoint

    m = build_model("tiny", pos_bias="learned", pos_grid=(4, 8), channels=8, heads=2).eval()
    save_checkpoint(tmp_path / "m.safetensors", m, {})
    back, cfg = load_model(tmp_path / "m.safetensors")
    assert cfg["pos_bias"] == "learned" and tuple(cfg["pos_grid"]) == (4, 8)
    assert torch.equal(back.pos_table, m.pos_table)
