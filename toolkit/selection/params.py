"""Reading cost parameters: the one way from what a user gives to a checked
:class:`~toolkit.selection.costs.CostParams`, and back to a config's ``[costs]`` table.

Every command (``--params``) and every stage that takes parameters goes through
:func:`load_params`, so they accept the same things and fail with the same one-line
errors. A file is TOML with a ``[costs]`` table: an experiment config (its other tables
are not read here) or the ``trained.toml`` that ``toolkit train`` writes. TOML has no
null, so ``max_candidates = 0`` stands for "no cap" (None) in tables and files.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from toolkit.config import read_toml
from toolkit.errors import ConfigError
from toolkit.selection.costs import CostParams

#: What a parameter file must hold, for the messages.
_EXPECTED = ("a [costs] table (an experiment config, or the trained.toml that `toolkit train` "
             "writes)")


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
        unknown key, a value out of range.
    """
    if source is None:
        return CostParams()
    if isinstance(source, CostParams):
        return source
    if isinstance(source, Mapping):
        return CostParams.from_dict(dict(source))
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
        return CostParams.from_dict(table)
    except ConfigError as e:
        raise ConfigError(f"{path}: [costs] {e}") from None


def costs_table(params: CostParams) -> dict:
    """``params`` as a config's ``[costs]`` table (``max_candidates`` None written as 0)."""
    table = params.to_dict()
    if table["max_candidates"] is None:
        table["max_candidates"] = 0
    return table
