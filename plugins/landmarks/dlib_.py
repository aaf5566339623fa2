"""``dlib68``: dlib's HOG face detector and 68-point shape predictor on every frame.

The models come from wheels (``pip install 'toolkit[landmarks]'``: ``dlib-bin`` and
``face-recognition-models``, which ships ``shape_predictor_68_face_landmarks.dat``); nothing
is downloaded at run time. The predictor was trained on the iBUG 300-W data set, whose terms
exclude commercial use: landmarks made with it are for research (:attr:`Dlib68.notice`).

Per frame, in order:

1. **Detection** (no face tracked yet, every ``redetect_every`` frames, or when the tracked
   face degrades): the HOG detector runs on the frame scaled so its longer side is
   ``detect_size`` (``upsample`` pyramid doublings; the largest face wins), or, while a face
   is tracked, on the region around it scaled so the face box is about 100 pixels (dlib's
   detector window is 80). No face: the frame is failed ("no face found") and the track ends.
2. **Tracking** between detections: the box of the last detection is moved by the similarity
   transform that takes that frame's stable points (eye corners 36, 39, 42, 45 and the nose
   27-35) to the previous frame's, so the box sits on the face as the detector placed it.
3. **Shape**: the 68-point predictor in the box, on the full-resolution frame's region
   around it enlarged (bilinear) so the box is about 400 pixels: dlib returns whole pixels,
   so this gives the points to a quarter of a frame pixel on a 100-pixel face.
4. **Degradation**: the stable points are fitted to those of the last detection by a
   similarity; the frame is degraded when their RMS misfit exceeds ``max_drift`` inter-ocular
   distances, or when the upper face (a grey patch spanning the eyes and nose, warped by that
   similarity) correlates with the last detection's patch by less than ``min_similarity``.
   A degraded tracked frame is detected again (step 1) and predicted again.
5. **Confidence**: ``clip(ncc, 0, 1) * clip(1 - misfit / 0.2, 0, 1)`` with the patch
   correlation ``ncc`` and the misfit in inter-ocular distances (1 on a detection frame).

Then the points of every run of found frames are smoothed over time by a Savitzky-Golay
filter (``smooth_window`` frames, degree 2: :func:`toolkit.ingest.landmarks.smooth_points`),
which keeps motion up to a parabola over the window and reduces frame-to-frame jitter to
about 0.7 of its standard deviation; it never crosses a failed frame.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from toolkit.ingest.landmarks import (
    N_POINTS,
    Landmarks,
    LandmarkSource,
    LandmarkSourceError,
    smooth_points,
)

#: The 68-point model inside the face-recognition-models package.
MODEL_FILE = "shape_predictor_68_face_landmarks.dat"
#: Stable points (rigid with the head): eye corners, nose.
STABLE = (36, 39, 42, 45) + tuple(range(27, 36))
#: Face box side (pixels) the local re-detection scales the region to.
LOCAL_BOX = 100.0
#: Face box side (pixels) the shape predictor sees (dlib gives whole pixels: a larger box
#: gives finer points).
SHAPE_BOX = 400.0

_loaded: dict = {}


def model_path() -> Path:
    """Where ``shape_predictor_68_face_landmarks.dat`` is installed (nothing is imported:
    face-recognition-models' own module needs setuptools' pkg_resources at import)."""
    spec = importlib.util.find_spec("face_recognition_models")
    for folder in (spec.submodule_search_locations or []) if spec else []:
        path = Path(folder) / "models" / MODEL_FILE
        if path.is_file():
            return path
    raise LandmarkSourceError(f"{MODEL_FILE} is not in the face-recognition-models package; "
                              "reinstall it: pip install --force-reinstall "
                              "face-recognition-models")


def _models(dlib):
    """dlib's face detector and the 68-point predictor, loaded once per process (1-2 s)."""
    path = str(model_path())
    if path not in _loaded:
        _loaded[path] = dlib.get_frontal_face_detector(), dlib.shape_predictor(path)
    return _loaded[path]


def _cz(p):
    return p[..., 0] + 1j * p[..., 1]


def _similarity(src, dst):
    """Least-squares ``dst ~ c * src + t`` of complex point sets (c, t complex)."""
    ms, md = src.mean(), dst.mean()
    s0, d0 = src - ms, dst - md
    c = np.sum(np.conj(s0) * d0) / max(np.sum(np.abs(s0) ** 2), 1e-12)
    return c, md - c * ms


def _iou(a, b):
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    if w <= 0 or h <= 0:
        return 0.0
    inter = w * h
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


