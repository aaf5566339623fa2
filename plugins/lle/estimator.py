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

import time
import warnings

import numpy as np

from toolkit.errors import ToolkitError
from toolkit.features import FeatureExtractor
from toolkit.features.preprocessing import box_sums, downscale, randomized_pca
from toolkit_plugins.lle.eigensolver import (
    EIGEN_SOLVERS,
    bottom_eigenvectors,
    reconstruction_operator,
    resolve_factorisation,
)
from toolkit_plugins.lle.neighbours import (
    barycenter_weights,
    bridged_neighbours,
    component_bridges,
    exact_neighbours,
    graph_components,
    local_grams,
    query_blocks,
    weights_from_gram,
)


class _Clock:
    """Adds the seconds since the last call to ``timings[stage]``."""

    def __init__(self, timings):
        self.timings, self.last = timings, time.perf_counter()

    def __call__(self, stage):
        now = time.perf_counter()
        self.timings[stage] = self.timings.get(stage, 0.0) + now - self.last
        self.last = now


class DisconnectedGraphError(ToolkitError, ValueError):
    """The neighbour graph falls apart and ``disconnected='raise'`` asked to refuse (a
    ValueError, and a ToolkitError that the CLI reports as one line)."""


#: The values of ``LLEFeatures(disconnected=...)``.
DISCONNECTED = ("connect", "raise")


