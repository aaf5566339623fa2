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


def test_ssim_is_one_for_identical_images_and_equals_scikit_image(stacks):
    from skimage.metrics import structural_similarity

    a, b = stacks
    np.testing.assert_allclose(metrics.ssim(a, a), 1.0)
    ours = metrics.ssim(a, b)
    grey = metrics.grey
    ref = [structural_similarity(grey(a[i]), grey(b[i]), data_range=255,
                                 gaussian_weights=True, sigma=1.5, use_sample_covariance=False)
           for i in range(len(a))]
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-6)
    assert np.all(ours < 0.99)


def test_ssim_equals_scikit_image_on_smooth_images_of_other_shapes():
    # smooth images (as mouths are), where including the border would change the value
    rng = np.random.default_rng(3)
    from scipy.ndimage import gaussian_filter
    from skimage.metrics import structural_similarity

    for shape in ((11, 11), (17, 30), (40, 23)):
        x = gaussian_filter(rng.normal(128, 60, (4, *shape, 3)), (0, 3, 3, 0))
        a = np.clip(x, 0, 255).astype(np.uint8)
        b = np.clip(x + 15 * np.sin(np.arange(shape[1]) / 3.0)[None, None, :, None], 0,
                    255).astype(np.uint8)
        ref = [structural_similarity(metrics.grey(a[i]), metrics.grey(b[i]), data_range=255,
                                     gaussian_weights=True, sigma=1.5,
                                     use_sample_covariance=False) for i in range(len(a))]
        np.testing.assert_allclose(metrics.ssim(a, b), ref, rtol=0, atol=1e-6)


def test_ssim_plugin_scores_the_mean_of_scikit_image_over_frames(stacks):
    from skimage.metrics import structural_similarity

    from toolkit import registry

    a, b = stacks
    n = len(a)
    pair = metrics.SequencePair(fps=25, rec_os=np.zeros(n, int), rec_fn=np.arange(n),
                                syn_os=np.zeros(n, int), syn_fn=np.arange(n),
                                rec_images=a, syn_images=b)
    ref = np.mean([structural_similarity(metrics.grey(a[i]), metrics.grey(b[i]),
                                         data_range=255, gaussian_weights=True, sigma=1.5,
                                         use_sample_covariance=False) for i in range(n)])
    assert registry.make_metric("ssim").score(pair) == pytest.approx(ref, abs=1e-6)


def test_ssim_of_images_smaller_than_its_window_is_an_error():
    a = np.zeros((2, 10, 12, 3), np.uint8)
    with pytest.raises(ValueError, match="at least 11 x 11"):
        metrics.ssim(a, a)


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


def test_pearson_of_a_constant_synthesis_is_zero_and_of_a_constant_recording_nan():
    assert metrics.pearson([1, 2, 3], [1, 1, 1]) == 0.0
    assert np.isnan(metrics.pearson([1, 1, 1], [1, 2, 3]))
    assert metrics.pearson([1, 2, 3], [2, 4, 6.5]) == pytest.approx(
        np.corrcoef([1, 2, 3], [2, 4, 6.5])[0, 1])


def test_a_frozen_synthesis_gets_a_height_correlation_of_zero_not_a_dropped_value():
    from toolkit import registry

    n = 6
    geo = np.stack([np.arange(n, dtype=float), np.full(n, 20.0)], axis=1)
    frozen = np.tile(geo[2], (n, 1))
    pair = metrics.SequencePair(fps=25, rec_os=np.zeros(n, int), rec_fn=np.arange(n),
                                syn_os=np.zeros(n, int), syn_fn=np.full(n, 2),
                                rec_geometry=geo, syn_geometry=frozen)
    assert registry.make_metric("height_corr").score(pair) == 0.0


def test_bootstrap_interval_is_scipy_bca_over_the_values():
    from scipy.stats import bootstrap

    x = np.random.default_rng(4).lognormal(0, 1, 12)
    m, lo, hi, n = stats.bootstrap_ci(x, 999, seed=7)
    ref = bootstrap((x,), np.mean, n_resamples=999, method="BCa",
                    rng=np.random.default_rng(7)).confidence_interval
    assert (lo, hi) == pytest.approx((ref.low, ref.high), rel=1e-12)
    assert m == pytest.approx(x.mean()) and n == 12
    # BCa differs from the percentile interval on skewed data, and is reproducible
    pct = bootstrap((x,), np.mean, n_resamples=999, method="percentile",
                    rng=np.random.default_rng(7)).confidence_interval
    assert (lo, hi) != pytest.approx((pct.low, pct.high), rel=1e-6)
    assert stats.bootstrap_ci(x, 999, seed=7) == (m, lo, hi, n)


