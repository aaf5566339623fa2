"""Cost parameters: one reader for tables, config files and trained files, one set of errors,
one ``--params`` flag on every command that selects."""

from __future__ import annotations

import pytest

from toolkit.cli import main
from toolkit.config import DEFAULTS, dumps, load_config
from toolkit.errors import ConfigError
from toolkit.selection.costs import CostParams
from toolkit.selection.params import costs_table, load_params, read_params


def test_none_and_costparams_pass_through_and_a_table_fills_the_defaults():
    assert load_params(None) == CostParams()
    p = CostParams(alpha_c=3.0, p=4)
    assert load_params(p) is p
    assert load_params({"n": 3}) == CostParams(n=3)
    # a config's [costs] table: max_candidates = 0 is "no cap"
    assert load_params(DEFAULTS["costs"]) == CostParams()
    assert load_params({"max_candidates": 0}).max_candidates is None
    assert load_params({"max_candidates": 7}).max_candidates == 7


def test_a_trained_file_and_a_config_file_give_the_same_parameters(tmp_path):
    want = CostParams(alpha_c=2.5, beta1=0.5, p=4, w_form="exponential", max_candidates=None)
    trained = tmp_path / "trained.toml"
    trained.write_text("# from toolkit train\n" + dumps({"costs": costs_table(want)}))
    cfg = load_config(overrides={"costs": costs_table(want)})
    config = tmp_path / "experiment.toml"
    config.write_text(dumps(cfg))
    assert load_params(trained) == want
    assert load_params(str(config)) == want  # other tables of a config are not read here
    assert load_params(config) == load_params(cfg["costs"])


def test_costs_table_round_trips_through_a_config():
    for p in (CostParams(), CostParams(max_candidates=5, backward_natural=True)):
        table = costs_table(p)
        assert table["max_candidates"] == (p.max_candidates or 0)
        cfg = load_config(overrides={"costs": table})  # a valid config table (ints, no None)
        assert load_params(cfg["costs"]) == p


@pytest.mark.parametrize("text, message", [
    ("[costs\n", r"bad\.toml: not valid TOML"),
    ("alpha_c = 2.0\n", r"bad\.toml: no \[costs\] table \(found alpha_c\); expected a \[costs\]"),
    ("costs = 3\n", r"bad\.toml: no \[costs\] table"),
    ("[costs]\nalpha = 1\n", r"bad\.toml: \[costs\] unknown cost parameter 'alpha'.*valid keys"),
    ("[costs]\np = 1\n", r"bad\.toml: \[costs\] cost parameter p=1 is out of range"),
    ("[costs]\nw_form = 'cubic'\n", r"bad\.toml: \[costs\] cost parameter w_form='cubic'"),
])
def test_bad_parameter_files_are_one_line_errors_naming_the_file_and_key(tmp_path, text,
                                                                         message):
    bad = tmp_path / "bad.toml"
    bad.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError, match=message) as e:
        load_params(bad)
    assert "\n" not in str(e.value)


def test_missing_and_non_utf8_parameter_files(tmp_path):
    with pytest.raises(ConfigError, match=r"missing\.toml: no such parameter file; train one"):
        load_params(tmp_path / "missing.toml")
    latin = tmp_path / "latin.toml"
    latin.write_bytes("[costs]\nalpha_c = 2.0  # caf\u00e9\n".encode("latin-1"))
    with pytest.raises(ConfigError, match=r"latin\.toml: the parameter file is not UTF-8 text "
                       r"\(byte 0xe9 at offset 28\); save it as UTF-8"):
        load_params(latin)
    with pytest.raises(ConfigError, match="must be a TOML file"):
        load_params(3.0)


def test_a_dict_with_an_unknown_key_is_the_same_error_as_in_a_file(tmp_path):
    with pytest.raises(ConfigError, match="unknown cost parameter 'alpah_c'"):
        load_params({"alpah_c": 1.0})


def _help(capsys, *argv):
    with pytest.raises(SystemExit):
        main([*argv, "--help"])
    return capsys.readouterr().out


@pytest.mark.parametrize("command", [["select"], ["compare"], ["animate"]])
def test_every_command_that_selects_takes_params_and_nothing_else(capsys, command):
    out = _help(capsys, *command)
    assert "--params TOML" in out and "--params-file" not in out
    assert "[costs]" in out


@pytest.mark.parametrize("argv", [
    ["select", "--db", "x.h5", "--sequence", "0"],
    ["compare", "--features", "pca", "--selectors", "greedy"],
    ["animate", "--text", "mama", "--out", "x.mp4"],
])
def test_a_bad_params_file_stops_every_command_with_the_same_line(tmp_path, capsys, argv,
                                                                  monkeypatch):
    monkeypatch.chdir(tmp_path)
    bad = tmp_path / "p.toml"
    bad.write_text("[costs]\np = 1\n")
    assert main(argv + ["--params", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err == f"toolkit: error: {bad}: [costs] cost parameter p=1 is out of range: " \
                  "expected an integer >= 2\n"
    assert not (tmp_path / "x.mp4").exists()


def test_trained_toml_is_read_back_whatever_the_names_hold(tmp_path):
    from toolkit.evaluation.train import trained_toml

    trained = CostParams(alpha_c=0.4641, beta2=2.0, w_form="exponential")
    res = {"trained_params": trained.to_dict(), "features_name": "my\nplugin [x] = 1",
           "selector": 'sel "q"', "objective": "geometry", "pareto": False,
           "corpus": {"content_hash": "ab" * 32}, "chosen": {"ratio": 0.4641},
           "split": {"seed": 3, "test_fraction": 0.2, "test": ['seq "1"\n'], "targets": []}}
    path = tmp_path / "trained.toml"
    path.write_text(trained_toml(res), encoding="utf-8")
    assert load_params(path) == trained
    training = read_params(path)[1]
    assert (training.features, training.selector) == (res["features_name"], res["selector"])
    assert training.test_sequences == ('seq "1"\n',)
    assert all(ln.startswith("#") for ln in path.read_text().split("[costs]")[0].splitlines()
               if ln)
