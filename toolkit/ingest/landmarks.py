"""Facial points for `toolkit ingest`: read landmark files, or find the points with a detector.

Three sources give the same :class:`FacePoints` (one row per video frame):

* **OpenFace 2.0** ``FeatureExtraction`` CSV: columns ``frame, face_id, timestamp,
  confidence, success, x_0..x_67, y_0..y_67`` (header names may carry leading spaces, as
  OpenFace writes them; other columns are ignored). Stable points: the eye corners 36, 39
  (image-left eye), 42, 45 (image-right eye) and the nose 27-35; blinks move the eyelid
  points, never the corners. Lip points 48, 54 (corners), 51, 57 (outer contour top and
  bottom) give the geometry. A frame is *failed* when ``success`` is 0 or ``confidence`` is
  below the threshold. When a frame has several faces, the most confident row is used.
* **Named points** CSV, one row per frame, a header line, these columns (``_x`` and ``_y``
  of each point):

  ===============================================  ========  ================================
  column                                           needed    meaning
  ===============================================  ========  ================================
  ``frame``                                        optional  frame number (consecutive)
  ``left_eye_x, left_eye_y``                       yes       centre of the image-left eye
  ``right_eye_x, right_eye_y``                     yes       centre of the image-right eye
  ``nose_x, nose_y``                               optional  nose tip (a sturdier pose fit)
  ``mouth_left_``, ``mouth_right_``, ``mouth_top_``  optional  mouth corners, top of the upper
  ``mouth_bottom_`` ``x, y``                                 lip, bottom of the lower lip
                                                             (all four or none): geometry
                                                             and the mouth centre
  ``confidence``                                   optional  0..1; below the threshold fails
  ``success``                                      optional  0 = failed
  ===============================================  ========  ================================

  An empty or NaN coordinate marks the frame as failed. Pixel coordinates, x to the right,
  y down, origin at the top-left pixel's centre. Without lip points the mouth centre is
  taken 0.95 inter-ocular distances below the eye midpoint and the geometry is measured
  from the images (:func:`toolkit.ingest.pose.image_geometry`).
* The **built-in detector** (:class:`FaceTracker`): scikit-image's LBP frontal-face cascade
  (OpenCV 5 no longer ships the Haar cascades or ``cv2.CascadeClassifier``) finds the face in
  the first frame where there is one; the eyes are the best level pair of dark blobs with
  bright sclera beside them in the box's upper part, the mouth centre is the centre of the reddest blob (CIE Lab a*) 0.6-1.8
  inter-ocular distances below the eyes, else 0.95 IOD below them, and the nose is put 0.6
  IOD below the eyes (approximate: these set where the crop sits, not how it moves). The
  head is then *tracked*: corners of the eye and nose region of that reference frame are
  followed into every frame with pyramidal Lucas-Kanade flow (after undoing the previous
  pose, so the residual motion is small; forward-backward checked) and a RANSAC similarity
  fit. A frame fails ("head tracking lost") when fewer than 40% of the points follow the
  fit; tracking resumes from the last good pose, so the head is found again when it returns.
  Tracking against one reference frame, not frame to frame, means the pose does not drift.

All coordinates are complex numbers ``x + 1j * y``. Errors raise :class:`IngestError`.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from toolkit.errors import ToolkitError
from toolkit.ingest.pose import DEFAULT_MOUTH_DROP

#: Default confidence below which a landmark frame counts as failed (OpenFace reports
#: about 0.98 while it tracks well and drops below 0.8 when it loses the face).
MIN_CONFIDENCE = 0.75

OPENFACE_EYES_LEFT = (36, 39)
OPENFACE_EYES_RIGHT = (42, 45)
OPENFACE_NOSE = tuple(range(27, 36))
#: Outer-lip points: left corner, right corner, top, bottom.
OPENFACE_LIPS = (48, 54, 51, 57)
OPENFACE_REQUIRED = ("confidence", "success")

NAMED_LIPS = ("mouth_left", "mouth_right", "mouth_top", "mouth_bottom")


class IngestError(ToolkitError):
    """A recording cannot be ingested: unreadable video, mismatched alignment or landmarks."""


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


# --------------------------------------------------------------------------------------
# CSV files
# --------------------------------------------------------------------------------------
def read_landmarks(path, min_confidence: float = MIN_CONFIDENCE) -> FacePoints:
    """Read an OpenFace 2.0 CSV or a named-points CSV (told apart by the header).

    Parameters
    ----------
    path : str or Path
    min_confidence : float
        Frames with a lower ``confidence`` are failed.

    Returns
    -------
    FacePoints
        One entry per CSV frame, in frame order.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as e:
        raise IngestError(f"{path}: cannot read the landmarks file: {e}") from None
    rows = list(csv.reader(io.StringIO(text), skipinitialspace=True))
    rows = [r for r in rows if r and any(c.strip() for c in r)]
    if not rows:
        raise IngestError(f"{path}: the landmarks file is empty; expected a header line and one "
                          "row per video frame")
    header = [h.strip() for h in rows[0]]
    body = rows[1:]
    col = {h: i for i, h in enumerate(header)}
    for ln, r in enumerate(body, 2):
        if len(r) != len(header):
            raise IngestError(f"{path}, line {ln}: {len(r)} values but the header has "
                              f"{len(header)} columns")
    if any(h.startswith("x_") for h in header) or "face_id" in col:
        fp = _openface(path, col, body, min_confidence)
    elif "left_eye_x" in col or "right_eye_x" in col:
        fp = _named(path, col, body, min_confidence)
    else:
        raise IngestError(
            f"{path}: not a landmarks file this toolkit reads: the header has neither OpenFace's "
            "x_0..x_67, y_0..y_67 columns nor the named-point columns left_eye_x, left_eye_y, "
            f"right_eye_x, right_eye_y (found {', '.join(header[:8])}...); see "
            "toolkit.ingest.landmarks for both formats"
        )
    fp.path = str(path)
    _check_eye_order(fp, path)
    return fp


