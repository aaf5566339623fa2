"""The evaluation protocol (DESIGN.md): which sequences are held out, how one held-out
recorded sequence is re-synthesised from its phones alone, and how the result is scored
against its recording.

Split by sequence, never by frame: a test sequence's frames are never candidates when it
is synthesised, and the features are fitted without it. A recording may lack frames (ingest
leaves out frames without a face): the sequence is synthesised over its whole frame range,
``fn = 0 .. max``, from its alignment (:func:`sequence_targets`), and scored on the frames
the recording has. :func:`select_one` is the unit of work that ``toolkit compare`` and
``toolkit train`` send to worker processes (it takes the light database, without images);
:func:`score_path` runs in the parent, which has them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import traceback

import numpy as np

import toolkit
import toolkit.evaluation
import toolkit.selection
from toolkit.cache import source_fingerprint
from toolkit.data.database import load_database
from toolkit.errors import ConfigError
from toolkit.evaluation.metrics import (
    SequencePair,
    jumps,
    provided_inputs,
    score_sequence,
    select_metrics,
)
from toolkit.registry import get_selector
from toolkit.selection import synthesise
from toolkit.selection.targets import sequence_targets
from toolkit.speaker.builtin import builtin_database


def open_database(cfg: dict):
    """The database named in ``cfg['corpus']['db']``, or the cached built-in speaker."""
    c = cfg["corpus"]
    db = c["db"]
    if isinstance(db, list):
        if len(db) != 1:
            raise ConfigError(f"corpus.db names {len(db)} databases; this command takes one "
                              "(only `toolkit compare` compares several speakers)")
        db = db[0]
    if db:
        return load_database(db)
    return builtin_database(c["minutes"], c["fps"], c["size"], c["seed"])


def database_files(cfg: dict) -> list[str]:
    """The database files ``cfg['corpus']['db']`` names (a list; empty: the built-in)."""
    db = cfg["corpus"]["db"]
    return [str(x) for x in db] if isinstance(db, list) else ([str(db)] if db else [])


def speaker_names(paths) -> list[str]:
    """A name per database file for reports and results: the file's stem, or
    ``folder-stem`` where two stems are equal.

    Raises
    ------
    ConfigError
        When a file is named twice, or two files still get the same name.
    """
    from pathlib import Path

    paths = [Path(p) for p in paths]
    seen = {}
    for p in paths:
        key = str(p.resolve())
        if key in seen:
            raise ConfigError(f"corpus.db names {p} twice; give each database once")
        seen[key] = p
    stems = [p.stem for p in paths]
    names = [f"{p.resolve().parent.name}-{p.stem}" if stems.count(p.stem) > 1 else p.stem
             for p in paths]
    for n in names:
        if names.count(n) > 1:
            raise ConfigError(f"corpus.db: two databases would both be called speaker {n!r}; "
                              "rename one of the files")
    return names


def split_sequences(db, fraction: float = 0.1, seed: int = 0, names=()) -> list[int]:
    """Held-out test sequences (``os`` numbers): the named ones, else a seeded fraction."""
    if names:
        return sorted({db.sequence_id(n) for n in names})
    if not 0 < fraction < 1:
        raise ConfigError(f"split.test_fraction must be between 0 and 1, got {fraction}")
    n = db.n_sequences
    if n < 2:
        raise ConfigError(f"{db.path}: a split needs at least 2 sequences, the database has {n}")
    k = min(n - 1, max(1, int(round(fraction * n))))
    rng = np.random.default_rng(seed)
    return sorted(int(i) for i in rng.choice(n, size=k, replace=False))


def light_database(db):
    """A copy of ``db`` without images and background, cheap to send to worker processes."""
    return dataclasses.replace(
        db, images=np.zeros((len(db), 1, 1, 3), np.uint8), background=None,
        background_mouth=None, articulation=None,
    )


def code_fingerprint(selector_name: str, metrics=()) -> str:
    """The code a synthesis and its scores are computed by, for cache keys: the toolkit's
    version and the source of the selector plugin, of the metric plugins, and of
    :mod:`toolkit.selection` and :mod:`toolkit.evaluation`
    (:func:`toolkit.cache.source_fingerprint`).

    Parameters
    ----------
    selector_name : str
        Entry-point name of the selector.
    metrics : sequence of Metric
        The metrics that score (instances or classes).
    """
    classes = [m if isinstance(m, type) else type(m) for m in metrics]
    return (f"{toolkit.__version__}:" + source_fingerprint(
        get_selector(selector_name), *classes, toolkit.selection, toolkit.evaluation))


def features_digest(features) -> str:
    """SHA-256 of a feature matrix's shape, dtype and values (what a selection reads)."""
    a = np.ascontiguousarray(features)
    h = hashlib.sha256(f"{a.shape}{a.dtype.str}".encode())
    h.update(a.data)
    return h.hexdigest()


