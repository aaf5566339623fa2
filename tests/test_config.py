"""Experiment configs: defaults, the shipped file, overrides, and errors naming the key."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from toolkit.config import DEFAULTS, dumps, load_config
from toolkit.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def test_shipped_default_toml_equals_the_defaults():
    with open(ROOT / "configs" / "default.toml", "rb") as f:
        assert tomllib.load(f) == DEFAULTS


def test_file_then_overrides(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('[costs]\nalpha_c = 2.5\n[features]\nnames = ["pca"]\n'
                 '[features.params.pca]\nn_components = 8\n')
    cfg = load_config(p, overrides={"costs": {"alpha_t": 3.0}})
    assert cfg["costs"]["alpha_c"] == 2.5 and cfg["costs"]["alpha_t"] == 3.0
    assert cfg["features"]["names"] == ["pca"]
    assert cfg["features"]["params"]["pca"] == {"n_components": 8}
    assert cfg["costs"]["beta1"] == DEFAULTS["costs"]["beta1"]


def test_unknown_key_lists_the_valid_ones(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[costs]\nalpha = 2\n")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    msg = str(e.value)
    assert "c.toml" in msg and "unknown key 'costs.alpha'" in msg and "alpha_c" in msg
    with pytest.raises(ConfigError, match="unknown key 'colour'"):
        load_config(overrides={"colour": 1})


def test_wrong_type_is_an_error(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('[split]\ntest_fraction = "a lot"\n')
    with pytest.raises(ConfigError, match="'split.test_fraction' must be float"):
        load_config(p)
    p.write_text("[costs]\np = true\n")
    with pytest.raises(ConfigError, match="'costs.p' must be int"):
        load_config(p)


def test_an_int_is_accepted_where_a_float_is_expected(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[costs]\nalpha_c = 2\n")
    assert load_config(p)["costs"]["alpha_c"] == 2


def test_bad_toml_and_missing_file(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[costs\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(p)
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(tmp_path / "none.toml")


def test_dumps_round_trips():
    cfg = load_config(overrides={"features": {"params": {"lle": {"n_neighbors": 9}}}})
    assert tomllib.loads(dumps(cfg)) == cfg


def test_dumps_quotes_awkward_keys_and_escapes_awkward_strings():
    awkward = ['dotted.key', 'a key with spaces', 'say "hi"', "it's", "tab\there",
               "line\nbreak", "back\\slash", "caf\u00e9 \u00fc\u00f1\u00ee\u00e7\u00f8d\u00e9 \u2603",
               "", "[table]", "= sign", "#hash"]
    doc = {
        "plain": {k: k for k in awkward},
        "nested": {k: {"value": k, "list": [k, k + "!"]} for k in awkward[:6]},
        "numbers": {"big": 10 ** 15, "small": 1e-300, "neg": -0.0, "flag": True},
    }
    text = dumps(doc)
    assert tomllib.loads(text) == doc
    # escaped, not written raw: no string breaks a line or ends a quoted key early
    assert "\nbreak" not in text and "line\\nbreak" in text
    assert '"say \\"hi\\""' in text and '"dotted.key"' in text


def test_dumps_refuses_what_toml_cannot_hold():
    with pytest.raises(ConfigError, match="cannot write as TOML"):
        dumps({"costs": {"max_candidates": None}})


def test_a_config_that_is_not_utf8_is_one_line_naming_the_file(tmp_path):
    p = tmp_path / "c.toml"
    p.write_bytes(b"[corpus]\ndb = \"caf\xe9.h5\"\n")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert str(e.value) == (f"{p}: the config file is not UTF-8 text (byte 0xe9 at offset 18); "
                            "save it as UTF-8")
    # a UTF-8 byte-order mark (some Windows editors write one) is not an error
    p.write_bytes(b"\xef\xbb\xbf[costs]\nalpha_c = 2.0\n")
    assert load_config(p)["costs"]["alpha_c"] == 2.0


def test_a_non_utf8_config_through_the_command_line_is_exit_status_2(tmp_path, capsys):
    from toolkit.cli import main

    p = tmp_path / "c.toml"
    p.write_bytes(b"[train]\nobjective = \"g\xe9ometry\"\n")
    assert main(["compare", "--config", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "c.toml: the config file is not UTF-8 text" in err
    assert main(["train", "--config", str(p)]) == 2
    assert "c.toml: the config file is not UTF-8 text" in capsys.readouterr().err
