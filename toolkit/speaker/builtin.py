"""The built-in speaker as a cached database: generated once per parameter set, then loaded.

A fresh machine needs no data: `toolkit compare` and `toolkit animate` without ``--db`` call
:func:`builtin_database`, which generates the procedural speaker into the cache folder
(``$TOOLKIT_CACHE``, default ``~/.cache/toolkit``) the first time and loads it afterwards.
The file name carries the toolkit version, the database schema version and every generation
parameter, so a change of any of them makes a new file instead of reusing a stale one.
"""

from __future__ import annotations

import sys
from pathlib import Path

from toolkit import __version__
from toolkit.cache import cache_dir
from toolkit.data.database import SCHEMA_VERSION


def builtin_path(minutes: float = 10.0, fps: float = 25.0, size: int = 64, seed: int = 0) -> Path:
    return cache_dir() / (f"builtin-v{__version__}-db{SCHEMA_VERSION}-{minutes:g}min-{fps:g}fps-"
                          f"{size}px-seed{seed}.h5")


def builtin_database(minutes: float = 10.0, fps: float = 25.0, size: int = 64, seed: int = 0,
                     quiet: bool = False):
    """Load the cached built-in speaker, generating it first if needed."""
    from toolkit.data.database import load_database

    path = builtin_path(minutes, fps, size, seed)
    if path.exists():
        return load_database(path)
    from toolkit.speaker import make_corpus

    if not quiet:
        print(f"generating the built-in speaker ({minutes:g} min, {fps:g} fps, {size}px, "
              f"seed {seed}) into {path} ...", file=sys.stderr)
    make_corpus(path, minutes=minutes, fps=fps, size=size, seed=seed)
    return load_database(path)
