"""Train and compare do not leak into each other: trained.toml records what it was trained
with, `compare --params` refuses test sequences the training saw, and the split and the
statistics have separate seeds."""

from __future__ import annotations

import argparse
import warnings

import pytest

from toolkit.cli import main
from toolkit.config import dumps
from toolkit.errors import ConfigError
from toolkit.selection.costs import CostParams
from toolkit.selection.params import (
    TRAINING_KEYS,
    Training,
    check_training,
    costs_table,
    read_params,
)

HASH = "ab" * 32


def _training(**kw):
    t = dict(database=HASH, features="lle", selector="viterbi", split_seed=0, test_fraction=0.1,
             test_sequences=("s1", "s2", "s3"), targets=("s4", "s5"), feature_params={})
    t.update(kw)
    return Training(**t)


def _write(tmp_path, training_table, name="trained.toml"):
    path = tmp_path / name
    path.write_text(dumps({"costs": costs_table(CostParams(alpha_c=0.5)),
                           "training": training_table}), encoding="utf-8")
    return path


def test_training_table_round_trips_through_a_trained_file(tmp_path):
    t = _training(feature_params={"n_neighbors": 12})
    params, back = read_params(_write(tmp_path, t.table()))
    assert params == CostParams(alpha_c=0.5) and back == t
    assert set(t.table()) == set(TRAINING_KEYS)
    # a config's [costs] table, a mapping or nothing: no training to check
    assert read_params({"alpha_c": 2.0})[1] is None and read_params(None)[1] is None
    plain = tmp_path / "plain.toml"
    plain.write_text(dumps({"costs": costs_table(CostParams())}))
    assert read_params(plain)[1] is None


@pytest.mark.parametrize("change, message", [
    ({"speaker": "x"}, r"\[training\]: unknown key 'speaker'; valid keys: database"),
    ({"split_seed": "0"}, r"\[training\]: split_seed \(split.seed .*\) must be int, got '0'"),
    ({"split_seed": True}, r"split_seed .* must be int, got True"),
    ({"test_sequences": ["a", 3]}, r"test_sequences .* must be a list of sequence names"),
    ({"database": None}, r"missing key 'database' \(content hash .*\); train again"),
])
def test_a_malformed_training_table_is_a_one_line_error_naming_file_and_key(tmp_path, change,
                                                                           message):
    table = _training().table()
    for k, v in change.items():
        if v is None:
            del table[k]
        else:
            table[k] = v
    path = _write(tmp_path, table, "bad.toml")
    with pytest.raises(ConfigError, match=message) as e:
        read_params(path)
    assert str(e.value).startswith(str(path)) and "\n" not in str(e.value)


def test_test_sequences_the_training_saw_are_refused_by_name():
    t = _training()
    # held out by the training too: fine, and no warning for its own feature space
    assert check_training(t, database=HASH, test_sequences=["s1", "s3"],
                          features={"lle": {}}) == []
    with pytest.raises(ConfigError) as e:
        check_training(t, database=HASH, test_sequences=["s1", "s4", "s9"], source="tr.toml")
    msg = str(e.value)
    assert msg.startswith("tr.toml was trained on 2 of these test sequences (s4, s9; "
                          "training targets: s4; all of them in the feature fit)")
    assert "split.seed = 0" in msg and "split.test_fraction = 0.1" in msg
    assert check_training(None, database=HASH, test_sequences=["s9"]) == []


def test_another_database_or_feature_space_is_a_warning():
    t = _training(feature_params={"n_neighbors": 12})
    notes = check_training(t, database="cd" * 32, test_sequences=["s9"])
    assert len(notes) == 1 and "another database" in notes[0] and HASH in notes[0]
    notes = check_training(t, database=HASH, test_sequences=["s1"],
                           features={"lle": {"n_neighbors": 12}, "pca": {}})
    assert len(notes) == 1 and "trained for feature space 'lle', not 'pca'" in notes[0]
    notes = check_training(t, database=HASH, test_sequences=["s1"], features={"lle": {}})
    assert len(notes) == 1 and "with parameters {'n_neighbors': 12}, not {}" in notes[0]


