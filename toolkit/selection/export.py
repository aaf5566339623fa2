"""A selection written out frame by frame, for other tools: JSON (versioned) or TSV.

For every output frame: its time, target phone and viseme class, the selected sample (its
index, source sequence and frame), the sample's mouth height and width, and the cost parts
of the path at that frame (``tc``, ``g``, ``f``, ``cc``, and ``total`` = ``alpha_t * tc +
alpha_c * cc``, so the frames' totals sum to the path's objective). Floats are written in
full (Python's shortest round-trip form), so :func:`read_selection` gives back exactly the
path's values.

JSON (schema ``toolkit.selection``, version 1)::

    {"schema": "toolkit.selection", "schema_version": 1, "fps": 25.0, "n_frames": T,
     "selector": "viterbi", "alpha_t": 1.0, "alpha_c": 1.0, "total": 123.4,
     "database": {"path": "...", "content_hash": "..."}, "source": {...},
     "columns": ["frame", "time", ...], "frames": [{"frame": 0, "time": 0.0, ...}, ...]}

TSV: one header line of the column names, then one line per frame, tab-separated.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from toolkit.data.phones import viseme_of
from toolkit.errors import ToolkitError
from toolkit.files import read_json_document, read_text, write_text_atomic

SCHEMA = "toolkit.selection"
SCHEMA_VERSION = 1
#: The columns, in order, and their types.
COLUMNS = {
    "frame": int, "time": float, "phone": str, "viseme": str, "sample": int,
    "sequence": str, "source_frame": int, "mouth_height": float, "mouth_width": float,
    "tc": float, "g": float, "f": float, "cc": float, "total": float,
}
SUFFIXES = (".json", ".tsv")


class ExportError(ToolkitError):
    """A selection export that cannot be written or read back."""


def selection_rows(db, path, targets) -> list:
    """One dict per output frame (keys :data:`COLUMNS`) of ``path`` for ``targets``.

    Parameters
    ----------
    db : Database
        The database the path selected from.
    path : toolkit.selection.Path
    targets : toolkit.selection.targets.Targets
        The targets the path was selected for (same length).
    """
    T = len(path)
    if len(targets) != T:
        raise ExportError(f"the path has {T} frames but the targets {len(targets)}")
    labels = targets.labels
    idx = np.asarray(path.indices, dtype=np.int64)
    names = list(db.sequence_names)
    rows = []
    for t in range(T):
        i = int(idx[t])
        o = int(db.os[i])
        rows.append({
            "frame": t, "time": t / targets.fps, "phone": labels[t],
            "viseme": viseme_of(labels[t]), "sample": i,
            "sequence": names[o] if o < len(names) else str(o),
            "source_frame": int(db.fn[i]), "mouth_height": float(db.geometry[i, 0]),
            "mouth_width": float(db.geometry[i, 1]), "tc": float(path.tc[t]),
            "g": float(path.g[t]), "f": float(path.f[t]), "cc": float(path.cc[t]),
            "total": float(path.alpha_t * path.tc[t] + path.alpha_c * path.cc[t]),
        })
    return rows


def check_export_path(file) -> str:
    """The suffix of ``file`` (``.json`` or ``.tsv``), or an :class:`ExportError`."""
    suffix = Path(file).suffix.lower()
    if suffix not in SUFFIXES:
        raise ExportError(f"{file}: export a selection as .json or .tsv (e.g. --export "
                          f"path.json), not {suffix or 'a file without a suffix'}")
    return suffix


def write_selection(file, db, path, targets, source: dict | None = None) -> Path:
    """Write the selection ``path`` frame by frame to ``file`` (``.json`` or ``.tsv``),
    atomically.

    Parameters
    ----------
    file : str or Path
    db, path, targets
        As :func:`selection_rows`.
    source : dict, optional
        What was synthesised (e.g. ``{"sequence": ...}`` or ``{"text": ...}``, the feature
        space); stored in the JSON file's ``source``.

    Returns
    -------
    pathlib.Path
    """
    suffix = check_export_path(file)
    rows = selection_rows(db, path, targets)
    if suffix == ".json":
        doc = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "fps": targets.fps,
               "n_frames": len(rows), "selector": path.selector, "alpha_t": path.alpha_t,
               "alpha_c": path.alpha_c, "total": float(path.total),
               "database": {"path": db.path, "content_hash": db.content_hash},
               "source": dict(source or {}), "columns": list(COLUMNS), "frames": rows}
        text = json.dumps(doc, indent=1) + "\n"
    else:
        buf = io.StringIO()
        w = csv.writer(buf, delimiter="\t", lineterminator="\n")
        w.writerow(list(COLUMNS))
        for r in rows:
            w.writerow([repr(r[c]) if COLUMNS[c] is float else r[c] for c in COLUMNS])
        text = buf.getvalue()
    write_text_atomic(file, text)
    return Path(file)


def read_selection(file) -> dict:
    """Read an exported selection back.

    Returns
    -------
    dict
        ``frames`` (list of dicts with the :data:`COLUMNS`, typed) and, for JSON, every
        other key of the file (``fps``, ``selector``, ``total``, ...).

    Raises
    ------
    ExportError
        A missing file, a suffix other than .json or .tsv, another schema or version, or
        a TSV whose header is not :data:`COLUMNS`.
    """
    suffix = check_export_path(file)
    if suffix == ".json":
        return read_json_document(file, "selection export", SCHEMA, SCHEMA_VERSION, ExportError)
    text = read_text(file, "selection export", ExportError)
    lines = list(csv.reader(io.StringIO(text), delimiter="\t"))
    if not lines or lines[0] != list(COLUMNS):
        raise ExportError(f"{file}: the header must be the columns {', '.join(COLUMNS)}")
    frames = []
    for k, line in enumerate(lines[1:], start=2):
        if len(line) != len(COLUMNS):
            raise ExportError(f"{file}, line {k}: {len(line)} fields, expected {len(COLUMNS)}")
        try:
            frames.append({c: typ(v) for (c, typ), v in zip(COLUMNS.items(), line)})
        except ValueError as e:
            raise ExportError(f"{file}, line {k}: {e}") from None
    return {"columns": list(COLUMNS), "frames": frames}
