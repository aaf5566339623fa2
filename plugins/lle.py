"""The ``lle`` feature space: locally linear embedding (Roweis and Saul 2000), at database scale.

This is the source's parameterisation (Liu and Ostermann). scikit-learn's
``LocallyLinearEmbedding`` picks its dense eigensolver for 12 components, which costs
O(n^3) time and O(n^2) memory (446 s and 6.6 GB for 20000 images here). This version

1. averages 2 x 2 pixel blocks (``downscale``) and reduces the images to ``pca_components``
   principal components (chunked randomized PCA, no float copy of the images), so that the
   neighbour search runs in 50 dimensions instead of 12288;
2. finds every sample's ``n_neighbors`` nearest neighbours and barycentric weights (all
   samples in one batched ``solve``), and the bottom eigenvectors of the sparse
   ``M = (I - W)^T (I - W)`` by LOBPCG, preconditioned with a sparse LU of
   ``I - W + eps I`` (nearly ``M^-1``, so LOBPCG needs 10-25 iterations). The result
   equals scikit-learn's exact dense LLE of the same input (largest subspace angle below
   0.001 degree on 5000 images);
3. maps new images with LLE's own out-of-sample rule: their barycentric weights over
   their nearest training samples applied to those samples' coordinates.

The constant vector is removed exactly and the rest rotated onto ``M``'s eigenvectors
(Rayleigh-Ritz), instead of dropping "the first" eigenvector, which is unreliable when the
bottom of the spectrum is nearly degenerate.

Cost, measured on 20000 images of the built-in speaker (2 shared cores): 55-90 s and
1.3 GB, dominated by the LU of ``I - W`` (76 M non-zeros). That misses the 30 s target
of issue 3. ``n_landmarks`` trades exactness for time: the eigenproblem is solved on a
seeded random subset and the other samples are mapped out of sample (5000 landmarks:
14-22 s and 0.6 GB), but the result is *not* the exact embedding (smallest subspace angle
to the full solution 26 degrees, LLE cost 3e6 times higher at 20000 samples), so it is
off by default.

Measured and rejected for step 2: ARPACK shift-invert (scikit-learn's
``eigen_solver='arpack'``) spent 280 s and 2.1 GB in the sparse LU of ``M``; the LU with
the MMD ordering did not finish in 100 s; AMG-preconditioned LOBPCG (pyamg smoothed
aggregation) did not converge in 500 iterations, ``M`` being a squared, fourth-order
operator; an incomplete LU (spilu) broke LOBPCG down; the LU of a 6-neighbour ``I - W``
as preconditioner did not converge in 300 iterations. The quality figures are printed by
``tests/benchmarks/test_bench_features.py``.
"""

from __future__ import annotations

import warnings

import numpy as np

from toolkit.features import FeatureExtractor

EIGEN_SOLVERS = ("lobpcg", "dense")
#: Below this many samples the dense solver is used anyway (faster, and exact).
DENSE_BELOW = 2000
#: Up to this many samples a failed LOBPCG falls back to the dense solver (8000: 0.5 GB).
DENSE_FALLBACK_MAX = 8000


def barycenter_weights(x, neighbours, reg: float) -> np.ndarray:
    """Weights that best reconstruct every row of ``x`` from its neighbours, summing to 1.

    Parameters
    ----------
    x : ndarray of shape (n, d)
        The points to reconstruct.
    neighbours : ndarray of shape (n, k, d)
        Their neighbours.
    reg : float
        Tikhonov regularisation, relative to the trace of each local Gram matrix (as
        scikit-learn's ``reg``); needed whenever ``k > d`` or neighbours coincide.

    Returns
    -------
    ndarray of shape (n, k)
    """
    diff = neighbours - x[:, None, :]
    gram = np.einsum("nkd,njd->nkj", diff, diff)
    trace = np.trace(gram, axis1=1, axis2=2)
    ridge = reg * np.where(trace > 0, trace, 1.0)
    k = gram.shape[1]
    gram[:, np.arange(k), np.arange(k)] += ridge[:, None]
    w = np.linalg.solve(gram, np.ones((len(x), k, 1)))[..., 0]
    return w / w.sum(axis=1, keepdims=True)


def reconstruction_operator(weights, indices):
    """The sparse ``I - W`` whose rows hold each sample's negated barycentric weights.

    ``M = (I - W)^T (I - W)`` is LLE's cost matrix: ``trace(Y^T M Y)`` is the error of
    reconstructing each sample's coordinates from its neighbours'.

    Parameters
    ----------
    weights, indices : ndarray of shape (n, k)

    Returns
    -------
    scipy.sparse.csc_matrix of shape (n, n)
    """
    from scipy import sparse

    n, k = weights.shape
    w = sparse.csr_matrix((weights.ravel(), indices.ravel(), np.arange(0, n * k + 1, k)),
                          shape=(n, n))
    return (sparse.identity(n, format="csr") - w).tocsc()


