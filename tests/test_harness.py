"""The comparison harness end to end on a small built-in corpus."""

from __future__ import annotations

import csv
import json

import pytest

from toolkit.cli import main
from toolkit.config import load_config
from toolkit.errors import ConfigError, PluginError
from toolkit.evaluation.compare import run_compare
from toolkit.evaluation.protocol import split_sequences
from toolkit.evaluation.results import load_results, write_results
from toolkit.registry import get_feature_extractor
from toolkit.report.compare import summary_rows


def small_cfg(db_path, **extra):
    ov = {"corpus": {"db": str(db_path)}, "features": {"names": ["pca"]},
          "selectors": {"names": ["viterbi", "greedy"]},
          "metrics": {"bootstrap": 200, "scatter_samples": 300, "strip_frames": 8},
          "split": {"test_fraction": 0.25}}
    for k, v in extra.items():
        ov.setdefault(k, {}).update(v)
    return load_config(overrides=ov)


def test_split_is_by_sequence_seeded_and_never_empty(small_corpus):
    db = small_corpus
    a = split_sequences(db, 0.25, seed=1)
    assert a == split_sequences(db, 0.25, seed=1)
    assert 1 <= len(a) < db.n_sequences
    assert split_sequences(db, 0.25, seed=1, names=[db.sequence_names[2]]) == [2]
    with pytest.raises(ConfigError, match="between 0 and 1"):
        split_sequences(db, 1.5)


def test_compare_end_to_end_writes_sane_files(tmp_path, small_corpus_path):
    out = tmp_path / "rep"
    rc = main(["compare", "--db", str(small_corpus_path), "--features", "pca",
               "--selectors", "viterbi,greedy", "--out", str(out), "--config",
               str(_cfg_file(tmp_path))])
    assert rc == 0
    res = load_results(out / "results.json")
    assert res["schema"] == "toolkit.results" and res["schema_version"] == 1
    assert set(res["combinations"]) == {"pca/viterbi", "pca/greedy"}
    assert res["corpus"]["synthetic"] is True and len(res["corpus"]["content_hash"]) == 64
    n_test = len(res["split"]["test"])
    for c in res["combinations"].values():
        assert c["status"] == "ok" and len(c["sequences"]) == n_test
        for m in c["sequences"].values():
            assert 0 < m["pixel_rmse"] < 100 and -1 <= m["ssim"] <= 1
            assert m["mean_run"] >= 1 and m["rtf"] > 0
    # Viterbi optimises the objective exactly; greedy cannot have a lower mean cost
    cv, cg = res["combinations"]["pca/viterbi"]["cost"], res["combinations"]["pca/greedy"]["cost"]
    assert cv["total_per_frame"] <= cg["total_per_frame"] + 1e-9
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * n_test and {"pixel_rmse", "ssim", "sequence"} <= set(rows[0])
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 5
    assert "SYNTHETIC" in html
    md = (out / "report.md").read_text()
    assert "| combination |" in md and "figures/metrics.png" in md
    assert (out / "figures" / "strips.png").exists()


def _cfg_file(tmp_path):
    p = tmp_path / "small.toml"
    p.write_text("[metrics]\nbootstrap = 200\nscatter_samples = 300\nstrip_frames = 8\n"
                 "[split]\ntest_fraction = 0.25\n")
    return p


def test_scoring_tells_a_copy_from_a_synthesis(small_corpus_path):
    # With its own frames allowed and alpha_c = 0, the target cost alone picks each frame's own
    # recording (its full +-n context matches only there): the metrics must be near ideal.
    cfg = small_cfg(small_corpus_path, costs={"alpha_c": 0.0}, selectors={"names": ["viterbi"]})
    own = run_compare(cfg, allow_own=True, log=lambda *a: None)
    honest = run_compare(small_cfg(small_corpus_path, selectors={"names": ["viterbi"]}),
                         log=lambda *a: None)
    m_own = own["summary"]["means"]["pca/viterbi"]
    m_honest = honest["summary"]["means"]["pca/viterbi"]
    assert m_own["pixel_rmse"]["mean"] < 2.0
    assert m_own["height_corr"]["mean"] > 0.98
    assert m_own["ssim"]["mean"] > 0.97
    assert m_honest["pixel_rmse"]["mean"] > 3 * m_own["pixel_rmse"]["mean"]
    assert m_honest["height_corr"]["mean"] < m_own["height_corr"]["mean"]


