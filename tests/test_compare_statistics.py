"""The comparison's statistics: the common set of sequences, tests against the best only,
what too few sequences can show, and measures that are never compared across feature spaces.
Built from hand-made per-sequence scores, so every expected number is known."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.evaluation import stats
from toolkit.evaluation.compare import common_sequences, summarise
from toolkit.report.compare import render_markdown, summary_rows, terminal_table

META = {
    "pixel_rmse": {"direction": -1, "label": "pixel RMSE", "needs": ["images"]},
    "feature_distance": {"direction": 0, "label": "feature distance", "needs": ["features"]},
    "own_units": {"direction": -1, "label": "ranked feature measure", "needs": ["features"]},
    "select_seconds": {"direction": -1, "label": "time", "needs": ["timing"]},
}


def _combos(values: dict, features=None, failed=()):
    """combination -> {sequence: {metric: value}}; ``failed``: (combination, sequence)."""
    out = {}
    for key, per in values.items():
        seqs = {s: {"status": "ok", **m} for s, m in per.items()}
        for k, s in failed:
            if k == key:
                seqs[s] = {"status": "failed", "error": "simulated"}
        out[key] = {"features": (features or {}).get(key, key.split("/")[0]),
                    "selector": key.split("/")[1], "status": "ok", "error": None,
                    "sequences": seqs, "cost": None}
    return out


def _scores(n, shift, seed=0, noise=0.05):
    rng = np.random.default_rng(seed)
    base = np.linspace(5, 15, n)
    return {f"s{i:02d}": {"pixel_rmse": float(base[i] + shift + rng.normal(0, noise)),
                          "select_seconds": 0.1}
            for i in range(n)}


def test_means_and_tests_use_only_the_sequences_every_combination_completed():
    vals = {"pca/viterbi": _scores(10, 0.0, 1), "pca/greedy": _scores(10, 1.0, 2)}
    combos = _combos(vals, failed=[("pca/greedy", "s03"), ("pca/greedy", "s07")])
    keys, common = common_sequences(combos)
    assert keys == ["pca/viterbi", "pca/greedy"] and len(common) == 8
    assert "s03" not in common and "s07" not in common
    summ = summarise(combos, {"pixel_rmse": META["pixel_rmse"]}, 200, 0.05, 0)
    assert summ["common"]["n"] == 8 and summ["common"]["of"] == 10
    kept = [vals["pca/viterbi"][s]["pixel_rmse"] for s in common]
    v = summ["means"]["pca/viterbi"]["pixel_rmse"]
    assert v["n"] == 8 and v["mean"] == pytest.approx(np.mean(kept))
    (t,) = summ["vs_best"]["pixel_rmse"]["tests"]
    assert t["n"] == 8


def test_a_metric_missing_on_one_sequence_is_dropped_there_for_every_combination():
    vals = {"pca/viterbi": _scores(8, 0.0, 1), "pca/greedy": _scores(8, 1.0, 2)}
    vals["pca/greedy"]["s02"]["pixel_rmse"] = float("nan")
    summ = summarise(_combos(vals), {"pixel_rmse": META["pixel_rmse"]}, 200, 0.05, 0)
    assert summ["common"]["n"] == 8 and summ["common"]["per_metric"]["pixel_rmse"] == 7
    assert summ["means"]["pca/viterbi"]["pixel_rmse"]["n"] == 7
    assert summ["means"]["pca/greedy"]["pixel_rmse"]["n"] == 7


def test_not_different_from_the_best_uses_k_minus_1_tests_against_the_best():
    n = 12
    vals = {"a/viterbi": _scores(n, 0.0, 1), "a/greedy": _scores(n, 0.01, 2),
            "a/beam": _scores(n, 3.0, 3), "b/viterbi": _scores(n, 4.0, 4)}
    summ = summarise(_combos(vals), {"pixel_rmse": META["pixel_rmse"]}, 200, 0.05, 0)
    vb = summ["vs_best"]["pixel_rmse"]
    best = summ["best"]["pixel_rmse"]
    assert vb["best"] == best and vb["n_tests"] == 3 and vb["attainable"]
    assert len(vb["tests"]) == 3 and all(t["a"] == best for t in vb["tests"])
    assert {t["b"] for t in vb["tests"]} == set(vals) - {best}
    np.testing.assert_allclose([t["p_holm"] for t in vb["tests"]],
                               stats.holm([t["p"] for t in vb["tests"]]))
    res = _results(summ, vals)
    header, rows = summary_rows(res)
    cell = {r[0]: r[1] for r in rows}
    assert cell[best].endswith(" *")
    other_close = ({"a/viterbi", "a/greedy"} - {best}).pop()
    assert cell[other_close].endswith(" ~")
    assert not cell["a/beam"].endswith(("~", "*")) and not cell["b/viterbi"].endswith(("~", "*"))
    # the all-pairs table stays, supplementary, adjusted over all 6 pairs
    assert len(summ["tests"]["pixel_rmse"]) == 6
    md = render_markdown(res, {})
    assert "## Tests against the best" in md and "## All pairs (supplementary)" in md
    assert "| median best - other | p | p (Holm) | significant | can reach alpha |" in md


def test_too_few_sequences_for_significance_is_said_instead_of_marking_everything():
    # 5 sequences, 3 tests against the best: the smallest Holm p is 3 * 2**-4 = 0.1875
    n = 5
    vals = {"a/viterbi": _scores(n, 0.0, 1), "a/greedy": _scores(n, 2.0, 2),
            "a/beam": _scores(n, 4.0, 3), "b/viterbi": _scores(n, 6.0, 4)}
    summ = summarise(_combos(vals), {"pixel_rmse": META["pixel_rmse"]}, 200, 0.05, 0)
    vb = summ["vs_best"]["pixel_rmse"]
    assert not vb["attainable"] and vb["min_p_holm"] == pytest.approx(3 / 16)
    assert vb["sequences_needed"] == 7
    assert all(not t["significant"] for t in vb["tests"])
    res = _results(summ, vals)
    _, rows = summary_rows(res)
    assert not any(c.endswith(" ~") for r in rows for c in r[1:])
    text = terminal_table(res)
    assert "Too few test sequences" in text and "0.188" in text and "At least 7" in text
    assert "Too few test sequences" in render_markdown(res, {})


def test_identical_combinations_are_not_different_on_every_metric():
    vals = {"pca/viterbi": _scores(10, 0.0, 1), "pca2/viterbi": _scores(10, 0.0, 1)}
    summ = summarise(_combos(vals), {"pixel_rmse": META["pixel_rmse"]}, 200, 0.05, 0)
    (t,) = summ["vs_best"]["pixel_rmse"]["tests"]
    assert t["n"] == 10 and t["n_nonzero"] == 0 and not t["significant"]
    _, rows = summary_rows(_results(summ, vals))
    marks = sorted(r[1][-1] for r in rows)
    assert marks == ["*", "~"]


def test_feature_space_distance_is_never_tested_or_ranked_across_feature_spaces():
    rng = np.random.default_rng(0)
    vals = {k: {f"s{i}": {"feature_distance": float(rng.random()), "own_units": float(rng.random())}
                for i in range(9)}
            for k in ("lle/viterbi", "lle/greedy", "pca/viterbi", "pca/greedy")}
    meta = {m: META[m] for m in ("feature_distance", "own_units")}
    summ = summarise(_combos(vals), meta, 200, 0.05, 0)
    for m in meta:
        assert m not in summ["best"] and m not in summ["vs_best"]
        pairs = {(t["a"], t["b"]) for t in summ["tests"][m]}
        assert pairs == {("lle/greedy", "lle/viterbi"), ("pca/greedy", "pca/viterbi")}
        assert all(m in summ["means"][k] for k in vals)
    # within one feature space a ranked measure in its units has a best
    one = {k: v for k, v in vals.items() if k.startswith("lle/")}
    summ = summarise(_combos(one), meta, 200, 0.05, 0)
    assert "own_units" in summ["best"] and "feature_distance" not in summ["best"]


def test_timings_are_ranked_but_not_tested():
    vals = {"pca/viterbi": _scores(9, 0.0, 1), "pca/greedy": _scores(9, 1.0, 2)}
    summ = summarise(_combos(vals), {"select_seconds": META["select_seconds"]}, 200, 0.05, 0)
    assert "select_seconds" in summ["best"]
    assert "select_seconds" not in summ["vs_best"] and "select_seconds" not in summ["tests"]


def _results(summ, vals):
    return {"summary": summ, "metrics": {m: META[m] for m in META},
            "combinations": _combos(vals), "config": {},
            "corpus": {"path": "x.h5", "synthetic": True, "samples": 1, "sequences": 1,
                       "fps": 25.0, "content_hash": "0" * 64},
            "split": {"test": []}, "cost_params": {}, "environment": {}, "plugins": {}}
