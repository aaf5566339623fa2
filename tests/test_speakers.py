"""Several speakers in one comparison: per-speaker results as a run on each alone, pooled
statistics with the speaker as a block, the speaker in results.csv and a per-speaker table
in the report; and the blocked statistics themselves."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from scipy.stats import wilcoxon

from toolkit.cli import main
from toolkit.config import load_config
from toolkit.data.database import load_database
from toolkit.errors import ConfigError
from toolkit.evaluation.compare import run_compare, run_compare_speakers
from toolkit.evaluation.protocol import open_database, speaker_names
from toolkit.evaluation.results import load_results, results_csv
from toolkit.evaluation.stats import blocked_bootstrap_ci, blocked_signed_rank, signed_rank
from toolkit.report.compare import render_markdown

QUIET = {"log": lambda *a, **k: None}
TIMINGS = ("select_seconds", "rtf")


@pytest.fixture(scope="module")
def second_speaker(tmp_path_factory):
    """Another one-minute built-in speaker, of another seed than ``small_corpus``."""
    from toolkit.speaker import make_corpus

    path = tmp_path_factory.mktemp("speaker2") / "other.h5"
    make_corpus(path, minutes=1.0, fps=25.0, size=32, seed=11)
    return path


def cfg_for(db, **extra):
    ov = {"corpus": {"db": db}, "features": {"names": ["pca"]},
          "selectors": {"names": ["greedy", "viterbi"]},
          "metrics": {"bootstrap": 200, "scatter_samples": 200, "strip_frames": 8},
          "split": {"test_fraction": 0.25}, "report": {"videos": 0}}
    for k, v in extra.items():
        ov.setdefault(k, {}).update(v)
    return load_config(overrides=ov)


def strip(combos):
    return {k: {s: {m: v for m, v in d.items() if m not in TIMINGS}
                for s, d in c["sequences"].items()} for k, c in combos.items()}


@pytest.fixture(scope="module")
def pooled_run(small_corpus_path, second_speaker):
    cfg = cfg_for([str(small_corpus_path), str(second_speaker)])
    return cfg, *run_compare_speakers(cfg, jobs=1, **QUIET)


def test_each_speaker_keeps_its_own_split_fits_and_results(pooled_run, small_corpus_path,
                                                           second_speaker):
    cfg, pooled, per = pooled_run
    assert list(per) == ["small", "other"]
    for name, path in (("small", small_corpus_path), ("other", second_speaker)):
        alone = run_compare(cfg_for(str(path)), jobs=1, **QUIET)
        assert per[name]["split"] == alone["split"]
        assert per[name]["corpus"]["content_hash"] == alone["corpus"]["content_hash"]
        assert strip(per[name]["combinations"]) == strip(alone["combinations"])
        assert per[name]["summary"]["means"]["pca/viterbi"]["height_rmse"] == \
            alone["summary"]["means"]["pca/viterbi"]["height_rmse"]
        def best(summary):  # the timings' best is the machine's, not the data's
            return {m: b for m, b in summary["best"].items()
                    if "timing" not in alone["metrics"][m]["needs"]}

        assert best(pooled["speakers"][name]["summary"]) == best(alone["summary"])
    # the two built-in speakers differ (other seeds: other sequences and faces)
    assert per["small"]["corpus"]["content_hash"] != per["other"]["corpus"]["content_hash"]


def test_pooled_statistics_cover_every_test_sequence_with_the_speaker_as_block(pooled_run):
    _, pooled, per = pooled_run
    n = sum(len(r["split"]["test"]) for r in per.values())
    assert len(pooled["split"]["test"]) == n
    for key, c in pooled["combinations"].items():
        assert len(c["sequences"]) == n
        for name, r in per.items():
            for seq, m in r["combinations"][key]["sequences"].items():
                got = c["sequences"][f"{name}:{seq}"]
                assert got["speaker"] == name and got["sequence"] == seq
                assert got["height_rmse"] == m["height_rmse"]
    # the pooled mean is the mean over all test sequences of both speakers
    vals = [m["height_rmse"] for r in per.values()
            for m in r["combinations"]["pca/greedy"]["sequences"].values()]
    got = pooled["summary"]["means"]["pca/greedy"]["height_rmse"]
    assert got["mean"] == pytest.approx(np.mean(vals)) and got["n"] == n
    assert got["ci_low"] <= got["mean"] <= got["ci_high"]
    # the paired tests are blocked by speaker
    t = pooled["summary"]["vs_best"]["height_rmse"]["tests"][0]
    assert t["blocks"] == 2 and t["n"] == n
    a = pooled["combinations"][t["a"]]["sequences"]
    b = pooled["combinations"][t["b"]]["sequences"]
    seqs = sorted(a)
    want = blocked_signed_rank([a[s]["height_rmse"] for s in seqs],
                               [b[s]["height_rmse"] for s in seqs],
                               [a[s]["speaker"] for s in seqs])
    assert t["p"] == pytest.approx(want["p"])


def test_results_csv_names_the_speaker_and_the_report_has_a_per_speaker_table(pooled_run):
    _, pooled, per = pooled_run
    rows = list(csv.reader(results_csv(pooled).splitlines()))
    assert rows[0][:4] == ["speaker", "features", "selector", "sequence"]
    got = {(r[0], r[2], r[3]) for r in rows[1:]}
    want = {(name, c["selector"], seq) for name, r in per.items()
            for c in r["combinations"].values() for seq in c["sequences"]}
    assert got == want
    md = render_markdown(pooled, {})
    assert "## Per speaker" in md and "2 speakers pooled: small" in md
    table = md.split("## Per speaker")[1]
    for name in per:
        assert f"| {name} | pca/greedy |" in table


def test_compare_command_takes_several_databases(tmp_path, small_corpus_path, second_speaker):
    conf = tmp_path / "c.toml"
    conf.write_text('[report]\nvideos = 0\n[metrics]\nbootstrap = 100\nscatter_samples = 200\n'
                    'strip_frames = 8\n[split]\ntest_fraction = 0.25\n')
    out = tmp_path / "rep"
    rc = main(["compare", "--config", str(conf), "--db", str(small_corpus_path), "--db",
               str(second_speaker), "--features", "pca", "--selectors", "greedy",
               "--out", str(out)])
    assert rc == 0
    pooled = load_results(out / "results.json")
    assert list(pooled["speakers"]) == ["small", "other"]
    for name in ("small", "other"):
        alone = load_results(out / "speakers" / name / "results.json")
        assert alone["corpus"]["content_hash"] == pooled["speakers"][name]["corpus"][
            "content_hash"]
        assert (out / "speakers" / name / "report.html").exists()
    assert "Per speaker" in (out / "report.md").read_text()
    with open(out / "results.csv") as f:
        assert next(csv.reader(f))[0] == "speaker"


def test_speaker_names_and_bad_lists(tmp_path):
    assert speaker_names(["x/a.h5", "y/b.h5"]) == ["a", "b"]
    assert speaker_names(["x/db.h5", "y/db.h5"]) == ["x-db", "y-db"]
    with pytest.raises(ConfigError, match="twice"):
        speaker_names(["x/a.h5", "x/./a.h5"])
    cfg = load_config(overrides={"corpus": {"db": ["a.h5", "b.h5"]}})
    with pytest.raises(ConfigError, match="only `toolkit compare`"):
        open_database(cfg)


def test_train_refuses_several_databases(tmp_path, small_corpus_path, second_speaker, capsys):
    rc = main(["train", "--db", str(small_corpus_path), "--db", str(second_speaker),
               "--out", str(tmp_path / "t")])
    err = capsys.readouterr().err
    assert rc == 2 and "corpus.db names 2 databases" in err


# --------------------------------------------------------------------------------------
# blocked statistics
# --------------------------------------------------------------------------------------
def test_one_block_is_the_exact_wilcoxon_test():
    rng = np.random.default_rng(0)
    for n in (3, 8, 15, 25):
        a, b = rng.normal(size=n) + 0.4, rng.normal(size=n)
        got = blocked_signed_rank(a, b, ["s"] * n)
        assert got["p"] == pytest.approx(wilcoxon(a - b, method="exact").pvalue, rel=1e-9)
        assert got["n"] == n and got["blocks"] == 1


def test_blocks_rank_within_the_speaker():
    rng = np.random.default_rng(1)
    # speaker A: small positive differences; speaker B: large differences of either sign
    da = 0.01 + 0.005 * rng.random(12)
    db = 100 * rng.normal(size=12)
    d = np.r_[da, db]
    blocks = ["A"] * 12 + ["B"] * 12
    blocked = blocked_signed_rank(d, np.zeros_like(d), blocks)
    pooled = signed_rank(d, np.zeros_like(d))
    # pooled ranks let B's large differences swamp A's consistent ones; within blocks they
    # count as much as B's
    assert blocked["p"] < pooled["p"]
    # scaling one speaker's differences changes nothing within blocks
    again = blocked_signed_rank(np.r_[da * 1000, db], np.zeros_like(d), blocks)
    assert again["p"] == blocked["p"] and again["statistic"] == blocked["statistic"]
    # swapping a and b keeps the two-sided p
    assert blocked_signed_rank(np.zeros_like(d), d, blocks)["p"] == pytest.approx(blocked["p"])


def test_blocked_test_is_exact_against_enumeration_with_ties():
    import itertools

    d = np.array([1.0, -2.0, 2.0, 3.0, -1.0, 4.0, 4.0])
    blocks = ["a", "a", "a", "b", "b", "b", "b"]
    got = blocked_signed_rank(d, np.zeros_like(d), blocks)
    from scipy.stats import rankdata

    r = np.r_[rankdata(np.abs(d[:3])), rankdata(np.abs(d[3:]))]
    t = r[d > 0].sum()
    sums = [sum(r[i] for i in range(7) if s[i]) for s in itertools.product((0, 1), repeat=7)]
    sums = np.array(sums)
    want = min(1.0, 2 * min(np.mean(sums <= t), np.mean(sums >= t)))
    assert got["statistic"] == t and got["p"] == pytest.approx(want)


def test_blocked_test_drops_nans_and_zeros_and_needs_two_differences():
    got = blocked_signed_rank([1, 2, np.nan, 5], [1, 1, 0, 4], ["a", "a", "b", "b"])
    assert got["n"] == 3 and got["n_nonzero"] == 2 and np.isfinite(got["p"])
    one = blocked_signed_rank([1, 2], [1, 1], ["a", "b"])
    assert np.isnan(one["p"]) and one["n_nonzero"] == 1
    with pytest.raises(ValueError, match="differ in length"):
        blocked_signed_rank([1, 2], [1, 2], ["a"])


def test_blocked_bootstrap_resamples_within_blocks():
    x = np.r_[np.full(10, 1.0), np.full(10, 5.0)]
    # each block is constant: every stratified resample has the same mean
    mean, lo, hi, n = blocked_bootstrap_ci(x, ["a"] * 10 + ["b"] * 10, 500, seed=0)
    assert (mean, lo, hi, n) == (3.0, pytest.approx(3.0), pytest.approx(3.0), 20)
    # unstratified, the mix of the two varies
    rng = np.random.default_rng(2)
    y = rng.normal(size=30)
    mean, lo, hi, n = blocked_bootstrap_ci(y, [i % 3 for i in range(30)], 2000, seed=0)
    assert lo < mean < hi and n == 30
    assert np.isnan(blocked_bootstrap_ci([1.0], ["a"])[1])
    assert blocked_bootstrap_ci([np.nan, 2.0, 2.0], ["a", "a", "b"]) == (2.0, 2.0, 2.0, 2)


def test_a_database_list_opens_its_files(small_corpus_path):
    db = open_database(load_config(overrides={"corpus": {"db": [str(small_corpus_path)]}}))
    assert db.content_hash == load_database(small_corpus_path).content_hash


def test_toolkit_report_renders_pooled_results_without_videos_and_says_why(pooled_run,
                                                                            tmp_path):
    from toolkit.evaluation.results import write_results
    from toolkit.report.videos import results_database

    _, pooled, _ = pooled_run
    db, why = results_database(pooled)
    assert db is None and "speakers/NAME" in why
    write_results(pooled, tmp_path)
    assert main(["report", str(tmp_path / "results.json")]) == 0
    assert "Per speaker" in (tmp_path / "report.md").read_text()
