"""Metrics and statistics: known values, agreement with reference implementations."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.evaluation import metrics, stats


@pytest.fixture
def stacks():
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, size=(5, 24, 24, 3), dtype=np.uint8)
    b = np.clip(a.astype(int) + rng.integers(-20, 21, size=a.shape), 0, 255).astype(np.uint8)
    return a, b


def test_ssim_is_one_for_identical_images_and_matches_scikit_image(stacks):
    from skimage.metrics import structural_similarity

    a, b = stacks
    np.testing.assert_allclose(metrics.ssim(a, a), 1.0)
    ours = metrics.ssim(a, b)
    grey = metrics.grey
    ref = [structural_similarity(grey(a[i:i + 1])[0], grey(b[i:i + 1])[0], data_range=255,
                                 gaussian_weights=True, sigma=1.5, use_sample_covariance=False)
           for i in range(len(a))]
    np.testing.assert_allclose(ours, ref, atol=0.02)
    assert np.all(ours < 0.99)


def test_pixel_rmse_of_a_constant_offset():
    a = np.full((2, 4, 4, 3), 100, np.uint8)
    assert metrics.pixel_rmse(a, a + 3) == pytest.approx(3.0)


def test_runs_and_jumps_of_a_selected_path():
    os_ = np.array([0, 0, 0, 1, 1, 0, 0, 0])
    fn = np.array([3, 4, 5, 9, 10, 7, 7, 8])
    assert metrics.run_lengths(os_, fn).tolist() == [3, 2, 1, 2]
    assert metrics.natural_steps(os_, fn).sum() == 4


def test_builtin_metrics_of_a_perfect_copy_are_ideal(stacks):
    a, _ = stacks
    geo = np.random.default_rng(1).random((5, 2)) * 10
    os_, fn = np.zeros(5, int), np.arange(5)
    lm = np.random.default_rng(2).random((5, 20, 2)) * 30
    pair = metrics.SequencePair(fps=25, rec_os=os_, rec_fn=fn, syn_os=os_, syn_fn=fn,
                                rec_images=a, syn_images=a, rec_geometry=geo, syn_geometry=geo,
                                rec_landmarks=lm, syn_landmarks=lm,
                                rec_features=geo, syn_features=geo, select_seconds=0.01)
    chosen = metrics.select_metrics((), pair.provides())
    m, failed = metrics.score_sequence(pair, chosen)
    assert not failed
    assert list(m) == [n for n in metrics.DEFAULT_ORDER
                       if n not in ("articulation_rmse", "lip_closure_error")]
    assert m["lmd"] == 0
    assert m["pixel_rmse"] == 0 and m["ssim"] == pytest.approx(1.0)
    assert m["height_rmse"] == 0 and m["height_corr"] == pytest.approx(1.0)
    assert metrics.jumps(os_, fn) == 0 and m["jumps_per_s"] == 0 and m["mean_run"] == 5
    assert m["change_mean_ratio"] == pytest.approx(1.0)
    assert m["feature_distance"] == 0
    assert m["select_seconds"] == 0.01
    assert m["rtf"] == pytest.approx(0.2 / 0.01)


def test_pearson_of_a_constant_is_nan():
    assert np.isnan(metrics.pearson([1, 1, 1], [1, 2, 3]))


def test_bootstrap_interval_contains_the_mean_and_shrinks_with_n():
    rng = np.random.default_rng(0)
    small = rng.normal(5, 1, 10)
    big = rng.normal(5, 1, 400)
    m, lo, hi, n = stats.bootstrap_ci(small)
    assert lo < m < hi and n == 10
    m2, lo2, hi2, _ = stats.bootstrap_ci(big)
    assert (hi2 - lo2) < (hi - lo)
    assert lo2 < 5 < hi2
    assert stats.bootstrap_ci([np.nan, 1.0])[3] == 1


def test_paired_wilcoxon_detects_a_consistent_difference_only():
    rng = np.random.default_rng(0)
    a = rng.normal(0, 1, 20)
    _, p, n = stats.paired_wilcoxon(a, a + 0.5 + rng.normal(0, 0.05, 20))
    assert n == 20 and p < 1e-3
    _, p_null, _ = stats.paired_wilcoxon(a, a + rng.normal(0, 1, 20))
    assert p_null > 0.01
    assert np.isnan(stats.paired_wilcoxon(a, a)[1])


def test_holm_adjustment():
    np.testing.assert_allclose(stats.holm([0.01, 0.04, 0.03]), [0.03, 0.06, 0.06])
    assert np.isnan(stats.holm([np.nan, 0.5])[0])


def test_pairwise_tests_pair_by_sequence():
    per = {"x": {"s1": 1.0, "s2": 2.0, "s3": 3.0, "s4": 4.0, "s5": 5.0, "s6": 6.0},
           "y": {"s1": 2.0, "s2": 3.0, "s3": 4.0, "s4": 5.0, "s5": 6.0, "s6": 7.5}}
    (row,) = stats.pairwise_tests(per)
    assert row["a"] == "x" and row["b"] == "y" and row["n"] == 6
    assert row["median_diff"] == -1.0
    assert row["p"] == pytest.approx(0.03125)
