"""The evaluation protocol (DESIGN.md): which sequences are held out, how one held-out
recorded sequence is re-synthesised from its phones alone, and how the result is scored
against its recording.

Split by sequence, never by frame: a test sequence's frames are never candidates when it
is synthesised, and the features are fitted without it. :func:`select_one` is the unit of
work that ``toolkit compare`` and ``toolkit train`` send to worker processes (it takes the
light database, without images); :func:`score_path` runs in the parent, which has them.
"""

from __future__ import annotations

import dataclasses
import traceback

import numpy as np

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
from toolkit.speaker.builtin import builtin_database


def open_database(cfg: dict):
    """The database named in ``cfg['corpus']['db']``, or the cached built-in speaker."""
    c = cfg["corpus"]
    if c["db"]:
        return load_database(c["db"])
    return builtin_database(c["minutes"], c["fps"], c["size"], c["seed"])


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


def select_one(light_db, features, os_, test_os, selector_name, selector_params, params,
                allow_own):
    """Synthesise one test sequence; returns a plain dict (or the error).

    ``seconds`` is the lattice construction plus the selection, both timed by the toolkit
    (:func:`~toolkit.selection.synthesise` and :func:`~toolkit.selection.run_selector`, which
    also limits BLAS to one thread), never by the selector.
    """
    try:
        selector = get_selector(selector_name)(**selector_params)
        exclude = [o for o in test_os if o != os_]  # the target itself is excluded by synthesise
        path = synthesise(light_db, features, os_, selector=selector, params=params,
                          exclude_os=exclude, allow_own=allow_own)
        seconds = path.info["lattice_seconds"] + path.seconds
        return {"ok": True, "indices": np.asarray(path.indices, int), "tc": np.asarray(path.tc),
                "g": np.asarray(path.g), "f": np.asarray(path.f), "cc": np.asarray(path.cc),
                "total": float(path.total), "seconds": seconds}
    except Exception as e:  # noqa: BLE001 - one failed combination must not stop the others
        return {"ok": False, "error": f"{type(e).__name__}: {e}",
                "traceback": traceback.format_exc(limit=6)}


def score_path(db, features, os_, indices, seconds, metrics=None) -> dict:
    """Scores of one selected path against the recording of sequence ``os_``.

    The path has one sample per target frame ``i`` (frame-centre sampling of the
    alignment); it is compared with the recorded sample whose ``fn`` is ``i``. Frames the
    recording lacks (left out at ingest) are skipped.

    Parameters
    ----------
    metrics : list of Metric, optional
        Default: every installed metric whose needs the database meets.

    Returns
    -------
    dict
        ``status``, ``frames`` (scored), ``jumps`` of the path, one value per metric and,
        where metrics raised, ``failed_metrics`` (name -> error).
    """
    if metrics is None:
        metrics = select_metrics((), provided_inputs(db))
    rec_idx = db.sequence_indices(os_)
    rec_fn = db.fn[rec_idx]
    indices = np.asarray(indices, int)
    frames = np.arange(len(indices))
    pos = np.searchsorted(rec_fn, frames)
    ok = (pos < len(rec_fn)) & (rec_fn[np.minimum(pos, len(rec_fn) - 1)] == frames)
    rec = rec_idx[pos[ok]]
    syn = indices[ok]
    pair = SequencePair.from_database(db, rec, syn, features=features, select_seconds=seconds)
    scores, failed = score_sequence(pair, metrics)
    m = {"status": "ok", "frames": pair.frames, "jumps": jumps(pair.syn_os, pair.syn_fn),
         **scores}
    if failed:
        m["failed_metrics"] = failed
    return m
