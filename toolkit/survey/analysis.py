"""The statistics of a survey: attention checks, then the design's own analysis.

- Attention: a rater passes a check stimulus when every answer to it is one of its expected
  answers; a rater is kept when it answered at least one check and passed at least
  ``min_check_pass`` of those it answered (default: all). Excluded raters are counted, and
  none of their answers is used. Check stimuli never enter the analysis.
- ``turing``: per condition, the proportion of answers "recording" with a Wilson score
  interval, and an exact binomial test (:func:`scipy.stats.binomtest`, two-sided) of each
  combination's count against the recordings' own proportion, taken as known. A sentence's
  animation by a combination counts as *indistinguishable* when the share of kept raters who
  judged it a recording is at least the share who judged that sentence's recording one; the
  share of sentences so judged is the source's headline figure (about 60 %, Liu and
  Ostermann 2009). Answers are treated as independent here (the interval does not widen for
  raters who answer alike).
- ``ab``: Bradley-Terry strengths per question, fitted by Newton's method on the logistic
  likelihood (a "no difference" counts half a win each way) with a weak Gaussian prior on the
  log-strengths (:data:`BT_PRIOR`, which keeps a condition that never wins finite and fixes
  their sum at 0), and bootstrap intervals.
- ``mos``: mean rating per condition and question, with bootstrap intervals.

The bootstrap resamples raters and sentences, both with replacement and independently: an
answer of rater r on sentence s enters a replicate as often as r and s were drawn together,
so the intervals account for raters and for sentences as sources of variation. Intervals are
percentile intervals; every statistic of one replicate uses the same draw.
"""

from __future__ import annotations

import numpy as np

from toolkit.errors import ToolkitError
from toolkit.survey.design import RECORDED

SURVEY_RESULTS_SCHEMA = "toolkit.survey.results"
SURVEY_RESULTS_VERSION = 1
#: Precision of the Gaussian prior on Bradley-Terry log-strengths (ridge penalty).
BT_PRIOR = 0.1

INDISTINGUISHABLE = ("a combination's animation of a sentence counts as indistinguishable "
                     "when the share of kept raters who judged it a recording is at least the "
                     "share who judged that sentence's recording a recording; the figure is "
                     "the share of sentences (rated in both conditions) so judged")


