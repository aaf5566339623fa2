"""The built-in face detector and head tracker (the landmark source ``lbp``): eyes, nose and
mouth centre of every frame of a video, as :class:`~toolkit.ingest.points.Landmarks`.

Detection: scikit-image's LBP frontal-face cascade finds the face in the first frame where
there is one; the eyes are the best level pair of dark blobs with bright sclera beside them
in the box's upper part, the mouth centre is the centre of the reddest blob (CIE Lab a*)
0.6-1.8 inter-ocular distances below the eyes, else 0.95 IOD below them, and the nose is put
0.6 IOD below the eyes (approximate: these set where the crop sits, not how it moves).

Tracking: corners of the eye and nose region of that reference frame are followed into
every frame with pyramidal Lucas-Kanade flow (after undoing the previous pose, so the
residual motion is small; forward-backward checked) and a RANSAC similarity fit. A frame
fails ("head tracking lost") when fewer than 40% of the points follow the fit; tracking
resumes from the last good pose, so the head is found again when it returns. Tracking
against one reference frame, not frame to frame, means the pose does not drift.

In the 68-point scheme the eye centres fill both corners of their eye (36 and 39, 42 and 45),
the nose is point 30 and the mouth centre is ``Landmarks.mouth_centre``; no lip points are
given (the mouth is placed once, then moves rigidly with the head). The confidence is the
fraction ``f`` of tracked points that agree with the fit, mapped piecewise linearly so that
the acceptance limit :data:`MIN_INLIER_FRACTION` is 0.75 (ingest's default threshold) and 1
stays 1: ``0.75 f / 0.4`` below it, ``0.75 + 0.25 (f - 0.4) / 0.6`` above.

All coordinates are complex numbers ``x + 1j * y``.
"""

from __future__ import annotations

import numpy as np

from toolkit.data.landmarks import (
    EYE_CORNERS_LEFT,
    EYE_CORNERS_RIGHT,
    N_POINTS,
    NOSE_TIP,
)
from toolkit.ingest.points import Landmarks
from toolkit.ingest.pose import DEFAULT_MOUTH_DROP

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

    def result(self) -> Landmarks:
        """The points of every frame seen so far (see the module docstring)."""
        n = len(self._rows)
        pts = np.full((n, N_POINTS, 2), np.nan)
        mouth = np.full((n, 2), np.nan)
        conf = np.zeros(n)
        reasons = []
        for i, (lm, c, why) in enumerate(self._rows):
            conf[i] = tracker_confidence(c)
            reasons.append(why)
            if lm is not None:
                for z, cols in ((lm[0], EYE_CORNERS_LEFT), (lm[1], EYE_CORNERS_RIGHT),
                                (lm[2], (NOSE_TIP,))):
                    pts[i, list(cols)] = z.real, z.imag
                mouth[i] = lm[3].real, lm[3].imag
        return Landmarks(points=pts, confidence=conf, reasons=reasons, source="lbp",
                         mouth_centre=mouth, info=dict(self.info))


def tracker_confidence(fraction: float) -> float:
    """The inlier fraction as a confidence in [0, 1]: :data:`MIN_INLIER_FRACTION` -> 0.75."""
    f = float(np.clip(fraction, 0.0, 1.0))
    lim = MIN_INLIER_FRACTION
    return 0.75 * f / lim if f < lim else 0.75 + 0.25 * (f - lim) / (1.0 - lim)
