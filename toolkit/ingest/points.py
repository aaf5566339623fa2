"""Facial points of a recording: the one type every landmark source gives ingest
(:class:`FacePoints`, one row per video frame), and the error ingest raises.

The sources are the landmark-file readers (:mod:`toolkit.ingest.landmark_files`) and the
built-in detector and tracker (:mod:`toolkit.ingest.tracker`). All coordinates are complex
numbers ``x + 1j * y`` in frame pixels (x to the right, y down, origin at the top-left
pixel's centre).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from toolkit.errors import ToolkitError

#: Default confidence below which a landmark frame counts as failed (OpenFace reports
#: about 0.98 while it tracks well and drops below 0.8 when it loses the face).
MIN_CONFIDENCE = 0.75


class IngestError(ToolkitError):
    """A recording cannot be ingested: mismatched alignment or landmarks, no usable face."""


@dataclass
class FacePoints:
    """Facial points of every frame of one video.

    Attributes
    ----------
    stable : complex ndarray of shape (n_frames, k)
        Points that move rigidly with the head (NaN where unknown).
    left_idx, right_idx : tuple of int
        Columns of ``stable`` whose mean is the image-left / image-right eye centre.
    lips : complex ndarray of shape (n_frames, 4) or None
        Left corner, right corner, top, bottom of the outer lip contour.
    mouth : complex ndarray of shape (n_frames,) or None
        Mouth centre per frame (only where no lip points exist: the detector's estimate).
    ok : bool ndarray of shape (n_frames,)
        False where detection failed or confidence is low.
    reasons : list of str
        Why each frame failed ('' for good frames).
    confidence : ndarray of shape (n_frames,)
    source : str
        ``'openface'``, ``'points-csv'`` or ``'detector'``.
    """

    stable: np.ndarray
    left_idx: tuple
    right_idx: tuple
    ok: np.ndarray
    reasons: list
    confidence: np.ndarray
    source: str
    lips: np.ndarray | None = None
    mouth: np.ndarray | None = None
    path: str | None = None
    info: dict = field(default_factory=dict)

    def __len__(self):
        return len(self.ok)
