"""Shared image preprocessing for feature plugins: box filters and a chunked randomized PCA.

Feature plugins receive uint8 images ``(n_samples, height, width, 3)`` and do their own
preprocessing (DESIGN.md, "Contracts"); these are the pieces several plugins need, public so
that a third-party plugin may use them too:

* :func:`box_sums` and :func:`downscale`: the average of ``factor`` x ``factor`` pixel blocks
  (a box filter), exact as uint16 block sums or rounded back to uint8. Mouth shape lives in
  the low spatial frequencies, sensor noise in the high ones.
* :func:`randomized_pca` and :func:`project`: the leading principal components of the
  pixels (scaled to [0, 1]) by a randomized SVD (Halko, Martinsson and Tropp 2011), and the
  coordinates of images on them. Both work in chunks of :data:`CHUNK` images straight from
  the uint8 array, so that the float copy of a database never exists: 20000 images of
  64 x 64 RGB are 983 MB as float32, one chunk is 50 MB.

Only numpy is imported.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["CHUNK", "PCAResult", "box_sums", "downscale", "image_rows", "project",
           "randomized_pca"]

#: Images converted to float per step: 1024 x 12288 float32 is 50 MB.
CHUNK = 1024


def image_rows(images) -> np.ndarray:
    """The images as one row of pixel values each, without a copy when possible.

    Parameters
    ----------
    images : ndarray of shape (n_samples, height, width, channels)

    Returns
    -------
    ndarray of shape (n_samples, height * width * channels), same dtype
        A view of ``images`` when it is C-contiguous.
    """
    return np.ascontiguousarray(images).reshape(len(images), -1)


def box_sums(images, factor: int) -> np.ndarray:
    """Exact sums of ``factor`` x ``factor`` pixel blocks, as uint16.

    Parameters
    ----------
    images : ndarray of shape (n_samples, height, width, 3), uint8
        ``height`` and ``width`` are cropped to multiples of ``factor``.
    factor : int
        Between 1 and 16 (255 * 16^2 still fits uint16); 1 gives the pixels as uint16.

    Returns
    -------
    ndarray of shape (n_samples, height // factor, width // factor, 3), uint16
        Divided by ``factor ** 2`` these are the box-filtered images, without rounding.

    Raises
    ------
    ValueError
        If ``factor`` is out of range or larger than the images.
    """
    factor = int(factor)
    if not 1 <= factor <= 16:
        raise ValueError(f"downscale factor must be between 1 and 16, got {factor}")
    n, h, w, c = images.shape
    hh, ww = h // factor, w // factor
    if hh == 0 or ww == 0:
        raise ValueError(f"cannot downscale {h}x{w} images by {factor}")
    out = np.empty((n, hh, ww, c), np.uint16)
    for s in range(0, n, CHUNK):
        part = images[s:s + CHUNK, :hh * factor, :ww * factor]
        # the sum of factor^2 strided views: 10x faster than a two-axis reduction of a
        # reshaped array
        total = out[s:s + CHUNK]
        total[...] = 0
        for dy in range(factor):
            for dx in range(factor):
                total += part[:, dy::factor, dx::factor]
    return out


def downscale(images, factor: int) -> np.ndarray:
    """Average ``factor`` x ``factor`` pixel blocks (box filter), rounded back to uint8.

    Parameters
    ----------
    images : ndarray of shape (n_samples, height, width, 3), uint8
        ``height`` and ``width`` are cropped to multiples of ``factor``.
    factor : int
        1 (or less) returns ``images`` itself, unchanged.

    Returns
    -------
    ndarray of shape (n_samples, height // factor, width // factor, 3), uint8
    """
    factor = int(factor)
    if factor <= 1:
        return images
    sums = box_sums(images, factor)
    out = np.empty(sums.shape, np.uint8)
    for s in range(0, len(sums), CHUNK):
        part = sums[s:s + CHUNK].astype(np.float32)
        part *= np.float32(1 / factor ** 2)
        out[s:s + CHUNK] = np.rint(part)
    return out


class PCAResult(NamedTuple):
    """What :func:`randomized_pca` returns (a tuple: ``mean, components, ... = result``).

    Attributes
    ----------
    mean : ndarray of shape (n_pixels,), float32
        Mean of the scaled pixel rows; ``n_pixels = height * width * channels``.
    components : ndarray of shape (n_components, n_pixels), float32
        Orthonormal rows; each row's largest-magnitude entry is positive (a fixed sign).
    explained_variance : ndarray of shape (n_components,), float64
        Variance of the data along each component (divided by ``n_samples - 1``).
    total_variance : float
        Sum of the variances of all pixels (for explained-variance ratios).
    """

    mean: np.ndarray
    components: np.ndarray
    explained_variance: np.ndarray
    total_variance: float


def _centred_chunks(rows, mean):
    for start in range(0, len(rows), CHUNK):
        yield start, rows[start:start + CHUNK].astype(np.float32) * np.float32(1 / 255) - mean


def randomized_pca(images, n_components: int, *, n_iter: int = 4, n_oversamples: int = 10,
                   random_state: int = 0) -> PCAResult:
    """Leading principal components of images scaled to [0, 1], without a float copy.

    A randomized SVD (Halko, Martinsson and Tropp 2011, algorithm 4.4, with a QR
    re-orthonormalisation at every half step of the power iteration) of the centred pixel
    rows, which are converted to float32 one chunk of :data:`CHUNK` images at a time.

    Parameters
    ----------
    images : ndarray of shape (n_samples, height, width, channels), uint8
    n_components : int
        At most ``min(n_samples, height * width * channels)``.
    n_iter : int, default 4
        Power iterations (4 make the leading components accurate to float precision on
        mouth images, whose spectrum decays slowly; 2 give the subspace for a neighbour
        search).
    n_oversamples : int, default 10
        Extra random directions beyond ``n_components``.
    random_state : int, default 0
        Seed of the random test matrix: the same seed gives the same components.

    Returns
    -------
    PCAResult
        ``(mean, components, explained_variance, total_variance)``.

    Raises
    ------
    ValueError
        If ``n_components`` is out of range.
    """
    rows = image_rows(images)
    n, dim = rows.shape
    if not 1 <= n_components <= min(n, dim):
        raise ValueError(f"n_components={n_components} must be between 1 and "
                         f"min(n_samples, n_pixels) = {min(n, dim)}")
    total = np.zeros(dim, np.float64)
    total_sq = np.zeros(dim, np.float64)
    for start in range(0, n, CHUNK):
        c = rows[start:start + CHUNK].astype(np.float32) * np.float32(1 / 255)
        total += c.sum(axis=0, dtype=np.float64)
        total_sq += np.einsum("ij,ij->j", c, c, dtype=np.float64)
    mean64 = total / n
    total_variance = float(np.sum(total_sq / n - mean64**2) * n / max(n - 1, 1))
    mean = mean64.astype(np.float32)

    def times(right):  # (X - mean) @ right, right of shape (dim, l)
        out = np.empty((n, right.shape[1]), np.float64)
        for s, c in _centred_chunks(rows, mean):
            out[s:s + len(c)] = c @ right
        return out

    def times_t(left):  # (X - mean).T @ left, left of shape (n, l)
        out = np.zeros((dim, left.shape[1]), np.float64)
        for s, c in _centred_chunks(rows, mean):
            out += c.T @ left[s:s + len(c)].astype(np.float32)
        return out

    width = min(n_components + n_oversamples, n, dim)
    rng = np.random.default_rng(random_state)
    omega = rng.standard_normal((dim, width)).astype(np.float32)
    q, _ = np.linalg.qr(times(omega))
    for _ in range(n_iter):
        # re-orthonormalise at every half step: plain power iteration loses the small
        # components to rounding
        z, _ = np.linalg.qr(times_t(q))
        q, _ = np.linalg.qr(times(z.astype(np.float32)))
    b = times_t(q).T  # (width, dim) = q.T @ (X - mean)
    _, s, vt = np.linalg.svd(b, full_matrices=False)
    comps = vt[:n_components]
    signs = np.sign(comps[np.arange(n_components), np.argmax(np.abs(comps), axis=1)])
    comps = comps * signs[:, None]
    var = s[:n_components] ** 2 / max(n - 1, 1)
    return PCAResult(mean, comps.astype(np.float32), var, total_variance)


def project(images, mean, components) -> np.ndarray:
    """Coordinates of ``images`` (scaled to [0, 1]) on principal ``components``.

    Computed in float64, so that a row's coordinates do not depend on which other images
    share its chunk: a held-out frame maps exactly as it would among the training images.

    Parameters
    ----------
    images : ndarray of shape (n_samples, height, width, channels), uint8
    mean : ndarray of shape (n_pixels,)
        From :func:`randomized_pca`; ``n_pixels = height * width * channels``.
    components : ndarray of shape (n_components, n_pixels)

    Returns
    -------
    ndarray of shape (n_samples, n_components), float64
    """
    rows = image_rows(images)
    out = np.empty((len(rows), len(components)), np.float64)
    comps = np.asarray(components, np.float64).T
    mean = np.asarray(mean, np.float64)
    for s in range(0, len(rows), CHUNK):
        out[s:s + CHUNK] = (rows[s:s + CHUNK] * (1 / 255) - mean) @ comps
    return out