def test_same_config_same_results_apart_from_timings(small_corpus_path):
    cfg = small_cfg(small_corpus_path, selectors={"names": ["greedy"]})
    a = run_compare(cfg, log=lambda *a: None)
    b = run_compare(cfg, log=lambda *a: None)

    def strip(res):
        res = json.loads(json.dumps(res, default=str))
        res.pop("wall_seconds")
        res["features"] = {k: {kk: vv for kk, vv in v.items()
                               if kk not in ("fit_seconds", "cache_hit", "wall_seconds")}
                           for k, v in res["features"].items()}
        for c in res["combinations"].values():
            for m in c["sequences"].values():
                m.pop("select_seconds"), m.pop("rtf")
        for m in res["summary"]["means"].values():
            m.pop("select_seconds", None), m.pop("rtf", None)
        res["summary"]["best"].pop("select_seconds", None), res["summary"]["best"].pop("rtf", None)
        return res
    assert strip(a) == strip(b)
    assert b["features"]["pca"]["cache_hit"] is True


def test_a_failing_plugin_is_recorded_and_the_others_finish(small_corpus_path, monkeypatch):
    from toolkit import registry

    cls = registry.get_selector("greedy")

    def broken(self, lattice):
        raise MemoryError("simulated out of memory")
    monkeypatch.setattr(cls, "select", broken)
    res = run_compare(small_cfg(small_corpus_path), jobs=1, log=lambda *a: None)
    assert res["combinations"]["pca/greedy"]["status"] == "failed"
    assert "simulated out of memory" in res["combinations"]["pca/greedy"]["error"]
    assert res["combinations"]["pca/viterbi"]["status"] == "ok"
    assert "pca/viterbi" in res["summary"]["means"]


def test_report_rerenders_from_the_json_alone(tmp_path, small_corpus_path):
    res = run_compare(small_cfg(small_corpus_path, selectors={"names": ["greedy"]}),
                      log=lambda *a: None)
    write_results(res, tmp_path / "a")
    assert main(["report", str(tmp_path / "a" / "results.json"), "--out", str(tmp_path / "b")]) == 0
    assert (tmp_path / "b" / "report.html").stat().st_size > 10000
    assert (tmp_path / "b" / "report.md").read_text().startswith("# Comparison report")


def test_unknown_plugin_and_config_key_list_the_valid_ones(tmp_path, small_corpus_path):
    with pytest.raises(PluginError, match="unknown feature space 'lel'; installed: .*pca"):
        run_compare(small_cfg(small_corpus_path, features={"names": ["lel"]}), log=lambda *a: None)
    rc = main(["compare", "--db", str(small_corpus_path), "--selectors", "vitrebi",
               "--out", str(tmp_path / "x")])
    assert rc == 2
    bad = tmp_path / "bad.toml"
    bad.write_text("[split]\nfraction = 0.1\n")
    with pytest.raises(ConfigError, match="unknown key 'split.fraction'; valid keys in split"):
        load_config(bad)


class PCATwin(get_feature_extractor("pca")):
    """The PCA plugin under a second name: a feature space identical to ``pca``."""

    name = "pcatwin"


def test_two_identical_feature_spaces_are_not_different_on_any_metric(small_corpus_path):
    from toolkit import FEATURES_GROUP, registry

    registry.register_entry_point(FEATURES_GROUP, "pcatwin", "tests.test_harness:PCATwin")
    try:
        cfg = small_cfg(small_corpus_path, features={"names": ["pca", "pcatwin"]},
                        selectors={"names": ["greedy"]}, split={"test_fraction": 0.5})
        res = run_compare(cfg, log=lambda *a: None)
    finally:
        registry.unregister_entry_point(FEATURES_GROUP, "pcatwin")
        registry.clear_cache()
    assert_two_combinations_not_different(res)


def assert_two_combinations_not_different(res) -> list:
    """Two combinations that select the same paths: on every tested metric the paired test
    against the best has no nonzero difference and is not significant, and the summary
    table marks one best (*) and the other not different (~). Returns the tested metrics."""
    summ = res["summary"]
    assert summ["common"]["n"] >= 6
    tested = [m for m, meta in res["metrics"].items()
              if meta["direction"] and "timing" not in meta["needs"]]
    assert tested and set(summ["vs_best"]) == set(tested)
    for m in tested:
        vb = summ["vs_best"][m]
        assert vb["attainable"]
        (t,) = vb["tests"]
        assert t["n_nonzero"] == 0 and not t["significant"]
    header, rows = summary_rows(res)
    for i, m in enumerate(header[1:], start=1):
        if m in tested:
            assert sorted(r[i][-1] for r in rows) == ["*", "~"], m
    return tested
