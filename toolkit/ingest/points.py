"""Facial points of a recording, one row per video frame: :class:`Landmarks`, what every
landmark source returns (68-point scheme, float ``(x, y)``), and :class:`FacePoints`, the
stable and lip points that ingest's head-pose fit takes from them (complex ``x + 1j * y``);
and the error ingest raises.

The sources are plugins (:mod:`toolkit.ingest.landmarks`): the landmark-file readers
(:mod:`toolkit.ingest.landmark_files`), the built-in detector and tracker
(:mod:`toolkit.ingest.tracker`) and dlib's predictor. Coordinates are frame pixels (x to the
right, y down, origin at the top-left pixel's centre).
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
class Landmarks:
    """Facial points of every frame of one video, in the 68-point scheme
    (:mod:`toolkit.data.landmarks`), as a landmark source returns them.

    Attributes
    ----------
    points : float ndarray of shape (n_frames, 68, 2)
        ``(x, y)`` in frame pixels; NaN for a point the source does not give and for every
        point of a frame without a face.
    confidence : ndarray of shape (n_frames,)
        0..1, comparable across sources: ingest drops frames below ``--min-confidence``
        (:data:`MIN_CONFIDENCE` by default). 0 where no face was found.
    reasons : list of str
        Why each failed frame failed (``'no face found'``, ...); ``''`` for good frames.
    source : str
        Name of the landmark source.
    mouth_centre : float ndarray of shape (n_frames, 2) or None
        A mouth-centre estimate, for detectors that place the mouth without lip points.
    path : str or None
        The file the points were read from (file readers).
    info : dict
        Facts the source reports (JSON-serialisable), e.g. how many faces a frame had.
    """

    points: np.ndarray
    confidence: np.ndarray
    reasons: list
    source: str
    mouth_centre: np.ndarray | None = None
    path: str | None = None
    info: dict = field(default_factory=dict)

    def __len__(self):
        return len(self.points)

    @property
    def found(self) -> np.ndarray:
        """Frames the source reports no failure for, bool ndarray of shape (n_frames,)."""
        return np.array([not r for r in self.reasons], bool)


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
        Name of the landmark source.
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