def _column(path, col, body, name):
    """Column ``name`` as floats (NaN where empty); None when the header lacks it."""
    if name not in col:
        return None
    j = col[name]
    out = np.empty(len(body))
    for i, r in enumerate(body):
        v = r[j].strip()
        if v == "" or v.lower() == "nan":
            out[i] = np.nan
            continue
        try:
            out[i] = float(v)
        except ValueError:
            raise IngestError(f"{path}, line {i + 2}, column {name!r}: expected a number, got "
                              f"{v!r}") from None
    return out


def _missing(path, col, names, what):
    miss = [n for n in names if n not in col]
    if miss:
        few = ", ".join(miss[:6]) + (", ..." if len(miss) > 6 else "")
        raise IngestError(f"{path}: {what} CSV is missing the column(s) {few} "
                          f"({len(miss)} missing); {_FORMAT_HINT[what]}")


_FORMAT_HINT = {
    "OpenFace": "write it with OpenFace 2.0 FeatureExtraction -2Dfp (it needs frame, "
                "confidence, success, x_0..x_67 and y_0..y_67)",
    "named-points": "it needs left_eye_x, left_eye_y, right_eye_x, right_eye_y (see "
                    "toolkit.ingest.landmarks for the optional columns)",
}


def _openface(path, col, body, min_conf):
    names = ["frame"] + list(OPENFACE_REQUIRED) + [f"x_{i}" for i in range(68)] + \
        [f"y_{i}" for i in range(68)]
    _missing(path, col, names, "OpenFace")
    frame = _column(path, col, body, "frame")
    conf = _column(path, col, body, "confidence")
    succ = _column(path, col, body, "success")
    xs = np.stack([_column(path, col, body, f"x_{i}") for i in range(68)], axis=1)
    ys = np.stack([_column(path, col, body, f"y_{i}") for i in range(68)], axis=1)
    pts = xs + 1j * ys
    # Several faces per frame: keep the most confident row of each frame.
    order = np.lexsort((-np.nan_to_num(conf, nan=-1.0), frame))
    f_sorted = frame[order]
    keep = order[np.r_[True, f_sorted[1:] != f_sorted[:-1]]]
    frames = frame[keep]
    _check_consecutive(path, frames)
    pts, conf, succ = pts[keep], conf[keep], succ[keep]
    stable_idx = OPENFACE_EYES_LEFT + OPENFACE_EYES_RIGHT + OPENFACE_NOSE
    stable = pts[:, list(stable_idx)]
    lips = pts[:, list(OPENFACE_LIPS)]
    ok, reasons = _judge(stable, lips, conf, succ, min_conf)
    return FacePoints(stable=stable, left_idx=(0, 1), right_idx=(2, 3), ok=ok, reasons=reasons,
                      confidence=np.nan_to_num(conf, nan=0.0), source="openface", lips=lips,
                      info={"faces_per_frame_max":
                            int(np.max(np.unique(frame, return_counts=True)[1]))})


