"""The pose of a mouth in a frame (``/background/mouth`` of the database): where a normalised
mouth image sits in a full frame, as a similarity transform.

A pose is the row ``(cx, cy, scale, angle)``: the centre of the mouth image in frame pixels,
frame pixels per mouth-image pixel, and the rotation in radians, counter-clockwise *as seen
on the screen* (the sense of ``cv2.getRotationMatrix2D``; y points down). Pixel ``(i, j)``
(column, row) has its centre at ``(x, y) = (i, j)``, so an ``h x w`` mouth image has its
centre at ``n0 = ((w - 1) / 2, (h - 1) / 2)``. Mouth pixel ``(u, v)`` lands at::

    x = cx + scale * ( cos(angle) * (u - u0) + sin(angle) * (v - v0))
    y = cy + scale * (-sin(angle) * (u - u0) + cos(angle) * (v - v0))

Ingest cuts mouths out of frames with the inverse of this map, the renderer pastes them
back with it and the built-in speaker draws its face with it: all three use
:func:`pose_matrix`, so a mouth cut out and pasted back lands where it came from.
In complex numbers (``z = x + 1j * y``) the map is ``z = c + scale * exp(-1j * angle) *
(n - n0)``, which :func:`to_image` and :func:`to_normalised` apply to points.
"""

from __future__ import annotations

import numpy as np


def _centre(shape) -> tuple[float, float]:
    """``(u0, v0)`` of a mouth image of side ``shape`` (int) or shape ``(h, w, ...)``."""
    if np.ndim(shape) == 0:
        h = w = int(shape)
    else:
        h, w = (int(v) for v in tuple(shape)[:2])
    return (w - 1) / 2.0, (h - 1) / 2.0


def pose_matrix(pose, shape) -> np.ndarray:
    """The 2x3 affine matrix sending mouth-image pixels to frame pixels.

    Parameters
    ----------
    pose : array of shape (4,) or (n, 4)
        ``(cx, cy, scale, angle)`` (see the module docstring).
    shape : int or tuple
        The mouth image's side (square images) or its shape ``(h, w[, channels])``.

    Returns
    -------
    ndarray of shape (2, 3), or (n, 2, 3) for n poses, float64
        ``M`` with ``frame = M[:, :2] @ (u, v) + M[:, 2]``; ``cv2.warpAffine(mouth, M, (W,
        H))`` pastes a mouth, and the same ``M`` with ``cv2.WARP_INVERSE_MAP`` cuts one out.
    """
    pose = np.asarray(pose, dtype=float)
    if pose.shape[-1:] != (4,):
        raise ValueError(f"a pose is (cx, cy, scale, angle), got shape {pose.shape}")
    u0, v0 = _centre(shape)
    cx, cy, s, a = np.moveaxis(pose, -1, 0)
    c, sn = s * np.cos(a), s * np.sin(a)
    m = np.empty(pose.shape[:-1] + (2, 3))
    # image y points down, so a counter-clockwise turn on screen is [[c, s], [-s, c]]
    m[..., 0, 0], m[..., 0, 1] = c, sn
    m[..., 1, 0], m[..., 1, 1] = -sn, c
    m[..., 0, 2] = cx - c * u0 - sn * v0
    m[..., 1, 2] = cy + sn * u0 - c * v0
    return m


def to_image(n, pose, shape):
    """Mouth-image points (complex ``u + 1j * v``, any shape) -> frame points (complex)."""
    cx, cy, s, a = (float(v) for v in pose)
    u0, v0 = _centre(shape)
    return complex(cx, cy) + s * np.exp(-1j * a) * (np.asarray(n) - complex(u0, v0))


def to_normalised(z, pose, shape):
    """Frame points (complex, any shape) -> mouth-image points (complex); inverse of
    :func:`to_image`."""
    cx, cy, s, a = (float(v) for v in pose)
    u0, v0 = _centre(shape)
    return (np.asarray(z) - complex(cx, cy)) / (s * np.exp(-1j * a)) + complex(u0, v0)
