"""``lbp``: the built-in face detector and head tracker (scikit-image's LBP frontal-face
cascade in the first frame with a face, then a rigid Lucas-Kanade head tracker).

It gives the eye centres, the nose and a mouth centre, no lip points, so ingest measures
the mouth geometry from the images and stores no mouth landmarks. It needs scikit-image
(``toolkit[video]``, which reading video needs anyway) and nothing else: the fallback when
``dlib68`` is not installed. See :mod:`toolkit.ingest.tracker` for the method.
"""

from __future__ import annotations

from toolkit.ingest.landmarks import FaceTracker, LandmarkSource


class LBPDetector(LandmarkSource):
    """Eyes, nose and mouth centre of every frame from the LBP cascade and a rigid tracker.

    Parameters
    ----------
    detect_size : int
        Frames are scaled so their longer side is at most this for the face cascade.
    """

    name = "lbp"
    version = "1.0"
    reads_frames = True
    requires = (("skimage", "scikit-image"),)
    extra = "video"

    def __init__(self, detect_size: int = 320):
        self.detect_size = detect_size

    def _locate(self, frames):
        tracker = FaceTracker(detect_size=self.detect_size)
        for frame in frames:
            tracker.update(frame)
        return tracker.result()
