"""Metrics (docs/design.md §7) against values computed by hand on small arrays; numpy and torch agree."""

import math

import numpy as np
import pytest
import torch

from omnibench.eval.metrics import MetricConfig, compute_metrics, mean_metrics, metric_keys
from omnibench.geometry.erp import row_weights

GT = np.array([[1.0, 2.0, 0.0],
               [4.0, 5.0, 6.0]])
PRED = np.array([[1.0, 4.0, 3.0],
                 [0.0, 5.5, np.nan]])


def test_hand_computed_values_with_masks():
    m = compute_metrics(PRED, GT)
    # scored pixels: (1 vs 1), (4 vs 2), (5.5 vs 5); GT 0 is invalid, pred 0 and NaN are not predicted
    assert m["n_pixels"] == 3
    assert m["coverage"] == pytest.approx(3 / 5)
    assert m["abs_rel"] == pytest.approx((0 / (1 + 1e-6) + 2 / (2 + 1e-6) + 0.5 / (5 + 1e-6)) / 3, rel=1e-12)
    assert m["rmse"] == pytest.approx(math.sqrt((0 + 4 + 0.25) / 3))
    assert m["log10"] == pytest.approx((0 + math.log10(2) + math.log10(1.1)) / 3)
    assert m["delta1"] == pytest.approx(2 / 3)
    assert m["delta2"] == pytest.approx(2 / 3)  # ratio 2 > 1.5625
    assert m["delta3"] == pytest.approx(2 / 3)  # ratio 2 > 1.953125


def test_epsilon_enters_abs_rel():
    g = np.array([[1e-6, 1.0]])
    p = np.array([[2e-6, 1.0]])
    m = compute_metrics(p, g, eps=1e-6)
    assert m["abs_rel"] == pytest.approx((1e-6 / 2e-6 + 0) / 2)
    assert compute_metrics(p, g, eps=0.0)["abs_rel"] == pytest.approx(0.5)


def test_domain_mask_restricts_gt_valid_and_scored():
    mask = np.array([[True, True, True], [False, True, True]])
    m = compute_metrics(PRED, GT, mask=mask)
    # GT-valid in domain: 1, 2, 5, 6 -> scored 1, 2, 5
    assert m["n_pixels"] == 3 and m["coverage"] == pytest.approx(3 / 4)


def test_range_cap_and_min_depth_exclude_gt():
    m = compute_metrics(PRED, GT, max_depth=4.5, min_depth=1.5)
    # GT-valid: 2, 4 -> only (4 vs 2) is predicted
    assert m["n_pixels"] == 1 and m["coverage"] == pytest.approx(0.5)
    assert m["abs_rel"] == pytest.approx(2 / (2 + 1e-6))


def test_prediction_clamping():
    g = np.array([[1.0, 2.0, 20.0]])
    p = np.array([[0.05, 2.0, 50.0]])
    m = compute_metrics(p, g, clamp_min=0.1, clamp_max=10.0)
    # clamped: 0.1, 2, 10
    assert m["abs_rel"] == pytest.approx((0.9 / (1 + 1e-6) + 0 + 10 / (20 + 1e-6)) / 3)
    assert m["rmse"] == pytest.approx(math.sqrt((0.81 + 0 + 100) / 3))
    # clamping never invents predictions where there were none
    p0 = np.array([[0.0, 2.0, 50.0]])
    assert compute_metrics(p0, g, clamp_min=0.1)["n_pixels"] == 2


def test_area_weighting_normalised_by_sum_of_weights():
    H, W = 4, 8
    g = np.ones((H, W))
    p = np.ones((H, W))
    p[0] = 2.0  # the top row is wrong by a factor 2 (AbsRel 1 there)
    w = row_weights(H)
    m = compute_metrics(p, g, area_weighting=True)
    assert m["abs_rel"] == pytest.approx(w[0] * 1.0 / w.sum(), rel=1e-6)
    assert m["delta1"] == pytest.approx(1 - w[0] / w.sum())
    assert m["n_pixels"] == H * W  # a count, not a weight
    unweighted = compute_metrics(p, g)
    assert unweighted["abs_rel"] == pytest.approx(0.25, rel=1e-5)
    # explicit weights multiply in and are normalised the same way
    ew = np.zeros((H, W))
    ew[:, :4] = 1
    m2 = compute_metrics(p, g, weights=ew)
    assert m2["abs_rel"] == pytest.approx(0.25, rel=1e-5) and m2["coverage"] == 1.0


def test_perfect_prediction():
    rng = np.random.default_rng(0)
    g = rng.uniform(0.5, 10, (8, 16))
    m = compute_metrics(g.copy(), g)
    assert m["abs_rel"] == 0 and m["rmse"] == 0 and m["log10"] == 0
    assert m["delta1"] == m["delta2"] == m["delta3"] == 1
    assert m["coverage"] == 1 and m["n_pixels"] == 128


def test_double_prediction():
    g = np.random.default_rng(1).uniform(0.5, 10, (8, 16))
    m = compute_metrics(2 * g, g)
    assert m["delta1"] == 0
    assert m["abs_rel"] == pytest.approx(1.0, abs=1e-5)  # 1 - ε/(D+ε)
    assert m["log10"] == pytest.approx(math.log10(2))


def test_empty_mask_gives_nan_not_zero():
    m = compute_metrics(np.zeros((2, 4)), np.ones((2, 4)))
    assert m["n_pixels"] == 0 and m["coverage"] == 0
    for k in ("abs_rel", "rmse", "log10", "delta1"):
        assert math.isnan(m[k])


def test_torch_matches_numpy_and_per_item():
    g = np.stack([GT, GT * 2])
    p = np.stack([PRED, GT * 2])
    mn = compute_metrics(p, g, per_item=True)
    mt = compute_metrics(torch.tensor(p), torch.tensor(g), per_item=True)
    for k in metric_keys():
        assert np.allclose(np.asarray(mt[k]), mn[k], equal_nan=True)
    assert mn["abs_rel"][1] == 0 and mn["n_pixels"].tolist() == [3, 5]
    # pooled == all pixels at once
    pooled = compute_metrics(torch.tensor(p, dtype=torch.float32), torch.tensor(g, dtype=torch.float32))
    assert pooled["n_pixels"] == 8
    assert isinstance(pooled["abs_rel"], float)


def test_config_validation_and_record():
    cfg = MetricConfig(max_depth=10.0, area_weighting=True)
    assert cfg.to_dict() == {"eps": 1e-6, "min_depth": None, "max_depth": 10.0, "clamp_min": None,
                             "clamp_max": None, "area_weighting": True}
    with pytest.raises(ValueError):
        MetricConfig(min_depth=5, max_depth=1)
    with pytest.raises(ValueError):
        compute_metrics(np.ones((2, 3)), np.ones((2, 4)))
    with pytest.raises(ValueError):
        compute_metrics(np.ones((2, 3)), np.ones((2, 3)), area_weighting=True)  # not an ERP grid


def test_mean_metrics_skips_empty_items():
    a = compute_metrics(np.ones((2, 4)), np.ones((2, 4)))
    b = compute_metrics(np.zeros((2, 4)), np.ones((2, 4)))
    m = mean_metrics([a, b])
    assert m["abs_rel"] == 0 and m["n_pixels"] == 8
    assert m["coverage"] == 0.5  # coverage 0 of the empty item still counts
