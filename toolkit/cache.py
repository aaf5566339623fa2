"""Where the toolkit caches what it can regenerate (the built-in speaker, fitted spaces,
training evaluations), and the fingerprint of the code a cached result came from.

``$TOOLKIT_CACHE`` when set, else ``~/.cache/toolkit``; read at each call, so a test or a
notebook can point it elsewhere after import. Cache keys include
:func:`source_fingerprint` of the code that computed the result, so an edited plugin or
stage never serves a stale result.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import os
import sys
import types
from pathlib import Path


def cache_dir(*parts: str) -> Path:
    """The cache folder (or a folder inside it), created when missing."""
    base = os.environ.get("TOOLKIT_CACHE") or Path.home() / ".cache" / "toolkit"
    d = Path(base, *parts)
    d.mkdir(parents=True, exist_ok=True)
    return d


def source_files(obj) -> list:
    """The source files the code of ``obj`` (a class, function or module) lives in.

    A package: every ``.py`` file under it. A module (or a class or function, by its
    module): its file, and, when the module belongs to a subpackage (``toolkit_plugins.lle``,
    not a top-level package), every file of that subpackage too, since a plugin split into
    modules changes when any of them does. Files that cannot be found are left out.
    """
    mod = obj if isinstance(obj, types.ModuleType) else inspect.getmodule(obj)
    if mod is None:
        return []
    if hasattr(mod, "__path__"):
        return sorted(p for d in mod.__path__ for p in Path(d).rglob("*.py"))
    try:
        own = inspect.getsourcefile(mod)
    except TypeError:  # a built-in module
        own = None
    files = {Path(own)} if own else set()
    package = getattr(mod, "__package__", None) or ""
    if "." in package:
        parent = sys.modules.get(package)
        if parent is not None and hasattr(parent, "__path__"):
            files.update(p for d in parent.__path__ for p in Path(d).rglob("*.py"))
    return sorted(files)


def source_fingerprint(*objects) -> str:
    """SHA-256 over the source of ``objects`` (:func:`source_files`), for cache keys.

    Each file enters with its path below its top-level package and its bytes, so the key
    is the same for the same code wherever it is installed, and any edit changes it. An
    object whose source cannot be found enters by its module name and ``__version__``.
    """
    h = hashlib.sha256()
    for obj in objects:
        files = source_files(obj)
        if not files:
            mod = obj if isinstance(obj, types.ModuleType) else inspect.getmodule(obj)
            name = getattr(mod, "__name__", repr(obj))
            h.update(f"{name}=={getattr(mod, '__version__', '?')}\n".encode())
        for f in files:
            h.update(_file_digest(str(f)).encode())
    return h.hexdigest()


def _file_digest(path: str) -> str:
    st = os.stat(path)
    return _digest(path, st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=4096)
def _digest(path: str, mtime_ns: int, size: int) -> str:
    # keyed by modification time and size: an edited file is read again
    p = Path(path)
    parts = p.parts
    # the path below the outermost folder that is a package (has __init__.py)
    top = len(parts) - 1
    while top > 0 and (Path(*parts[:top]) / "__init__.py").exists():
        top -= 1
    rel = "/".join(parts[top:])
    return f"{rel}:{hashlib.sha256(p.read_bytes()).hexdigest()}\n"