def select_one(light_db, features, os_, test_os, selector_name, selector_params, params,
                allow_own):
    """Synthesise one test sequence over its whole frame range; a plain dict (or the error).

    The targets are :func:`sequence_targets`; the candidates exclude every sequence of
    ``test_os`` (``os_`` too, unless ``allow_own``). ``seconds`` is the lattice
    construction plus the selection, both timed by the toolkit
    (:func:`~toolkit.selection.synthesise` and :func:`~toolkit.selection.run_selector`, which
    also limits BLAS to one thread), never by the selector.
    """
    try:
        selector = get_selector(selector_name)(**selector_params)
        exclude = {int(o) for o in test_os if o != os_}
        if not allow_own:
            exclude.add(int(os_))
        path = synthesise(light_db, features, targets=sequence_targets(light_db, os_),
                          selector=selector, params=params, exclude_os=sorted(exclude))
        seconds = path.info["lattice_seconds"] + path.seconds
        return {"ok": True, "indices": np.asarray(path.indices, int), "tc": np.asarray(path.tc),
                "g": np.asarray(path.g), "f": np.asarray(path.f), "cc": np.asarray(path.cc),
                "total": float(path.total), "seconds": seconds}
    except Exception as e:  # noqa: BLE001 - one failed combination must not stop the others
        return {"ok": False, "error": f"{type(e).__name__}: {e}",
                "traceback": traceback.format_exc(limit=6)}


def score_path(db, features, os_, indices, seconds, metrics=None) -> dict:
    """Scores of one selected path against the recording of sequence ``os_``.

    The path has one sample per target frame ``i`` (:func:`sequence_targets`); it is
    compared with the recorded sample whose ``fn`` is ``i``. Frames the recording lacks
    (left out at ingest) are not scored, and changes between frames are measured only
    between frames consecutive in the recording (:class:`SequencePair`).

    Parameters
    ----------
    metrics : list of Metric, optional
        Default: every installed metric whose needs the database meets.

    Returns
    -------
    dict
        ``status`` ("ok"), ``frames`` (scored), ``jumps`` of the path between consecutive
        recorded frames, one value per metric and, where metrics raised,
        ``failed_metrics`` (name -> error). A path that shares no frame with the recording
        gives ``status`` "failed" and its ``error``.
    """
    if metrics is None:
        metrics = select_metrics((), provided_inputs(db))
    rec_idx = db.sequence_indices(os_)
    rec_fn = db.fn[rec_idx]
    indices = np.asarray(indices, int)
    frames = np.arange(len(indices))
    pos = np.searchsorted(rec_fn, frames)
    ok = (pos < len(rec_fn)) & (rec_fn[np.minimum(pos, len(rec_fn) - 1)] == frames)
    if not ok.any():
        name = db.sequence_names[os_] if os_ < db.n_sequences else str(os_)
        have = f"frames {rec_fn.min()}..{rec_fn.max()}" if len(rec_fn) else "no frames"
        return {"status": "failed", "error": f"the selected path of {len(indices)} frames "
                f"shares no frame with the recording of {name} ({have})"}
    rec = rec_idx[pos[ok]]
    syn = indices[ok]
    pair = SequencePair.from_database(db, rec, syn, features=features, select_seconds=seconds)
    scores, failed = score_sequence(pair, metrics)
    m = {"status": "ok", "frames": pair.frames,
         "jumps": jumps(pair.syn_os, pair.syn_fn, pair.recorded_steps()), **scores}
    if failed:
        m["failed_metrics"] = failed
    return m
