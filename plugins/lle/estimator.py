"""The ``lle`` estimator: :class:`LLEFeatures`, exact LLE of the box-filtered mouth images.

The fit box-filters the images (:func:`toolkit.features.preprocessing.box_sums`), proposes
neighbour candidates by a PCA of the downscaled images
(:func:`toolkit.features.preprocessing.randomized_pca`), finds the exact neighbours and
weights (:mod:`toolkit_plugins.lle.neighbours`) and solves the eigenproblem
(:mod:`toolkit_plugins.lle.eigensolver`), on all training samples or, with ``n_landmarks``,
on a seeded subset whose coordinates the others get out of sample. New images are mapped
by LLE's own out-of-sample rule: their barycentric weights over their exact nearest
training (landmark) images applied to those images' coordinates, so the fitted object keeps
the training images' block sums.
"""

from __future__ import annotations

import warnings

import numpy as np

from toolkit.features import FeatureExtractor
from toolkit.features.preprocessing import box_sums, downscale, randomized_pca
from toolkit_plugins.lle.eigensolver import (
    EIGEN_SOLVERS,
    bottom_eigenvectors,
    reconstruction_operator,
)
from toolkit_plugins.lle.neighbours import (
    exact_neighbours,
    local_grams,
    query_blocks,
    weights_from_gram,
)


