"""Head pose and mouth normalisation for `toolkit ingest`: points in, similarity transforms out.

The job of this module is geometry only (arrays in, arrays out, no I/O):

1. **Head pose.** Every frame's stable facial points (eye corners or centres, nose) are fitted
   with a least-squares similarity transform (Umeyama / Procrustes) to one *template* of the
   sequence: the generalised-Procrustes mean shape, expressed in the *face frame*, whose
   origin is the midpoint of the eye centres, whose x axis is the eye line (image-left eye to
   image-right eye), whose y axis points down (like image rows) and whose unit is the
   inter-ocular distance (IOD). A frame's pose is the transform face frame -> image.
2. **Mouth frame.** The mouth centre is a fixed point of the face frame (the median, over the
   sequence, of the centre of the outer lip points when there are lip points, else a default
   offset below the eyes), so the crop moves rigidly with the head and the lips move inside it.
3. **Normalised image.** Pixel ``n`` of the ``size x size`` mouth image shows the face-frame
   point ``m + (n - n0) / D`` with ``n0 = ((size - 1) / 2, (size - 1) / 2)`` (the image centre,
   in OpenCV's pixel-centre convention) and ``D = iod_fraction * size`` mouth-image pixels per
   IOD. Every crop therefore has the mouth centre at the image centre, the eye line
   horizontal and the same scale.
4. **Smoothing.** The pose parameters ``(cx, cy, log scale, angle)`` are interpolated across
   failed frames and smoothed with a Gaussian over time, so that landmark noise does not make
   the crops jitter.

A pose is stored as the row ``(cx, cy, scale, angle)`` of ``Database.background_mouth``
(:mod:`toolkit.data.pose` defines it and maps points and pixels with it); the mouth images
are cut out with the inverse of :func:`toolkit.data.pose.pose_matrix`, so a renderer that
pastes them back with it puts every mouth where it came from.

Points are handled as complex numbers ``x + 1j * y`` (image coordinates, y down): a similarity
transform is then ``z -> c * z + t`` with complex ``c``.
"""

from __future__ import annotations

import numpy as np

from toolkit.data.pose import pose_matrix, to_normalised

#: Default mouth-image pixels per inter-ocular distance, as a fraction of the image size:
#: a 64-pixel crop spans 1.43 IOD, which holds the lips (about 0.8-0.9 IOD wide), the
#: nostrils' lower edge and the chin's upper part.
IOD_FRACTION = 0.7
#: Where the mouth centre sits below the eye midpoint, in IOD, when no lip points are known
#: (adult faces: 0.9-1.1; the astronaut photograph measures 0.9).
DEFAULT_MOUTH_DROP = 0.95


# --------------------------------------------------------------------------------------
# Similarity fits
# --------------------------------------------------------------------------------------
def fit_similarity(src, dst):
    """Least-squares similarity ``dst ~ c * src + t`` (no reflection), in complex form.

    Parameters
    ----------
    src, dst : complex ndarray of shape (k,)
        Corresponding points; entries that are NaN in either are ignored.

    Returns
    -------
    c, t : complex
        Scale-rotation and translation; NaN when fewer than two valid pairs.
    """
    src = np.asarray(src, complex)
    dst = np.asarray(dst, complex)
    ok = np.isfinite(src) & np.isfinite(dst)
    if ok.sum() < 2:
        return complex(np.nan, np.nan), complex(np.nan, np.nan)
    s, d = src[ok], dst[ok]
    ms, md = s.mean(), d.mean()
    s0, d0 = s - ms, d - md
    den = np.sum(np.abs(s0) ** 2)
    if den <= 1e-12:
        return complex(np.nan, np.nan), complex(np.nan, np.nan)
    c = np.sum(np.conj(s0) * d0) / den
    return complex(c), complex(md - c * ms)


def face_template(points, good, left_idx, right_idx, iterations: int = 3):
    """Generalised-Procrustes mean shape of the stable points, in the face frame.

    Parameters
    ----------
    points : complex ndarray of shape (n_frames, k)
        Stable points of every frame (NaN where unknown).
    good : bool ndarray of shape (n_frames,)
        Frames to use.
    left_idx, right_idx : sequence of int
        Columns whose mean is the image-left / image-right eye centre.

    Returns
    -------
    template : complex ndarray of shape (k,)
        Eye centres at ``-0.5`` and ``+0.5`` (IOD units), y down.
    """
    idx = np.flatnonzero(good)
    if idx.size == 0:
        raise ValueError("no good frame to build the face template from")
    tpl = _to_face_frame(points[idx[0]], left_idx, right_idx)
    for _ in range(iterations):
        aligned = []
        for i in idx:
            c, t = fit_similarity(points[i], tpl)
            if np.isfinite(c):
                aligned.append(c * points[i] + t)
        mean = np.nanmean(np.array(aligned), axis=0)
        tpl = _to_face_frame(mean, left_idx, right_idx)
    return tpl


