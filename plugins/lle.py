"""The ``lle`` feature space: locally linear embedding (Roweis and Saul 2000), at database scale.

This is the source's parameterisation (Liu and Ostermann). scikit-learn's
``LocallyLinearEmbedding`` picks its dense eigensolver for 12 components, which costs
O(n^3) time and O(n^2) memory (446 s and 6.6 GB for 20000 images here). This version

1. reduces the images to ``pca_components`` principal components (chunked randomized PCA,
   no float copy of the images), so that the neighbour search runs in 50 dimensions instead
   of 12288;
2. finds ``n_neighbors`` nearest neighbours and the barycentric reconstruction weights of
   every sample, all samples at once (one batched ``solve`` instead of a Python loop);
3. takes the bottom eigenvectors of the sparse ``M = (I - W)^T (I - W)`` with ARPACK in
   shift-invert mode (a sparse LU of ``M``: about 2 s for 20000 samples), then removes the
   constant vector exactly and rotates the rest onto ``M``'s eigenvectors (Rayleigh-Ritz),
   instead of dropping "the first" eigenvector, which is unreliable when the bottom of the
   spectrum is nearly degenerate.

AMG-preconditioned LOBPCG (pyamg) was tried for step 3 and rejected: ``M`` is a squared,
fourth-order operator on which smoothed aggregation is a poor preconditioner, and LOBPCG
had not converged after 500 iterations (25 s for 5000 samples, reconstruction error 800
times the exact one). The quality against scikit-learn's exact dense solution is measured in
``tests/benchmarks/test_bench_features.py``.

New images are mapped out of sample the way LLE defines it: their barycentric weights over
their nearest training samples (in the PCA space) applied to those samples' coordinates.
"""

from __future__ import annotations

import warnings

import numpy as np

from toolkit.features import FeatureExtractor

EIGEN_SOLVERS = ("arpack", "dense")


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


def lle_matrix(weights, indices):
    """The sparse LLE cost matrix ``M = (I - W)^T (I - W)``.

    Parameters
    ----------
    weights, indices : ndarray of shape (n, k)

    Returns
    -------
    scipy.sparse.csr_matrix of shape (n, n)
    """
    from scipy import sparse

    n, k = weights.shape
    w = sparse.csr_matrix((weights.ravel(), indices.ravel(), np.arange(0, n * k + 1, k)),
                          shape=(n, n))
    iw = sparse.identity(n, format="csr") - w
    return (iw.T @ iw).tocsr()