def test_bootstrap_of_constant_or_single_values_is_sane():
    assert stats.bootstrap_ci([2.5, 2.5, 2.5]) == (2.5, 2.5, 2.5, 3)
    m, lo, hi, n = stats.bootstrap_ci([4.0])
    assert m == 4.0 and np.isnan(lo) and np.isnan(hi) and n == 1
    assert np.isnan(stats.bootstrap_ci([])[0])
    m, lo, hi, n = stats.bootstrap_ci([1.0, 3.0])
    assert n == 2 and (np.isnan(lo) or lo <= m <= hi)


def test_paired_wilcoxon_detects_a_consistent_difference_only():
    rng = np.random.default_rng(0)
    a = rng.normal(0, 1, 20)
    _, p, n = stats.paired_wilcoxon(a, a + 0.5 + rng.normal(0, 0.05, 20))
    assert n == 20 and p < 1e-3
    _, p_null, _ = stats.paired_wilcoxon(a, a + rng.normal(0, 1, 20))
    assert p_null > 0.01
    assert np.isnan(stats.paired_wilcoxon(a, a)[1])


def test_signed_rank_reports_the_non_zero_differences_it_used():
    a = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, np.nan])
    b = np.array([1.0, 2.0, 2.0, 3.0, 4.0, 5.0, 6.0, 0.0])
    r = stats.signed_rank(a, b)
    assert r["n"] == 7 and r["n_nonzero"] == 5
    # five positive differences of one size: the exact two-sided p is 2 / 2**5
    assert r["p"] == pytest.approx(2 / 2 ** 5)
    assert r["p"] == pytest.approx(stats.min_signed_rank_p(5))
    assert r["median_diff"] == 1.0


def test_smallest_attainable_p_and_the_sequences_needed():
    assert stats.min_signed_rank_p(6) == pytest.approx(1 / 32)
    assert stats.min_signed_rank_p(1) == 1.0
    # Holm over 3 tests at 0.05: 3 * 2**(1-n) < 0.05 needs n >= 7
    assert not stats.attainable(6, 3, 0.05) and stats.attainable(7, 3, 0.05)
    for m in (1, 2, 3, 7, 20):
        for alpha in (0.05, 0.01, 0.1):
            need = stats.sequences_needed(m, alpha)
            assert stats.attainable(need, m, alpha) and not stats.attainable(need - 1, m, alpha)


def test_holm_adjustment():
    np.testing.assert_allclose(stats.holm([0.01, 0.04, 0.03]), [0.03, 0.06, 0.06])
    assert np.isnan(stats.holm([np.nan, 0.5])[0])


def test_pairwise_tests_pair_by_sequence():
    per = {"x": {"s1": 1.0, "s2": 2.0, "s3": 3.0, "s4": 4.0, "s5": 5.0, "s6": 6.0},
           "y": {"s1": 2.0, "s2": 3.0, "s3": 4.0, "s4": 5.0, "s5": 6.0, "s6": 7.5}}
    (row,) = stats.pairwise_tests(per)
    assert row["a"] == "x" and row["b"] == "y" and row["n"] == 6 and row["n_nonzero"] == 6
    assert row["median_diff"] == -1.0
    assert row["p"] == pytest.approx(0.03125)


def test_tests_against_the_best_are_k_minus_1_holm_over_those_only():
    rng = np.random.default_rng(2)
    seqs = [f"s{i}" for i in range(10)]
    base = rng.normal(10, 1, 10)
    per = {"best": dict(zip(seqs, base)),
           "close": dict(zip(seqs, base + rng.normal(0, 0.3, 10))),
           "worse": dict(zip(seqs, base + 2 + rng.normal(0, 0.1, 10))),
           "worst": dict(zip(seqs, base + 5 + rng.normal(0, 0.1, 10)))}
    rows = stats.tests_against_best(per, "best")
    assert [(r["a"], r["b"]) for r in rows] == [("best", "close"), ("best", "worse"),
                                                ("best", "worst")]
    raw = [r["p"] for r in rows]
    np.testing.assert_allclose([r["p_holm"] for r in rows], stats.holm(raw))
    assert [r["significant"] for r in rows] == [False, True, True]
    # all pairs adjust over 6 tests: a stricter correction than the 3 against the best
    allp = stats.pairwise_tests(per)
    assert len(allp) == 6
    by = {(r["a"], r["b"]): r for r in allp}
    assert by[("best", "worse")]["p_holm"] >= rows[1]["p_holm"]


def test_pairwise_tests_within_groups_never_pair_across_them():
    per = {k: {"s1": 1.0, "s2": 2.0, "s3": v} for k, v in
           (("lle/a", 3.0), ("lle/b", 4.0), ("pca/a", 5.0), ("pca/b", 6.0))}
    rows = stats.pairwise_tests(per, groups={k: k.split("/")[0] for k in per})
    assert {(r["a"], r["b"]) for r in rows} == {("lle/a", "lle/b"), ("pca/a", "pca/b")}
