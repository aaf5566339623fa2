"""The ``umap`` feature space: UMAP (McInnes, Healy and Melville 2018) of the PCA-reduced images.

The PCA is the shared :func:`toolkit.features.preprocessing.randomized_pca`.

The module is named ``umap_`` so that it never shadows the ``umap`` package it wraps.

umap-learn compiles its numba kernels on first use (about a minute in a fresh
environment). numba caches the compiled code on disk (``cache=True`` in umap's kernels) in
``__pycache__`` beside umap's sources; where that folder is not writable (a system-wide or
read-only install) the cache would silently be lost, so :func:`_import_umap` points
``NUMBA_CACHE_DIR`` at ``~/.cache/toolkit/numba`` first. The user's cache is used, not
``$TOOLKIT_CACHE``, because compiled code depends on the machine, not on the data.
"""

from __future__ import annotations

import importlib.util
import inspect
import os
import sys
import warnings
from pathlib import Path

import numpy as np

from toolkit.errors import MissingDependencyError
from toolkit.features import FeatureExtractor
from toolkit.features.preprocessing import project, randomized_pca


def _import_umap():
    """Import umap-learn with a persistent numba cache; a clear error when it is missing."""
    spec = importlib.util.find_spec("umap")
    if spec is None:
        raise MissingDependencyError("umap-learn", "umap", "the 'umap' feature space")
    if "NUMBA_CACHE_DIR" not in os.environ and "numba" not in sys.modules:
        pkg = Path(spec.origin).parent
        if not os.access(pkg / "__pycache__" if (pkg / "__pycache__").exists() else pkg,
                         os.W_OK):
            cache = Path.home() / ".cache" / "toolkit" / "numba"
            cache.mkdir(parents=True, exist_ok=True)
            os.environ["NUMBA_CACHE_DIR"] = str(cache)
    try:
        import umap
    except ImportError as e:  # installed but broken (e.g. numba does not match numpy)
        raise MissingDependencyError("umap-learn", "umap",
                                     f"the 'umap' feature space (import failed: {e})") from e
    return umap


def _stable_layout(umap) -> dict:
    """Pin umap-learn 0.6's legacy (0.5.x) pipeline, so an upgrade never changes results."""
    if "compatibility_layout" in inspect.signature(umap.UMAP.__init__).parameters:
        return {"compatibility_layout": True}
    return {}


class UMAPFeatures(FeatureExtractor):
    """UMAP embedding of the mouth images after a PCA reduction.

    Parameters
    ----------
    n_components : int, default 12
    n_neighbors : int, default 15
    min_dist : float, default 0.1
    pca_components : int, default 50
        PCA dimension before UMAP (0: raw pixels, slow).
    n_epochs : int or None, default None
        UMAP's optimisation epochs (None: umap's default, 200 for large data).
    random_state : int, default 0
        A fixed seed also makes UMAP single-threaded, which is what makes it reproducible.

    Attributes
    ----------
    umap_ : umap.UMAP
    embedding_ : ndarray of shape (n_train, n_components)
    """

    name = "umap"
    version = "1"

    def __init__(self, n_components=12, n_neighbors=15, min_dist=0.1, pca_components=50,
                 n_epochs=None, random_state=0):
        self.n_components = n_components
        self.n_neighbors = n_neighbors
        self.min_dist = min_dist
        self.pca_components = pca_components
        self.n_epochs = n_epochs
        self.random_state = random_state

    def _reduce(self, images):
        if self.pca_mean_ is None:
            return images.reshape(len(images), -1).astype(np.float32) / 255.0
        return project(images, self.pca_mean_, self.pca_components_).astype(np.float32)

    def _fit(self, images):
        umap = _import_umap()
        n = len(images)
        if n <= int(self.n_components) + 1:
            raise ValueError(f"UMAP needs more than n_components + 1 = "
                             f"{int(self.n_components) + 1} images, got {n}")
        seed = self._rng_seed()
        p = int(self.pca_components or 0)
        if p and p < min(n, int(np.prod(images.shape[1:]))):
            self.pca_mean_, self.pca_components_, _, _ = randomized_pca(
                images, p, n_iter=2, random_state=seed)
        else:
            self.pca_mean_ = self.pca_components_ = None
        z = self._reduce(images)
        self.umap_ = umap.UMAP(n_components=int(self.n_components),
                               n_neighbors=min(int(self.n_neighbors), n - 1),
                               min_dist=float(self.min_dist), n_epochs=self.n_epochs,
                               random_state=seed, transform_seed=seed,
                               **_stable_layout(umap))
        with warnings.catch_warnings():
            # "n_jobs overridden to 1 by setting random_state": that is the point
            warnings.filterwarnings("ignore", message=".*n_jobs value.*", category=UserWarning)
            self.embedding_ = np.asarray(self.umap_.fit_transform(z), dtype=np.float64)
        return self

    def _transform(self, images):
        _import_umap()
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", category=UserWarning)
            return np.asarray(self.umap_.transform(self._reduce(images)), dtype=np.float64)