def bottom_eigenvectors(m, n_components: int, *, solver: str = "arpack", tol: float = 1e-6,
                        max_iter=None, random_state: int = 0):
    """The ``n_components`` eigenvectors of ``m`` with the smallest eigenvalues above the
    constant vector, orthogonal to it.

    Parameters
    ----------
    m : sparse matrix of shape (n, n), symmetric positive semi-definite, ``m @ 1 = 0``
    n_components : int
    solver : {'arpack', 'dense'}

    Returns
    -------
    vectors : ndarray of shape (n, n_components)
        Orthonormal columns, orthogonal to the constant vector, eigenvalues ascending.
    values : ndarray of shape (n_components,)
    """
    n = m.shape[0]
    k = n_components + 1
    if solver == "dense" or n <= 4 * k:
        from scipy.linalg import eigh

        _, vecs = eigh(m.toarray(), subset_by_index=(0, k - 1))
    elif solver == "arpack":
        from scipy.sparse.linalg import eigsh

        v0 = np.random.default_rng(random_state).uniform(-1, 1, n)
        try:
            _, vecs = eigsh(m, k, sigma=0.0, tol=tol, maxiter=max_iter, v0=v0)
        except RuntimeError:
            # m is singular (its constant null vector): should the LU give up, shift below 0
            shift = -1e-9 * float(m.diagonal().mean())
            _, vecs = eigsh(m, k, sigma=shift, tol=tol, maxiter=max_iter, v0=v0)
    else:
        raise ValueError(f"eigen_solver must be one of {EIGEN_SOLVERS}, got {solver!r}")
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
    eigen_solver : {'arpack', 'dense'}, default 'arpack'
        'dense' is the exact O(n^3) solver, for small databases and reference results.
    tol : float, default 1e-6
        ARPACK tolerance.
    random_state : int, default 0

    Attributes
    ----------
    embedding_ : ndarray of shape (n_train, n_components)
        Coordinates of the training images (unit-norm columns).
    eigenvalues_ : ndarray of shape (n_components,)
    reconstruction_error_ : float
        ``trace(Y^T M Y)``, the LLE cost of ``embedding_`` (lower is better).
    n_graph_components_ : int
        Connected components of the neighbour graph (more than 1 gives a degenerate
        embedding; a warning says so).
    """

    name = "lle"
    version = "1"

    def __init__(self, n_components=12, n_neighbors=20, reg=1e-3, pca_components=50,
                 eigen_solver="arpack", tol=1e-6, random_state=0):
        self.n_components = n_components
        self.n_neighbors = n_neighbors
        self.reg = reg
        self.pca_components = pca_components
        self.eigen_solver = eigen_solver
        self.tol = tol
        self.random_state = random_state

    # the reduced representation in which neighbours are searched
    def _reduce(self, images):
        if self.pca_mean_ is None:
            return images.reshape(len(images), -1).astype(np.float64) / 255.0
        from toolkit_plugins.pca import project

        return project(images, self.pca_mean_, self.pca_components_)

    def _fit(self, images):
        from scipy.sparse.csgraph import connected_components
        from sklearn.neighbors import NearestNeighbors

        from toolkit_plugins.pca import randomized_pca

        if self.eigen_solver not in EIGEN_SOLVERS:
            raise ValueError(f"eigen_solver must be one of {EIGEN_SOLVERS}, "
                             f"got {self.eigen_solver!r}")
        n = len(images)
        k = int(self.n_neighbors)
        if not 1 <= k < n:
            raise ValueError(f"n_neighbors={k} must be at least 1 and below the number of "
                             f"images ({n})")
        if not 1 <= int(self.n_components) < n - 1:
            raise ValueError(f"n_components={self.n_components} must be between 1 and "
                             f"n_samples - 2 = {n - 2}")
        seed = self._rng_seed()
        p = int(self.pca_components or 0)
        dim = int(np.prod(images.shape[1:]))
        if p and p < min(n, dim):
            # 2 power iterations: the neighbour search needs the subspace, not the exact
            # trailing components
            self.pca_mean_, self.pca_components_, _, _ = randomized_pca(
                images, p, n_iter=2, random_state=seed)
        else:
            self.pca_mean_ = self.pca_components_ = None
        z = self._reduce(images)
        self.nn_ = NearestNeighbors(n_neighbors=k).fit(z)
        ind = self.nn_.kneighbors(z, n_neighbors=k + 1, return_distance=False)
        # drop each sample itself; with duplicate images it need not come first, and then
        # the last (farthest) neighbour goes instead
        keep = ind != np.arange(n)[:, None]
        keep[keep.all(axis=1), -1] = False
        ind = ind[keep].reshape(n, k)
        w = barycenter_weights(z, z[ind], float(self.reg))
        m = lle_matrix(w, ind)
        graph = m.copy()
        graph.data[:] = 1
        self.n_graph_components_ = int(connected_components(graph, directed=False)[0])
        if self.n_graph_components_ > 1:
            warnings.warn(
                f"the {k}-nearest-neighbour graph of the {n} images has "
                f"{self.n_graph_components_} disconnected parts; LLE then separates the parts "
                "instead of describing the mouth shapes; increase n_neighbors",
                RuntimeWarning, stacklevel=3)
        y, vals = bottom_eigenvectors(m, int(self.n_components), solver=self.eigen_solver,
                                      tol=float(self.tol), random_state=seed)
        self.embedding_ = y
        self.eigenvalues_ = vals
        self.reconstruction_error_ = float(vals.sum())
        self.train_reduced_ = z
        return self

    def fit_transform(self, images, y=None, **fit_params):
        """Fit and return ``embedding_``, the training images' own LLE coordinates.

        Returns
        -------
        ndarray of shape (n_samples, n_components), float64
        """
        return self.fit(images).embedding_.copy()

    def _transform(self, images):
        z = self._reduce(images)
        ind = self.nn_.kneighbors(z, n_neighbors=int(self.n_neighbors), return_distance=False)
        w = barycenter_weights(z, self.train_reduced_[ind], float(self.reg))
        return np.einsum("nk,nkc->nc", w, self.embedding_[ind])

