"""Statistics over test sequences: BCa bootstrap confidence intervals, paired signed-rank
tests, Holm's adjustment and what a number of test sequences can show at all.

The unit of every statistic is the test sequence (one value per sequence and combination):
frames of one sequence are not independent. Paired tests use the exact Wilcoxon signed-rank
distribution where scipy computes it (up to 50 non-zero differences without ties, or 13
with ties), so :func:`min_signed_rank_p` is the smallest p-value a test on ``n`` non-zero
differences can give, and :func:`attainable` says whether Holm-adjusted significance is
reachable before any test is run.
"""

from __future__ import annotations

import itertools
import math
import warnings

import numpy as np


def bootstrap_ci(values, n_resamples: int = 2000, level: float = 0.95, seed: int = 0):
    """Mean and BCa bootstrap confidence interval of the mean (NaNs dropped).

    The interval is scipy's bias-corrected and accelerated bootstrap
    (``scipy.stats.bootstrap(method="BCa")``), resampling the values (one per test
    sequence), with a fixed seed so that a report is reproducible.

    Parameters
    ----------
    values : sequence of float
        One value per sequence.
    n_resamples : int
    level : float
        Confidence level.
    seed : int

    Returns
    -------
    (mean, low, high, n)
        With fewer than two values the interval is NaN; constant values give the
        degenerate interval ``[mean, mean]`` (every resample has the same mean).
    """
    x = np.asarray(values, float).reshape(-1)
    x = x[np.isfinite(x)]
    n = len(x)
    if n == 0:
        return float("nan"), float("nan"), float("nan"), 0
    mean = float(x.mean())
    if n < 2:
        return mean, float("nan"), float("nan"), n
    if np.all(x == x[0]):
        return mean, mean, mean, n
    from scipy.stats import bootstrap

    with warnings.catch_warnings():
        # too few distinct values for BCa's jackknife: the interval comes back NaN
        warnings.simplefilter("ignore")
        res = bootstrap((x,), np.mean, n_resamples=int(n_resamples), confidence_level=level,
                        method="BCa", vectorized=True, rng=np.random.default_rng(seed))
    lo, hi = (float(v) for v in res.confidence_interval)
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return mean, float("nan"), float("nan"), n
    return mean, lo, hi, n


def signed_rank(a, b) -> dict:
    """Two-sided Wilcoxon signed-rank test of paired per-sequence values ``a - b``.

    Pairs with a NaN on either side are dropped, and so are zero differences (Wilcoxon's
    convention); the p-value is exact up to 50 non-zero differences without ties and 13
    with ties (scipy's ``method="auto"``), the normal approximation beyond.

    Returns
    -------
    dict
        ``n`` (pairs with both values), ``n_nonzero`` (differences the test used),
        ``statistic``, ``p`` (NaN with fewer than 2 non-zero differences: no evidence
        either way, reported as not significant) and ``median_diff`` (median of ``a - b``
        over the ``n`` pairs).
    """
    a = np.asarray(a, float).reshape(-1)
    b = np.asarray(b, float).reshape(-1)
    ok = np.isfinite(a) & np.isfinite(b)
    d = a[ok] - b[ok]
    nz = d[d != 0]
    out = {"n": int(len(d)), "n_nonzero": int(len(nz)), "statistic": float("nan"),
           "p": float("nan"), "median_diff": float(np.median(d)) if len(d) else float("nan")}
    if len(nz) < 2:
        return out
    from scipy.stats import wilcoxon

    res = wilcoxon(nz, zero_method="wilcox", alternative="two-sided", method="auto")
    out.update(statistic=float(res.statistic), p=float(res.pvalue))
    return out


def paired_wilcoxon(a, b):
    """``(statistic, p_value, n_pairs)`` of :func:`signed_rank`."""
    r = signed_rank(a, b)
    return r["statistic"], r["p"], r["n"]


def min_signed_rank_p(n_nonzero: int) -> float:
    """The smallest two-sided p-value of the exact signed-rank test on ``n`` differences.

    It is reached when every difference has the same sign: ``2 / 2**n`` (1 for n < 2).
    """
    n = int(n_nonzero)
    return 1.0 if n < 2 else min(1.0, 2.0 ** (1 - n))


def attainable(n_nonzero: int, n_tests: int, alpha: float) -> bool:
    """Whether a test on ``n_nonzero`` differences can be significant at ``alpha`` after
    Holm's adjustment over ``n_tests`` tests (the smallest p is multiplied by ``n_tests``)."""
    return max(1, int(n_tests)) * min_signed_rank_p(n_nonzero) < alpha


def sequences_needed(n_tests: int, alpha: float) -> int:
    """The fewest non-zero differences with which :func:`attainable` can be true."""
    m = max(1, int(n_tests))
    # m * 2 ** (1 - n) < alpha  <=>  n > 1 + log2(m / alpha)
    return max(2, math.floor(1 + math.log2(m / alpha)) + 1)


def holm(pvalues):
    """Holm-Bonferroni adjusted p-values (NaNs stay NaN and are not counted)."""
    p = np.asarray(pvalues, float)
    out = np.full_like(p, np.nan)
    ok = np.flatnonzero(np.isfinite(p))
    if not len(ok):
        return out
    order = ok[np.argsort(p[ok], kind="stable")]
    m = len(order)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out


def _adjust(rows: list, alpha: float) -> list:
    adj = holm([r["p"] for r in rows])
    for r, pa in zip(rows, adj):
        r["p_holm"] = float(pa)
        r["significant"] = bool(np.isfinite(pa) and pa < alpha)
        r["attainable"] = attainable(r["n_nonzero"], len(rows), alpha)
    return rows


def _paired(per_combo: dict, x: str, y: str) -> dict:
    common = sorted(set(per_combo[x]) & set(per_combo[y]))
    r = signed_rank([per_combo[x][s] for s in common], [per_combo[y][s] for s in common])
    return {"a": x, "b": y, **r}


def tests_against_best(per_combo: dict, best: str, alpha: float = 0.05) -> list:
    """Paired tests of every combination against the best one, for one metric.

    ``per_combo`` maps a combination name to a dict ``sequence -> value``; each test pairs
    the sequences both combinations scored. These are the ``k - 1`` tests behind "not
    significantly different from the best": their p-values are Holm-adjusted over those
    ``k - 1`` tests only. Each row: ``a`` (the best), ``b``, ``n``, ``n_nonzero``,
    ``statistic``, ``p``, ``median_diff`` (``a - b``), ``p_holm``, ``significant`` and
    ``attainable`` (whether ``n_nonzero`` differences could give significance at all).
    """
    rows = [_paired(per_combo, best, k) for k in sorted(per_combo) if k != best]
    return _adjust(rows, alpha)


def pairwise_tests(per_combo: dict, alpha: float = 0.05, *, groups: dict | None = None) -> list:
    """Paired tests between every two combinations, for one metric (supplementary).

    Holm-adjusted over the pairs of this metric. With ``groups`` (combination -> group),
    only combinations of the same group are paired: a measure in each feature space's own
    units is never tested across feature spaces. Rows as in :func:`tests_against_best`.
    """
    pairs = [(x, y) for x, y in itertools.combinations(sorted(per_combo), 2)
             if groups is None or groups[x] == groups[y]]
    return _adjust([_paired(per_combo, x, y) for x, y in pairs], alpha)