class _Track:
    """The face being followed: the last detection's box, stable points and patch."""

    # Upper-face patch in the eye frame: u across (eye centres at -0.5, +0.5), v down.
    U = np.linspace(-1.0, 1.0, 32)
    V = np.linspace(-0.6, 0.9, 24)

    def __init__(self, gray, box, pts):
        self.box = np.asarray(box, float)
        self.ref = _cz(pts[list(STABLE)])
        self.grid = self._grid(pts)
        self.patch = self._sample(gray, self.grid)
        self.last = self.ref
        self.since = 0

    @classmethod
    def _grid(cls, pts):
        z = _cz(pts)
        left, right = z[[36, 39]].mean(), z[[42, 45]].mean()
        e = right - left
        uu, vv = np.meshgrid(cls.U, cls.V)
        return (left + right) / 2 + e * (uu + 1j * vv)

    @staticmethod
    def _sample(gray, grid):
        import cv2

        return cv2.remap(gray, grid.real.astype(np.float32), grid.imag.astype(np.float32),
                         cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float64)

    def box_now(self):
        """The detection's box moved with the head to the previous frame (l, t, r, b)."""
        c, t = _similarity(self.ref, self.last)
        l, tp, r, b = self.box
        centre = c * complex((l + r) / 2, (tp + b) / 2) + t
        half = abs(c) * np.array([(r - l) / 2, (b - tp) / 2])
        return (centre.real - half[0], centre.imag - half[1], centre.real + half[0],
                centre.imag + half[1])

    def compare(self, gray, pts):
        """(misfit in IOD, patch correlation) of a frame's points against the detection's."""
        z = _cz(pts[list(STABLE)])
        c, t = _similarity(self.ref, z)
        iod = abs(z[2:4].mean() - z[0:2].mean())
        misfit = np.sqrt(np.mean(np.abs(z - (c * self.ref + t)) ** 2)) / max(iod, 1e-9)
        now = self._sample(gray, c * self.grid + t)
        a, b = self.patch - self.patch.mean(), now - now.mean()
        den = np.sqrt((a * a).sum() * (b * b).sum())
        ncc = float((a * b).sum() / den) if den > 0 else 0.0
        return float(misfit), ncc


