"""Landmark sources for the tests: one that keeps the contract, and ones that each break
one guarantee (no heavy import here: the import check runs on this module)."""

from __future__ import annotations

import numpy as np

from toolkit.ingest.landmarks import Landmarks, LandmarkSource
from toolkit.testing.landmarks import FACELESS, N_FRAMES, check_video_points


class Good(LandmarkSource):
    """The true points of the check video, faceless frames reported."""

    name = "fake"
    version = "1"

    def _locate(self, frames):
        truth = check_video_points()
        reasons = ["no face found" if i in FACELESS else "" for i in range(N_FRAMES)]
        return Landmarks(points=truth, confidence=np.where(np.isnan(truth[:, 0, 0]), 0, 1.0),
                         reasons=reasons, source=self.name)


class PointsOnFaceless(Good):
    def _locate(self, frames):
        lm = super()._locate(frames)
        lm.points[list(FACELESS)] = lm.points[0]
        lm.reasons = [""] * N_FRAMES
        return lm


class FindsNothing(Good):
    def _locate(self, frames):
        lm = super()._locate(frames)
        lm.points[:] = np.nan
        lm.reasons = ["no face found"] * N_FRAMES
        return lm


class Random(Good):
    def _locate(self, frames):
        lm = super()._locate(frames)
        lm.points += np.random.default_rng().normal(0, 0.1, lm.points.shape)
        return lm


class NeedsAbsent(Good):
    requires = (("toolkit_no_such_module", "toolkit-no-such-package"),)
    extra = "nothing"


class ImportsDirectly(NeedsAbsent):
    def locate(self, frames=None):  # skips the base class's check of `requires`
        import toolkit_no_such_module  # noqa: F401


class BadReadsFrames(Good):
    reads_frames = 1


class BadRequires(Good):
    requires = ("dlib",)


class BadVersion(Good):
    version = ""


class BadNotice(Good):
    notice = None


class NoExtra(Good):
    requires = (("dlib", "dlib-bin"),)