def _trained_for(db, fraction, seed=0, features="pca"):
    from toolkit.evaluation.protocol import split_sequences

    test = [db.sequence_names[o] for o in split_sequences(db, fraction, seed)]
    rest = [n for n in db.sequence_names if n not in test]
    return _training(database=db.content_hash, features=features, split_seed=seed,
                     test_fraction=fraction, test_sequences=tuple(test), targets=tuple(rest[:3]))


def test_compare_refuses_params_trained_on_its_test_sequences(tmp_path, small_corpus_path,
                                                              capsys):
    from toolkit.data.database import load_database
    from toolkit.evaluation.protocol import split_sequences

    db = load_database(small_corpus_path)
    # trained with seed 1; compared with seed 0: the test sequences differ
    path = _write(tmp_path, _trained_for(db, 0.25, seed=1).table())
    trained_test = {db.sequence_names[o] for o in split_sequences(db, 0.25, 1)}
    ours = [db.sequence_names[o] for o in split_sequences(db, 0.25, 0)]
    leaked = sorted(s for s in ours if s not in trained_test)
    assert leaked
    cfg = tmp_path / "c.toml"
    cfg.write_text("[split]\ntest_fraction = 0.25\n")
    rc = main(["compare", "--db", str(small_corpus_path), "--features", "pca", "--selectors",
               "greedy", "--params", str(path), "--config", str(cfg), "--out",
               str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and f"({', '.join(leaked)};" in err
    assert not (tmp_path / "out").exists()
    # the split it was trained with is accepted (--split-seed picks it)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        rc = main(["compare", "--db", str(small_corpus_path), "--features", "pca",
                   "--selectors", "greedy", "--params", str(path), "--config", str(cfg),
                   "--split-seed", "1", "--out", str(tmp_path / "ok")])
    assert rc == 0
    assert not [w for w in seen if "trained" in str(w.message)]


def test_compare_warns_when_trained_for_another_feature_space(tmp_path, small_corpus_path):
    from toolkit.data.database import load_database

    db = load_database(small_corpus_path)
    path = _write(tmp_path, _trained_for(db, 0.25, features="lle").table())
    cfg = tmp_path / "c.toml"
    cfg.write_text("[split]\ntest_fraction = 0.25\n[metrics]\nbootstrap = 50\n")
    with pytest.warns(UserWarning, match="trained for feature space 'lle', not 'pca'"):
        rc = main(["compare", "--db", str(small_corpus_path), "--features", "pca",
                   "--selectors", "greedy", "--params", str(path), "--config", str(cfg),
                   "--out", str(tmp_path / "out")])
    assert rc == 0


@pytest.mark.parametrize("command", ["compare", "train"])
def test_split_seed_and_statistics_seed_are_two_options(command):
    from toolkit.commands import compare as compare_cmd
    from toolkit.commands import train as train_cmd

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    (compare_cmd if command == "compare" else train_cmd).register(sub)
    def seeds(*argv):
        ov = compare_cmd.overrides_from_args(parser.parse_args([command, *argv]))
        return {k: v for k, v in ov.items() if k in ("run", "split")}

    assert seeds("--seed", "7") == {"run": {"seed": 7}}
    assert seeds("--split-seed", "3") == {"split": {"seed": 3}}
    assert seeds("--split-seed", "3", "--seed", "7") == {"split": {"seed": 3},
                                                          "run": {"seed": 7}}


def test_select_warns_when_its_sequence_was_used_in_training(tmp_path, small_corpus_path,
                                                             capsys):
    from toolkit.data.database import load_database

    db = load_database(small_corpus_path)
    t = _trained_for(db, 0.25, features="pca")
    seen = next(n for n in db.sequence_names if n not in t.test_sequences)
    path = _write(tmp_path, t.table())
    with pytest.warns(UserWarning, match=rf"\({seen}; .*not a held-out result"):
        assert main(["select", "--db", str(small_corpus_path), "--sequence", seen,
                     "--features", "pca", "--params", str(path)]) == 0
    assert seen in capsys.readouterr().out
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a sequence the training held out: nothing to say
        assert main(["select", "--db", str(small_corpus_path), "--sequence",
                     t.test_sequences[0], "--features", "pca", "--params", str(path)]) == 0
