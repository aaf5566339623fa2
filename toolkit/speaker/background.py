"""The built-in speaker's background sequence: a full face with natural head motion and blinks.

The renderer of animations pastes selected mouth samples into these frames. The face is drawn
with the same polygon painter as the mouths; its mouth region shows the neutral closed mouth,
drawn from the very mouth model of the samples through the stored similarity pose, so a
mouth sample warped with ``background_mouth[i]`` (see :func:`toolkit.data.pose.pose_matrix`)
lands exactly on the face's own mouth.

Layout, in units of the frame size ``F = 4 * size``: the mouth image (``0.4 F`` across, so a
base scale of 1.6 background pixels per mouth pixel) is centred at ``(0.5, 0.66)``; the head
turns about a pivot at the neck, ``(0.5, 0.62)``. Head motion is a sum of slow sinusoids
(0.05-0.5 Hz) plus a little smooth noise in translation, rotation (about 2 degrees) and
scale (about 1.5 %); blinks come every 1.5-6 s and last about 0.25 s.
"""

from __future__ import annotations

import numpy as np

from toolkit.data.pose import pose_matrix
from toolkit.speaker.articulation import NEUTRAL
from toolkit.speaker.render import SKIN, mouth_layers, paint

MOUTH_CENTRE = (0.5, 0.66)
PIVOT = (0.5, 0.62)
MOUTH_SPAN = 0.4            # mouth image width as a fraction of the frame
SUPERSAMPLE = 2
HAIR = np.array([58.0, 40.0, 30.0])
BROW = np.array([70.0, 50.0, 38.0])
EYE_WHITE = np.array([236.0, 232.0, 226.0])
IRIS = np.array([84.0, 62.0, 44.0])
PUPIL = np.array([18.0, 14.0, 14.0])
SHIRT = np.array([58.0, 78.0, 118.0])
BACKDROP = (np.array([150.0, 160.0, 172.0]), np.array([112.0, 120.0, 134.0]))


def _ellipse(cx, cy, ax, ay, m=40, a0=0.0, a1=2 * np.pi):
    t = np.linspace(a0, a1, m, endpoint=(a1 - a0) < 2 * np.pi - 1e-9)
    return np.stack([cx + ax * np.cos(t), cy + ay * np.sin(t)], axis=-1)


def _smooth_motion(n, fps, rng, amplitude, freqs=(0.05, 0.5)):
    """A sum of three slow sinusoids plus smoothed noise, shape (n,), about +-amplitude."""
    t = np.arange(n) / fps
    x = np.zeros(n)
    for _ in range(3):
        f = rng.uniform(*freqs)
        x += rng.uniform(0.3, 1.0) * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
    noise = rng.normal(0, 1, n)
    k = max(1, int(fps * 0.4))
    noise = np.convolve(noise, np.ones(k) / k, mode="same") * np.sqrt(k) * 0.15
    x = x + noise
    return amplitude * x / max(np.abs(x).max(), 1e-9)


def blink_track(n, fps, rng) -> np.ndarray:
    """Eyelid closure per frame (0 open, 1 shut), shape (n,)."""
    closed = np.zeros(n)
    t = np.arange(n) / fps
    at = rng.uniform(0.5, 2.0)
    while at < t[-1] + 1:
        tau = t - at
        # Fast closing (80 ms), a short hold (40 ms), slower opening (130 ms).
        shape = np.where(tau < 0, 0.0,
                         np.where(tau < 0.08, tau / 0.08,
                                  np.where(tau < 0.12, 1.0,
                                           np.clip(1 - (tau - 0.12) / 0.13, 0, 1))))
        closed = np.maximum(closed, shape)
        at += 1.5 + rng.exponential(2.5)
    return closed


def head_motion(n, fps, rng) -> np.ndarray:
    """Head pose per frame: ``(tx, ty, scale, angle)`` in frame units, factor, radians."""
    return np.stack([_smooth_motion(n, fps, rng, 0.014), _smooth_motion(n, fps, rng, 0.009),
                     1.0 + _smooth_motion(n, fps, rng, 0.015),
                     np.deg2rad(_smooth_motion(n, fps, rng, 2.2))], axis=1)


