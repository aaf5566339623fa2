"""The eigenproblem of LLE: the bottom eigenvectors of ``M = (I - W)^T (I - W)``.

``I - W`` (:func:`reconstruction_operator`) holds each sample's negated barycentric
weights; ``trace(Y^T M Y)`` is the error of reconstructing every sample's coordinates from
its neighbours', and the embedding is the ``n_components`` bottom eigenvectors of ``M``
orthogonal to the constant vector, which ``M`` annihilates (:func:`bottom_eigenvectors`).

Two solvers: LAPACK on the dense ``M`` (exact, O(n^3) time and O(n^2) memory; used below
:data:`DENSE_BELOW` samples) and LOBPCG on the sparse ``M`` with the constant vector as a
constraint, preconditioned by the sparse LU of ``I - W + eps I``, whose plain and
transposed solves together nearly apply ``M^-1`` (:func:`preconditioner_lu`). The LU is
Intel MKL PARDISO's (:mod:`toolkit_plugins.lle.pardiso`) where MKL loads, else scipy's
SuperLU; both take it in a nested-dissection order from METIS (PARDISO its own,
SuperLU :func:`fill_reducing_order`), which keeps its fill small. Either way the constant
vector is then removed exactly and the rest rotated onto ``M``'s eigenvectors
(Rayleigh-Ritz), so that a nearly degenerate bottom of the spectrum cannot leave a constant
component in the result.
"""

from __future__ import annotations

import time
import warnings

import numpy as np

#: The values of ``LLEFeatures(eigen_solver=...)``.
EIGEN_SOLVERS = ("lobpcg", "dense")
#: Below this many samples the dense solver is used anyway (faster, and exact).
DENSE_BELOW = 2000
#: Up to this many samples a failed LOBPCG falls back to the dense solver (8000: 0.5 GB).
DENSE_FALLBACK_MAX = 8000


def reconstruction_operator(weights, indices):
    """The sparse ``I - W`` whose rows hold each sample's negated barycentric weights.

    ``M = (I - W)^T (I - W)`` is LLE's cost matrix: ``trace(Y^T M Y)`` is the error of
    reconstructing each sample's coordinates from its neighbours'.

    Parameters
    ----------
    weights, indices : ndarray of shape (n, k)
        Entries with ``indices < 0`` are absent (rows with fewer neighbours, as
        :func:`toolkit_plugins.lle.neighbours.bridged_neighbours` pads them).

    Returns
    -------
    scipy.sparse.csc_matrix of shape (n, n)
    """
    from scipy import sparse

    n, k = weights.shape
    if (indices >= 0).all():
        w = sparse.csr_matrix((weights.ravel(), indices.ravel(), np.arange(0, n * k + 1, k)),
                              shape=(n, n))
    else:
        keep = indices >= 0
        w = sparse.csr_matrix((weights[keep], (np.nonzero(keep)[0], indices[keep])),
                              shape=(n, n))
    return (sparse.identity(n, format="csr") - w).tocsc()


def bottom_eigenvectors(a, n_components: int, *, solver: str = "lobpcg", tol: float = 1e-9,
                        max_iter: int = 300, random_state: int = 0, timings=None,
                        factorisation: str = "auto"):
    """Bottom eigenvectors of ``M = a^T a`` orthogonal to the constant vector.

    Parameters
    ----------
    a : sparse matrix of shape (n, n)
        ``I - W`` with rows of ``W`` summing to 1 (so ``a @ 1 = 0``).
    n_components : int
    solver : {'lobpcg', 'dense'}
        'lobpcg': LOBPCG on ``M`` in the complement of the constant vector, preconditioned
        by the sparse LU of ``a + eps I``, solved plainly and transposed (for
        ``n > DENSE_BELOW``;
        should it break down, the dense solver up to
        ``DENSE_FALLBACK_MAX`` samples); 'dense': LAPACK on the dense ``M`` (exact, O(n^3)).
    tol, max_iter : LOBPCG's tolerance and iteration limit.
    factorisation : {'auto', 'pardiso', 'superlu'}
        Who takes the preconditioner's LU (:func:`preconditioner_lu`).
    timings : dict, optional
        Receives the seconds of the 'factorisation' (the preconditioner) and of the
        'eigensolver' (the iterations or LAPACK, and the final rotation).

    Returns
    -------
    vectors : ndarray of shape (n, n_components)
        Orthonormal columns, orthogonal to the constant vector, eigenvalues ascending.
    values : ndarray of shape (n_components,)
    """
    from scipy import sparse

    timings = {} if timings is None else timings
    t0 = time.perf_counter()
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
                           seed=random_state, timings=timings, factorisation=factorisation)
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
    timings["eigensolver"] = (timings.get("eigensolver", 0.0) + time.perf_counter() - t0
                              - timings.get("factorisation", 0.0))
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