def part_share(y, labels) -> np.ndarray:
    """Per coordinate, the share of its variance explained by the graph part of each
    sample (1: a pure part indicator, 0: every part spans the same mean)."""
    y = np.asarray(y, np.float64)
    total = y.var(axis=0)
    within = np.zeros(y.shape[1])
    for c in np.unique(labels):
        part = y[labels == c]
        within += len(part) * part.var(axis=0)
    return np.where(total > 0, 1 - within / len(y) / np.where(total > 0, total, 1), 0.0)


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
    factorisation : {'auto', 'pardiso', 'superlu'}, default 'auto'
        Who takes the sparse LU that preconditions LOBPCG: Intel MKL PARDISO (the ``mkl``
        wheel, x86-64; at 60000 images it factorises in 72.6 s against SuperLU's 421.1 s) or
        scipy's SuperLU.
        'auto': PARDISO where it loads. Only the convergence depends on it: the results
        agree to the tolerance (``tests/test_plugins_features.py``).
    tol : float, default 1e-9
        LOBPCG tolerance on the residual norms (LLE's eigenvalues are 1e-9 .. 1e-5); a
        warning is given when a wanted eigenvector's residual ends above 100 x tol.
    random_state : int, default 0
        Seeds the landmark subset, the PCA and the eigensolver's start.
    disconnected : {'connect', 'raise'}, default 'connect'
        What to do when the neighbour graph falls apart (separate sessions, lighting,
        a run of identical frames): LLE's cost then has one null vector per part, and its
        first coordinates only tell the parts apart. 'connect' joins every pair of parts
        by its closest images, each added to the other's neighbours (as scikit-learn's
        Isomap does), warns and says so in ``fit_notes_``; the embedding is then unique,
        but a weak bridge leaves a coordinate that mostly separates the parts.
        'raise' refuses with a :class:`DisconnectedGraphError` (a ValueError) that
        names the parts' sizes.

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
        Connected components of the landmarks' neighbour graph, before any joining.
    component_sizes_ : ndarray of int
        Their sizes, largest first.
    bridges_ : ndarray of shape (n_bridges, 2), int
        Landmark pairs added as each other's neighbours to join the parts (none when
        the graph is connected).
    part_share_ : ndarray of shape (n_components,)
        Per coordinate, the share of its variance that the graph parts explain
        (:func:`part_share`; 1: a part indicator; all 0 for a connected graph).
    factorisation_ : {'pardiso', 'superlu'}
        Who took the LU (what ``factorisation='auto'`` resolved to).
    fit_timings_ : dict
        Seconds per stage of the fit (box filter, pca, pca candidates, blocks, exact
        neighbours, weights, graph, factorisation, eigensolver, out of sample).
    fit_notes_ : list of str
        What the fit did beyond the usual, for the fit summary (`toolkit features fit`
        prints it): the joining of a disconnected graph and how far the coordinates still
        separate the parts.
    """

    name = "lle"
    version = "5"

    def __init__(self, n_components=12, n_neighbors=20, reg=1e-3, pca_components=50,
                 downscale=2, n_candidates=60, n_landmarks=None, eigen_solver="lobpcg",
                 tol=1e-9, random_state=0, disconnected="connect", factorisation="auto"):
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
        self.disconnected = disconnected
        self.factorisation = factorisation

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
        from sklearn.neighbors import NearestNeighbors

        if self.eigen_solver not in EIGEN_SOLVERS:
            raise ValueError(f"eigen_solver must be one of {EIGEN_SOLVERS}, "
                             f"got {self.eigen_solver!r}")
        # a bad value fails before the work
        self.factorisation_ = resolve_factorisation(self.factorisation)
        if self.disconnected not in DISCONNECTED:
            raise ValueError(f"disconnected must be one of {DISCONNECTED}, "
                             f"got {self.disconnected!r}")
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
        self.fit_timings_ = timings = {}
        clock = _Clock(timings)
        sums, self.scale_ = self._sums(images)
        clock("box filter")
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
        clock("pca")
        rng = np.random.default_rng(seed)
        land = np.arange(n) if n_land == n else np.sort(rng.choice(n, n_land, replace=False))
        zl, sl = z[land], sums[land]
        self.nn_ = NearestNeighbors().fit(zl)
        c = min(n_land, int(self.n_candidates) + 1)  # + 1: each sample finds itself
        dz, cand = self.nn_.kneighbors(zl, n_neighbors=c)
        clock("pca candidates")
        blocks = query_blocks(cand, graph=True)
        clock("blocks (metis)")
        ind, self.certified_fraction_ = exact_neighbours(
            sl, zl, sl, self.nn_, k, c, self.scale_, self_index=np.arange(n_land),
            blocks=blocks, candidates=(dz, cand))
        clock("exact neighbours")
        w = weights_from_gram(local_grams(sl, sl, ind, self.scale_, blocks), float(self.reg))
        clock("weights")
        ind, w = self._join_components(ind, w, zl, sl, n_land)
        a = reconstruction_operator(w, ind)
        clock("graph")
        y, vals = bottom_eigenvectors(a, int(self.n_components), solver=self.eigen_solver,
                                      tol=float(self.tol), random_state=seed,
                                      timings=timings, factorisation=self.factorisation_)
        clock.last = time.perf_counter()
        if self.n_graph_components_ > 1:
            self.part_share_ = part_share(y, graph_components(ind[:, :k])[1])
            split = np.flatnonzero(self.part_share_ >= 0.9)
            self.fit_notes_.append(
                f"{len(split)} of the {y.shape[1]} coordinates are at least 90 % part "
                f"indicator (coordinates {', '.join(map(str, split)) or 'none'})")
        else:
            self.part_share_ = np.zeros(y.shape[1])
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
            clock("out of sample")
        self.embedding_ = embedding
        return self

    def _join_components(self, ind, w, z, sums, n_land):
        """Detect a disconnected neighbour graph; refuse, or join its parts (Isomap's way).

        Sets ``n_graph_components_``, ``component_sizes_``, ``bridges_`` and
        ``fit_notes_``; returns the neighbour lists and weights the operator is built from.
        """
        k = ind.shape[1]
        count, labels = graph_components(ind)
        self.n_graph_components_ = count
        self.component_sizes_ = np.sort(np.bincount(labels))[::-1]
        self.bridges_ = np.zeros((0, 2), np.int64)
        self.fit_notes_ = []
        if count == 1:
            return ind, w
        sizes = ", ".join(str(int(c)) for c in self.component_sizes_[:8])
        sizes += ", ..." if count > 8 else ""
        what = (f"the {k}-nearest-neighbour graph of the {n_land} (landmark) images has "
                f"{count} disconnected parts ({sizes} images)")
        if self.disconnected == "raise":
            raise DisconnectedGraphError(
                f"{what}: LLE cannot place them relative to each other, and its first "
                "coordinates would only tell which part an image is in (recordings from "
                "separate sessions or lighting do this); increase n_neighbors, normalise the "
                "lighting, use another feature space, or set disconnected='connect' "
                "([features.params.lle] in the config) to join the parts")
        self.bridges_ = component_bridges(labels, z, sums, self.scale_)
        wide = bridged_neighbours(ind, self.bridges_)
        weights = np.zeros(wide.shape, np.float64)
        weights[:, :k] = w
        changed = np.flatnonzero((wide[:, k:] >= 0).any(axis=1))
        x = sums.astype(np.float64) * self.scale_
        for r in changed:
            nb = wide[r][wide[r] >= 0]
            weights[r, :len(nb)] = barycenter_weights(x[r:r + 1], x[nb][None], float(self.reg))[0]
        note = (f"{what}; joined by {len(self.bridges_)} edges between the closest images of "
                "each pair of parts (as scikit-learn's Isomap); the parts are only weakly "
                "coupled, so the first coordinates may still mostly separate them")
        self.fit_notes_.append(note)
        warnings.warn(note, RuntimeWarning, stacklevel=4)
        return wide, weights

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