def wilson_interval(k: int, n: int, alpha: float = 0.05) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``k / n``.

    Returns
    -------
    (low, high) : floats in [0, 1]; ``(nan, nan)`` when ``n`` is 0.
    """
    from scipy.stats import norm

    if n <= 0:
        return float("nan"), float("nan")
    z = float(norm.ppf(1 - alpha / 2))
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def binomial_p(k: int, n: int, p0: float) -> float:
    """Two-sided exact binomial test of ``k`` successes in ``n`` against rate ``p0``."""
    from scipy.stats import binomtest

    if n <= 0 or not np.isfinite(p0):
        return float("nan")
    return float(binomtest(int(k), int(n), float(p0)).pvalue)


def bradley_terry(wins, prior: float = BT_PRIOR, tol: float = 1e-10,
                  max_iter: int = 100) -> np.ndarray:
    """Bradley-Terry log-strengths from a matrix of (weighted) wins.

    Maximises ``sum_ij W_ij log sigmoid(t_i - t_j) - prior / 2 * |t|^2`` by Newton's method
    with step halving (the objective is strictly concave, so the maximum is unique).

    Parameters
    ----------
    wins : ndarray of shape (C, C)
        ``wins[i, j]``: how often ``i`` was preferred to ``j`` (ties as halves).
    prior : float
        Ridge penalty; > 0.

    Returns
    -------
    ndarray of shape (C,)
        Log-strengths, summing to 0: ``P(i preferred to j) = sigmoid(t_i - t_j)``.
    """
    W = np.asarray(wins, dtype=float)
    C = len(W)
    N = W + W.T
    t = np.zeros(C)

    def objective(t):
        d = t[:, None] - t[None, :]
        return float((W * -np.logaddexp(0.0, -d)).sum() - prior / 2 * t @ t)

    f = objective(t)
    for _ in range(max_iter):
        d = t[:, None] - t[None, :]
        P = 1.0 / (1.0 + np.exp(-d))
        grad = W.sum(axis=1) - (N * P).sum(axis=1) - prior * t
        V = N * P * (1 - P)
        H = V - np.diag(V.sum(axis=1) + prior)
        step = np.linalg.solve(H, -grad)
        s = 1.0
        while True:
            t_new = t + s * step
            f_new = objective(t_new)
            if f_new >= f - 1e-12 or s < 1e-6:
                break
            s /= 2
        done = np.abs(t_new - t).max() < tol
        t, f = t_new, f_new
        if done:
            break
    return t - t.mean()


def bootstrap_counts(n_raters: int, n_sentences: int, n_boot: int, seed: int):
    """How often each rater and each sentence is drawn in each two-way bootstrap replicate.

    An observation of rater ``r`` on sentence ``s`` has weight ``raters[b, r] *
    sentences[b, s]`` in replicate ``b`` (:func:`bootstrap_weights`).

    Returns
    -------
    raters : ndarray of shape (n_boot, n_raters), int
    sentences : ndarray of shape (n_boot, n_sentences), int
    """
    rng = np.random.default_rng(seed)
    cr = np.stack([np.bincount(rng.integers(0, n_raters, n_raters), minlength=n_raters)
                   for _ in range(n_boot)])
    cs = np.stack([np.bincount(rng.integers(0, n_sentences, n_sentences),
                               minlength=n_sentences) for _ in range(n_boot)])
    return cr, cs


def bootstrap_weights(counts, raters, sentences) -> np.ndarray:
    """Weights of observations (rater and sentence indices) in every replicate.

    Returns
    -------
    ndarray of shape (n_boot, n_obs), float
    """
    cr, cs = counts
    return (cr[:, np.asarray(raters)] * cs[:, np.asarray(sentences)]).astype(float)


def _percentile(x, alpha):
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if not x.size:
        return float("nan"), float("nan")
    lo, hi = np.percentile(x, [100 * alpha / 2, 100 * (1 - alpha / 2)])
    return float(lo), float(hi)


def attention(manifest: dict, answers: list[dict], min_check_pass: float = 1.0) -> dict:
    """Per rater: answers, checks answered and passed, and whether the rater is kept."""
    st = manifest["stimuli"]
    has_checks = any(s.get("check") for s in st.values())
    per = {r: {"answered": 0, "checks_answered": 0, "checks_passed": 0, "finished": False}
           for r in manifest["raters"]}
    by_stim: dict = {}
    for a in answers:
        by_stim.setdefault((a["rater"], a["stimulus"]), []).append(a)
    for (r, sid), rows in by_stim.items():
        p = per[r]
        p["answered"] += 1
        s = st[sid]
        if s.get("check"):
            p["checks_answered"] += 1
            exp = s["expected"]
            p["checks_passed"] += all(int(a["value"]) in exp[a["question"]] for a in rows)
    for r, p in per.items():
        p["finished"] = p["answered"] == len(manifest["raters"][r])
        if p["answered"] == 0:
            p["status"] = "not started"
        elif not has_checks:
            p["status"] = "kept"
        elif p["checks_answered"] == 0:
            p["status"] = "no check answered"
        elif p["checks_passed"] < min_check_pass * p["checks_answered"] - 1e-9:
            p["status"] = "failed attention checks"
        else:
            p["status"] = "kept"
    statuses = [p["status"] for p in per.values()]
    return {
        "total": len(per), "started": sum(p["answered"] > 0 for p in per.values()),
        "finished": sum(p["finished"] for p in per.values()),
        "failed_attention": statuses.count("failed attention checks"),
        "no_check_answered": statuses.count("no check answered"),
        "kept": statuses.count("kept"), "min_check_pass": min_check_pass,
        "per_rater": per,
    }


def _turing(manifest, rows, alpha):
    conds = manifest["conditions"]
    k = {c: 0 for c in conds}
    n = {c: 0 for c in conds}
    per_s: dict = {}
    for a in rows:
        c = a["conditions"][0]
        k[c] += int(a["value"] == 1)
        n[c] += 1
        d = per_s.setdefault(a["sentence"], {}).setdefault(c, [0, 0])
        d[0] += int(a["value"] == 1)
        d[1] += 1
    p0 = k[RECORDED] / n[RECORDED] if n[RECORDED] else float("nan")
    out = {}
    for c in conds:
        lo, hi = wilson_interval(k[c], n[c], alpha)
        entry = {"judged_real": k[c], "n": n[c],
                 "proportion": k[c] / n[c] if n[c] else float("nan"),
                 "ci_low": lo, "ci_high": hi}
        if c != RECORDED:
            entry["p_value_vs_recorded"] = binomial_p(k[c], n[c], p0)
            both = [s for s, d in per_s.items() if d.get(c, [0, 0])[1] and
                    d.get(RECORDED, [0, 0])[1]]
            indist = [s for s in both if per_s[s][c][0] / per_s[s][c][1]
                      >= per_s[s][RECORDED][0] / per_s[s][RECORDED][1] - 1e-12]
            entry["indistinguishable"] = {
                "sentences": len(indist), "of": len(both),
                "share": len(indist) / len(both) if both else float("nan")}
        out[c] = entry
    sentences = {s: {c: {"judged_real": v[0], "n": v[1]} for c, v in d.items()}
                 for s, d in sorted(per_s.items())}
    return {"reference_rate": p0, "conditions": out, "sentences": sentences,
            "indistinguishable_definition": INDISTINGUISHABLE}


def _index(rows, n_boot, seed):
    """Dense rater and sentence indices of the rows, and the bootstrap's draws of both."""
    raters = sorted({a["rater"] for a in rows})
    sentences = sorted({a["sentence"] for a in rows})
    ri = np.array([raters.index(a["rater"]) for a in rows], int)
    si = np.array([sentences.index(a["sentence"]) for a in rows], int)
    return ri, si, bootstrap_counts(len(raters), len(sentences), n_boot, seed)