def bottom_eigenvectors(a, n_components: int, *, solver: str = "lobpcg", tol: float = 1e-9,
                        max_iter: int = 300, random_state: int = 0):
    """Bottom eigenvectors of ``M = a^T a`` orthogonal to the constant vector.

    Parameters
    ----------
    a : sparse matrix of shape (n, n)
        ``I - W`` with rows of ``W`` summing to 1 (so ``a @ 1 = 0``).
    n_components : int
    solver : {'lobpcg', 'dense'}
        'lobpcg': LOBPCG on ``M`` preconditioned by the sparse LU of ``a + eps I`` (for
        ``n > DENSE_BELOW``; should it break down, the dense solver up to
        ``DENSE_FALLBACK_MAX`` samples); 'dense': LAPACK on the dense ``M`` (exact, O(n^3)).
    tol, max_iter : LOBPCG's tolerance and iteration limit.

    Returns
    -------
    vectors : ndarray of shape (n, n_components)
        Orthonormal columns, orthogonal to the constant vector, eigenvalues ascending.
    values : ndarray of shape (n_components,)
    """
    from scipy import sparse

    a = sparse.csc_matrix(a)
    m = (a.T @ a).tocsr()
    n = m.shape[0]
    k = n_components + 1
    if solver not in EIGEN_SOLVERS:
        raise ValueError(f"eigen_solver must be one of {EIGEN_SOLVERS}, got {solver!r}")
    vecs = None
    if solver == "lobpcg" and n > DENSE_BELOW:
        try:
            vecs = _lobpcg(a, m, k, tol=tol, max_iter=max_iter, seed=random_state)
        except (ValueError, np.linalg.LinAlgError) as e:
            # LOBPCG's Rayleigh-Ritz step can break down on (near-)degenerate spectra
            if n > DENSE_FALLBACK_MAX:
                raise RuntimeError(f"LLE eigensolver (LOBPCG) failed on {n} samples ({e}); "
                                   "try another random_state or fewer n_landmarks") from e
            warnings.warn(f"LOBPCG failed ({e}); using the dense eigensolver",
                          RuntimeWarning, stacklevel=3)
    if vecs is None:
        from scipy.linalg import eigh

        _, vecs = eigh(m.toarray(), subset_by_index=(0, k - 1))
    # Remove the constant direction exactly, keep the n_components-dimensional rest, and
    # rotate it onto m's eigenvectors inside that subspace (Rayleigh-Ritz).
    one = np.full(n, 1 / np.sqrt(n))
    vecs = vecs - np.outer(one, one @ vecs)
    u, _, _ = np.linalg.svd(vecs, full_matrices=False)
    basis = u[:, :n_components]
    small = basis.T @ (m @ basis)
    vals, rot = np.linalg.eigh((small + small.T) / 2)
    out = basis @ rot
    # a fixed sign per coordinate, so that equal inputs give equal outputs
    signs = np.sign(out[np.argmax(np.abs(out), axis=0), np.arange(n_components)])
    return out * signs, vals


