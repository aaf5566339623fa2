"""The survey's clips: recorded and synthesised test sequences rendered onto the background face.

A recorded clip and the synthesised clips of the same sentence use the same background
frames, the same frame rate and the same sound (the recording's, where the database keeps
it), so they differ only in which mouth sample is shown at each frame. A compare run stores
its selections by name (``[sequence, first frame, frames]`` runs, see
:func:`toolkit.evaluation.compare.selected_runs`);
:func:`toolkit.evaluation.results.path_indices` turns them back into sample indices of the
database. Clips are rendered by the reports' tile renderer
(:func:`toolkit.animate.render.write_tiles`) as one unlabelled tile. The broken clip of the
attention checks is the recording with its frames shuffled in time.
"""

from __future__ import annotations

import numpy as np

from toolkit.animate.render import Tile, sequence_audio, write_tiles
from toolkit.evaluation.results import path_indices, recorded_indices

__all__ = ["path_indices", "recorded_indices", "recording_audio", "render_clip", "shuffled"]

#: The recording's sound as ``(samples, rate)``, or ``(None, None)`` (the clips are silent).
recording_audio = sequence_audio


def render_clip(db, indices, path, *, audio=None, sample_rate=None) -> dict:
    """Render the mouth samples ``indices`` onto ``db``'s background face as an H.264 MP4.

    One unlabelled tile of :func:`toolkit.animate.render.write_tiles` at the background's
    own size, so a clip shows nothing of which condition it is.

    Parameters
    ----------
    db : Database
    indices : array of int, shape (T,)
        One sample per output frame, at ``db.fps``.
    path : str or Path
        The MP4 file to write (atomically).
    audio : ndarray of shape (n_samples,), optional
        Mono speech starting with the first frame (cut to the clip's length).
    sample_rate : int, optional
        Needed with ``audio``.

    Returns
    -------
    dict
        What :func:`toolkit.video.write_mp4` returns (frames, duration, codecs, ...).
    """
    return write_tiles(path, db, [Tile("", np.asarray(indices, dtype=np.int64))], audio=audio,
                       sample_rate=sample_rate, size=None, labels=False)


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
