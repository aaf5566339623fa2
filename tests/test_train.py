"""Training the unit selection: Pareto helpers, the smoothness objective, a small run end to
end, cross-validation of the whole rule, the primary endpoint, resume, trained.toml and what
it records."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from toolkit.cli import main
from toolkit.config import load_config
from toolkit.errors import ConfigError
from toolkit.evaluation.train import (
    PRIMARY,
    RATIO_FLOOR,
    SECONDARY,
    Evaluator,
    bisection_levels,
    compare_trained_with_default,
    operating_point,
    pareto_front,
    path_digest,
    run_train,
    smoothness,
    trained_toml,
)
from toolkit.selection.params import read_params


def test_pareto_front_keeps_exactly_the_non_dominated_points():
    pts = np.array([[1, 5], [2, 2], [3, 1], [3, 3], [5, 0.5], [6, 6], [2, 2.5]])
    assert pareto_front(pts).tolist() == [0, 1, 2, 4]


def test_operating_point_is_the_knee_nearest_utopia():
    pts = np.array([[0, 10], [1, 1], [10, 0], [9, 9]])
    front = pareto_front(pts)
    assert operating_point(pts, front) == 1


def test_smoothness_has_its_optimum_at_the_recording_so_freezing_cannot_win():
    assert smoothness({"change_p95_ratio": 1.0}) == 0.0
    # twice as jumpy and half as lively are equally far from the recording
    assert smoothness({"change_p95_ratio": 2.0}) == pytest.approx(math.log(2))
    assert smoothness({"change_p95_ratio": 0.5}) == pytest.approx(math.log(2))
    # a frozen mouth (no change at all) is the worst, finite, not the best
    frozen = smoothness({"change_p95_ratio": 0.0})
    assert frozen == pytest.approx(-math.log(RATIO_FLOOR)) and frozen > smoothness(
        {"change_p95_ratio": 5.0})
    assert math.isnan(smoothness({"change_p95_ratio": float("nan")}))
    assert math.isnan(smoothness({}))
    # on a front of (lip, smoothness), freezing (perfect lip-sync error is not enough) is
    # dominated by a point that moves like the recording
    pts = np.array([[1.0, smoothness({"change_p95_ratio": 0.0})],
                    [1.0, smoothness({"change_p95_ratio": 1.1})]])
    assert pareto_front(pts).tolist() == [1]


def test_primary_endpoint_is_tested_alone_and_the_others_are_holm_adjusted():
    rng = np.random.default_rng(0)
    seqs = [f"s{k}" for k in range(12)]
    metrics = (PRIMARY,) + SECONDARY
    default = {s: {m: float(rng.normal()) for m in metrics} for s in seqs}
    trained = {s: {m: v + (0.5 + 0.1 * rng.random() if m in (PRIMARY, "ssim") else
                           0.3 * rng.normal()) for m, v in d.items()} for s, d in default.items()}
    comp = compare_trained_with_default({"trained": trained, "default": default}, 200, 0.05, 0)
    assert list(comp) == list(metrics)
    assert comp[PRIMARY]["role"] == "primary" and comp[PRIMARY]["p_holm"] == comp[PRIMARY]["p"]
    second = [comp[m] for m in SECONDARY]
    assert all(c["role"] == "secondary" for c in second)
    # Holm over the secondary metrics: never below the raw p, the smallest times their count
    assert all(c["p_holm"] >= c["p"] for c in second)
    smallest = min(second, key=lambda c: c["p"])
    assert smallest["p_holm"] == pytest.approx(min(1.0, len(SECONDARY) * smallest["p"]))
    assert comp[PRIMARY]["significant"] and comp["ssim"]["significant"]
    for c in comp.values():
        assert c["significant"] == (c["p_holm"] < 0.05)


def test_bisection_levels_take_every_index_once_each_between_two_taken_before():
    for n in range(12):
        levels = bisection_levels(n)
        assert sorted(i for lv in levels for i in lv) == list(range(n))
        if n >= 2:
            assert levels[0] == [0, n - 1]
        seen = set(levels[0])
        for lv in levels[1:]:
            for i in lv:
                assert min(seen) < i < max(seen) and i not in seen
            seen |= set(lv)


@pytest.mark.parametrize("selector", ["viterbi", "greedy"])
def test_the_envelope_rule_gives_the_path_a_selection_would(small_corpus_path, selector):
    from toolkit.data.database import load_database
    from toolkit.evaluation.protocol import light_database, select_one, split_sequences
    from toolkit.features import fit_feature_space
    from toolkit.selection.costs import CostParams

    db = load_database(small_corpus_path)
    test_os = split_sequences(db, 0.25, 0)
    space = fit_feature_space(db, "pca", {"n_components": 6}, exclude_os=tuple(test_os))
    targets = [o for o in range(db.n_sequences) if o not in test_os][:4]
    ev = Evaluator(db, space, targets, test_os, selector, {}, "geometry")
    grid = [CostParams(alpha_c=float(r)) for r in np.logspace(-2, 2, 13)]
    ev.many(grid)
    assert ev.selected + ev.inferred == 13 * len(targets)
    if selector == "greedy":  # not exact: the rule does not hold, nothing is inferred
        assert ev.inferred == 0
        return
    assert ev.inferred > 0  # paths repeat between neighbouring ratios on this corpus
    # every evaluation, inferred or selected, has the path a selection there gives
    light = light_database(db)
    for p in grid:
        for o in targets:
            out = select_one(light, space.features, o, test_os + [o], selector, {}, p, False)
            assert ev.done[ev.key(p)][db.sequence_names[o]]["path"] == path_digest(
                out["indices"])
    # and a refinement between two ratios that selected one path runs no selection
    n = ev.selected
    for o in targets:
        name = db.sequence_names[o]
        for a, b in zip(grid, grid[1:]):
            if ev.done[ev.key(a)][name]["path"] == ev.done[ev.key(b)][name]["path"]:
                mid = CostParams(alpha_c=float(np.sqrt(a.alpha_c * b.alpha_c)))
                ev(mid, "refine", [o])
                assert ev.selected == n
                assert ev.done[ev.key(mid)][name] == ev.done[ev.key(a)][name]
                break


def tiny_cfg(db_path, **train):
    t = {"grid_points": 4, "refine_evals": 2, "folds": 2, "max_targets": 4, "ratio_min": 0.1,
         "ratio_max": 10.0}
    t.update(train)
    return load_config(overrides={"corpus": {"db": str(db_path)}, "split": {"test_fraction": 0.25},
                                  "metrics": {"bootstrap": 100}, "train": t})


def test_train_end_to_end_and_trained_params_are_accepted_by_compare(tmp_path, small_corpus_path):
    out = tmp_path / "train"
    cfg = tiny_cfg(small_corpus_path)
    res = run_train(cfg, "pca", "viterbi", out, log=lambda *a: None)
    assert res["kind"] == "train"
    grid = [e for e in res["evaluations"] if e["tag"] == "grid"]
    np.testing.assert_allclose([e["ratio"] for e in grid], [0.1, 0.464159, 2.154435, 10.0], rtol=1e-5)
    assert len(res["evaluations"]) >= 4
    assert all(np.isfinite(e["jumps_per_s"]) and e["mean_run"] >= 1 for e in grid)
    # the chosen point is on the Pareto front of what was evaluated
    chosen = (res["chosen"]["lip"], res["chosen"]["smooth"])
    front = [(res["evaluations"][i]["lip"], res["evaluations"][i]["smooth"])
             for i in res["pareto_front"]]
    assert chosen in front
    assert set(res["split"]["targets"]).isdisjoint(res["split"]["test"])
    # cross-validation: each target left out once, scored by a rule that did not see it
    assert len(res["cv"]) == 2
    left_out = [s for fold in res["cv"] for s in fold["sequences"]]
    assert sorted(left_out) == sorted(res["split"]["targets"])
    for fold in res["cv"]:
        assert fold["evaluations"] >= 4  # the grid and the refinement ran inside the fold
        assert 0.1 / 10 ** (1 / 3) <= fold["chosen_ratio"] <= 10.0 * 10 ** (1 / 3)
    assert res["cv_summary"]["n"] == len(res["split"]["targets"])
    comp = res["test"]["comparison"]
    assert res["test"]["primary"] == "lip" and comp["lip"]["role"] == "primary"
    assert comp["lip"]["n"] == len(res["split"]["test"]) or np.isnan(comp["lip"]["p"])
    text = trained_toml(res)
    costs = tomllib.loads(text)["costs"]
    assert costs["alpha_c"] == pytest.approx(res["trained_params"]["alpha_c"])
    assert costs["continuation"] == "free"
    p = tmp_path / "trained.toml"
    p.write_text(text)
    params, training = read_params(p)
    assert params.alpha_c == pytest.approx(res["trained_params"]["alpha_c"])
    assert training.database == res["corpus"]["content_hash"]
    assert list(training.test_sequences) == res["split"]["test"]
    assert list(training.targets) == res["split"]["targets"]
    assert (training.features, training.selector) == ("pca", "viterbi")
    assert (training.split_seed, training.test_fraction) == (0, 0.25)
    # compare with the split it was trained with: accepted
    cmp_cfg = tmp_path / "split.toml"
    cmp_cfg.write_text("[split]\ntest_fraction = 0.25\n[metrics]\nbootstrap = 100\n")
    rc = main(["compare", "--db", str(small_corpus_path), "--features", "pca", "--selectors",
               "greedy", "--params", str(p), "--config", str(cmp_cfg),
               "--out", str(tmp_path / "cmp")])
    assert rc == 0


def test_an_interrupted_training_resumes_without_reevaluating(tmp_path, small_corpus_path,
                                                               monkeypatch):
    import json

    from toolkit.data.database import load_database
    from toolkit.evaluation import train as train_module
    from toolkit.evaluation.protocol import split_sequences

    out = tmp_path / "train"
    cfg = tiny_cfg(small_corpus_path, refine_evals=0)
    store = out / "evaluations.jsonl"

    def per_sequence_evaluations():
        return sum(len(json.loads(x)["per_sequence"]) for x in store.read_text().splitlines())

    calls = []
    orig = train_module.select_one

    def counting(*a, **k):
        calls.append(1)
        return orig(*a, **k)
    monkeypatch.setattr(train_module, "select_one", counting)
    run_train(cfg, "pca", "greedy", out, log=lambda *a: None)
    n_test = len(split_sequences(load_database(small_corpus_path), 0.25, 0))
    # 4 grid ratios x 4 targets, and the default (ratio 1, off the grid) on each fold's
    # left-out targets; the folds' own grids reuse the full rule's evaluations
    assert per_sequence_evaluations() == 4 * 4 + 4
    assert len(calls) == 4 * 4 + 4 + 2 * n_test
    lines = store.read_text().splitlines()
    calls.clear()
    run_train(cfg, "pca", "greedy", out, log=lambda *a: None)
    # only the held-out test comparison is recomputed (trained + default per test sequence)
    assert len(calls) == 2 * n_test
    assert store.read_text().splitlines() == lines
    # cut after the first grid point, mid-line: the rest is evaluated again, no more
    store.write_text("\n".join(lines[:1]) + "\n" + lines[1][:20])
    calls.clear()
    run_train(cfg, "pca", "greedy", out, log=lambda *a: None)
    assert len(calls) == 3 * 4 + 4 + 2 * n_test
    calls.clear()  # what was written after the cut line is read back
    run_train(cfg, "pca", "greedy", out, log=lambda *a: None)
    assert len(calls) == 2 * n_test


def test_train_cli_writes_toml_results_and_reports(tmp_path, small_corpus_path):
    cfgfile = tmp_path / "t.toml"
    cfgfile.write_text("[train]\ngrid_points = 3\nrefine_evals = 0\nfolds = 2\nmax_targets = 3\n"
                       "[split]\ntest_fraction = 0.25\n[metrics]\nbootstrap = 100\n")
    out = tmp_path / "tr"
    rc = main(["train", "--features", "pca", "--selector", "greedy", "--db",
               str(small_corpus_path), "--config", str(cfgfile), "--out", str(out)])
    assert rc == 0
    for name in ("trained.toml", "results.json", "report.html", "report.md", "evaluations.jsonl"):
        assert (out / name).exists(), name
    assert (out / "report.html").read_text().count("data:image/png;base64,") == 3
    assert main(["report", str(out / "results.json")]) == 0


def test_bad_training_config_names_the_key(small_corpus_path, tmp_path):
    with pytest.raises(ConfigError, match="train.search: unknown parameter"):
        run_train(tiny_cfg(small_corpus_path, search=["gamma"]), "pca", "viterbi", tmp_path,
                  log=lambda *a: None)
    with pytest.raises(ConfigError, match="train.objective must be 'geometry' or 'pixel'"):
        run_train(tiny_cfg(small_corpus_path, objective="vibes"), "pca", "viterbi", tmp_path,
                  log=lambda *a: None)