class LLEFeatures(FeatureExtractor):
    """Exact locally linear embedding of the box-filtered mouth images.

    Parameters
    ----------
    n_components : int, default 12
    n_neighbors : int, default 20
        Neighbours per sample, exact in the box-filtered pixels.
    reg : float, default 1e-3
        Regularisation of the local Gram matrices (relative to their trace).
    pca_components : int, default 50
        Dimension of the PCA that proposes neighbour candidates (0: none; the search then
        runs in all the pixels, slower but with the same result).
    downscale : int, default 2
        Average ``downscale`` x ``downscale`` pixel blocks first (1 to 16; 1: the raw
        pixels). Mouth shape lives in the low frequencies, sensor noise in the high ones.
    n_candidates : int, default 60
        Candidates per sample from the PCA; more settle more samples without the
        brute-force search (the result is exact either way).
    n_landmarks : int or None, default None
        Solve the eigenproblem on at most this many samples (a seeded random subset) and
        map the others out of sample: faster, but no longer the exact embedding
        (``tests/benchmarks/test_bench_features.py`` measures how far it is). None or 0:
        all samples, exact.
    eigen_solver : {'lobpcg', 'dense'}, default 'lobpcg'
        'dense' is the exact O(n^3) LAPACK solver, for small problems and references.
    tol : float, default 1e-9
        LOBPCG tolerance on the residual norms (LLE's eigenvalues are 1e-9 .. 1e-5); a
        warning is given when a wanted eigenvector's residual ends above 100 x tol.
    random_state : int, default 0
        Seeds the landmark subset, the PCA and the eigensolver's start.

    Attributes
    ----------
    embedding_ : ndarray of shape (n_train, n_components)
        Coordinates of the training images (landmarks: unit-norm eigenvector entries;
        the others: their out-of-sample map).
    landmarks_ : ndarray of shape (n_landmarks,), int
        Indices of the landmark images in the training images.
    landmark_sums_ : ndarray of shape (n_landmarks, p), uint16
        The landmarks' block sums (times ``scale_``: box-filtered pixel values in [0, 1]),
        kept for the out-of-sample map.
    landmark_reduced_ : ndarray of shape (n_landmarks, pca_components)
        Their PCA coordinates (what ``nn_`` indexes).
    eigenvalues_ : ndarray of shape (n_components,)
    reconstruction_error_ : float
        ``trace(Y^T M Y)`` over the landmarks, LLE's own objective (lower is better).
    certified_fraction_ : float
        Share of the landmarks whose neighbours the PCA bound settled (the others were
        searched by brute force).
    n_graph_components_ : int
        Connected components of the landmarks' neighbour graph (more than 1 gives a
        degenerate embedding; a warning says so).
    """

    name = "lle"
    version = "3"

    def __init__(self, n_components=12, n_neighbors=20, reg=1e-3, pca_components=50,
                 downscale=2, n_candidates=60, n_landmarks=None, eigen_solver="lobpcg",
                 tol=1e-9, random_state=0):
        self.n_components = n_components
        self.n_neighbors = n_neighbors
        self.reg = reg
        self.pca_components = pca_components
        self.downscale = downscale
        self.n_candidates = n_candidates
        self.n_landmarks = n_landmarks
        self.eigen_solver = eigen_solver
        self.tol = tol
        self.random_state = random_state

    def _sums(self, images):
        """Block sums of the (downscaled) images as (n, p) uint16 rows, and their scale."""
        f = int(self.downscale or 1)
        sums = box_sums(images, f)
        return sums.reshape(len(sums), -1), 1.0 / (255.0 * f * f)

    def _project(self, sums):
        """PCA coordinates (float64) of block-sum rows: an orthonormal projection."""
        if self.pca_components_ is None:
            return sums * self.scale_
        out = np.empty((len(sums), len(self.pca_components_)), np.float64)
        for s in range(0, len(sums), 2048):
            rows = sums[s:s + 2048] * self.scale_ - self.pca_mean_
            out[s:s + 2048] = rows @ self.pca_components_.T
        return out

    def _fit(self, images):
        from scipy.sparse.csgraph import connected_components
        from sklearn.neighbors import NearestNeighbors

        if self.eigen_solver not in EIGEN_SOLVERS:
            raise ValueError(f"eigen_solver must be one of {EIGEN_SOLVERS}, "
                             f"got {self.eigen_solver!r}")
        n = len(images)
        k = int(self.n_neighbors)
        n_land = min(n, int(self.n_landmarks or n))
        if not 1 <= k < n_land:
            raise ValueError(f"n_neighbors={k} must be at least 1 and below the number of "
                             f"images ({n}) and of landmarks ({n_land})")
        if not 1 <= int(self.n_components) < n_land - 1:
            raise ValueError(f"n_components={self.n_components} must be between 1 and "
                             f"the number of landmark images - 2 = {n_land - 2}")
        if int(self.n_candidates) < k + 1:
            raise ValueError(f"n_candidates={self.n_candidates} must exceed "
                             f"n_neighbors={k}")
        seed = self._rng_seed()
        sums, self.scale_ = self._sums(images)
        p = int(self.pca_components or 0)
        if p and p < min(n, sums.shape[1]):
            small = downscale(images, int(self.downscale or 1))
            # 2 power iterations: the candidate search needs the subspace, not the exact
            # trailing components; re-orthonormalised in float64, so that PCA distances
            # are a strict lower bound of pixel distances (what the exact search relies on)
            mean, comps, _, _ = randomized_pca(small, p, n_iter=2, random_state=seed)
            del small
            self.pca_mean_ = np.asarray(mean, np.float64)
            self.pca_components_ = np.linalg.qr(np.asarray(comps, np.float64).T)[0].T
        else:
            self.pca_mean_ = self.pca_components_ = None
        z = self._project(sums)
        rng = np.random.default_rng(seed)
        land = np.arange(n) if n_land == n else np.sort(rng.choice(n, n_land, replace=False))
        zl, sl = z[land], sums[land]
        self.nn_ = NearestNeighbors().fit(zl)
        c = min(n_land, int(self.n_candidates) + 1)  # + 1: each sample finds itself
        dz, cand = self.nn_.kneighbors(zl, n_neighbors=c)
        blocks = query_blocks(cand, graph=True)
        ind, self.certified_fraction_ = exact_neighbours(
            sl, zl, sl, self.nn_, k, c, self.scale_, self_index=np.arange(n_land),
            blocks=blocks, candidates=(dz, cand))
        w = weights_from_gram(local_grams(sl, sl, ind, self.scale_, blocks), float(self.reg))
        a = reconstruction_operator(w, ind)
        graph = a.copy()
        graph.data[:] = 1
        self.n_graph_components_ = int(connected_components(graph, directed=False)[0])
        if self.n_graph_components_ > 1:
            warnings.warn(
                f"the {k}-nearest-neighbour graph of the {n_land} (landmark) images has "
                f"{self.n_graph_components_} disconnected parts; LLE then separates the parts "
                "instead of describing the mouth shapes; increase n_neighbors",
                RuntimeWarning, stacklevel=3)
        y, vals = bottom_eigenvectors(a, int(self.n_components), solver=self.eigen_solver,
                                      tol=float(self.tol), random_state=seed)
        self.landmarks_ = land
        self.landmark_embedding_ = y
        self.landmark_sums_ = sl
        self.landmark_reduced_ = zl
        self.eigenvalues_ = vals
        self.reconstruction_error_ = float(vals.sum())
        embedding = np.empty((n, y.shape[1]), np.float64)
        embedding[land] = y
        rest = np.setdiff1d(np.arange(n), land)
        if rest.size:
            embedding[rest] = self._map(sums[rest], z[rest])
        self.embedding_ = embedding
        return self

    def _map(self, sums, z):
        """LLE's out-of-sample map: barycentric weights over the exact nearest landmarks."""
        k = int(self.n_neighbors)
        ind, _ = exact_neighbours(sums, z, self.landmark_sums_, self.nn_, k,
                                  int(self.n_candidates), self.scale_)
        blocks = query_blocks(ind, graph=False)
        w = weights_from_gram(local_grams(sums, self.landmark_sums_, ind, self.scale_, blocks),
                              float(self.reg))
        return np.einsum("nk,nkc->nc", w, self.landmark_embedding_[ind])

    def _transform(self, images):
        sums, _ = self._sums(images)
        return self._map(sums, self._project(sums))