def _to_face_frame(shape, left_idx, right_idx):
    left = np.nanmean(shape[list(left_idx)])
    right = np.nanmean(shape[list(right_idx)])
    e = right - left
    # z -> (z - mid) / e puts the eyes at -0.5 and +0.5 on the real axis.
    return (shape - (left + right) / 2) / e


def fit_poses(points, good, template):
    """Per-frame transform face frame -> image.

    Parameters
    ----------
    points : complex ndarray of shape (n_frames, k)
    good : bool ndarray of shape (n_frames,)
    template : complex ndarray of shape (k,)

    Returns
    -------
    c, t : complex ndarray of shape (n_frames,)
        ``image = c * face + t``; NaN for frames that are not good.
    residual : ndarray of shape (n_frames,)
        RMS distance (image pixels) between the points and the fitted template.
    """
    n = len(points)
    c = np.full(n, np.nan, complex)
    t = np.full(n, np.nan, complex)
    res = np.full(n, np.nan)
    for i in np.flatnonzero(good):
        ci, ti = fit_similarity(template, points[i])
        c[i], t[i] = ci, ti
        if np.isfinite(ci):
            d = points[i] - (ci * template + ti)
            res[i] = float(np.sqrt(np.nanmean(np.abs(d) ** 2)))
    return c, t, res


# --------------------------------------------------------------------------------------
# Poses as (cx, cy, scale, angle)
# --------------------------------------------------------------------------------------
def mouth_poses(c, t, mouth, size: int, iod_fraction: float = IOD_FRACTION):
    """Mouth pose rows ``(cx, cy, scale, angle)`` from face-frame transforms.

    Parameters
    ----------
    c, t : complex ndarray of shape (n_frames,)
        Transform face frame -> image of every frame.
    mouth : complex
        Mouth centre in the face frame.
    size : int
        Side of the normalised mouth image.

    Returns
    -------
    ndarray of shape (n_frames, 4)
    """
    d = iod_fraction * size
    centre = c * mouth + t
    return np.stack([centre.real, centre.imag, np.abs(c) / d, -np.angle(c)], axis=1)


def smooth_poses(poses, known, sigma: float = 1.0):
    """Interpolate poses across unknown frames, then smooth them over time.

    Parameters
    ----------
    poses : ndarray of shape (n_frames, 4)
        ``(cx, cy, scale, angle)``; rows where ``known`` is False are ignored.
    known : bool ndarray of shape (n_frames,)
    sigma : float
        Standard deviation of the Gaussian, in frames; 0 switches smoothing off.

    Returns
    -------
    ndarray of shape (n_frames, 4)
        Frames before the first / after the last known one take its pose.

    Notes
    -----
    The scale is smoothed in log space and the angle after unwrapping, so that the filter
    is the same for zooming in and out and never averages across the +-pi seam.
    """
    poses = np.asarray(poses, float)
    n = len(poses)
    idx = np.flatnonzero(known)
    if idx.size == 0:
        return np.full_like(poses, np.nan)
    p = poses[idx].copy()
    p[:, 2] = np.log(p[:, 2])
    p[:, 3] = np.unwrap(p[:, 3])
    frames = np.arange(n)
    full = np.stack([np.interp(frames, idx, p[:, j]) for j in range(4)], axis=1)
    if sigma > 0 and n > 1:
        from scipy.ndimage import gaussian_filter1d

        # Odd reflection at both ends (2 x[0] - x[k]) keeps a head that is moving at the
        # first or last frame on its track; plain 'nearest' padding would pull those poses
        # back by about 0.4 sigma frames of motion.
        k = min(n - 1, int(np.ceil(4 * sigma)))
        padded = np.concatenate([2 * full[:1] - full[k:0:-1], full,
                                 2 * full[-1:] - full[-2:-k - 2:-1]])
        full = gaussian_filter1d(padded, sigma, axis=0, mode="nearest")[k:k + n]
    full[:, 2] = np.exp(full[:, 2])
    full[:, 3] = (full[:, 3] + np.pi) % (2 * np.pi) - np.pi
    return full


def usable_background(known, max_gap: int):
    """Frames whose pose is measured, or interpolated across a gap of at most ``max_gap``.

    Parameters
    ----------
    known : bool ndarray of shape (n_frames,)
    max_gap : int

    Returns
    -------
    bool ndarray of shape (n_frames,)
        Leading and trailing failed frames (no pose on one side) are never usable.
    """
    known = np.asarray(known, bool)
    out = known.copy()
    idx = np.flatnonzero(known)
    for a, b in zip(idx[:-1], idx[1:]):
        if 1 < b - a <= max_gap + 1:
            out[a + 1:b] = True
    return out