class Dlib68(LandmarkSource):
    """dlib's HOG detector and 68-point shape predictor, tracked and smoothed (module docs).

    Parameters
    ----------
    detect_size : int
        Longer side (pixels) of the frame as the whole-frame detection sees it.
    upsample : int
        Pyramid doublings of the whole-frame detection (1 finds faces of 40 pixels at
        ``detect_size``).
    redetect_every : int
        Frames between scheduled detections while a face is tracked.
    max_drift : float
        Misfit of the stable points (inter-ocular distances) above which a frame is degraded.
    min_similarity : float
        Upper-face patch correlation below which a frame is degraded.
    smooth_window : int
        Frames of the Savitzky-Golay smoother (odd; 1 switches it off).
    """

    name = "dlib68"
    version = "1.0"
    reads_frames = True
    requires = (("dlib", "dlib-bin"), ("face_recognition_models", "face-recognition-models"))
    extra = "landmarks"
    notice = ("dlib68's shape predictor (shape_predictor_68_face_landmarks.dat, shipped in "
              "face-recognition-models) was trained on the iBUG 300-W data set, whose terms "
              "exclude commercial use: use these landmarks for research only")

    def __init__(self, detect_size: int = 320, upsample: int = 1, redetect_every: int = 10,
                 max_drift: float = 0.06, min_similarity: float = 0.6, smooth_window: int = 5):
        self.detect_size = detect_size
        self.upsample = upsample
        self.redetect_every = redetect_every
        self.max_drift = max_drift
        self.min_similarity = min_similarity
        self.smooth_window = smooth_window

    # -- detection -----------------------------------------------------------------------
    def _detect_whole(self, detector, gray):
        import cv2

        h, w = gray.shape
        f = min(1.0, self.detect_size / max(h, w))
        small = cv2.resize(gray, None, fx=f, fy=f, interpolation=cv2.INTER_AREA) \
            if f < 1 else gray
        rects, _, _ = detector.run(small, int(self.upsample), 0.0)
        if not rects:
            return None
        r = max(rects, key=lambda r: r.width() * r.height())
        # cv2.resize maps pixel centres by x' = (x + 0.5) f - 0.5.
        return tuple((v + 0.5) / f - 0.5 for v in (r.left(), r.top(), r.right(), r.bottom()))

    def _detect_near(self, detector, gray, box):
        import cv2

        l, t, r, b = box
        side = max(r - l, b - t)
        h, w = gray.shape
        x0, y0 = int(max(0, l - side)), int(max(0, t - side))
        x1, y1 = int(min(w, r + side + 1)), int(min(h, b + side + 1))
        if x1 - x0 < 16 or y1 - y0 < 16:
            return None
        f = LOCAL_BOX / max(side, 1.0)
        region = gray[y0:y1, x0:x1]
        region = cv2.resize(region, None, fx=f, fy=f,
                            interpolation=cv2.INTER_AREA if f < 1 else cv2.INTER_LINEAR)
        rects, _, _ = detector.run(np.ascontiguousarray(region), 0, 0.0)
        if not rects:
            return None
        found = [tuple((v + 0.5) / f - 0.5 + o for v, o in
                       ((q.left(), x0), (q.top(), y0), (q.right(), x0), (q.bottom(), y0)))
                 for q in rects]
        best = max(found, key=lambda q: _iou(q, box))
        return best if _iou(best, box) > 0 else None

    @staticmethod
    def _shape(dlib, predictor, gray, box):
        """The 68 points in ``box``, to sub-pixel precision: dlib returns whole pixels, so
        the predictor runs on the region around the box enlarged to a :data:`SHAPE_BOX`
        pixel box (bilinear), and the points are mapped back."""
        import cv2

        l, t, r, b = box
        side = max(r - l, b - t, 1.0)
        f = float(np.clip(SHAPE_BOX / side, 1.0, 4.0))
        h, w = gray.shape
        x0, y0 = int(max(0, np.floor(l - side / 2))), int(max(0, np.floor(t - side / 2)))
        x1, y1 = int(min(w, np.ceil(r + side / 2) + 1)), int(min(h, np.ceil(b + side / 2) + 1))
        region = gray[y0:y1, x0:x1]
        if f > 1.0:
            region = cv2.resize(region, None, fx=f, fy=f, interpolation=cv2.INTER_LINEAR)
        # cv2.resize maps pixel centres by x' = (x + 0.5) f - 0.5.
        rect = dlib.rectangle(*(int(round((v - o + 0.5) * f - 0.5))
                                for v, o in ((l, x0), (t, y0), (r, x0), (b, y0))))
        s = predictor(np.ascontiguousarray(region), rect)
        p = np.array([[s.part(k).x, s.part(k).y] for k in range(N_POINTS)], float)
        return (p + 0.5) / f - 0.5 + [x0, y0]

    # -- one frame -----------------------------------------------------------------------
    def _frame(self, dlib, detector, predictor, gray, track):
        """(points or None, confidence, reason, track) of one grey frame."""
        tracked = None
        if track is not None:
            pts = self._shape(dlib, predictor, gray, track.box_now())
            misfit, ncc = track.compare(gray, pts)
            if misfit <= self.max_drift and ncc >= self.min_similarity:
                conf = float(np.clip(ncc, 0, 1) * np.clip(1 - misfit / 0.2, 0, 1))
                tracked = pts, conf
                if track.since < self.redetect_every:
                    return self._follow(track, pts, conf)
        box = None
        if track is not None:
            box = self._detect_near(detector, gray, track.box_now())
        if box is None:
            box = self._detect_whole(detector, gray)
        if box is None:
            if tracked is not None:
                # A scheduled detection missed a face the tracker still holds well.
                track.since = 0
                return self._follow(track, *tracked)
            return None, 0.0, "no face found", None
        pts = self._shape(dlib, predictor, gray, box)
        return pts, 1.0, "", _Track(gray, box, pts)

    @staticmethod
    def _follow(track, pts, conf):
        track.last = _cz(pts[list(STABLE)])
        track.since += 1
        return pts, conf, "", track

    def _locate(self, frames):
        import cv2
        import dlib

        detector, predictor = _models(dlib)
        rows, conf, reasons = [], [], []
        track = None
        detections = 0
        for rgb in frames:
            rgb = np.asarray(rgb)
            gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if rgb.ndim == 3 else rgb
            gray = np.ascontiguousarray(gray, np.uint8)
            pts, c, why, new = self._frame(dlib, detector, predictor, gray, track)
            detections += new is not None and new is not track
            track = new
            rows.append(np.full((N_POINTS, 2), np.nan) if pts is None else pts)
            conf.append(c)
            reasons.append(why)
        n = len(rows)
        points = np.stack(rows) if n else np.zeros((0, N_POINTS, 2))
        found = np.array([not r for r in reasons], bool)
        points = smooth_points(points, found, self.smooth_window)
        return Landmarks(points=points, confidence=np.asarray(conf, float), reasons=reasons,
                         source=self.name,
                         info={"detections": int(detections), "frames_found": int(found.sum()),
                               "model": MODEL_FILE})
