"""Landmark files another tool wrote, read into :class:`~toolkit.ingest.points.Landmarks`
(68-point scheme, one row per video frame). Two formats, told apart by the header
(:func:`sniff_landmark_file`); the landmark sources ``openface-csv`` and ``points-csv`` are
these readers:

* **OpenFace 2.0** ``FeatureExtraction`` CSV: columns ``frame, face_id, timestamp,
  confidence, success, x_0..x_67, y_0..y_67`` (header names may carry leading spaces, as
  OpenFace writes them; other columns are ignored): all 68 points. A frame is *failed* when
  ``success`` is 0 (its points are NaN: OpenFace writes zeros there; ingest also drops
  frames whose ``confidence`` is below its threshold).
  When a frame has several faces, the most confident row is used.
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

  In the 68-point scheme an eye centre is given as both corners of that eye (36 and 39,
  42 and 45: their midpoint is the eye's centre), the nose tip as point 30, and the mouth
  points as 48 (left), 54 (right), 51 (top), 57 (bottom); the other points are NaN. An empty
  or NaN coordinate makes ingest drop the frame. Pixel coordinates, x to the right, y down,
  origin at the top-left pixel's centre. Without lip points the mouth centre is taken 0.95
  inter-ocular distances below the eye midpoint and the geometry is measured from the
  images (:func:`toolkit.ingest.pose.image_geometry`).

Errors raise :class:`~toolkit.ingest.points.IngestError`.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from toolkit.data.landmarks import (
    EYE_CORNERS_LEFT,
    EYE_CORNERS_RIGHT,
    N_POINTS,
    NOSE_TIP,
)
from toolkit.files import read_text
from toolkit.ingest.points import IngestError, Landmarks

OPENFACE_REQUIRED = ("confidence", "success")
NAMED_LIPS = ("mouth_left", "mouth_right", "mouth_top", "mouth_bottom")
#: Scheme points of the named points (an eye centre fills both corners of its eye).
NAMED_POINTS = {"left_eye": EYE_CORNERS_LEFT, "right_eye": EYE_CORNERS_RIGHT,
                "nose": (NOSE_TIP,), "mouth_left": (48,), "mouth_right": (54,),
                "mouth_top": (51,), "mouth_bottom": (57,)}


# --------------------------------------------------------------------------------------
def _lines(text: str):
    """The lines of ``text``, ends kept, one at a time."""
    start = 0
    while start < len(text):
        end = text.find("\n", start)
        end = len(text) if end < 0 else end + 1
        yield text[start:end]
        start = end


class _Body:
    """The body rows of a CSV as floats, one row per line (NaN where empty or ``nan``), so
    a long recording's file costs 8 bytes a cell, not a Python string each. The first cell
    of each column that is not a number is kept to be reported if that column is used."""

    def __init__(self, values: np.ndarray, bad: dict):
        self.values, self.bad = values, bad

    def __len__(self) -> int:
        return len(self.values)


def _rows(path):
    """Header (stripped names) and body rows (:class:`_Body`) of a CSV, every row as long as
    the header."""
    path = Path(path)
    text = read_text(path, "landmarks file", IngestError)
    # line by line from the text itself: a StringIO of it would hold 4 bytes a character
    reader = csv.reader(_lines(text), skipinitialspace=True)
    header = None
    values = None
    bad: dict = {}
    n = 0
    for r in reader:
        if not r or not any(c.strip() for c in r):
            continue
        if header is None:
            header = [h.strip() for h in r]
            values = np.empty((max(1, text.count("\n")), len(header)))
            continue
        if len(r) != len(header):
            raise IngestError(f"{path}, line {n + 2}: {len(r)} values but the header has "
                              f"{len(header)} columns")
        if n == len(values):
            values = np.concatenate([values, np.empty_like(values)])
        row = values[n]
        for j, c in enumerate(r):
            v = c.strip()
            if v == "" or v.lower() == "nan":
                row[j] = np.nan
                continue
            try:
                row[j] = float(v)
            except ValueError:
                row[j] = np.nan
                bad.setdefault(j, (n, v))
        n += 1
    if header is None:
        raise IngestError(f"{path}: the landmarks file is empty; expected a header line and one "
                          "row per video frame")
    del text
    return header, _Body(values[:n], bad)


def _format_of(path, header) -> str:
    col = set(header)
    if any(h.startswith("x_") for h in header) or "face_id" in col:
        return "openface-csv"
    if "left_eye_x" in col or "right_eye_x" in col:
        return "points-csv"
    raise IngestError(
        f"{path}: not a landmarks file this toolkit reads: the header has neither OpenFace's "
        "x_0..x_67, y_0..y_67 columns nor the named-point columns left_eye_x, left_eye_y, "
        f"right_eye_x, right_eye_y (found {', '.join(header[:8])}...); see "
        "toolkit.ingest.landmark_files for both formats"
    )


def sniff_landmark_file(path) -> str:
    """``'openface-csv'`` or ``'points-csv'``: the format of a landmarks CSV, by its header."""
    header, _ = _rows(path)
    return _format_of(path, header)


def read_landmarks(path) -> Landmarks:
    """Read an OpenFace 2.0 CSV or a named-points CSV (told apart by the header).

    Returns
    -------
    Landmarks
        One entry per CSV frame, in frame order; ``source`` is ``'openface-csv'`` or
        ``'points-csv'``.
    """
    header, _ = _rows(path)
    if _format_of(path, header) == "openface-csv":
        return read_openface_csv(path)
    return read_points_csv(path)


def read_openface_csv(path) -> Landmarks:
    """Read an OpenFace 2.0 ``FeatureExtraction`` CSV (see the module docstring)."""
    path = Path(path)
    header, body = _rows(path)
    col = {h: i for i, h in enumerate(header)}
    names = ["frame"] + list(OPENFACE_REQUIRED) + [f"x_{i}" for i in range(N_POINTS)] + \
        [f"y_{i}" for i in range(N_POINTS)]
    _missing(path, col, names, "OpenFace")
    frame = _column(path, col, body, "frame")
    conf = _column(path, col, body, "confidence")
    succ = _column(path, col, body, "success")
    xs = np.stack([_column(path, col, body, f"x_{i}") for i in range(N_POINTS)], axis=1)
    ys = np.stack([_column(path, col, body, f"y_{i}") for i in range(N_POINTS)], axis=1)
    _check_confidence(path, conf)
    # Several faces per frame: keep the most confident row of each frame.
    order = np.lexsort((-np.nan_to_num(conf, nan=-1.0), frame))
    f_sorted = frame[order]
    keep = order[np.r_[True, f_sorted[1:] != f_sorted[:-1]]]
    _check_consecutive(path, frame[keep])
    pts = np.stack([xs[keep], ys[keep]], axis=2)
    conf, succ = conf[keep], succ[keep]
    failed = np.isfinite(succ) & (succ == 0)
    pts[failed] = np.nan  # OpenFace writes zeros where it found no face
    reasons = ["tracker reports no success" if f else "" for f in failed]
    lm = Landmarks(points=pts, confidence=np.nan_to_num(conf, nan=0.0),
                   reasons=_no_points(pts, reasons), source="openface-csv", path=str(path),
                   info={"faces_per_frame_max":
                         int(np.max(np.unique(frame, return_counts=True)[1]))})
    _check_eye_order(lm, path)
    return lm


def read_points_csv(path) -> Landmarks:
    """Read a named-points CSV (see the module docstring for its columns)."""
    path = Path(path)
    header, body = _rows(path)
    col = {h: i for i, h in enumerate(header)}
    _missing(path, col, ["left_eye_x", "left_eye_y", "right_eye_x", "right_eye_y"],
             "named-points")
    frame = _column(path, col, body, "frame") if "frame" in col else None
    if frame is not None:
        order = np.argsort(frame, kind="stable")
        _check_consecutive(path, frame[order])
    else:
        order = np.arange(len(body))
    if "nose_x" in col or "nose_y" in col:
        _missing(path, col, ["nose_x", "nose_y"], "named-points")
    lip_cols = [f"{n}_{a}" for n in NAMED_LIPS for a in "xy"]
    present = [c for c in lip_cols if c in col]
    if present and len(present) != len(lip_cols):
        _missing(path, col, lip_cols, "named-points")
    n = len(body)
    pts = np.full((n, N_POINTS, 2), np.nan)
    for name, where in NAMED_POINTS.items():
        if f"{name}_x" not in col:
            continue
        xy = np.stack([_column(path, col, body, f"{name}_{a}")[order] for a in "xy"], axis=1)
        for j in where:
            pts[:, j] = xy
    conf = _column(path, col, body, "confidence")[order] if "confidence" in col else np.ones(n)
    succ = _column(path, col, body, "success")[order] if "success" in col else np.ones(n)
    _check_confidence(path, conf)
    reasons = ["tracker reports no success" if (np.isfinite(s) and s == 0) else ""
               for s in succ]
    lm = Landmarks(points=pts, confidence=np.nan_to_num(conf, nan=0.0),
                   reasons=_no_points(pts, reasons), source="points-csv", path=str(path))
    _check_eye_order(lm, path)
    return lm


def _no_points(pts, reasons):
    """A row without a single coordinate says so (a frame without a face gives a reason)."""
    empty = np.all(np.isnan(pts), axis=(1, 2))
    return [r or ("missing eye/nose points" if e else "") for r, e in zip(reasons, empty)]


def _check_confidence(path, conf):
    bad = np.flatnonzero(np.isfinite(conf) & ((conf < 0) | (conf > 1)))
    if bad.size:
        raise IngestError(f"{path}, line {bad[0] + 2}, column 'confidence': {conf[bad[0]]:g} is "
                          "outside 0..1")


def _column(path, col, body, name):
    """Column ``name`` as floats (NaN where empty); None when the header lacks it."""
    if name not in col:
        return None
    j = col[name]
    if j in body.bad:
        i, v = body.bad[j]
        raise IngestError(f"{path}, line {i + 2}, column {name!r}: expected a number, got "
                          f"{v!r}")
    return body.values[:, j].copy()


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


def _check_consecutive(path, frames):
    if len(frames) and np.any(np.diff(frames) != 1):
        k = int(np.flatnonzero(np.diff(frames) != 1)[0])
        raise IngestError(
            f"{path}: frame numbers must be consecutive (one row per video frame), but frame "
            f"{frames[k]:g} is followed by {frames[k + 1]:g}"
        )


def _check_eye_order(lm: Landmarks, path):
    left = lm.points[:, list(EYE_CORNERS_LEFT), 0].mean(axis=1)
    right = lm.points[:, list(EYE_CORNERS_RIGHT), 0].mean(axis=1)
    both = np.isfinite(left) & np.isfinite(right) & lm.found
    if both.any() and np.median(right[both] - left[both]) <= 0:
        raise IngestError(
            f"{path}: the left eye is to the right of the right eye in most frames; 'left' and "
            "'right' mean the image's left and right (the speaker's right eye is the image-left "
            "one): swap the columns"
        )