def _named(path, col, body, min_conf):
    _missing(path, col, ["left_eye_x", "left_eye_y", "right_eye_x", "right_eye_y"],
             "named-points")
    frame = _column(path, col, body, "frame") if "frame" in col else None
    if frame is not None:
        order = np.argsort(frame, kind="stable")
        _check_consecutive(path, frame[order])
    else:
        order = np.arange(len(body))

    def pt(name):
        x = _column(path, col, body, f"{name}_x")
        y = _column(path, col, body, f"{name}_y")
        return (x + 1j * y)[order]

    stable = [pt("left_eye"), pt("right_eye")]
    has_nose = "nose_x" in col or "nose_y" in col
    if has_nose:
        _missing(path, col, ["nose_x", "nose_y"], "named-points")
        stable.append(pt("nose"))
    stable = np.stack(stable, axis=1)
    lip_cols = [f"{n}_{a}" for n in NAMED_LIPS for a in "xy"]
    present = [c for c in lip_cols if c in col]
    lips = None
    if present:
        if len(present) != len(lip_cols):
            _missing(path, col, lip_cols, "named-points")
        lips = np.stack([pt(n) for n in NAMED_LIPS], axis=1)
    n = len(body)
    conf = _column(path, col, body, "confidence")[order] if "confidence" in col else np.ones(n)
    succ = _column(path, col, body, "success")[order] if "success" in col else np.ones(n)
    ok, reasons = _judge(stable, lips, conf, succ, min_conf)
    return FacePoints(stable=stable, left_idx=(0,), right_idx=(1,), ok=ok, reasons=reasons,
                      confidence=np.nan_to_num(conf, nan=0.0), source="points-csv", lips=lips)


def _check_consecutive(path, frames):
    if len(frames) and np.any(np.diff(frames) != 1):
        k = int(np.flatnonzero(np.diff(frames) != 1)[0])
        raise IngestError(
            f"{path}: frame numbers must be consecutive (one row per video frame), but frame "
            f"{frames[k]:g} is followed by {frames[k + 1]:g}"
        )


def _judge(stable, lips, conf, succ, min_conf):
    n = len(stable)
    ok = np.ones(n, bool)
    reasons = [""] * n
    for i in range(n):
        why = ""
        if not np.isnan(succ[i]) and succ[i] == 0:
            why = "tracker reports no success"
        elif np.isnan(conf[i]) or conf[i] < min_conf:
            why = f"low confidence {conf[i]:.2f} < {min_conf:g}"
        elif not np.all(np.isfinite(stable[i])):
            why = "missing eye/nose points"
        elif lips is not None and not np.all(np.isfinite(lips[i])):
            why = "missing lip points"
        if why:
            ok[i] = False
            reasons[i] = why
    return ok, reasons


def _check_eye_order(fp: FacePoints, path):
    if not fp.ok.any():
        return
    left = np.nanmean(fp.stable[fp.ok][:, list(fp.left_idx)], axis=1)
    right = np.nanmean(fp.stable[fp.ok][:, list(fp.right_idx)], axis=1)
    if np.median((right - left).real) <= 0:
        raise IngestError(
            f"{path}: the left eye is to the right of the right eye in most frames; 'left' and "
            "'right' mean the image's left and right (the speaker's right eye is the image-left "
            "one): swap the columns"
        )


