"""Where the toolkit caches what it can regenerate: the built-in speaker and fitted spaces.

``$TOOLKIT_CACHE`` when set, else ``~/.cache/toolkit``; read at each call, so a test or a
notebook can point it elsewhere after import.
"""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir(*parts: str) -> Path:
    """The cache folder (or a folder inside it), created when missing."""
    base = os.environ.get("TOOLKIT_CACHE") or Path.home() / ".cache" / "toolkit"
    d = Path(base, *parts)
    d.mkdir(parents=True, exist_ok=True)
    return d
