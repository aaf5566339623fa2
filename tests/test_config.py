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