# --------------------------------------------------------------------------------------
# Built-in detector
# --------------------------------------------------------------------------------------
#: Face-box proportions of scikit-image's LBP frontal-face cascade, measured on the
#: astronaut photograph: where the eye search starts, as (x, y) fractions of the box.
BOX_LEFT_EYE = (0.34, 0.37)
BOX_RIGHT_EYE = (0.72, 0.37)
#: A frame fails when fewer than this fraction of the tracked points agree with the fit.
MIN_INLIER_FRACTION = 0.4


class FaceTracker:
    """The built-in face detector and head tracker (see the module docstring).

    Call :meth:`update` with every frame in order, then :meth:`result`.

    Parameters
    ----------
    detect_size : int
        Frames are scaled so their longer side is at most this for the face cascade.
    """

    def __init__(self, detect_size: int = 320):
        self.detect_size = detect_size
        self._ref = None  # (gray, points (k,2) float32, landmark points complex (4,))
        self._prev = None  # 2x3 affine: reference -> previous frame
        self._rows = []  # per frame: (landmarks complex (4,) or None, confidence, reason)
        self.info = {}

    # -- detection in one frame --------------------------------------------------------
    def detect(self, rgb):
        """Face box and the landmark guesses ``[left eye, right eye, nose, mouth]`` or None."""
        import cv2
        from skimage import data
        from skimage.feature import Cascade

        if not hasattr(self, "_cascade"):
            self._cascade = Cascade(data.lbp_frontal_face_cascade_filename())
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        h, w = gray.shape
        f = min(1.0, self.detect_size / max(h, w))
        small = cv2.resize(gray, None, fx=f, fy=f, interpolation=cv2.INTER_AREA) if f < 1 else gray
        side = min(small.shape)
        found = self._cascade.detect_multi_scale(
            img=small.astype(np.float64) / 255.0, scale_factor=1.15, step_ratio=1,
            min_size=(max(24, side // 6), max(24, side // 6)), max_size=(side, side),
            min_neighbor_number=2)
        if not found:
            return None
        best = max(found, key=lambda d: d["width"] * d["height"])
        x, y, bw, bh = (best["c"] / f, best["r"] / f, best["width"] / f, best["height"] / f)

        def at(p):
            return complex(x + p[0] * bw, y + p[1] * bh)

        pair = self._find_eyes(gray, (x, y, bw, bh))
        if pair is None:
            left = self._refine_eye(gray, at(BOX_LEFT_EYE), bw)
            right = self._refine_eye(gray, at(BOX_RIGHT_EYE), bw)
        else:
            left, right = pair
        iod = abs(right - left)
        # A pair that is implausible for this box falls back to the proportions.
        if not (0.25 * bw < iod < 0.6 * bw) or abs((right - left).imag) > 0.2 * bw:
            left, right = at(BOX_LEFT_EYE), at(BOX_RIGHT_EYE)
        mid, e = (left + right) / 2, right - left
        down = 1j * e  # perpendicular to the eye line, pointing down the face
        nose = mid + 0.6 * down
        mouth = self._refine_mouth(rgb, mid, e)
        if mouth is None:
            mouth = mid + DEFAULT_MOUTH_DROP * down
        return (x, y, bw, bh), np.array([left, right, nose, mouth])

    @staticmethod
    def _refine_mouth(rgb, mid, e):
        """Centre of the reddest blob (the lips, CIE Lab a*) below the eyes, or None.

        Red blobs are weighted by their area and their nearness to the face's midline.

        Searched 0.6-1.8 inter-ocular distances below the eye midpoint and 0.7 to either
        side, in the face's own (eye-line) frame.
        """
        import cv2

        iod = abs(e)
        rot = e / iod
        k = max(8, int(round(iod / 4)))  # samples per IOD: enough to find a lip blob
        uu, vv = np.meshgrid(np.linspace(-0.7, 0.7, int(1.4 * k) + 1),
                             np.linspace(0.6, 1.8, int(1.2 * k) + 1))
        z = mid + iod * rot * (uu + 1j * vv)
        mx, my = z.real.astype(np.float32), z.imag.astype(np.float32)
        patch = cv2.remap(rgb, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        a = cv2.cvtColor(patch, cv2.COLOR_RGB2LAB)[..., 1].astype(np.float32)
        med = np.median(a)
        mad = np.median(np.abs(a - med)) + 1.0
        mask = (a > med + 4 * mad).astype(np.uint8)
        n, lab, stats, cent = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if n <= 1:
            return None
        # The lips sit on the face's midline; blushed cheeks are as red but off to the side.
        cu = np.interp(cent[1:, 0], np.arange(uu.shape[1]), uu[0])
        j = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA] * np.exp(-(cu / 0.3) ** 2)))
        if stats[j, cv2.CC_STAT_AREA] < 4:
            return None
        bx, by, bw, bh = (stats[j, q] for q in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP,
                                               cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT))
        cx, cy = bx + (bw - 1) / 2, by + (bh - 1) / 2
        u = np.interp(cx, np.arange(uu.shape[1]), uu[0])
        v = np.interp(cy, np.arange(vv.shape[0]), vv[:, 0])
        return mid + iod * rot * complex(u, v)

    @staticmethod
    def _find_eyes(gray, box):
        """The image-left and image-right eye centres in a face box, or None.

        An eye is a dark blob (iris, pupil) with bright sclera beside it: candidates are the
        local minima of the smoothed image, scored by how much darker they are than the
        brightest point within a tenth of the box to either side (nostrils and eyebrows sit
        in skin, which is darker than sclera). The best-scoring pair that is level (within
        0.12 of the box width) and 0.25-0.6 box widths apart wins. The search starts 0.15
        box heights above the box, because the cascade's box sometimes sits low.
        """
        import cv2

        x, y, bw, bh = box
        h, w = gray.shape
        x0, x1 = max(0, int(x + 0.05 * bw)), min(w, int(x + 0.95 * bw))
        y0, y1 = max(0, int(y - 0.15 * bh)), min(h, int(y + 0.6 * bh))
        if x1 - x0 < 8 or y1 - y0 < 8:
            return None
        g = cv2.GaussianBlur(gray[y0:y1, x0:x1].astype(np.float32), (0, 0), max(1.0, bw / 80))
        k = max(3, int(bw / 10) | 1)
        bright = cv2.dilate(g, np.ones((1, k), np.uint8))
        score = bright - g
        minima = (g <= cv2.erode(g, np.ones((5, 5), np.uint8))) & (score > 5)
        ys, xs = np.nonzero(minima)
        if len(xs) < 2:
            return None
        sc = score[ys, xs]
        cx = x + bw / 2 - x0
        cand = []
        for side in (xs < cx, xs >= cx):
            idx = np.flatnonzero(side)
            cand.append(idx[np.argsort(-sc[idx])[:8]])
        best, best_s = None, -np.inf
        for i in cand[0]:
            for j in cand[1]:
                dx, dy = xs[j] - xs[i], abs(ys[j] - ys[i])
                if 0.25 * bw < dx < 0.6 * bw and dy < 0.12 * bw and sc[i] + sc[j] > best_s:
                    best, best_s = (i, j), sc[i] + sc[j]
        if best is None:
            return None
        i, j = best
        return complex(x0 + xs[i], y0 + ys[i]), complex(x0 + xs[j], y0 + ys[j])

    @staticmethod
    def _refine_eye(gray, guess, bw):
        """Darkest blob (iris and pupil) near ``guess``, searched in a window of the box."""
        import cv2

        r = int(max(4, 0.1 * bw))
        x0, y0 = int(round(guess.real)) - r, int(round(guess.imag)) - int(0.7 * r)
        x1, y1 = x0 + 2 * r + 1, y0 + int(1.4 * r) + 1
        h, w = gray.shape
        if x0 < 0 or y0 < 0 or x1 > w or y1 > h:
            return guess
        win = cv2.GaussianBlur(gray[y0:y1, x0:x1].astype(np.float32), (0, 0), max(1.0, bw / 60))
        iy, ix = np.unravel_index(np.argmin(win), win.shape)
        return complex(x0 + ix, y0 + iy)

    # -- tracking ----------------------------------------------------------------------
    def update(self, rgb) -> None:
        import cv2

        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        if self._ref is None:
            det = self.detect(rgb)
            if det is None:
                self._rows.append((None, 0.0, "no face found"))
                return
            (x, y, bw, bh), lm = det
            mask = np.zeros_like(gray)
            # Eyes and nose only: the mouth and jaw move on their own.
            mask[int(y + 0.15 * bh):int(y + 0.62 * bh), int(x + 0.1 * bw):int(x + 0.9 * bw)] = 255
            pts = cv2.goodFeaturesToTrack(gray, maxCorners=80, qualityLevel=0.01,
                                          minDistance=max(2.0, bw / 25), mask=mask, blockSize=5)
            if pts is None or len(pts) < 6:
                self._rows.append((None, 0.0, "too few trackable points on the face"))
                return
            self._ref = (gray, pts.reshape(-1, 2).astype(np.float32), lm)
            self._prev = np.array([[1.0, 0, 0], [0, 1.0, 0]])
            self.info["reference_frame"] = len(self._rows)
            self.info["face_box"] = [float(v) for v in (x, y, bw, bh)]
            self.info["tracked_points"] = int(len(pts))
            self._rows.append((lm, 1.0, ""))
            return
        ref_gray, ref_pts, lm = self._ref
        a = self._prev
        for _ in range(2):
            a, conf = self._refine(ref_gray, ref_pts, gray, a)
            if a is None:
                break
        if a is None or conf < MIN_INLIER_FRACTION:
            self._rows.append((None, 0.0 if a is None else conf, "head tracking lost"))
            return
        self._prev = a
        z = np.stack([lm.real, lm.imag, np.ones(len(lm))], axis=1) @ a.T
        self._rows.append((z[:, 0] + 1j * z[:, 1], conf, ""))

    @staticmethod
    def _refine(ref_gray, ref_pts, gray, a):
        """One step: undo pose ``a`` on the frame, track the residual motion, compose."""
        import cv2

        h, w = ref_gray.shape
        back = cv2.warpAffine(gray, a, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_REPLICATE)
        p0 = ref_pts.reshape(-1, 1, 2)
        p1, st, _ = cv2.calcOpticalFlowPyrLK(ref_gray, back, p0, None, winSize=(15, 15),
                                             maxLevel=3)
        if p1 is None:
            return None, 0.0
        # Forward-backward check: a point that does not come back was tracked wrongly.
        p0b, st2, _ = cv2.calcOpticalFlowPyrLK(back, ref_gray, p1, None, winSize=(15, 15),
                                               maxLevel=3)
        fb = np.linalg.norm((p0b - p0).reshape(-1, 2), axis=1)
        good = (st.ravel() == 1) & (st2.ravel() == 1) & (fb < 1.0)
        if good.sum() < 4:
            return None, 0.0
        b, inl = cv2.estimateAffinePartial2D(p0[good], p1[good], method=cv2.RANSAC,
                                             ransacReprojThreshold=1.5, refineIters=20)
        if b is None:
            return None, 0.0
        conf = float(inl.sum()) / len(ref_pts)
        # Compose: reference -> (undone frame) -> frame.
        a3 = np.vstack([a, [0, 0, 1]])
        b3 = np.vstack([b, [0, 0, 1]])
        return (a3 @ b3)[:2], conf

    def result(self) -> FacePoints:
        n = len(self._rows)
        stable = np.full((n, 3), np.nan, complex)
        mouth = np.full(n, np.nan, complex)
        conf = np.zeros(n)
        ok = np.zeros(n, bool)
        reasons = []
        for i, (lm, c, why) in enumerate(self._rows):
            conf[i] = c
            reasons.append(why)
            if lm is not None:
                stable[i] = lm[:3]
                mouth[i] = lm[3]
                ok[i] = True
        return FacePoints(stable=stable, left_idx=(0,), right_idx=(1,), ok=ok, reasons=reasons,
                          confidence=conf, source="detector", mouth=mouth, info=dict(self.info))