def _face_layers(n, blink, gaze):
    """Polygons of the face (relative frame units), as :func:`mouth_layers` returns them."""
    skin = SKIN
    layers = []

    def still(points, colour, thick=0, kind="fill"):
        layers.append((kind, np.broadcast_to(points, (n,) + points.shape),
                       np.broadcast_to(colour, (n, 3)), thick))

    still(_ellipse(0.5, 0.43, 0.31, 0.40), HAIR)
    still(np.array([[0.40, 0.70], [0.60, 0.70], [0.61, 1.05], [0.39, 1.05]]), skin * 0.88)
    still(np.array([[0.05, 1.05], [0.16, 0.90], [0.40, 0.86], [0.5, 0.9], [0.60, 0.86],
                    [0.84, 0.90], [0.95, 1.05]]), SHIRT)
    for side in (-1, 1):
        still(_ellipse(0.5 + side * 0.272, 0.43, 0.032, 0.062), skin * 0.93)
    t = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    jaw = 1 - 0.2 * np.clip(np.sin(t), 0, 1) ** 2   # narrower towards the chin
    face = np.stack([0.5 + 0.275 * np.cos(t) * jaw, 0.47 + 0.37 * np.sin(t)], -1)
    still(face, skin)
    for side in (-1, 1):
        still(_ellipse(0.5 + side * 0.165, 0.56, 0.055, 0.032), skin * np.array([1.03, 0.95, 0.97]))
    top = _ellipse(0.5, 0.43, 0.31, 0.40, 30, np.pi, 2 * np.pi)
    xs = np.linspace(0.78, 0.22, 30)
    hairline = np.stack([xs, 0.19 + 0.03 * np.cos((xs - 0.5) * 9) + 0.35 * (xs - 0.5) ** 2], -1)
    still(np.concatenate([top, hairline]), HAIR)
    for side in (-1, 1):
        xb = 0.5 + side * np.linspace(0.05, 0.165, 8)
        still(np.stack([xb, 0.305 - 0.012 * np.sin(np.linspace(0.3, np.pi, 8))], -1), BROW,
              3.0, "line")
    for side in (-1, 1):
        ex, ey = 0.5 + side * 0.11, 0.35
        still(_ellipse(ex, ey, 0.045, 0.018), EYE_WHITE)
        gx = ex + gaze[:, 0]
        gy = ey + gaze[:, 1]
        ring = np.stack([np.cos(t[::3]), np.sin(t[::3])], -1)
        layers.append(("fill", np.stack([gx, gy], -1)[:, None] + 0.016 * ring[None],
                       np.broadcast_to(IRIS, (n, 3)), 0))
        layers.append(("fill", np.stack([gx, gy], -1)[:, None] + 0.0075 * ring[None],
                       np.broadcast_to(PUPIL, (n, 3)), 0))
        # Upper eyelid: from above the eye down to the blink level.
        x = ex + 0.05 * np.linspace(-1, 1, 21)
        arc = np.sqrt(np.clip(1 - ((x - ex) / 0.05) ** 2, 0, 1))
        above = ey - 0.03 * arc - 0.004
        upper, lower = ey - 0.018 * arc, ey + 0.018 * arc
        level = 0.12 + 0.88 * blink
        edge = upper[None] + level[:, None] * (lower - upper)[None]
        lid = np.concatenate([np.broadcast_to(np.stack([x, above], -1), (n, 21, 2)),
                              np.stack([np.broadcast_to(x[::-1], (n, 21)), edge[:, ::-1]], -1)],
                             1)
        layers.append(("fill", lid, np.broadcast_to(skin * 0.96, (n, 3)), 0))
        layers.append(("line", np.stack([np.broadcast_to(x, (n, 21)), edge], -1),
                       np.broadcast_to(BROW * 0.6, (n, 3)), 1.5))
        still(np.stack([x, above - 0.004], -1), skin * 0.88, 1.0, "line")
    for side in (-1, 1):
        still(np.array([[0.5 + side * 0.03, 0.37], [0.5 + side * 0.038, 0.44],
                        [0.5 + side * 0.05, 0.49]]), skin * 0.9, 1.5, "line")
    still(_ellipse(0.5, 0.478, 0.042, 0.028), skin * 1.03)
    return layers


def render_background(n_frames: int, size: int, fps: float, rng):
    """The background face sequence and the pose of the mouth in every frame.

    Parameters
    ----------
    n_frames : int
    size : int
        Mouth image size; the frames are ``4 * size`` pixels square.
    fps : float
    rng : numpy.random.Generator

    Returns
    -------
    frames : ndarray of shape (n_frames, 4*size, 4*size, 3), uint8, RGB
    mouth : ndarray of shape (n_frames, 4), float32
        ``(cx, cy, scale, angle)`` of the normalised mouth image in each frame (see
        :mod:`toolkit.data.pose`).
    """
    import cv2

    F = 4 * size
    k = SUPERSAMPLE
    head = head_motion(n_frames, fps, rng)
    blink = blink_track(n_frames, fps, rng)
    gaze = np.stack([_smooth_motion(n_frames, fps, rng, 0.006, (0.05, 0.2)),
                     _smooth_motion(n_frames, fps, rng, 0.003, (0.05, 0.2))], 1)

    # Head transform of frame points: x' = pivot + t + s R(a) (x - pivot), in pixels.
    pivot = np.array(PIVOT) * F - 0.5
    t = head[:, :2] * F
    s, a = head[:, 2], head[:, 3]

    def image_pose(centre_px, base_scale):
        d = centre_px - pivot
        rx = np.cos(a) * d[0] + np.sin(a) * d[1]
        ry = -np.sin(a) * d[0] + np.cos(a) * d[1]
        return np.stack([pivot[0] + t[:, 0] + s * rx, pivot[1] + t[:, 1] + s * ry,
                         s * base_scale, a], 1)

    face_pose = image_pose(np.full(2, (F - 1) / 2.0), 1.0)
    mouth_pose = image_pose(np.array(MOUTH_CENTRE) * F - 0.5, MOUTH_SPAN * F / size)

    r = (np.arange(k * F) + 0.5) / (k * F)
    grad = BACKDROP[0][None, :] + (BACKDROP[1] - BACKDROP[0])[None, :] * r[:, None]
    backdrop = np.broadcast_to(grad[:, None, :], (k * F, k * F, 3)).astype(np.uint8)

    # The two painters run in lock step: each face canvas gets its mouth straight away.
    faces = paint(lambda i: backdrop.copy(), _face_layers(n_frames, blink, gaze),
                  pose_matrix(face_pose, F), F, k)
    neutral = np.tile(NEUTRAL, (n_frames, 1))
    frames = np.empty((n_frames, F, F, 3), np.uint8)
    for i, img in paint(lambda i: next(faces)[1], mouth_layers(neutral),
                        pose_matrix(mouth_pose, size), size, k):
        frames[i] = cv2.resize(img, (F, F), interpolation=cv2.INTER_AREA)
    noise = rng.standard_normal(frames.shape, np.float32) * 1.5
    frames = np.clip(np.rint(frames + noise), 0, 255).astype(np.uint8)
    return frames, mouth_pose.astype(np.float32)
