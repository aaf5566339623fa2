"""``openface-csv`` and ``points-csv``: facial points another tool wrote, one row per frame.

The formats are those of :mod:`toolkit.ingest.landmark_files` (OpenFace 2.0
``FeatureExtraction`` CSVs with all 68 points; CSVs of named points: eye centres, nose tip,
four lip points). Neither reads the video; both are made with the file's ``path``.
"""

from __future__ import annotations

from toolkit.ingest.landmarks import (
    LandmarkSource,
    LandmarkSourceError,
    read_openface_csv,
    read_points_csv,
)


class _FileSource(LandmarkSource):
    reads_frames = False
    version = "1.0"

    def __init__(self, path=None):
        self.path = path

    def _read(self, path):
        raise NotImplementedError

    def _locate(self, frames):
        if self.path is None:
            raise LandmarkSourceError(f"landmark source {self.name!r} reads a file; make it "
                                      f"with path=FILE (--landmarks {self.name}:FILE)")
        return self._read(self.path)


class OpenFaceCSV(_FileSource):
    """All 68 points of an OpenFace 2.0 ``FeatureExtraction`` CSV (``-2Dfp``), with its
    ``confidence``; rows with ``success`` 0 are failed frames."""

    name = "openface-csv"

    def _read(self, path):
        return read_openface_csv(path)


class PointsCSV(_FileSource):
    """Named points (eye centres, optional nose tip and four lip points, optional confidence
    and success) from a CSV, placed in the 68-point scheme."""

    name = "points-csv"

    def _read(self, path):
        return read_points_csv(path)
