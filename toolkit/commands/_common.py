"""Small helpers shared by the command modules (standard library only at import)."""

from __future__ import annotations

import os
from pathlib import Path

DEFAULT_CACHE = Path(os.environ.get("TOOLKIT_CACHE", Path.home() / ".cache" / "toolkit"))


def cache_dir() -> Path:
    """Where the built-in speaker and fitted feature spaces are cached (``$TOOLKIT_CACHE``)."""
    d = Path(os.environ.get("TOOLKIT_CACHE", DEFAULT_CACHE))
    d.mkdir(parents=True, exist_ok=True)
    return d


def add_group(sub, name: str, help: str):
    """A noun with verbs (``toolkit corpus make``); bare ``toolkit corpus`` prints its help."""
    p = sub.add_parser(name, help=help, description=help)
    p.set_defaults(_parser=p)
    return p, p.add_subparsers(dest=f"{name}_command", metavar="VERB")