def _lobpcg(a, m, k: int, *, tol: float, max_iter: int, seed: int):
    """``k`` bottom eigenvectors of ``m = a^T a`` by LOBPCG with an LU preconditioner."""
    from scipy import sparse
    from scipy.sparse.linalg import LinearOperator, lobpcg, splu

    n = m.shape[0]
    # a is singular (a @ 1 = 0); the small shift makes it invertible without moving the
    # preconditioner far from m^-1 (eps^2 against eigenvalues of 1e-10 .. 1e-6 here)
    lu = splu((a + 1e-6 * sparse.identity(n, format="csc")).tocsc(), permc_spec="COLAMD")

    def apply(b):
        return lu.solve(lu.solve(np.asarray(b, np.float64), trans="T"))

    pre = LinearOperator((n, n), matvec=apply, matmat=apply, dtype=np.float64)
    # a few guard vectors beyond k: the last vectors of a LOBPCG block converge slowly
    # when the gap to the next eigenvalue is small, and those are then discarded
    block = min(k + 6, n // 2)
    x0 = np.random.default_rng(seed).standard_normal((n, block))
    x0[:, 0] = 1.0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        vals, vecs = lobpcg(m, x0, M=pre, tol=tol, maxiter=max_iter, largest=False)
    del caught  # LOBPCG's own warning also covers the guard vectors; judge the wanted ones
    order = np.argsort(vals)[:k]
    vals, vecs = vals[order], vecs[:, order]
    residual = np.linalg.norm(m @ vecs - vecs * vals, axis=0)
    if residual.max() > 100 * tol:
        warnings.warn(f"LLE eigensolver (LOBPCG) stopped after {max_iter} iterations with "
                      f"residual {residual.max():.2g} > 100 x tol={tol:g}; the embedding may be "
                      "inexact", RuntimeWarning, stacklevel=4)
    return vecs


class LLEFeatures(FeatureExtractor):
    """Locally linear embedding of the mouth images, after a PCA reduction.

    Parameters
    ----------
    n_components : int, default 12
    n_neighbors : int, default 20
        Neighbours per sample (in the PCA space).
    reg : float, default 1e-3
        Regularisation of the local Gram matrices (relative to their trace).
    pca_components : int, default 50
        Dimension of the PCA reduction before the neighbour search (0: none, raw pixels).
    downscale : int, default 2
        Average ``downscale`` x ``downscale`` pixel blocks before the PCA (1: none). Mouth
        shape lives in the low frequencies; this makes the PCA four times cheaper.
    n_landmarks : int or None, default None
        Solve the eigenproblem on at most this many samples (a seeded random subset) and
        map the others out of sample: much faster, but no longer the exact embedding (see
        the module docstring). None or 0: all samples, exact.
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
    eigenvalues_ : ndarray of shape (n_components,)
    reconstruction_error_ : float
        ``trace(Y^T M Y)`` over the landmarks, LLE's own objective (lower is better).
    n_graph_components_ : int
        Connected components of the landmarks' neighbour graph (more than 1 gives a
        degenerate embedding; a warning says so).
    """

    name = "lle"
    version = "2"

    def __init__(self, n_components=12, n_neighbors=20, reg=1e-3, pca_components=50,
                 downscale=2, n_landmarks=None, eigen_solver="lobpcg", tol=1e-9,
                 random_state=0):
        self.n_components = n_components
        self.n_neighbors = n_neighbors
        self.reg = reg
        self.pca_components = pca_components
        self.downscale = downscale
        self.n_landmarks = n_landmarks
        self.eigen_solver = eigen_solver
        self.tol = tol
        self.random_state = random_state

    # the reduced representation in which neighbours are searched
    def _reduce(self, images):
        from toolkit_plugins.pca import downscale, project

        small = downscale(images, int(self.downscale or 1))
        if self.pca_mean_ is None:
            return small.reshape(len(small), -1).astype(np.float64) / 255.0
        return project(small, self.pca_mean_, self.pca_components_)

    def _fit(self, images):
        from scipy.sparse.csgraph import connected_components
        from sklearn.neighbors import NearestNeighbors

        from toolkit_plugins.pca import downscale, randomized_pca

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
        seed = self._rng_seed()
        p = int(self.pca_components or 0)
        small = downscale(images, int(self.downscale or 1))
        if p and p < min(n, int(np.prod(small.shape[1:]))):
            # 2 power iterations: the neighbour search needs the subspace, not the exact
            # trailing components
            self.pca_mean_, self.pca_components_, _, _ = randomized_pca(
                small, p, n_iter=2, random_state=seed)
        else:
            self.pca_mean_ = self.pca_components_ = None
        z = self._reduce(images)
        rng = np.random.default_rng(seed)
        land = np.arange(n) if n_land == n else np.sort(rng.choice(n, n_land, replace=False))
        zl = z[land]
        self.nn_ = NearestNeighbors(n_neighbors=k).fit(zl)
        ind = self.nn_.kneighbors(zl, n_neighbors=k + 1, return_distance=False)
        # drop each sample itself; with duplicate images it need not come first, and then
        # the last (farthest) neighbour goes instead
        keep = ind != np.arange(n_land)[:, None]
        keep[keep.all(axis=1), -1] = False
        ind = ind[keep].reshape(n_land, k)
        w = barycenter_weights(zl, zl[ind], float(self.reg))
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
        self.landmark_reduced_ = zl
        self.eigenvalues_ = vals
        self.reconstruction_error_ = float(vals.sum())
        embedding = np.empty((n, y.shape[1]), np.float64)
        embedding[land] = y
        rest = np.setdiff1d(np.arange(n), land)
        if rest.size:
            embedding[rest] = self._map(z[rest])
        self.embedding_ = embedding
        return self

    def _map(self, z):
        """Barycentric out-of-sample map of reduced points ``z`` (n, p) onto the landmarks."""
        out = np.empty((len(z), self.landmark_embedding_.shape[1]), np.float64)
        step = 4096  # bounds the (step, k, p) neighbour array
        for s in range(0, len(z), step):
            part = z[s:s + step]
            ind = self.nn_.kneighbors(part, n_neighbors=int(self.n_neighbors),
                                      return_distance=False)
            w = barycenter_weights(part, self.landmark_reduced_[ind], float(self.reg))
            out[s:s + step] = np.einsum("nk,nkc->nc", w, self.landmark_embedding_[ind])
        return out

    def _transform(self, images):
        return self._map(self._reduce(images))