def _mos(manifest, rows, n_boot, alpha, seed):
    conds = manifest["conditions"]
    out = {}
    if not rows:
        return {q["key"]: {} for q in manifest["questions"]}
    ri, si, counts = _index(rows, n_boot, seed)
    values = np.array([a["value"] for a in rows], float)
    for q in manifest["questions"]:
        key = q["key"]
        out[key] = {}
        for c in conds:
            sel = np.array([a["question"] == key and a["conditions"][0] == c for a in rows])
            if not sel.any():
                continue
            v = values[sel]
            w = bootstrap_weights(counts, ri[sel], si[sel])
            with np.errstate(invalid="ignore", divide="ignore"):
                boot = (w @ v) / w.sum(axis=1)
            lo, hi = _percentile(boot, alpha)
            out[key][c] = {"mean": float(v.mean()), "ci_low": lo, "ci_high": hi,
                           "n": int(sel.sum()),
                           "counts": {str(int(s)): int((v == s).sum())
                                      for s, _ in q["choices"]}}
    return out


def _ab(manifest, rows, n_boot, alpha, seed):
    conds = manifest["conditions"]
    C = len(conds)
    out = {}
    if not rows:
        return {q["key"]: {} for q in manifest["questions"]}
    ri, si, counts = _index(rows, n_boot, seed)
    for q in manifest["questions"]:
        key = q["key"]
        sel = [j for j, a in enumerate(rows) if a["question"] == key]
        # each answer as a C x C matrix of wins (ties: half each way), flattened
        M = np.zeros((len(sel), C * C))
        ties = np.zeros((C, C), int)
        for r, j in enumerate(sel):
            a = rows[j]
            ia, ib = (conds.index(c) for c in a["conditions"])
            v = int(a["value"])
            if v == 0:
                M[r, ia * C + ib] = 1
            elif v == 1:
                M[r, ib * C + ia] = 1
            else:
                M[r, ia * C + ib] = M[r, ib * C + ia] = 0.5
                ties[ia, ib] += 1
                ties[ib, ia] += 1
        wins = M.sum(axis=0).reshape(C, C)
        theta = bradley_terry(wins)
        W = bootstrap_weights(counts, ri[sel], si[sel])
        boot = np.array([bradley_terry((w @ M).reshape(C, C)) for w in W])
        strengths = {}
        for i, c in enumerate(conds):
            lo, hi = _percentile(boot[:, i], alpha)
            strengths[c] = {"log_strength": float(theta[i]), "ci_low": lo, "ci_high": hi,
                            "share": float(np.exp(theta[i]) / np.exp(theta).sum())}
        pairs = {}
        for i in range(C):
            for j in range(i + 1, C):
                lo, hi = _percentile(boot[:, i] - boot[:, j], alpha)
                n_ij = int(round(wins[i, j] + wins[j, i]))
                pairs[f"{conds[i]} vs {conds[j]}"] = {
                    "a": conds[i], "b": conds[j], "n": n_ij,
                    "a_preferred": float(wins[i, j] - ties[i, j] / 2),
                    "b_preferred": float(wins[j, i] - ties[i, j] / 2),
                    "no_difference": int(ties[i, j]),
                    "p_a_preferred": float(1 / (1 + np.exp(theta[j] - theta[i]))),
                    "difference": float(theta[i] - theta[j]), "ci_low": lo, "ci_high": hi,
                    "significant": bool(lo > 0 or hi < 0)}
        out[key] = {"strengths": strengths, "pairs": pairs, "n": len(sel)}
    return out


