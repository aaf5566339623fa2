"""Landmark files another tool wrote, read into :class:`~toolkit.ingest.points.FacePoints`
(one row per video frame). Two formats, told apart by the header:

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

All coordinates are complex numbers ``x + 1j * y``. Errors raise
:class:`~toolkit.ingest.points.IngestError`.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from toolkit.files import read_text
from toolkit.ingest.points import MIN_CONFIDENCE, FacePoints, IngestError

OPENFACE_EYES_LEFT = (36, 39)
OPENFACE_EYES_RIGHT = (42, 45)
OPENFACE_NOSE = tuple(range(27, 36))
#: Outer-lip points: left corner, right corner, top, bottom.
OPENFACE_LIPS = (48, 54, 51, 57)
OPENFACE_REQUIRED = ("confidence", "success")

NAMED_LIPS = ("mouth_left", "mouth_right", "mouth_top", "mouth_bottom")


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
    text = read_text(path, "landmarks file", IngestError)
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
            "toolkit.ingest.landmark_files for both formats"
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
                    "toolkit.ingest.landmark_files for the optional columns)",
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
