"""The survey's clips: recorded and synthesised test sequences rendered onto the background face.

A recorded clip and the synthesised clips of the same sentence use the same background
frames, the same frame rate and the same sound (the recording's, where the database keeps
it), so they differ only in which mouth sample is shown at each frame. A compare run stores
its selections by name (``[sequence, first frame, frames]`` runs, see
:func:`toolkit.evaluation.compare.selected_runs`); :func:`path_indices` turns them back into
sample indices of the database. The broken clip of the attention checks is the recording
with its frames shuffled in time.
"""

from __future__ import annotations

import numpy as np

from toolkit.animate.render import iter_frames
from toolkit.errors import ToolkitError
from toolkit.video import write_mp4


def render_clip(db, indices, path, *, audio=None, sample_rate=None) -> dict:
    """Render the mouth samples ``indices`` onto ``db``'s background face as an H.264 MP4.

    Parameters
    ----------
    db : Database
    indices : array of int, shape (T,)
        One sample per output frame, at ``db.fps``.
    path : str or Path
        The MP4 file to write (atomically).
    audio : ndarray of shape (n_samples,), optional
        Mono speech starting with the first frame (cut to the clip's length here).
    sample_rate : int, optional
        Needed with ``audio``.

    Returns
    -------
    dict
        What :func:`toolkit.video.write_mp4` returns (frames, duration, codecs, ...).
    """
    indices = np.asarray(indices, dtype=np.int64)
    if audio is not None:
        if not sample_rate:
            raise ToolkitError("render_clip: audio given without its sample_rate")
        audio = np.asarray(audio)[: int(round(len(indices) / db.fps * sample_rate))]
    return write_mp4(path, iter_frames(db, indices), db.fps, audio=audio,
                     sample_rate=sample_rate if audio is not None else None)


def recording_audio(db, os_: int):
    """The sound of recorded sequence ``os_`` as ``(samples, sample_rate)``, or ``(None, None)``.

    Ingested recordings keep their sound
    (:meth:`~toolkit.data.database.Database.sequence_audio`); the built-in speaker has none,
    so its clips are silent.
    """
    got = db.sequence_audio(os_)
    if got is None:
        return None, None
    samples, rate = got
    return np.asarray(samples), int(rate)


def recorded_indices(db, os_: int, n_frames: int) -> np.ndarray:
    """The recorded samples of sequence ``os_`` for frames ``0 .. n_frames-1``.

    A frame the recording lacks (left out at ingest) shows the last recorded frame before it,
    so the clip keeps the sentence's timing.
    """
    idx = db.sequence_indices(os_)
    if not len(idx):
        raise ToolkitError(f"sequence {db.sequence_names[os_]!r} has no samples in {db.path}")
    fn = db.fn[idx]
    pos = np.searchsorted(fn, np.arange(n_frames), side="right") - 1
    return idx[np.maximum(pos, 0)]


def path_indices(db, runs, where: str = "results") -> np.ndarray:
    """Sample indices of a selection stored as ``[sequence name, first frame, frames]`` runs.

    Raises
    ------
    ToolkitError
        When a run names a sequence or frame the database lacks.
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


def shuffled(indices, seed: int) -> np.ndarray:
    """The frames of a clip in a random order that moves every frame (the broken clip)."""
    indices = np.asarray(indices)
    rng = np.random.default_rng(seed)
    n = len(indices)
    if n < 2:
        return indices.copy()
    # a random cyclic shift composed with a shuffle: no frame stays where it was
    perm = rng.permutation(n)
    derange = np.empty(n, np.int64)
    derange[perm] = np.roll(perm, 1)
    return indices[derange]
