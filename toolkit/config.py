"""Experiment configuration: TOML files (read by tomllib, written by tomli-w) checked against
the defaults.

``DEFAULTS`` is the complete default configuration; ``configs/default.toml`` in the
repository is the same thing written out for people to copy (a test keeps the two equal).
A user's file, and command-line overrides on top of it, may only use keys that exist here;
anything else is a :class:`~toolkit.errors.ConfigError` that lists the valid keys.
Plugin parameters (``[features.params.lle]``) and cost parameters (``[costs]``) are checked
by the plugin and by :class:`toolkit.selection.costs.CostParams` when they are used.

Named variants (``[features.variants.lle_k10]`` with ``plugin = "lle"`` and its parameters,
likewise ``[selectors.variants.NAME]``) and a ``[sweep]`` of lists
(``"features.lle.n_neighbors" = [8, 12, 20]``) are checked for their shape here (a variant
names its plugin; a swept path is ``features.NAME.PARAM``, ``selectors.NAME.PARAM`` or
``costs.KEY`` with a non-empty list of values); their plugins and parameters are checked by
:mod:`toolkit.evaluation.variants` when a comparison expands them.
"""

from __future__ import annotations

import copy
import re
import tomllib
from pathlib import Path

import tomli_w

from toolkit.errors import ConfigError
from toolkit.files import read_text

DEFAULTS: dict = {
    "corpus": {
        # a database file, or a list of them (several speakers compared in one run);
        # empty: the built-in speaker, generated once and cached
        "db": "",
        "minutes": 10.0,
        "fps": 25.0,
        "size": 64,
        "seed": 0,
    },
    "split": {
        # held-out test sequences: this fraction of them, drawn with this seed ...
        "test_fraction": 0.1,
        "seed": 0,
        # ... unless they are named here
        "test_sequences": [],
    },
    "features": {
        "names": ["lle", "pca"],
        # per plugin: keyword arguments of its constructor, e.g. [features.params.lle]
        "params": {},
        # named variants: [features.variants.NAME] with plugin = "lle" and its parameters;
        # NAME is then used in names like a plugin
        "variants": {},
    },
    "selectors": {
        "names": ["viterbi", "beam", "greedy"],
        "params": {},
        "variants": {},
    },
    # unit-selection cost parameters (SYSTEM.md section 3), see toolkit.selection.costs.CostParams
    "costs": {
        "alpha_t": 1.0,
        "alpha_c": 1.0,
        "beta1": 1.0,
        "beta2": 1.0,
        "p": 5,
        "n": 10,
        "w_form": "bounded",
        "backward_natural": False,
        # "free": a natural continuation (the next recorded frame) costs nothing, CC = 0;
        # "literal": f is charged on every pair, as the source's formula is written
        "continuation": "free",
        "max_candidates": 0,
    },
    "metrics": {
        # metric plugins to score with (`toolkit plugins` lists them); empty: every
        # installed metric whose needs the database meets
        "names": [],
        # bootstrap resamples for the 95% confidence intervals of the means
        "bootstrap": 2000,
        # significance level of the paired Wilcoxon signed-rank tests
        "alpha": 0.05,
        # frames in the report's frame strips
        "strip_frames": 16,
        # samples drawn for the embedding scatter of each feature space
        "scatter_samples": 3000,
    },
    # a sweep: "features.NAME.PARAM", "selectors.NAME.PARAM" or "costs.KEY" = [values]; every
    # combination of the values ("product") or the i-th values together ("zip") is a variant,
    # all run as one comparison on one split (toolkit.evaluation.variants)
    "sweep": {
        "mode": "product",
    },
    "run": {
        "seed": 0,
        "jobs": 1,
        # a Dask scheduler to run the independent work on, "tcp://HOST:PORT" or
        # "tls://HOST:PORT" (an unsecured tcp:// scheduler: on a trusted network only)
        "scheduler": "",
        # or "local:N": a LocalCluster of N worker processes on this machine
        "cluster": "",
        # tls:// certificate files; empty: dask's own configuration (distributed.comm.tls.*)
        "tls_ca_file": "",
        "tls_cert": "",
        "tls_key": "",
    },
    # the videos of the compare and train reports
    "report": {
        # test sequences shown as videos, spread over the ranking by video_metric of the
        # best combination: 3 = the best, the median and the worst (0: no videos)
        "videos": 3,
        # the lip-sync metric that ranks them (a metric of the results; the train report
        # ranks by the training objective instead)
        "video_metric": "height_rmse",
        # longest video, seconds (from the start of the sentence)
        "video_seconds": 4.0,
        # longer side of each tile, pixels
        "tile_size": 256,
    },
    # `toolkit train`: the weight search of SYSTEM.md section 4
    "train": {
        # lip-sync objective: "geometry" (mean of mouth height and width RMSE, pixels) or
        # "pixel" (pixel RMSE of the mouth images)
        "objective": "geometry",
        # true: lip-sync error and smoothness are both objectives, and the operating point
        # is chosen on their Pareto front; false: the lowest lip-sync error is chosen (the
        # front is still computed and shown)
        "pareto": False,
        # log grid of the ratio alpha_c / alpha_t
        "ratio_min": 0.01,
        "ratio_max": 100.0,
        "grid_points": 13,
        # derivative-free refinement around the best grid point (evaluations)
        "refine_evals": 8,
        # sequence folds of the training sequences for the cross-validated estimate
        "folds": 5,
        # training sequences re-synthesised per evaluation (0: all)
        "max_targets": 40,
        # further parameters to search after the ratio, from: beta1, beta2, p, n, w_form
        "search": [],
        # evaluations allowed for that further search
        "budget": 0,
    },
}

