"""Reading cost parameters: the one way from what a user gives to a checked
:class:`~toolkit.selection.costs.CostParams` (and, for a trained file, to what it was trained
with), and back to a config's ``[costs]`` table.

Every command (``--params``) and every stage that takes parameters goes through
:func:`load_params` (or :func:`read_params`, which also returns the file's
:class:`Training`), so they accept the same things and fail with the same one-line
errors. A file is TOML with a ``[costs]`` table: an experiment config (its other tables
are not read here) or the ``trained.toml`` that ``toolkit train`` writes, whose
``[training]`` table records the database, split, feature space and selector it was trained
with, so that :func:`check_training` can refuse a comparison on sequences the training saw.
TOML has no null, so ``max_candidates = 0`` stands for "no cap" (None) in tables and files.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from toolkit.config import read_toml
from toolkit.errors import ConfigError
from toolkit.selection.costs import CostParams

#: What a parameter file must hold, for the messages.
_EXPECTED = ("a [costs] table (an experiment config, or the trained.toml that `toolkit train` "
             "writes)")


#: The keys of a trained file's [training] table, their types and meaning.
TRAINING_KEYS = {
    "database": (str, "content hash of the database it was trained on"),
    "features": (str, "feature space"),
    "feature_params": (dict, "the feature space's [features.params] table"),
    "selector": (str, "selector"),
    "split_seed": (int, "split.seed of the held-out test sequences"),
    "test_fraction": (float, "split.test_fraction"),
    "test_sequences": (list, "the held-out test sequences (names), which took no part"),
    "targets": (list, "the training sequences re-synthesised to choose the parameters"),
}


@dataclass(frozen=True)
class Training:
    """What the parameters of a trained file were trained with (its ``[training]`` table).

    Training used every sequence of the database except ``test_sequences``: the feature
    space was fitted on them, ``targets`` were re-synthesised from them.
    """

    database: str
    features: str
    selector: str
    split_seed: int
    test_fraction: float
    test_sequences: tuple = ()
    targets: tuple = ()
    feature_params: dict = field(default_factory=dict)

    def table(self) -> dict:
        """The ``[training]`` table of a trained file (keys in :data:`TRAINING_KEYS`)."""
        return {"database": self.database, "features": self.features,
                "feature_params": dict(self.feature_params), "selector": self.selector,
                "split_seed": int(self.split_seed), "test_fraction": float(self.test_fraction),
                "test_sequences": list(self.test_sequences), "targets": list(self.targets)}

    @classmethod
    def from_table(cls, table, where: str = "[training]") -> "Training":
        """Checked :class:`Training` from a ``[training]`` table.

        Raises
        ------
        ConfigError
            Naming ``where`` and the key: a missing or unknown key, a value of the wrong type.
        """
        if not isinstance(table, Mapping):
            raise ConfigError(f"{where} must be a table, got {type(table).__name__}")
        unknown = sorted(set(table) - set(TRAINING_KEYS))
        if unknown:
            raise ConfigError(f"{where}: unknown key {unknown[0]!r}; valid keys: "
                              + ", ".join(TRAINING_KEYS))
        missing = [k for k in TRAINING_KEYS if k not in table]
        if missing:
            raise ConfigError(f"{where}: missing key {missing[0]!r} "
                              f"({TRAINING_KEYS[missing[0]][1]}); train again with "
                              "`toolkit train` to write a complete file")
        for k, (kind, what) in TRAINING_KEYS.items():
            v = table[k]
            ok = (isinstance(v, (int, float)) if kind is float else isinstance(v, kind)) \
                and not (isinstance(v, bool) and kind is not bool)
            if kind is list:
                ok = ok and all(isinstance(x, str) for x in v)
            if not ok:
                want = "a list of sequence names" if kind is list else kind.__name__
                raise ConfigError(f"{where}: {k} ({what}) must be {want}, got {v!r}")
        return cls(database=table["database"], features=table["features"],
                   selector=table["selector"], split_seed=table["split_seed"],
                   test_fraction=float(table["test_fraction"]),
                   test_sequences=tuple(table["test_sequences"]),
                   targets=tuple(table["targets"]),
                   feature_params=dict(table["feature_params"]))


def load_params(source=None) -> CostParams:
    """Cost parameters from None, a CostParams, a ``[costs]`` table or a TOML file.

    Parameters
    ----------
    source : None, CostParams, mapping, str or Path
        None: the published defaults. A mapping: the keys of a config's ``[costs]`` table
        (missing keys take the defaults). A path: a TOML file with a ``[costs]`` table.

    Returns
    -------
    CostParams

    Raises
    ------
    ConfigError
        One line naming the file (when there is one), the key and what is wrong: a missing,
        unreadable, non-UTF-8 or invalid TOML file, a file without a ``[costs]`` table, an
        unknown key, a value out of range, a malformed ``[training]`` table.
    """
    return read_params(source)[0]


def read_params(source=None) -> tuple[CostParams, Training | None]:
    """Like :func:`load_params`, and also what a trained file was trained with.

    Returns
    -------
    params : CostParams
    training : Training or None
        The file's ``[training]`` table (None for anything but a file that has one: a
        config, a table, the defaults).
    """
    if source is None:
        return CostParams(), None
    if isinstance(source, CostParams):
        return source, None
    if isinstance(source, Mapping):
        return CostParams.from_dict(dict(source)), None
    if not isinstance(source, (str, os.PathLike)):
        raise ConfigError(f"cost parameters must be a TOML file, a [costs] table or "
                          f"CostParams, got {type(source).__name__}")
    path = Path(source)
    doc = read_toml(path, "parameter file", hint="train one with `toolkit train`, or leave out "
                    "--params for the published defaults")
    table = doc.get("costs")
    if not isinstance(table, dict):
        found = ", ".join(sorted(doc)) or "nothing"
        raise ConfigError(f"{path}: no [costs] table (found {found}); expected {_EXPECTED}")
    try:
        params = CostParams.from_dict(table)
    except ConfigError as e:
        raise ConfigError(f"{path}: [costs] {e}") from None
    if "training" not in doc:
        return params, None
    return params, Training.from_table(doc["training"], f"{path}: [training]")


def check_training(training: Training | None, *, database: str, test_sequences,
                   features=None, source="the parameter file") -> list[str]:
    """Refuse parameters trained on sequences that a comparison holds out for testing.

    Training used every sequence but its own test sequences (its feature fit and its
    targets), so on the same database every test sequence of the comparison must be one of
    the training's test sequences.

    Parameters
    ----------
    training : Training or None
        From :func:`read_params`; None (not a trained file) passes.
    database : str
        Content hash of the comparison's database.
    test_sequences : iterable of str
        The comparison's test sequences (names).
    features : mapping of str to dict, optional
        The comparison's feature spaces and their ``[features.params]`` tables.
    source : str
        The file, for the messages.

    Returns
    -------
    list of str
        Warnings: a file trained on another database (nothing can be checked), or for
        another feature space than one compared.

    Raises
    ------
    ConfigError
        Naming the sequences, when any test sequence was used in training.
    """
    if training is None:
        return []
    if training.database != database:
        return [f"{source} was trained on another database (content hash "
                f"{training.database}, this one is {database}): whether its training saw "
                "these test sequences cannot be checked"]
    held = set(training.test_sequences)
    leaked = sorted(s for s in test_sequences if s not in held)
    if leaked:
        targets = sorted(set(leaked) & set(training.targets))
        how = (f"training targets: {', '.join(targets)}; all of them in the feature fit"
               if targets else "all of them in the feature fit")
        raise ConfigError(
            f"{source} was trained on {len(leaked)} of these test sequences "
            f"({', '.join(leaked)}; {how}), so their scores would not be held out; compare "
            f"with the split it was trained with (split.seed = {training.split_seed}, "
            f"split.test_fraction = {training.test_fraction:g}) or train again with this one")
    notes = []
    for name, fparams in dict(features or {}).items():
        if name != training.features:
            notes.append(f"{source} was trained for feature space {training.features!r}, not "
                         f"{name!r}: its weights may not suit {name!r}")
        elif dict(fparams or {}) != training.feature_params:
            notes.append(f"{source} was trained for {name!r} with parameters "
                         f"{training.feature_params}, not {dict(fparams or {})}: its weights "
                         "may not suit them")
    return notes


def costs_table(params: CostParams) -> dict:
    """``params`` as a config's ``[costs]`` table (``max_candidates`` None written as 0)."""
    table = params.to_dict()
    if table["max_candidates"] is None:
        table["max_candidates"] = 0
    return table
