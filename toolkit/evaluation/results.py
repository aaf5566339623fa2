"""Results files: ``results.json`` (versioned schema ``toolkit.results``) and
``results.csv``, written atomically and read back with a check of the schema.

Floats are rounded to 6 significant digits and NaN is written as ``null`` (asv's style), so
results diff well; the reports are rendered from the JSON alone. A synthesis's selected
samples are stored by name, as ``[sequence, first frame, frames]`` runs
(:func:`toolkit.evaluation.compare.selected_runs`); :func:`path_indices` turns them back into
sample indices of the database, and :func:`recorded_indices` gives the recording to show
beside them.
"""

from __future__ import annotations

import io
import json
import platform
import re
import sys
from pathlib import Path

import numpy as np

from toolkit import FEATURES_GROUP, METRICS_GROUP, SELECTORS_GROUP, __version__
from toolkit.errors import ToolkitError
from toolkit.evaluation.metrics import DEFAULT_ORDER
from toolkit.files import read_json_document, write_text_atomic
from toolkit.registry import discover

RESULTS_SCHEMA = "toolkit.results"
RESULTS_VERSION = 1


def environment() -> dict:
    """Versions of Python, the platform and the packages the results depend on."""
    from importlib import metadata

    pk = {}
    for name in ("numpy", "scipy", "scikit-learn", "h5py", "opencv-contrib-python-headless",
                 "pymetis", "mkl", "umap-learn", "torch", "joblib", "dask", "distributed"):
        try:
            pk[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pk[name] = None
    return {"toolkit": __version__, "python": sys.version.split()[0],
            "platform": platform.platform(), "packages": pk}


def plugin_versions(feature_names, selector_names) -> dict:
    out = {}
    for group, names in ((FEATURES_GROUP, feature_names), (SELECTORS_GROUP, selector_names)):
        plugins = discover(group)
        for n in names:
            info = plugins.get(n)
            out[n] = {"group": group, "value": info.value if info else None,
                      "package": info.package if info else None,
                      "version": str(getattr(info.cls, "version", None) or info.version)
                      if info else None}
    return out


def metric_metadata(metrics) -> dict:
    """What the results record of each metric, in scoring order (the reports' order).

    Parameters
    ----------
    metrics : list of Metric

    Returns
    -------
    dict of {name: {"direction", "label", "needs", "plugin", "package", "version"}}
        ``plugin`` is the entry point's ``module:Class``; ``package`` the distribution that
        declared it.
    """
    found = discover(METRICS_GROUP)
    out = {}
    for m in metrics:
        cls = type(m)
        info = found.get(m.name)
        if info is None or info.cls is not cls:
            info = None
        out[m.name] = {
            "direction": int(m.direction), "label": str(m.label), "needs": list(m.needs),
            "plugin": info.value if info else f"{cls.__module__}:{cls.__qualname__}",
            "package": info.package if info else None,
            "version": str(getattr(cls, "version", None) or (info.version if info else None)),
        }
    return out


def metric_names(results: dict) -> list:
    """The metrics of a results file in their order (older files: the built-in order)."""
    return list(results.get("metrics") or DEFAULT_ORDER)


def _metric_errors(m: dict) -> str:
    return "; ".join(f"{k} failed: {v}" for k, v in (m.get("failed_metrics") or {}).items())


def clean_json(x, digits: int = 6):
    """Round floats to ``digits`` significant digits and make NaN ``NaN`` (asv's style)."""
    if isinstance(x, dict):
        return {str(k): clean_json(v, digits) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [clean_json(v, digits) for v in x]
    if isinstance(x, (np.floating, float)):
        x = float(x)
        if not np.isfinite(x):
            return None if np.isnan(x) else x
        return float(f"{x:.{digits}g}")
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.ndarray):
        return clean_json(x.tolist(), digits)
    return x


def write_results(results: dict, out_dir) -> Path:
    """Write ``results.json`` and ``results.csv`` into ``out_dir`` (atomically)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "results.json", json.dumps(clean_json(results), indent=1) + "\n")
    write_text_atomic(out / "results.csv", results_csv(results))
    return out / "results.json"


def results_csv(results: dict) -> str:
    """One row per combination and test sequence, every metric a column (and, for several
    speakers pooled, the speaker first).

    A sweep of cost parameters adds a ``costs`` column after ``selector``: the cost setting
    of the combination (``alpha_c=0.1``). For a training run: one row per test sequence and
    parameter set (trained, default).
    """
    import csv

    names = metric_names(results)
    cols = ["features", "selector", "sequence", "status"] + names + ["jumps", "frames", "error"]
    buf = io.StringIO()
    w = csv.writer(buf)
    if results.get("kind") == "train":
        cols = ["features", "selector", "params", "sequence", "lip", "smooth"] + names
        w.writerow(cols)
        for label, per in results["test"]["per_sequence"].items():
            for seq, m in per.items():
                row = [results["features_name"], results["selector"], label, seq]
                for k in cols[4:]:
                    v = m.get(k, "")
                    row.append(f"{v:.6g}" if isinstance(v, float) else v)
                w.writerow(row)
        return buf.getvalue()
    swept_costs = any(c.get("costs") for c in results["combinations"].values())
    if swept_costs:
        cols.insert(2, "costs")
    lead = 5 if swept_costs else 4
    # several speakers pooled: the speaker is a column, the sequence its own name
    speakers = "speakers" in results
    w.writerow((["speaker"] if speakers else []) + cols)
    for c in results["combinations"].values():
        head = [c["features"], c["selector"]] + ([c.get("costs") or ""] if swept_costs else [])
        for seq, m in c["sequences"].items():
            row = head + [m.get("sequence", seq) if speakers else seq, m.get("status", "ok")]
            for k in cols[lead:-1]:
                v = m.get(k, "")
                row.append(f"{v:.6g}" if isinstance(v, float) else v)
            row.append(m.get("error") or _metric_errors(m))
            w.writerow(([m.get("speaker", "")] if speakers else []) + row)
        if not c["sequences"]:
            w.writerow(([""] if speakers else []) + head + ["", c["status"]]
                       + [""] * (len(cols) - lead - 1) + [c["error"] or ""])
    return buf.getvalue()


def load_results(path) -> dict:
    """A results file, with its schema checked (one line naming the file otherwise)."""
    return read_json_document(path, "results file", RESULTS_SCHEMA, RESULTS_VERSION)


def path_indices(db, runs, where: str = "results") -> np.ndarray:
    """Sample indices of a selection stored as ``[sequence name, first frame, frames]`` runs.

    Raises
    ------
    ToolkitError
        When a run is malformed or names a sequence or frame the database lacks.
    """
    out = []
    for run in runs:
        try:
            name, first, n = str(run[0]), int(run[1]), int(run[2])
        except (TypeError, ValueError, IndexError):
            raise ToolkitError(f"{where}: a selected run must be [sequence, first frame, "
                               f"frames], got {run!r}") from None
        if name not in db.sequence_names:
            raise ToolkitError(f"{where}: selected sequence {name!r} is not in {db.path}; "
                               "pass the database the comparison ran on with --db")
        idx = db.sequence_indices(db.sequence_names.index(name))
        fn = db.fn[idx]
        want = np.arange(first, first + n)
        pos = np.searchsorted(fn, want)
        ok = (pos < len(fn)) & (fn[np.minimum(pos, len(fn) - 1)] == want)
        if not ok.all():
            missing = int(want[~ok][0])
            raise ToolkitError(f"{where}: selected frame {name}:{missing} is not in {db.path}; "
                               "pass the database the comparison ran on with --db")
        out.append(idx[pos])
    return np.concatenate(out) if out else np.zeros(0, np.int64)


def recorded_indices(db, os_: int, n_frames: int) -> np.ndarray:
    """The recorded samples of sequence ``os_`` for frames ``0 .. n_frames-1``.

    A frame the recording lacks (left out at ingest) shows the last recorded frame before it,
    so a video of the recording keeps the sentence's timing.
    """
    idx = db.sequence_indices(os_)
    if not len(idx):
        raise ToolkitError(f"sequence {db.sequence_names[os_]!r} has no samples in {db.path}")
    fn = db.fn[idx]
    pos = np.searchsorted(fn, np.arange(n_frames), side="right") - 1
    return idx[np.maximum(pos, 0)]


#: The scores a train evaluation record holds per sequence.
EVALUATION_SCORES = ("lip", "smooth", "jumps_per_s", "mean_run")


def _evaluation_record(rec) -> bool:
    if not isinstance(rec, dict) or not isinstance(rec.get("ident"), str) or \
            not isinstance(rec.get("key"), str) or not isinstance(rec.get("tag", ""), str):
        return False
    per = rec.get("per_sequence")
    if not isinstance(per, dict):
        return False
    for name, scores in per.items():
        if not isinstance(scores, dict) or set(scores) - {"path"} != set(EVALUATION_SCORES):
            return False
        if not all(isinstance(scores[k], (int, float)) and not isinstance(scores[k], bool)
                   for k in EVALUATION_SCORES):
            return False
        if "path" in scores and not (isinstance(scores["path"], str)
                                     and re.fullmatch(r"[0-9a-f]{16}", scores["path"])):
            return False
    return True


def read_evaluations(path, ident: str) -> tuple[dict, dict]:
    """The evaluations of training run ``ident`` in a train store (``evaluations.jsonl``).

    Every line is parsed as JSON and checked to be an evaluation record (``ident``,
    ``key``, ``tag``, ``per_sequence``: sequence name -> the :data:`EVALUATION_SCORES`
    numbers, and optionally ``path``, 16 hex digits of the selected path's digest); nothing
    in the file is run. A line that does not parse (one cut by an interruption) is skipped;
    a line that is not UTF-8 or not such a record is skipped with a warning.

    Returns
    -------
    done : dict
        Parameter key -> sequence name -> scores.
    tags : dict
        Parameter key -> the tag it was first evaluated under.
    """
    import warnings

    done: dict = {}
    tags: dict = {}
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        return done, tags
    odd = 0
    for line in data.split(b"\n"):
        if not line.strip():
            continue
        try:
            rec = json.loads(line.decode("utf-8"))
        except UnicodeDecodeError:
            odd += 1
            continue
        except json.JSONDecodeError:
            continue  # a line cut by an interruption
        if not _evaluation_record(rec):
            odd += 1
            continue
        if rec["ident"] == ident:
            done.setdefault(rec["key"], {}).update(rec["per_sequence"])
            tags.setdefault(rec["key"], rec.get("tag", ""))
    if odd:
        warnings.warn(f"{path}: ignored {odd} line(s) that are not train evaluation records "
                      "(not UTF-8 JSON objects with ident, key and per_sequence scores)",
                      RuntimeWarning, stacklevel=2)
    return done, tags
