"""The ``pca`` feature space: principal components of the mouth pixels (Cosatto and Graf).

The PCA is a randomized SVD (Halko, Martinsson and Tropp 2011) computed in chunks straight
from the uint8 images, so that a 20000 x 12288 database never exists as a float matrix
(983 MB in float32); the other plugins use :func:`randomized_pca` to reduce the images
before their neighbour searches.
"""

from __future__ import annotations

import numpy as np

from toolkit.features import FeatureExtractor

#: Images converted to float per step: 1024 x 12288 float32 is 50 MB.
CHUNK = 1024


def _rows(images) -> np.ndarray:
    """View of ``images`` (n, h, w, 3) as (n, h*w*3) rows, without a copy when possible."""
    return np.ascontiguousarray(images).reshape(len(images), -1)


def box_sums(images, factor: int) -> np.ndarray:
    """Exact sums of ``factor`` x ``factor`` pixel blocks, as uint16.

    Parameters
    ----------
    images : ndarray of shape (n, h, w, 3), uint8
        ``h`` and ``w`` are cropped to multiples of ``factor``.
    factor : int
        Between 1 and 16 (255 * 16^2 still fits uint16); 1 gives the pixels as uint16.

    Returns
    -------
    ndarray of shape (n, h // factor, w // factor, 3), uint16
        Divided by ``factor ** 2`` these are the box-filtered images, without rounding.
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
    images : ndarray of shape (n, h, w, 3), uint8
        ``h`` and ``w`` are cropped to multiples of ``factor``.
    factor : int
        1 returns ``images`` unchanged.

    Returns
    -------
    ndarray of shape (n, h // factor, w // factor, 3), uint8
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


def _centered_chunks(rows, mean):
    for start in range(0, len(rows), CHUNK):
        yield start, rows[start:start + CHUNK].astype(np.float32) * np.float32(1 / 255) - mean


def randomized_pca(images, n_components: int, *, n_iter: int = 4, n_oversamples: int = 10,
                   random_state: int = 0):
    """Leading principal components of images scaled to [0, 1], without a float copy.

    Parameters
    ----------
    images : ndarray of shape (n_samples, h, w, 3), uint8
    n_components : int
        At most ``min(n_samples, h * w * 3)``.
    n_iter : int
        Power iterations (4 make the leading components accurate to float precision on
        mouth images, whose spectrum decays slowly).
    n_oversamples : int
    random_state : int

    Returns
    -------
    mean : ndarray of shape (h*w*3,), float32
    components : ndarray of shape (n_components, h*w*3), float32
        Orthonormal rows; each row's largest-magnitude entry is positive (a fixed sign).
    explained_variance : ndarray of shape (n_components,), float64
    total_variance : float
        Sum of the variances of all pixels (for explained-variance ratios).
    """
    rows = _rows(images)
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
        for s, c in _centered_chunks(rows, mean):
            out[s:s + len(c)] = c @ right
        return out

    def times_t(left):  # (X - mean).T @ left, left of shape (n, l)
        out = np.zeros((dim, left.shape[1]), np.float64)
        for s, c in _centered_chunks(rows, mean):
            out += c.T @ left[s:s + len(c)].astype(np.float32)
        return out

    width = min(n_components + n_oversamples, n, dim)
    rng = np.random.default_rng(random_state)
    omega = rng.standard_normal((dim, width)).astype(np.float32)
    q, _ = np.linalg.qr(times(omega))
    for _ in range(n_iter):
        # re-orthonormalise at every half step: plain power iteration loses the small
        # components to rounding (Halko et al., algorithm 4.4)
        z, _ = np.linalg.qr(times_t(q))
        q, _ = np.linalg.qr(times(z.astype(np.float32)))
    b = times_t(q).T  # (width, dim) = q.T @ (X - mean)
    _, s, vt = np.linalg.svd(b, full_matrices=False)
    comps = vt[:n_components]
    signs = np.sign(comps[np.arange(n_components), np.argmax(np.abs(comps), axis=1)])
    comps = comps * signs[:, None]
    var = s[:n_components] ** 2 / max(n - 1, 1)
    return mean, comps.astype(np.float32), var, total_variance


def project(images, mean, components) -> np.ndarray:
    """Coordinates of ``images`` on PCA ``components``.

    Parameters
    ----------
    images : ndarray of shape (n, h, w, 3), uint8
    mean : ndarray of shape (h*w*3,)
    components : ndarray of shape (k, h*w*3)

    Returns
    -------
    ndarray of shape (n, k), float64
    """
    rows = _rows(images)
    out = np.empty((len(rows), len(components)), np.float64)
    # float64 here (float32 in the fit): a row's coordinates then do not depend on which
    # other images share its batch, so a held-out frame maps exactly like a cached one
    comps = np.asarray(components, np.float64).T
    mean = np.asarray(mean, np.float64)
    for s in range(0, len(rows), CHUNK):
        out[s:s + CHUNK] = (rows[s:s + CHUNK] * (1 / 255) - mean) @ comps
    return out


class PCAFeatures(FeatureExtractor):
    """Principal components of the RGB pixels (scaled to [0, 1]).

    Parameters
    ----------
    n_components : int, default 12
    n_iter : int, default 4
        Power iterations of the randomized SVD.
    random_state : int, default 0

    Attributes
    ----------
    mean_ : ndarray of shape (h*w*3,)
    components_ : ndarray of shape (n_components, h*w*3)
    explained_variance_ : ndarray of shape (n_components,)
    explained_variance_ratio_ : ndarray of shape (n_components,)
    """

    name = "pca"
    version = "1"

    def __init__(self, n_components=12, n_iter=4, random_state=0):
        self.n_components = n_components
        self.n_iter = n_iter
        self.random_state = random_state

    def _fit(self, images):
        mean, comps, var, total = randomized_pca(images, int(self.n_components),
                                                 n_iter=int(self.n_iter),
                                                 random_state=self._rng_seed())
        self.mean_, self.components_, self.explained_variance_ = mean, comps, var
        self.explained_variance_ratio_ = var / total if total > 0 else np.zeros_like(var)
        return self

    def _transform(self, images):
        return project(images, self.mean_, self.components_)