def analyse(manifest: dict, answers: list[dict], *, n_boot: int = 2000, alpha: float = 0.05,
            seed: int = 0, min_check_pass: float = 1.0) -> dict:
    """The results of a survey (a JSON-ready dict; reports are rendered from it).

    Parameters
    ----------
    manifest : dict
        The survey's manifest (:func:`toolkit.survey.make.load_manifest`).
    answers : list of dict
        ``rater``, ``stimulus``, ``question``, ``value`` (and optionally ``seconds``) per
        answer, e.g. :meth:`toolkit.survey.store.AnswerStore.answers`.
    n_boot : int
        Bootstrap replicates (``ab``, ``mos``).
    alpha : float
        1 - confidence level of the intervals.
    seed : int
    min_check_pass : float in [0, 1]
        Share of its answered attention checks a rater must pass to be kept.
    """
    if not 0 <= min_check_pass <= 1:
        raise ToolkitError(f"--min-check-pass must be between 0 and 1, got {min_check_pass}")
    if n_boot < 1:
        raise ToolkitError(f"--bootstrap must be at least 1, got {n_boot}")
    design = manifest["design"]
    st = manifest["stimuli"]
    for a in answers:
        if a["stimulus"] not in st or a["rater"] not in manifest["raters"]:
            raise ToolkitError(f"answer of rater {a['rater']!r} to {a['stimulus']!r} is not in "
                               "this survey's manifest")
    att = attention(manifest, answers, min_check_pass)
    kept = {r for r, p in att["per_rater"].items() if p["status"] == "kept"}
    rows = [{**a, "sentence": st[a["stimulus"]]["sentence"],
             "conditions": st[a["stimulus"]]["conditions"]}
            for a in answers if a["rater"] in kept and not st[a["stimulus"]].get("check")]
    secs = [float(a["seconds"]) for a in answers if a.get("seconds") not in (None, "")]
    res = {
        "schema": SURVEY_RESULTS_SCHEMA,
        "schema_version": SURVEY_RESULTS_VERSION,
        "design": design,
        "survey": {k: manifest.get(k) for k in ("created", "seed", "source", "fps", "audio",
                                                "conditions", "questions")},
        "sentences": [s["name"] for s in manifest.get("sentences", [])],
        "params": {"n_boot": n_boot, "alpha": alpha, "seed": seed,
                   "min_check_pass": min_check_pass, "bt_prior": BT_PRIOR},
        "raters": att,
        "answers": {"total": len(answers), "used": len(rows),
                    "median_seconds": float(np.median(secs)) if secs else None},
    }
    if design == "turing":
        res["turing"] = _turing(manifest, rows, alpha)
    elif design == "mos":
        res["mos"] = _mos(manifest, rows, n_boot, alpha, seed)
    elif design == "ab":
        res["ab"] = _ab(manifest, rows, n_boot, alpha, seed)
    else:
        raise ToolkitError(f"unknown survey design {design!r} in the manifest")
    return res