# --------------------------------------------------------------------------------------
# Cutting the mouth out
# --------------------------------------------------------------------------------------
def warp_mouth(frame, pose, size: int):
    """Cut the normalised mouth image of one frame.

    Parameters
    ----------
    frame : uint8 ndarray of shape (H, W, 3)
    pose : sequence of 4 floats
        ``(cx, cy, scale, angle)`` in this frame's pixels.
    size : int

    Returns
    -------
    uint8 ndarray of shape (size, size, 3)

    Notes
    -----
    When the crop shrinks the image (scale > 1) the region is low-pass filtered first
    (Gaussian, sigma = 0.5 * sqrt(scale**2 - 1) frame pixels), because bilinear sampling alone
    would alias fine texture into noise that differs from frame to frame. Only a box around
    the crop is filtered, so the cost does not grow with the frame size.
    """
    import cv2

    m = pose_matrix(pose, size)
    s = float(pose[2])
    corners = np.array([[0, 0, 1], [size - 1, 0, 1], [0, size - 1, 1], [size - 1, size - 1, 1]],
                       float) @ m.T
    pad = int(np.ceil(3 * s)) + 3
    h, w = frame.shape[:2]
    x0 = max(int(np.floor(corners[:, 0].min())) - pad, 0)
    y0 = max(int(np.floor(corners[:, 1].min())) - pad, 0)
    x1 = min(int(np.ceil(corners[:, 0].max())) + pad + 1, w)
    y1 = min(int(np.ceil(corners[:, 1].max())) + pad + 1, h)
    if x1 <= x0 or y1 <= y0:
        return np.zeros((size, size, 3), np.uint8)
    region = frame[y0:y1, x0:x1]
    if s > 1.0:
        sigma = 0.5 * np.sqrt(s * s - 1.0)
        region = cv2.GaussianBlur(region, (0, 0), sigma)
    m = m.copy()
    m[0, 2] -= x0
    m[1, 2] -= y0
    return cv2.warpAffine(np.ascontiguousarray(region), m, (size, size),
                          flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


# --------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------
def lip_geometry(lips, poses, size: int):
    """Mouth height and width in normalised pixels from outer-lip points.

    Parameters
    ----------
    lips : complex ndarray of shape (n_frames, 4)
        Left corner, right corner, top of the upper lip, bottom of the lower lip, in image
        pixels (OpenFace points 48, 54, 51, 57).
    poses : ndarray of shape (n_frames, 4)

    Returns
    -------
    ndarray of shape (n_frames, 2)
        ``(height, width)``: distance top-bottom and left-right in the normalised image.
    """
    out = np.full((len(lips), 2), np.nan)
    for i, (pts, pose) in enumerate(zip(lips, poses)):
        n = to_normalised(pts, pose, size)
        out[i] = abs(n[3] - n[2]), abs(n[1] - n[0])
    return out


def image_geometry(images, threshold: float = 3.0):
    """Mouth height and width measured from the normalised images (no lip landmarks).

    Method (skin-model segmentation): the normalisation puts the mouth at the image centre,
    so the outer band of every crop (``|v| > 0.3 size`` or ``|u| > 0.42 size``) is skin. A
    Gaussian model of the skin colour in CIE Lab (lightness at half weight, because shading
    varies more than hue) is fitted to that band over the whole sequence, every pixel gets
    its Mahalanobis distance to the skin, and pixels farther than ``threshold`` are
    "mouth": lips (redder), the cavity (darker), teeth (lighter). Inside the central
    window (``|u| < 0.46 size``, ``|v| < 0.3 size``) the width is the run of columns holding
    at least two mouth pixels that passes through (or nearest to) the centre column, gaps of
    up to ``size / 10`` bridged (thin mouth corners break away); the height is the same run
    over the rows of the middle third of the columns, gaps up to ``size / 20`` (so that the
    nostrils stay out). Projections, not connected regions, because teeth and thin corners
    fragment the mouth region.

    Limits: it needs lips that differ from the skin in colour or lightness; a closed mouth
    with pale lips can shrink to the lip line, and beards, lipstick, strong shadows
    (nasolabial folds, nostrils that touch the lips) or a crop whose band is not skin bias
    it. It measures a bounding box, not the anatomical outer lip contour, so its values are
    biased against landmark-based geometry (on the astronaut photograph's open smile, with
    the crop centred by landmarks: height 15.1 vs 15.2, width 39 +- 5 vs 40.3 pixels; on the
    built-in speaker's mouths: correlation 0.99 with the true height and width, height
    1.6 pixels too large). Its frame-to-frame changes are what it is good for.

    Parameters
    ----------
    images : uint8 ndarray of shape (n, size, size, 3)
        Normalised mouth images of one sequence (RGB).
    threshold : float
        Mahalanobis distance from the skin model above which a pixel is mouth.

    Returns
    -------
    ndarray of shape (n, 2)
        ``(height, width)`` in pixels; 0 where no region is found.
    """
    images = np.asarray(images, np.uint8)
    if len(images) == 0:
        return np.zeros((0, 2))
    return measure_mouths(images, skin_model([images], len(images)), threshold)


#: Skin pixels the colour model of :func:`skin_model` is fitted to, at most.
SKIN_PIXELS = 200_000


def _lab(images) -> np.ndarray:
    import cv2

    feat = np.stack([cv2.cvtColor(x, cv2.COLOR_RGB2LAB) for x in images]).astype(np.float32)
    feat[..., 0] *= 0.5
    return feat


def _frame_coords(h: int, w: int):
    yy, xx = np.mgrid[0:h, 0:w]
    return (xx - (w - 1) / 2) / w, (yy - (h - 1) / 2) / h


def skin_model(blocks, n: int):
    """The skin colour model of :func:`image_geometry`, fitted block by block.

    Parameters
    ----------
    blocks : iterable of uint8 ndarray (k, size, size, 3)
        The ``n`` normalised mouth images of a sequence, in order, in blocks of any size
        (so a long recording is never in memory whole); the result is the same as for the
        whole array at once.
    n : int
        Their total number.

    Returns
    -------
    (mean, inverse covariance) of the outer band's pixels in half-lightness CIE Lab,
    every k-th band pixel taking part when there are more than :data:`SKIN_PIXELS`.
    """
    picked, seen, step, per = [], 0, 1, None
    for block in blocks:
        block = np.asarray(block, np.uint8)
        if len(block) == 0:
            continue
        h, w = block.shape[1:3]
        u, v = _frame_coords(h, w)
        band = (np.abs(v) > 0.3) | (np.abs(u) > 0.42)
        if per is None:
            per = int(band.sum())
            total = per * n
            step = total // SKIN_PIXELS + 1 if total > SKIN_PIXELS else 1
        pix = _lab(block)[:, band].reshape(-1, 3)
        # the global indices seen + k that are multiples of step
        first = (-seen) % step
        picked.append(pix[first::step])
        seen += len(pix)
    if not picked:
        raise ValueError("no images to fit the skin colour model to")
    pix = np.concatenate(picked)
    mu = pix.mean(axis=0)
    # The floor on the covariance keeps a perfectly flat (synthetic) skin from turning
    # every compression artefact into "mouth".
    icov = np.linalg.inv(np.cov(pix.T) + np.eye(3) * 4.0)
    return mu, icov


def measure_mouths(images, model, threshold: float = 3.0) -> np.ndarray:
    """Mouth height and width of each image under a :func:`skin_model` (the measuring step
    of :func:`image_geometry`); works on any block of a sequence's images.

    Returns
    -------
    ndarray of shape (n, 2): ``(height, width)`` in pixels, 0 where no region is found.
    """
    import cv2

    images = np.asarray(images, np.uint8)
    n, h, w = images.shape[:3]
    if n == 0:
        return np.zeros((0, 2))
    mu, icov = model
    feat = _lab(images)
    u, v = _frame_coords(h, w)
    window = (np.abs(v) < 0.3) & (np.abs(u) < 0.46)
    middle = np.abs(u[0]) < 0.15
    gap = max(2, w // 10)
    out = np.zeros((n, 2))
    for i in range(n):
        d = feat[i] - mu
        dist = np.sqrt(np.einsum("...i,ij,...j->...", d, icov, d))
        dist = cv2.GaussianBlur(dist, (0, 0), 0.7)
        mask = (dist > threshold) & window
        # Projections instead of connected regions: thin mouth corners and lips broken by
        # teeth fragment a region, but still fill the columns and rows they span.
        cols = _run_through_centre(mask.sum(axis=0) >= 2, gap)
        rows = _run_through_centre(mask[:, middle].sum(axis=1) >= 1, max(1, h // 20))
        out[i] = rows, cols
    return out


def _run_through_centre(flags, gap: int) -> int:
    """Length of the run of True (gaps up to ``gap`` bridged) at or nearest the centre."""
    idx = np.flatnonzero(flags)
    if idx.size == 0:
        return 0
    breaks = np.flatnonzero(np.diff(idx) > gap + 1)
    starts = np.r_[idx[0], idx[breaks + 1]]
    ends = np.r_[idx[breaks], idx[-1]]
    c = (len(flags) - 1) / 2
    dist = np.maximum(0, np.maximum(starts - c, c - ends))
    j = int(np.argmin(dist))
    return int(ends[j] - starts[j] + 1)
