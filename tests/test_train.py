"""Training the unit selection: Pareto helpers, a small run end to end, resume, trained.toml."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from toolkit.cli import main
from toolkit.config import load_config
from toolkit.errors import ConfigError
from toolkit.evaluation.train import (
    operating_point,
    pareto_front,
    run_train,
    trained_toml,
)


def test_pareto_front_keeps_exactly_the_non_dominated_points():
    pts = np.array([[1, 5], [2, 2], [3, 1], [3, 3], [5, 0.5], [6, 6], [2, 2.5]])
    assert pareto_front(pts).tolist() == [0, 1, 2, 4]


def test_operating_point_is_the_knee_nearest_utopia():
    pts = np.array([[0, 10], [1, 1], [10, 0], [9, 9]])
    front = pareto_front(pts)
    assert operating_point(pts, front) == 1


def tiny_cfg(db_path, **train):
    t = {"grid_points": 4, "refine_evals": 2, "folds": 2, "max_targets": 4, "ratio_min": 0.1,
         "ratio_max": 10.0}
    t.update(train)
    return load_config(overrides={"corpus": {"db": str(db_path)}, "split": {"test_fraction": 0.25},
                                  "metrics": {"bootstrap": 100}, "train": t})


def test_train_end_to_end_and_trained_params_are_accepted_by_compare(tmp_path, small_corpus_path):
    out = tmp_path / "train"
    res = run_train(tiny_cfg(small_corpus_path), "pca", "viterbi", out, log=lambda *a: None)
    assert res["kind"] == "train"
    grid = [e for e in res["evaluations"] if e["tag"] == "grid"]
    np.testing.assert_allclose([e["ratio"] for e in grid], [0.1, 0.464159, 2.154435, 10.0], rtol=1e-5)
    assert len(res["evaluations"]) >= 4
    # the chosen point is on the Pareto front of what was evaluated
    chosen = (res["chosen"]["lip"], res["chosen"]["smooth"])
    front = [(res["evaluations"][i]["lip"], res["evaluations"][i]["smooth"])
             for i in res["pareto_front"]]
    assert chosen in front
    assert set(res["split"]["targets"]).isdisjoint(res["split"]["test"])
    assert len(res["cv"]) == 2
    for fold in res["cv"]:
        assert set(fold["sequences"]) <= set(res["split"]["targets"])
    comp = res["test"]["comparison"]["lip"]
    assert comp["n"] == len(res["split"]["test"]) or np.isnan(comp["p"])
    text = trained_toml(res)
    costs = tomllib.loads(text)["costs"]
    assert costs["alpha_c"] == pytest.approx(res["trained_params"]["alpha_c"])
    p = tmp_path / "trained.toml"
    p.write_text(text)
    rc = main(["compare", "--db", str(small_corpus_path), "--features", "pca", "--selectors",
               "greedy", "--params", str(p), "--out", str(tmp_path / "cmp")])
    assert rc == 0


def test_an_interrupted_training_resumes_without_reevaluating(tmp_path, small_corpus_path,
                                                               monkeypatch):
    from toolkit.evaluation import train as train_module

    out = tmp_path / "train"
    cfg = tiny_cfg(small_corpus_path, refine_evals=0)
    run_train(cfg, "pca", "greedy", out, log=lambda *a: None)
    lines = (out / "evaluations.jsonl").read_text().splitlines()
    assert len(lines) == 4
    calls = []
    orig = train_module.select_one

    def counting(*a, **k):
        calls.append(1)
        return orig(*a, **k)
    monkeypatch.setattr(train_module, "select_one", counting)
    run_train(cfg, "pca", "greedy", out, log=lambda *a: None)
    # only the held-out test comparison is recomputed (trained + default per test sequence)
    from toolkit.data.database import load_database
    from toolkit.evaluation.protocol import split_sequences

    n_test = len(split_sequences(load_database(small_corpus_path), 0.25, 0))
    assert len(calls) == 2 * n_test
    assert len((out / "evaluations.jsonl").read_text().splitlines()) == 4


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
