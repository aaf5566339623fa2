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


def _trivial_interval(x):
    """``(mean, low, high, n)`` where no resampling is needed: no values (all NaN), one
    value (NaN interval) or constant values (the degenerate interval); else None."""
    n = len(x)
    if n == 0:
        return float("nan"), float("nan"), float("nan"), 0
    mean = float(x.mean())
    if n < 2:
        return mean, float("nan"), float("nan"), n
    if np.all(x == x[0]):
        return mean, mean, mean, n
    return None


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
    trivial = _trivial_interval(x)
    if trivial is not None:
        return trivial
    mean = float(x.mean())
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


def blocked_signed_rank(a, b, blocks) -> dict:
    """Two-sided signed-rank test of paired values ``a - b`` with blocks (stratified).

    The pairs of several speakers are pooled with the speaker as a block: the absolute
    differences are ranked within their block (midranks for ties), and the statistic is
    the sum over blocks of the ranks of the positive differences. Under the null
    hypothesis every difference's sign is a fair coin, independently, so its distribution
    is the convolution of the blocks' signed-rank distributions: computed exactly
    (the ranks are multiples of 1/2) unless that is large (more than 5e7 steps), then by
    the normal approximation with the tie-corrected variance. Ranking within blocks keeps
    a speaker with larger differences (a larger mouth in pixels) from outweighing the
    others; with one block this is the exact Wilcoxon signed-rank test. Pairs with a NaN
    and zero differences are dropped, as in :func:`signed_rank`.

    Parameters
    ----------
    a, b : sequence of float
        Paired values.
    blocks : sequence
        The block (speaker) of each pair.

    Returns
    -------
    dict
        As :func:`signed_rank`, plus ``blocks`` (blocks with a non-zero difference).
    """
    from scipy.stats import norm, rankdata

    a = np.asarray(a, float).reshape(-1)
    b = np.asarray(b, float).reshape(-1)
    blk = np.asarray(list(blocks), dtype=object).reshape(-1)
    if not len(a) == len(b) == len(blk):
        raise ValueError(f"a, b and blocks differ in length ({len(a)}, {len(b)}, {len(blk)})")
    ok = np.isfinite(a) & np.isfinite(b)
    d, blk = a[ok] - b[ok], blk[ok]
    out = {"n": int(len(d)), "n_nonzero": int(np.count_nonzero(d)), "statistic": float("nan"),
           "p": float("nan"), "median_diff": float(np.median(d)) if len(d) else float("nan"),
           "blocks": 0}
    nz = d != 0
    d, blk = d[nz], blk[nz]
    if len(d) < 2:
        return out
    ranks2, positive = [], []
    names = list(dict.fromkeys(blk.tolist()))
    for name in names:
        sel = np.array([x == name for x in blk])
        r = rankdata(np.abs(d[sel]))  # midranks: multiples of 1/2
        ranks2.append(np.rint(2 * r).astype(np.int64))
        positive.append(d[sel] > 0)
    r2 = np.concatenate(ranks2)
    pos = np.concatenate(positive)
    t2 = int(r2[pos].sum())
    total = int(r2.sum())
    if total * len(r2) <= 5e7:
        dist = np.zeros(total + 1)
        dist[0] = 1.0
        top = 0
        for r in r2:  # each difference adds its rank with probability 1/2
            dist[r:top + r + 1] += dist[:top + 1].copy()
            dist[:top + r + 1] *= 0.5
            top += int(r)
        p = 2 * min(dist[:t2 + 1].sum(), dist[t2:].sum())
    else:
        mean, var = total / 2, float(np.sum(r2.astype(float) ** 2)) / 4
        z = (t2 - mean) / np.sqrt(var)
        p = 2 * norm.sf(abs(z))
    out.update(statistic=t2 / 2, p=float(min(1.0, p)), blocks=len(names))
    return out


def blocked_bootstrap_ci(values, blocks, n_resamples: int = 2000, level: float = 0.95,
                         seed: int = 0):
    """Mean over all values and a stratified bootstrap interval, resampling within blocks.

    Each resample draws, within every block (speaker), as many values as the block has,
    with replacement; the interval is the percentile interval of the resampled means (BCa's
    jackknife acceleration is not defined for strata here). NaNs are dropped. Returns
    ``(mean, low, high, n)`` as :func:`bootstrap_ci`.
    """
    x = np.asarray(values, float).reshape(-1)
    blk = np.asarray(list(blocks), dtype=object).reshape(-1)
    if len(x) != len(blk):
        raise ValueError(f"values and blocks differ in length ({len(x)}, {len(blk)})")
    ok = np.isfinite(x)
    x, blk = x[ok], blk[ok]
    n = len(x)
    trivial = _trivial_interval(x)
    if trivial is not None:
        return trivial
    mean = float(x.mean())
    rng = np.random.default_rng(seed)
    sums = np.zeros(int(n_resamples))
    for name in dict.fromkeys(blk.tolist()):
        v = x[np.array([b == name for b in blk])]
        sums += v[rng.integers(0, len(v), (int(n_resamples), len(v)))].sum(axis=1)
    lo, hi = np.quantile(sums / n, [(1 - level) / 2, (1 + level) / 2])
    return mean, float(lo), float(hi), n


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


def _paired(per_combo: dict, x: str, y: str, blocks: dict | None = None) -> dict:
    common = sorted(set(per_combo[x]) & set(per_combo[y]))
    a, b = [per_combo[x][s] for s in common], [per_combo[y][s] for s in common]
    r = signed_rank(a, b) if blocks is None else \
        blocked_signed_rank(a, b, [blocks[s] for s in common])
    return {"a": x, "b": y, **r}


def tests_against_best(per_combo: dict, best: str, alpha: float = 0.05, *,
                       blocks: dict | None = None) -> list:
    """Paired tests of every combination against the best one, for one metric.

    ``per_combo`` maps a combination name to a dict ``sequence -> value``; each test pairs
    the sequences both combinations scored. These are the ``k - 1`` tests behind "not
    significantly different from the best": their p-values are Holm-adjusted over those
    ``k - 1`` tests only. Each row: ``a`` (the best), ``b``, ``n``, ``n_nonzero``,
    ``statistic``, ``p``, ``median_diff`` (``a - b``), ``p_holm``, ``significant`` and
    ``attainable`` (whether ``n_nonzero`` differences could give significance at all).
    With ``blocks`` (sequence -> speaker) each test is :func:`blocked_signed_rank`.
    """
    rows = [_paired(per_combo, best, k, blocks) for k in sorted(per_combo) if k != best]
    return _adjust(rows, alpha)


def pairwise_tests(per_combo: dict, alpha: float = 0.05, *, groups: dict | None = None,
                   blocks: dict | None = None) -> list:
    """Paired tests between every two combinations, for one metric (supplementary).

    Holm-adjusted over the pairs of this metric. With ``groups`` (combination -> group),
    only combinations of the same group are paired: a measure in each feature space's own
    units is never tested across feature spaces. Rows as in :func:`tests_against_best`.
    """
    pairs = [(x, y) for x, y in itertools.combinations(sorted(per_combo), 2)
             if groups is None or groups[x] == groups[y]]
    return _adjust([_paired(per_combo, x, y, blocks) for x, y in pairs], alpha)
