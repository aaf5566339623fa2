"""Files a user asked for: written atomically, read with one-line errors.

A write goes to a temporary file beside the target, which is flushed to disk (``fsync``),
given the mode a plain ``open()`` would have given the target, and renamed onto it; the
folder is then flushed too, so that after a crash the path holds either the old file or
the complete new one, never a half-written one. Reading a text file a user wrote (a config,
a parameter file) fails with one line naming the file when it is missing or not UTF-8.
"""

from __future__ import annotations

import contextlib
import json
import os
import stat
import tempfile
from pathlib import Path

from toolkit.errors import ToolkitError


def umask() -> int:
    """The process's file-creation mask (read without changing it where the OS allows)."""
    with contextlib.suppress(OSError, ValueError):
        with open("/proc/self/status", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    mask = os.umask(0o022)  # elsewhere the only way to read it is to set it and set it back
    os.umask(mask)
    return mask


def open_mode(path: str | os.PathLike) -> int:
    """The permission bits ``open(path, "w")`` would leave ``path`` with.

    An existing file keeps its mode; a new one gets ``0o666 & ~umask``.
    """
    try:
        return stat.S_IMODE(os.stat(path).st_mode)
    except (FileNotFoundError, NotADirectoryError):
        return 0o666 & ~umask()


def _fsync(path: str | os.PathLike, directory: bool = False) -> None:
    flags = os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0)
    try:
        fd = os.open(path, flags)
    except OSError:
        if directory:  # some systems (Windows) cannot open a folder; the rename still stands
            return
        raise
    try:
        os.fsync(fd)
    except OSError:
        if not directory:  # a few file systems refuse fsync on a folder, never on a file
            raise
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None, prefix: str | None = None):
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``.

    The finished temporary file is given the mode of :func:`open_mode` and flushed to disk
    before the rename, and the folder after it. On any exception the temporary file is
    removed and ``path`` is left exactly as it was. ``prefix`` and ``suffix`` name the
    temporary file (default ``.NAME.`` and ``.tmp``).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        prefix=prefix if prefix is not None else f".{path.name}.",
        suffix=suffix if suffix is not None else ".tmp", dir=path.parent,
    )
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        os.chmod(tmp, open_mode(path))  # mkstemp made it 0600
        _fsync(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise
    _fsync(path.parent, directory=True)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically (UTF-8)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def _read_bytes(path, what: str, error: type[ToolkitError], hint: str) -> bytes:
    """The bytes of ``path``, or ``PATH: no such WHAT[; HINT]`` / ``PATH: cannot read the
    WHAT: REASON`` as ``error``."""
    try:
        return Path(path).read_bytes()
    except FileNotFoundError:
        raise error(f"{path}: no such {what}" + (f"; {hint}" if hint else "")) from None
    except OSError as e:
        raise error(f"{path}: cannot read the {what}: {e.strerror or e}") from None


def read_text(path: str | os.PathLike, what: str, error: type[ToolkitError] = ToolkitError,
              hint: str = "") -> str:
    """The UTF-8 text of a file a user wrote, or one line saying why it cannot be read.

    Parameters
    ----------
    path : str or Path
    what : str
        What the file is, for the message (e.g. ``"config file"``).
    error : ToolkitError subclass
        The exception to raise.
    hint : str
        Appended to the message of a missing file (e.g. how to make one).

    Raises
    ------
    error
        ``PATH: no such WHAT``, ``PATH: cannot read the WHAT: REASON`` or ``PATH: the WHAT
        is not UTF-8 text (byte 0x.. at offset N); save it as UTF-8``.
    """
    data = _read_bytes(path, what, error, hint)
    bom = 3 if data.startswith(b"\xef\xbb\xbf") else 0  # some editors start UTF-8 with one
    try:
        return data[bom:].decode("utf-8")
    except UnicodeDecodeError as e:
        at = bom + e.start
        raise error(f"{path}: the {what} is not UTF-8 text (byte 0x{data[at]:02x} at "
                    f"offset {at}); save it as UTF-8") from None


def read_json_document(path: str | os.PathLike, what: str, schema: str, version: int,
                       error: type[ToolkitError] = ToolkitError, hint: str = "") -> dict:
    """A JSON file the toolkit wrote, with its ``schema`` and ``schema_version`` checked.

    Parameters
    ----------
    path : str or Path
    what : str
        What the file is, for the message (e.g. ``"results file"``).
    schema : str
        The value its ``schema`` key must have.
    version : int
        The ``schema_version`` this toolkit reads.
    error : ToolkitError subclass
        The exception to raise.
    hint : str
        Appended to the message of a missing file.

    Raises
    ------
    error
        One line naming the file: missing, unreadable, not UTF-8 (see :func:`read_text`),
        not JSON, another schema, or another version.
    """
    data = _read_bytes(path, what, error, hint)
    try:
        doc = json.loads(data.decode("utf-8"))  # parsed, never run
    except UnicodeDecodeError as e:
        raise error(f"{path}: not a JSON {what} (not UTF-8 text: byte 0x{data[e.start]:02x} "
                    f"at offset {e.start})") from None
    except json.JSONDecodeError as e:
        raise error(f"{path}: not a JSON {what} ({e})") from None
    if not isinstance(doc, dict):
        raise error(f"{path}: not a toolkit {what} (a JSON {type(doc).__name__}, not an "
                    "object)")
    found = doc.get("schema")
    if found != schema:
        raise error(f"{path}: not a toolkit {what} (schema {found!r}, expected {schema!r})")
    if doc.get("schema_version") != version:
        raise error(f"{path}: {what} schema version {doc.get('schema_version')!r}, this "
                    f"toolkit reads {version}")
    return doc
