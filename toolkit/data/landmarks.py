"""The 68-point facial landmark scheme (iBUG 300-W, as dlib and OpenFace number it) and the
20 mouth points of it that a database keeps per sample (``/landmarks``).

Point numbers are 0-based, as dlib and OpenFace write them: 0-16 jaw, 17-26 eyebrows, 27-35
nose (27-30 the bridge down to the tip, 31-35 the base), 36-41 image-left eye (36 its outer,
39 its inner corner), 42-47 image-right eye (42 inner, 45 outer corner), 48-59 the outer lip
contour, 60-67 the inner one. "Left" and "right" are the image's: the speaker's right eye is
the image-left one. Both lip contours run clockwise on the screen, starting at the
image-left corner:

=====  ===========================  =====  ===========================
point  where                        point  where
=====  ===========================  =====  ===========================
48     outer left corner            60     inner left corner
49-50  upper lip, outer, left half  61     upper lip, inner, left
51     upper lip, outer, midline    62     upper lip, inner, midline
52-53  upper lip, outer, right      63     upper lip, inner, right
54     outer right corner           64     inner right corner
55-56  lower lip, outer, right      65     lower lip, inner, right
57     lower lip, outer, midline    66     lower lip, inner, midline
58-59  lower lip, outer, left       67     lower lip, inner, left
=====  ===========================  =====  ===========================

Row ``k`` of a database's ``(n, 20, 2)`` mouth landmarks is point ``48 + k``.
"""

from __future__ import annotations

import numpy as np

#: Points of the full scheme.
N_POINTS = 68
#: The mouth points a database keeps, in this order (row k is point 48 + k).
MOUTH_POINTS = tuple(range(48, 68))
N_MOUTH = len(MOUTH_POINTS)
#: Eye corners: image-left eye outer and inner, image-right eye inner and outer.
EYE_CORNERS_LEFT = (36, 39)
EYE_CORNERS_RIGHT = (42, 45)
#: The nose, bridge and base (rigid with the head).
NOSE = tuple(range(27, 36))
NOSE_TIP = 30
#: Outer lip contour: left corner, right corner, top and bottom at the midline.
OUTER_LIPS = (48, 54, 51, 57)
#: Pairs of inner-lip points facing each other across the opening (upper, lower).
INNER_PAIRS = ((61, 67), (62, 66), (63, 65))


def mouth_row(point: int) -> int:
    """Row of scheme point ``point`` (48-67) in a ``(n, 20, 2)`` mouth-landmark array."""
    if point not in MOUTH_POINTS:
        raise ValueError(f"point {point} is not a mouth point (48-67)")
    return point - MOUTH_POINTS[0]


def inner_gap(mouth) -> np.ndarray:
    """Opening of the lips: mean distance of the facing inner-lip points (61-67, 62-66, 63-65).

    Parameters
    ----------
    mouth : ndarray of shape (n, 20, 2)
        Mouth landmarks (rows 48-67).

    Returns
    -------
    ndarray of shape (n,)
        In the landmarks' units; NaN where a point is NaN.
    """
    m = np.asarray(mouth, float)
    d = [np.linalg.norm(m[:, mouth_row(a)] - m[:, mouth_row(b)], axis=1) for a, b in INNER_PAIRS]
    return np.mean(d, axis=0)


def mouth_width(mouth) -> np.ndarray:
    """Distance between the outer lip corners 48 and 54, shape (n,)."""
    m = np.asarray(mouth, float)
    return np.linalg.norm(m[:, mouth_row(54)] - m[:, mouth_row(48)], axis=1)