# Sections whose keys are free (plugin names -> their parameters).
_FREE = {("features", "params"), ("selectors", "params")}
# Sections whose keys are free variant names -> a plugin and its parameters.
_VARIANTS = {("features", "variants"), ("selectors", "variants")}
#: What a variant's or a generated sweep variant's name may be made of.
VARIANT_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
SWEEP_MODES = ("product", "zip")


def _check_variant(name: str, value, dotted: str, source: str) -> None:
    if not isinstance(value, dict):
        raise ConfigError(f"{source}: [{dotted}] must be a table: plugin = \"NAME\" and the "
                          "plugin's parameters")
    if not VARIANT_NAME.fullmatch(name):
        raise ConfigError(f"{source}: variant name {name!r} ([{dotted}]) may hold only letters, "
                          "digits, '_', '.' and '-', starting with a letter or digit")
    plugin = value.get("plugin")
    if not isinstance(plugin, str) or not plugin:
        raise ConfigError(f"{source}: [{dotted}] needs plugin = \"NAME\" (the plugin this "
                          f"variant runs), got {plugin!r}")


def _check_sweep(key: str, value, source: str) -> None:
    if key == "mode":
        if value not in SWEEP_MODES:
            raise ConfigError(f"{source}: 'sweep.mode' must be one of {', '.join(SWEEP_MODES)}, "
                              f"got {value!r}")
        return
    parts = key.split(".")
    ok = (len(parts) == 3 and parts[0] in ("features", "selectors")) or \
        (len(parts) == 2 and parts[0] == "costs")
    if not ok or not all(parts):
        raise ConfigError(f"{source}: sweep key {key!r} must be \"features.NAME.PARAM\", "
                          "\"selectors.NAME.PARAM\" or \"costs.KEY\" (quoted), e.g. "
                          "\"features.lle.n_neighbors\" = [8, 12, 20]")
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{source}: sweep {key!r} must be a non-empty list of values, got "
                          f"{value!r}")
    for v in value:
        if isinstance(v, (dict, list)):
            raise ConfigError(f"{source}: sweep {key!r} must list plain values (numbers, "
                              f"strings, booleans), got {v!r}")
    if len(set(map(repr, value))) != len(value):
        raise ConfigError(f"{source}: sweep {key!r} lists a value twice: {value!r}")
# Keys that take a string or a list of strings.
_STR_OR_LIST = {("corpus", "db")}


def _check(user: dict, ref: dict, where: tuple, source: str) -> None:
    for key, value in user.items():
        path = where + (key,)
        dotted = ".".join(path)
        if where in _FREE:
            if not isinstance(value, dict):
                raise ConfigError(f"{source}: [{dotted}] must be a table of plugin parameters")
            continue
        if where in _VARIANTS:
            _check_variant(key, value, dotted, source)
            continue
        if where == ("sweep",):
            _check_sweep(key, value, source)
            continue
        if key not in ref:
            valid = ", ".join(sorted(ref)) or "(none)"
            section = ".".join(where) or "top level"
            raise ConfigError(f"{source}: unknown key '{dotted}'; valid keys in {section}: {valid}")
        expected = ref[key]
        if path in _STR_OR_LIST and isinstance(value, list):
            if not value or not all(isinstance(v, str) and v for v in value):
                raise ConfigError(f"{source}: '{dotted}' must be a file name or a non-empty "
                                  f"list of file names, got {value!r}")
            continue
        if isinstance(expected, dict):
            if not isinstance(value, dict):
                raise ConfigError(f"{source}: '{dotted}' must be a table ([{dotted}])")
            _check(value, expected, path, source)
            continue
        if isinstance(expected, bool) != isinstance(value, bool) or not isinstance(
            value, (type(expected), int) if isinstance(expected, float) else type(expected)
        ):
            raise ConfigError(
                f"{source}: '{dotted}' must be {type(expected).__name__} like the default "
                f"{expected!r}, got {value!r}"
            )


def _merge(base: dict, extra: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def read_toml(path: str | Path, what: str = "config file", hint: str = "") -> dict:
    """The tables of a TOML file, or a one-line :class:`ConfigError` naming the file.

    Missing, unreadable, not UTF-8 and not valid TOML each have their own message.
    """
    text = read_text(path, what, ConfigError, hint)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> dict:
    """The defaults, updated by the TOML file at ``path`` and then by ``overrides``."""
    cfg = copy.deepcopy(DEFAULTS)
    if path is not None:
        user = read_toml(path)
        _check(user, DEFAULTS, (), str(path))
        cfg = _merge(cfg, user)
    if overrides:
        _check(overrides, DEFAULTS, (), "command line")
        cfg = _merge(cfg, overrides)
    return cfg


def dumps(doc: dict) -> str:
    """A document (tables, scalars, lists) as TOML text, written by tomli-w.

    Keys that are not bare words are quoted and strings are escaped, so that
    :func:`tomllib.loads` gives ``doc`` back. TOML has no null: a None value is an error.
    """
    try:
        return tomli_w.dumps(doc)
    except TypeError as e:
        raise ConfigError(f"cannot write as TOML: {e}") from None
