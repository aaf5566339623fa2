"""The comparison harness scores with the registered metrics it is told to use, records what
they are, survives one that fails, and the reports take the metrics from the results."""

from __future__ import annotations

import copy
import dataclasses
import csv

import pytest

from toolkit import METRICS_GROUP, registry
from toolkit.cli import main
from toolkit.config import load_config
from toolkit.data.database import load_database
from toolkit.errors import ConfigError
from toolkit.evaluation.compare import run_compare
from toolkit.evaluation.results import load_results
from toolkit.report import train as train_report
from toolkit.report.compare import render_markdown, summary_rows, terminal_table


def small_cfg(db_path, **extra):
    ov = {"corpus": {"db": str(db_path)}, "features": {"names": ["pca"]},
          "selectors": {"names": ["greedy"]},
          "metrics": {"bootstrap": 100, "scatter_samples": 200, "strip_frames": 8},
          "split": {"test_fraction": 0.25}}
    for k, v in extra.items():
        ov.setdefault(k, {}).update(v)
    return load_config(overrides=ov)


def test_compare_metrics_flag_chooses_the_metrics_in_its_order(tmp_path, small_corpus_path,
                                                                capsys):
    out = tmp_path / "rep"
    rc = main(["compare", "--db", str(small_corpus_path), "--features", "pca", "--selectors",
               "greedy,viterbi", "--metrics", "mean_run,pixel_rmse,select_seconds", "--out", str(out)])
    assert rc == 0
    res = load_results(out / "results.json")
    assert list(res["metrics"]) == ["mean_run", "pixel_rmse", "select_seconds"]
    assert res["metrics"]["pixel_rmse"] == {
        "direction": -1, "label": "pixel RMSE (0-255)", "needs": ["images"],
        "plugin": "toolkit_plugins.metrics:PixelRMSE", "package": "toolkit", "version": "1.0"}
    for m in res["combinations"]["pca/greedy"]["sequences"].values():
        assert {"mean_run", "pixel_rmse", "select_seconds"} <= set(m)
        assert "ssim" not in m and "rtf" not in m
    # timings are summarised but not tested (they measure the machine); the others are
    assert set(res["summary"]["means"]["pca/greedy"]) == {"mean_run", "pixel_rmse",
                                                         "select_seconds"}
    assert set(res["summary"]["tests"]) == {"mean_run", "pixel_rmse"}
    with open(out / "results.csv") as f:
        header = next(csv.reader(f))
        rows = list(csv.reader(f))
    assert header == ["features", "selector", "sequence", "status", "mean_run", "pixel_rmse",
                      "select_seconds", "jumps", "frames", "error"]
    assert len(rows) == 2 * len(res["split"]["test"])
    # chosen metrics: the terminal shows them all, in their order
    table = capsys.readouterr().out
    head = next(ln for ln in table.splitlines() if ln.startswith("combination"))
    assert head.split() == ["combination", "mean_run", "pixel_rmse", "select_seconds"]


def test_a_named_metric_the_database_cannot_feed_is_a_one_line_error(tmp_path,
                                                                     small_corpus_path, capsys):
    # the built-in speaker without its mouth landmarks (a database of a source without lips)
    db = dataclasses.replace(load_database(small_corpus_path), landmarks=None)
    no_lm = db.save(tmp_path / "no_landmarks.h5")
    registry.register_entry_point(METRICS_GROUP, "landmarks_only",
                                  "tests.fake_metrics:LandmarksOnly")
    try:
        rc = main(["compare", "--db", str(no_lm), "--features", "pca",
                   "--selectors", "greedy", "--metrics", "pixel_rmse,landmarks_only",
                   "--out", str(tmp_path / "x")])
        err = capsys.readouterr().err
        assert rc == 2 and len(err.strip().splitlines()) == 1
        assert "metric 'landmarks_only' needs landmarks, which database" in err
        assert str(no_lm) in err
        # left to the default, it is simply not used (nor the built-in landmark metrics)
        res = run_compare(small_cfg(no_lm), log=lambda *a: None)
        assert not {"landmarks_only", "lmd", "lip_closure_error"} & set(res["metrics"])
        assert "pixel_rmse" in res["metrics"]
        # with the landmarks, it is used
        res = run_compare(small_cfg(small_corpus_path), log=lambda *a: None)
        assert {"landmarks_only", "lmd", "lip_closure_error"} <= set(res["metrics"])
    finally:
        registry.unregister_entry_point(METRICS_GROUP, "landmarks_only")
        registry.clear_cache()
    with pytest.raises(ConfigError, match="'metrics.names' must be list"):
        load_config(overrides={"metrics": {"names": "ssim"}})