#: The values of ``LLEFeatures(factorisation=...)``: who factorises ``I - W + eps I``.
FACTORISATIONS = ("auto", "pardiso", "superlu")


def resolve_factorisation(name: str) -> str:
    """'pardiso' or 'superlu' for a value of :data:`FACTORISATIONS` ('auto': PARDISO where
    the ``mkl`` wheel loads, else SuperLU)."""
    from toolkit_plugins.lle import pardiso

    if name not in FACTORISATIONS:
        raise ValueError(f"factorisation must be one of {FACTORISATIONS}, got {name!r}")
    if name == "auto":
        return "pardiso" if pardiso.available() else "superlu"
    if name == "pardiso" and not pardiso.available():
        raise ValueError("factorisation='pardiso' needs Intel MKL (run 'pip install mkl', "
                         "x86-64 only) or factorisation='superlu'")
    return name


class _Preconditioner:
    """``b -> (a + shift I)^-1 (a + shift I)^-T b`` from one LU, with :meth:`close`."""

    def __init__(self, solve, close=lambda: None, nnz=None):
        self._solve, self.close, self.nnz = solve, close, nnz

    def __call__(self, b):
        return self._solve(np.asarray(b, np.float64))


def preconditioner_lu(a, shift: float = 1e-6, factorisation: str = "auto"):
    """A solver ``b -> (a + shift I)^-1 (a + shift I)^-T b``, nearly ``(a^T a)^-1``.

    With ``factorisation='pardiso'`` (the default where Intel MKL loads), MKL PARDISO's LU in
    its own METIS order (:class:`toolkit_plugins.lle.pardiso.PardisoLU`): at 60000 samples it
    factorises in 72.6 s against SuperLU's 421.1 s, and it solves blocks of vectors at once.
    With 'superlu', scipy's SuperLU in a nested-dissection order with the diagonal preferred
    as pivot (``I - W`` has a unit diagonal); without pymetis, in SuperLU's COLAMD order.
    The returned callable has ``close()`` (frees the factor) and ``nnz`` (of the factor).
    """
    from scipy import sparse
    from scipy.sparse.linalg import splu

    n = a.shape[0]
    shifted = (a + shift * sparse.identity(n, format="csc")).tocsc()
    if resolve_factorisation(factorisation) == "pardiso":
        from toolkit_plugins.lle.pardiso import PardisoLU

        lu = PardisoLU(shifted)
        return _Preconditioner(lambda b: lu.solve(lu.solve(b, trans=True)), lu.close, lu.nnz)
    perm = fill_reducing_order(a)
    if perm is None:
        warnings.warn("pymetis is not installed: the LLE fit uses SuperLU's COLAMD ordering, "
                      "about 10x slower at 20000 images; run 'pip install pymetis' (a "
                      "dependency of toolkit)", RuntimeWarning, stacklevel=4)
        lu = splu(shifted, permc_spec="COLAMD")
        return _Preconditioner(lambda b: lu.solve(lu.solve(b, trans="T")),
                               nnz=lu.L.nnz + lu.U.nnz)
    inverse = np.empty(n, np.int64)
    inverse[perm] = np.arange(n)
    permuted = shifted.tocsr()[perm][:, perm].tocsc()

    # one LU, solved plainly and transposed: scipy 1.17's SuperLU solves a block of
    # vectors transposed about as fast as plainly (16 against 18 s for 17 vectors at 20000
    # samples, measured on a loaded machine), so a second LU of the transpose (which
    # earlier SuperLU builds needed, at twice the memory and CPU time) no longer pays
    lu = splu(permuted, permc_spec="NATURAL", diag_pivot_thresh=1e-3,
              options={"SymmetricMode": True})

    def solve(b):
        # (P s P^T)^-1 (P s P^T)^-T = P s^-1 s^-T P^T
        return lu.solve(lu.solve(b[perm], trans="T"))[inverse]

    return _Preconditioner(solve, nnz=lu.L.nnz + lu.U.nnz)


def _lobpcg(a, m, k: int, *, tol: float, max_iter: int, seed: int, timings: dict,
            factorisation: str = "auto"):
    """``k`` bottom eigenvectors of ``m = a^T a`` orthogonal to the constant vector, by
    LOBPCG with an LU preconditioner."""
    # a is singular (a @ 1 = 0); the small shift makes it invertible without moving the
    # preconditioner far from m^-1 on the wanted eigenvectors
    t0 = time.perf_counter()
    solve = preconditioner_lu(a, 1e-6, factorisation)
    timings["factorisation"] = time.perf_counter() - t0
    try:
        return _iterate(m, solve, k, tol=tol, max_iter=max_iter, seed=seed)
    finally:
        solve.close()


def _iterate(m, solve, k: int, *, tol: float, max_iter: int, seed: int):
    from scipy.sparse.linalg import LinearOperator, lobpcg

    n = m.shape[0]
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
                      "inexact", RuntimeWarning, stacklevel=5)
    return vecs


