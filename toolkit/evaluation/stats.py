"""Statistics over test sequences: bootstrap confidence intervals and paired tests."""

from __future__ import annotations

import itertools

import numpy as np


def bootstrap_ci(values, n_resamples: int = 2000, level: float = 0.95, seed: int = 0):
    """Mean and percentile-bootstrap confidence interval of the mean (NaNs dropped).

    Returns ``(mean, low, high, n)``; with fewer than two values the interval is NaN.
    """
    x = np.asarray(values, float)
    x = x[np.isfinite(x)]
    n = len(x)
    if n == 0:
        return float("nan"), float("nan"), float("nan"), 0
    mean = float(x.mean())
    if n < 2:
        return mean, float("nan"), float("nan"), n
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, n, size=(n_resamples, n))].mean(axis=1)
    a = (1 - level) / 2
    lo, hi = np.quantile(means, [a, 1 - a])
    return mean, float(lo), float(hi), n


def paired_wilcoxon(a, b):
    """Two-sided Wilcoxon signed-rank test of paired per-sequence values.

    Pairs with a NaN on either side are dropped. Returns ``(statistic, p_value, n_pairs)``;
    p is NaN when there are fewer than 2 pairs or all differences are zero (no evidence
    either way, reported as not significant).
    """
    from scipy.stats import wilcoxon

    a = np.asarray(a, float)
    b = np.asarray(b, float)
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    n = len(a)
    if n < 2 or np.all(a == b):
        return float("nan"), float("nan"), n
    res = wilcoxon(a, b, zero_method="wilcox", alternative="two-sided")
    return float(res.statistic), float(res.pvalue), n


def holm(pvalues):
    """Holm-Bonferroni adjusted p-values (NaNs stay NaN and are not counted)."""
    p = np.asarray(pvalues, float)
    out = np.full_like(p, np.nan)
    ok = np.flatnonzero(np.isfinite(p))
    if not len(ok):
        return out
    order = ok[np.argsort(p[ok])]
    m = len(order)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out


def pairwise_tests(per_combo: dict, alpha: float = 0.05) -> list:
    """Paired Wilcoxon tests between every two combinations, for one metric.

    ``per_combo`` maps a combination name to a dict ``sequence -> value``; only sequences
    both combinations scored are paired. p-values are Holm-adjusted over the pairs of this
    metric; ``significant`` uses the adjusted value.
    """
    rows = []
    for x, y in itertools.combinations(sorted(per_combo), 2):
        common = sorted(set(per_combo[x]) & set(per_combo[y]))
        a = [per_combo[x][s] for s in common]
        b = [per_combo[y][s] for s in common]
        stat, p, n = paired_wilcoxon(a, b)
        diff = np.asarray(a, float) - np.asarray(b, float)
        diff = diff[np.isfinite(diff)]
        rows.append({"a": x, "b": y, "n": n, "statistic": stat, "p": p,
                     "median_diff": float(np.median(diff)) if len(diff) else float("nan")})
    adj = holm([r["p"] for r in rows])
    for r, pa in zip(rows, adj):
        r["p_holm"] = float(pa)
        r["significant"] = bool(np.isfinite(pa) and pa < alpha)
    return rows