def test_a_metric_that_raises_fails_for_that_sequence_and_the_others_go_on(
        small_corpus_path, tmp_path, monkeypatch):
    cls = registry.get_metric("ssim")
    calls = []

    def flaky(self, pair):
        calls.append(1)
        if len(calls) == 1:
            raise FloatingPointError("simulated failure on one sequence")
        return 0.5
    monkeypatch.setattr(cls, "_score", flaky)
    res = run_compare(small_cfg(small_corpus_path, metrics={"names": ["ssim", "pixel_rmse"]}),
                      log=lambda *a: None)
    seqs = list(res["combinations"]["pca/greedy"]["sequences"].values())
    assert len(seqs) >= 2
    assert seqs[0]["failed_metrics"] == {"ssim": "FloatingPointError: simulated failure on "
                                                 "one sequence"}
    assert "ssim" not in seqs[0] and "pixel_rmse" in seqs[0]
    assert all(m["ssim"] == 0.5 and "failed_metrics" not in m for m in seqs[1:])
    assert res["combinations"]["pca/greedy"]["status"] == "ok"
    assert res["summary"]["means"]["pca/greedy"]["ssim"]["n"] == len(seqs) - 1
    md = render_markdown(res, {})
    assert "## Failed metrics" in md and "simulated failure on one sequence" in md
    assert "FAILED metric ssim on pca/greedy" in terminal_table(res)


def test_reports_take_order_and_labels_from_the_results(small_corpus_path):
    res = run_compare(small_cfg(small_corpus_path, metrics={"names": ["pixel_rmse", "ssim"]}),
                      log=lambda *a: None)
    header, _ = summary_rows(res)
    assert header == ["combination", "pixel_rmse", "ssim"]
    flipped = copy.deepcopy(res)
    flipped["metrics"] = {"ssim": {**res["metrics"]["ssim"], "label": "structural sim."},
                          "pixel_rmse": res["metrics"]["pixel_rmse"]}
    header, _ = summary_rows(flipped)
    assert header == ["combination", "ssim", "pixel_rmse"]
    md = render_markdown(flipped, {})
    assert "| ssim | structural sim. | higher | images | toolkit_plugins.metrics:SSIM |" in md
    # the terminal omits the width twins and timings unless the metrics were chosen
    full = run_compare(small_cfg(small_corpus_path), log=lambda *a: None)
    head = next(ln for ln in terminal_table(full).splitlines() if ln.startswith("combination"))
    assert head.split() == ["combination", "pixel_rmse", "ssim", "height_rmse", "height_corr",
                            "lmd", "lip_closure_error", "articulation_rmse", "jumps_per_s",
                            "mean_run", "rtf"]


def test_train_report_labels_come_from_the_results():
    res = {"objective": "geometry",
           "metrics": {"pixel_rmse": {"label": "pixel RMSE (0-255)"},
                       "change_p95_ratio": {"label": "95th pct frame change / recording's"}}}
    assert train_report.label(res, "pixel_rmse") == "pixel RMSE (0-255)"
    assert train_report.label(res, "lip") == "lip-sync error (geometry)"
    assert train_report.label(res, "smooth") == \
        "smoothness: |log(95th pct frame change / recording's)|"
    assert train_report.label({"objective": "pixel"}, "ssim") == "ssim"
