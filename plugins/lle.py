"""The ``lle`` feature space: locally linear embedding (Roweis and Saul 2000), at database scale.

This is the source's parameterisation (Liu and Ostermann). scikit-learn's
``LocallyLinearEmbedding`` picks its dense eigensolver for 12 components, which costs
O(n^3) time and O(n^2) memory (446 s and 6.6 GB for 20000 images here). This version
computes the exact LLE of the 2 x 2 box-filtered images (``downscale``; 3072 values for
64 x 64 RGB), at 20000 images in about 20 s and 1.2 GB:

1. **Exact neighbours, proposed by a PCA.** The images are projected on ``pca_components``
   principal components (chunked randomized PCA, re-orthonormalised); the ``n_candidates``
   nearest in that space are the candidates, and their exact pixel distances are computed
   block by block (a METIS partition of the candidate graph groups queries that share
   candidates, so that each block is one matrix product). An orthonormal projection never
   lengthens a distance, so a sample whose ``n_neighbors``-th exact distance is below the
   PCA distance of its farthest candidate provably has its exact neighbours; the others
   (0.04 % at 20000 images) are searched by brute force.
2. **Exact barycentric weights** from each sample's local Gram matrix in the box-filtered
   pixels, again from one product per block (scikit-learn's regularisation ``reg``).
3. **The bottom eigenvectors** of the sparse ``M = (I - W)^T (I - W)`` by LOBPCG with
   the constant vector as a constraint, preconditioned with sparse LUs of ``I - W + eps I``
   and of its transpose (nearly ``M^-1``) in a nested-dissection order from METIS: 23 M
   non-zeros and 3.5 s at 20000 samples, against 76 M and 43 s with SuperLU's default
   COLAMD ordering.
4. **New images** are mapped with LLE's own out-of-sample rule: their barycentric weights
   over their exact nearest training images applied to those images' coordinates. The
   fitted object therefore keeps the training images' block sums (uint16; 123 MB for
   20000 images, as scikit-learn keeps its training data for the same purpose).

The result equals scikit-learn's exact dense LLE of the same box-filtered images (largest
subspace angle 0.002 degree on 5000 images). Neighbours and weights used to come from the
50 PCA coordinates themselves; that was 4x faster to compute but a different embedding,
measurably worse for the costs (5-NN mouth-height error 2.2 px against 1.3 px, viseme
accuracy 0.40 against 0.45 on 5000 images), so the PCA now only proposes candidates.
``tests/benchmarks/test_bench_features.py`` prints these comparisons, against the raw
pixels too.

The constant vector is removed exactly and the rest rotated onto ``M``'s eigenvectors
(Rayleigh-Ritz), instead of dropping "the first" eigenvector, which is unreliable when the
bottom of the spectrum is nearly degenerate.

``n_landmarks`` trades exactness for time and memory: the eigenproblem is solved on a
seeded random subset and the other samples are mapped out of sample (5000 of 20000 images:
10 to 15 s and 0.85 GB against 18 s and 1.2 GB), but the result is *not* the exact embedding
(subspace angles to the full solution 7 to 82 degrees, LLE cost 1200 times higher), so it
is off by default.

Measured and rejected for step 3: ARPACK shift-invert (scikit-learn's
``eigen_solver='arpack'``) spent 280 s and 2.1 GB in the sparse LU of ``M``; the LU with
the MMD ordering did not finish in 100 s; AMG-preconditioned LOBPCG (pyamg smoothed
aggregation) did not converge in 500 iterations, ``M`` being a squared, fourth-order
operator; an incomplete LU (spilu) broke LOBPCG down; the LU of a 6-neighbour ``I - W``
as preconditioner did not converge in 300 iterations; a float32 LU tripled the
iterations; shifts below 1e-6 broke LOBPCG down. Exact neighbours in the raw 64 x 64
pixels (no box filter) would need a brute-force search for 70 % of the samples (the PCA
bound is loose there: sensor noise lives outside any 50 components), about 120 s.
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
    return weights_from_gram(np.einsum("nkd,njd->nkj", diff, diff), reg)


def weights_from_gram(gram, reg: float) -> np.ndarray:
    """Barycentric weights from local Gram matrices ``gram[i] = D_i D_i^T``.

    ``D_i`` holds the differences of sample ``i``'s neighbours from it; the weights
    minimise ``|w D_i|^2`` subject to ``sum(w) = 1`` (scikit-learn's regularisation).

    Parameters
    ----------
    gram : ndarray of shape (n, k, k)
    reg : float

    Returns
    -------
    ndarray of shape (n, k)
    """
    gram = np.array(gram, dtype=np.float64)
    trace = np.trace(gram, axis1=1, axis2=2)
    ridge = reg * np.where(trace > 0, trace, 1.0)
    k = gram.shape[1]
    gram[:, np.arange(k), np.arange(k)] += ridge[:, None]
    w = np.linalg.solve(gram, np.ones((len(gram), k, 1)))[..., 0]
    return w / w.sum(axis=1, keepdims=True)


def _rows_f32(sums, index, scale, centre):
    """Rows ``index`` of the uint16 block sums, as float32 pixel values minus ``centre``."""
    rows = sums[index].astype(np.float32)
    rows *= np.float32(scale)
    rows -= centre
    return rows


def _squared_distances(q_sums, rows, t_sums, cols, scale):
    """Squared pixel distances (float64) between query ``rows`` and training ``cols``.

    Both sides are taken relative to the queries' mean, which keeps the float32 product
    accurate (distances of near neighbours are small against the pixel values).
    """
    centre = (q_sums[rows].mean(axis=0) * scale).astype(np.float32)
    a = _rows_f32(q_sums, rows, scale, centre)
    u = _rows_f32(t_sums, cols, scale, centre)
    return (np.einsum("ij,ij->i", a, a)[:, None].astype(np.float64)
            + np.einsum("ij,ij->i", u, u)[None, :] - 2.0 * (a @ u.T))


def query_blocks(neighbour_lists, size: int = 128, *, graph: bool = True):
    """Groups of about ``size`` queries that share many candidate neighbours.

    With ``graph`` (the queries are the training samples themselves), a METIS partition of
    their candidate graph; otherwise (or without pymetis) the queries sorted by their
    nearest candidate and cut into runs. A block's distances and inner products are then
    one matrix product against the union of its candidates, instead of one small product
    per query.
    """
    n = len(neighbour_lists)
    parts = max(1, n // size)
    if graph and parts > 1:
        try:
            import pymetis
        except ImportError:
            pymetis = None
        if pymetis is not None:
            from scipy import sparse

            c = neighbour_lists.shape[1]
            g = sparse.csr_matrix((np.ones(neighbour_lists.size, bool), neighbour_lists.ravel(),
                                   np.arange(0, neighbour_lists.size + 1, c)), shape=(n, n))
            g = (g + g.T).tocsr()
            g.setdiag(False)
            g.eliminate_zeros()
            g.sort_indices()
            _, member = pymetis.part_graph(parts, adjacency=pymetis.CSRAdjacency(
                g.indptr.astype(np.int64), g.indices.astype(np.int64)))
            member = np.asarray(member)
            order = np.argsort(member, kind="stable")
            cuts = np.searchsorted(member[order], np.arange(1, parts))
            return [b for b in np.split(order, cuts) if len(b)]
    order = np.argsort(neighbour_lists[:, 0], kind="stable")
    return [order[s:s + size] for s in range(0, n, size)]


def exact_neighbours(q_sums, q_z, t_sums, t_index, k: int, n_candidates: int, scale: float,
                     *, self_index=None, blocks=None, candidates=None):
    """The exact ``k`` nearest training rows of every query, in the box-filtered pixels.

    Candidates come from the PCA coordinates (``t_index``, a fitted scikit-learn
    ``NearestNeighbors`` on the training rows' coordinates ``z``); their exact distances
    are computed block by block. Because ``z`` is an orthonormal projection, PCA distances
    never exceed pixel distances: a query whose ``k``-th exact distance is below the
    PCA distance of its farthest candidate provably has its ``k`` nearest rows among the
    candidates. The others (0.04 % at 20000 images) are searched by brute force.

    Parameters
    ----------
    q_sums, t_sums : ndarray of shape (n_q, p), (n_t, p), uint16
        Block sums of the queries and the training images; times ``scale`` they are
        pixel values.
    q_z : ndarray of shape (n_q, d)
        PCA coordinates of the queries.
    t_index : sklearn.neighbors.NearestNeighbors
    k, n_candidates : int
    self_index : ndarray of shape (n_q,), optional
        The training row of each query, excluded from its neighbours (fit).
    blocks : list of index arrays, optional
        From :func:`query_blocks`; computed when not given.
    candidates : tuple of ndarray, optional
        ``t_index.kneighbors(q_z, n_neighbors=n_candidates)`` when the caller has it.

    Returns
    -------
    neighbours : ndarray of shape (n_q, k), int, nearest first
    certified : float
        Fraction of queries settled without the brute-force search.
    """
    n_t = len(t_sums)
    c = min(n_t, max(int(n_candidates), k + 1))
    dz, cand = (t_index.kneighbors(q_z, n_neighbors=c) if candidates is None
                else candidates)
    c = cand.shape[1]
    if blocks is None:
        blocks = query_blocks(cand, graph=self_index is not None)
    d2 = np.empty(cand.shape, np.float64)
    for b in blocks:
        union = np.unique(cand[b])
        full = _squared_distances(q_sums, b, t_sums, union, scale)
        d2[b] = np.take_along_axis(full, np.searchsorted(union, cand[b]), axis=1)
    if self_index is not None:
        d2[cand == np.asarray(self_index)[:, None]] = np.inf
    order = np.argsort(d2, axis=1, kind="stable")[:, :k]
    neighbours = np.take_along_axis(cand, order, axis=1)
    kth = np.sqrt(np.maximum(np.take_along_axis(d2, order[:, -1:], axis=1)[:, 0], 0.0))
    # a relative margin for the rounding of the float32 distances
    settled = (kth <= dz[:, -1] * (1 - 1e-5)) | (c == n_t)
    for s in range(0, int((~settled).sum()), 256):
        rows = np.flatnonzero(~settled)[s:s + 256]
        neighbours[rows] = _brute_force(q_sums, rows, t_sums, k, scale,
                                        None if self_index is None else self_index[rows])
    return neighbours, float(settled.mean())


def _brute_force(q_sums, rows, t_sums, k, scale, exclude):
    """The ``k`` nearest training rows of the queries ``rows`` against all training rows."""
    best_i = np.zeros((len(rows), 0), np.int64)
    best_d = np.zeros((len(rows), 0), np.float64)
    step = 4096
    for t in range(0, len(t_sums), step):
        idx = np.arange(t, min(t + step, len(t_sums)))
        d = _squared_distances(q_sums, rows, t_sums, idx, scale)
        if exclude is not None:
            d[np.asarray(exclude)[:, None] == idx[None, :]] = np.inf
        all_i = np.concatenate([best_i, np.broadcast_to(idx, d.shape)], axis=1)
        all_d = np.concatenate([best_d, d], axis=1)
        o = np.argsort(all_d, axis=1, kind="stable")[:, :k]
        best_i = np.take_along_axis(all_i, o, axis=1)
        best_d = np.take_along_axis(all_d, o, axis=1)
    return best_i


def local_grams(q_sums, t_sums, neighbours, scale: float, blocks):
    """Gram matrices of every query's neighbour differences, in the box-filtered pixels.

    Per block, one product of the union ``V`` of its neighbours with itself and with the
    queries gives ``G_i[j, l] = <v_j, v_l> - <q_i, v_j> - <q_i, v_l> + <q_i, q_i>`` (all
    relative to the block's mean, which keeps float32 accurate to about 1e-5 here).

    Returns
    -------
    ndarray of shape (n_q, k, k), float64
    """
    n_q, k = neighbours.shape
    gram = np.empty((n_q, k, k), np.float64)
    for b in blocks:
        union = np.unique(neighbours[b])
        centre = (q_sums[b].mean(axis=0) * scale).astype(np.float32)
        a = _rows_f32(q_sums, b, scale, centre)
        v = _rows_f32(t_sums, union, scale, centre)
        vv = (v @ v.T).astype(np.float64)
        qv = (a @ v.T).astype(np.float64)
        qq = np.einsum("ij,ij->i", a, a).astype(np.float64)
        pos = np.searchsorted(union, neighbours[b])
        cross = np.take_along_axis(qv, pos, axis=1)
        gram[b] = (vv[pos[:, :, None], pos[:, None, :]] - cross[:, :, None]
                   - cross[:, None, :] + qq[:, None, None])
    return gram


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
        'lobpcg': LOBPCG on ``M`` in the complement of the constant vector, preconditioned
        by the sparse LUs of ``a + eps I`` and its transpose (for ``n > DENSE_BELOW``;
        should it break down, the dense solver up to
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
            vecs = _lobpcg(a, m, n_components, tol=tol, max_iter=max_iter,
                           seed=random_state)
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


def fill_reducing_order(a):
    """A nested-dissection ordering (METIS) of the symmetrised sparsity pattern of ``a``.

    Factorising ``P a P^T`` in this order keeps the LU of ``I - W`` small: 23 M non-zeros
    and 3.5 s at 20000 samples, against 76 M and 43 s with SuperLU's own COLAMD ordering.
    Returns None when pymetis is not installed (the caller then uses COLAMD).
    """
    try:
        import pymetis
    except ImportError:
        return None
    pattern = (abs(a) + abs(a.T)).tocsr()
    pattern.setdiag(0)
    pattern.eliminate_zeros()
    pattern.sort_indices()
    perm, _ = pymetis.nested_dissection(pymetis.CSRAdjacency(
        pattern.indptr.astype(np.int64), pattern.indices.astype(np.int64)))
    perm = np.asarray(perm, np.int64)
    if not np.array_equal(np.sort(perm), np.arange(a.shape[0])):  # pragma: no cover
        raise RuntimeError("METIS returned no permutation of the LLE neighbour graph")
    return perm


def preconditioner_lu(a, shift: float = 1e-6):
    """A solver ``b -> (a + shift I)^-1 (a + shift I)^-T b``, nearly ``(a^T a)^-1``.

    The LU is taken in a nested-dissection order with the diagonal preferred as pivot
    (``I - W`` has a unit diagonal); without pymetis, in SuperLU's COLAMD order.
    """
    from scipy import sparse
    from scipy.sparse.linalg import splu

    n = a.shape[0]
    shifted = (a + shift * sparse.identity(n, format="csc")).tocsc()
    perm = fill_reducing_order(a)
    if perm is None:
        warnings.warn("pymetis is not installed: the LLE fit uses SuperLU's COLAMD ordering, "
                      "about 10x slower at 20000 images; run 'pip install pymetis' (a "
                      "dependency of toolkit)", RuntimeWarning, stacklevel=4)
        lu = splu(shifted, permc_spec="COLAMD")
        return lambda b: lu.solve(lu.solve(np.asarray(b, np.float64), trans="T"))
    inverse = np.empty(n, np.int64)
    inverse[perm] = np.arange(n)
    permuted = shifted.tocsr()[perm][:, perm].tocsc()

    def factor(x):
        return splu(x, permc_spec="NATURAL", diag_pivot_thresh=1e-3,
                    options={"SymmetricMode": True})

    # SuperLU's transposed solve is 3x slower than its plain one for a block of
    # vectors, so the transpose gets its own LU; the two factorisations run in parallel
    # (SuperLU releases the GIL; its solves are not thread-safe and stay sequential)
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(2) as pool:
        lu, lu_t = pool.map(factor, (permuted, permuted.T.tocsc()))

    def solve(b):
        b = np.asarray(b, np.float64)
        # (P s P^T)^-1 (P s P^T)^-T = P s^-1 s^-T P^T
        return lu.solve(lu_t.solve(b[perm]))[inverse]

    return solve


def _lobpcg(a, m, k: int, *, tol: float, max_iter: int, seed: int):
    """``k`` bottom eigenvectors of ``m = a^T a`` orthogonal to the constant vector, by
    LOBPCG with an LU preconditioner."""
    from scipy.sparse.linalg import LinearOperator, lobpcg

    n = m.shape[0]
    # a is singular (a @ 1 = 0); the small shift makes it invertible without moving the
    # preconditioner far from m^-1 on the wanted eigenvectors
    solve = preconditioner_lu(a, 1e-6)
    one = np.full((n, 1), 1 / np.sqrt(n))

    def deflate(x):
        x = np.asarray(x, np.float64)
        return x - one @ (one.T @ x) if x.ndim == 2 else x - one[:, 0] * (one[:, 0] @ x)

    def apply(b):
        # the constant vector (m's null vector) is a constraint of the search, and the
        # preconditioner, which amplifies it by 1 / shift^2, keeps out of its direction:
        # with the constant vector inside the block instead, LOBPCG's Gram matrices lost
        # definiteness on some 13534-image fits (breakdown, or 90 iterations)
        return deflate(solve(deflate(b)))

    pre = LinearOperator((n, n), matvec=apply, matmat=apply, dtype=np.float64)
    # a few guard vectors beyond k: the last vectors of a LOBPCG block converge slowly
    # when the gap to the next eigenvalue is small, and those are then discarded
    block = min(k + 4, n // 2)
    x0 = np.random.default_rng(seed).standard_normal((n, block))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        vals, vecs = lobpcg(m, x0, M=pre, Y=one, tol=tol, maxiter=max_iter, largest=False)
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
        map the others out of sample: faster, but no longer the exact embedding (see the
        module docstring). None or 0: all samples, exact.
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
        from toolkit_plugins.pca import box_sums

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
