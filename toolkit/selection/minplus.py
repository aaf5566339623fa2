"""The min-plus kernel of the Viterbi step: ``best[j] = min_k acc[k] + alpha_c CC(k, j)`` over
two candidate sets, blocked and pruned exactly, and the matrix-product form of the feature
distances it is built on.

Speed. ``|q_a - q_b|^2`` for all pairs of two sets is one matrix product of augmented vectors,
``[q, |q|^2, 1] . [-2q, 1, |q|^2]``, on centred features (distances are unchanged and the
product loses less precision to cancellation); ``alpha_c^2`` is folded into one side, so the
square root gives ``alpha_c f`` with no extra pass. Every pair is priced ``w_p + f`` and the
few same-sequence neighbours, which cost less (``0 <= g <= w_p``, and the charged ``f`` is
between 0, on a free natural continuation, and ``f``), are taken from the step's neighbour
tables (:mod:`toolkit.selection.neighbours`) with their exact cost.

Pruning, and why it is exact. Every pair's exact cost is at most its dense price
``w_p + f``, so the dense price of any pair, like the exact cost of any neighbour, is an
upper bound of ``best[j]``. Since ``f >= 0``, a predecessor ``k`` can win the dense part
for ``j`` only if ``acc[k] + alpha_c w_p`` is below an upper bound ``u[j]`` of ``best[j]``:
the better of the best neighbour and the cheapest-``acc`` predecessor; a neighbour that is
cut from the dense part is still compared through its exact cost. With the predecessors
sorted by ``acc``, each ``j`` needs only a prefix of them; rows with similar prefix lengths
share a block that fits a core's cache. Before that, predecessors that another one
*dominates* are dropped: if ``acc[k'] + alpha_c f(k', k) <= acc[k]``, the triangle inequality
gives ``acc[k'] + alpha_c f(k', j) <= acc[k] + alpha_c f(k, j)`` for every ``j``, so ``k``
never prices a jump below ``k'`` (the cheapest :data:`DOMINATORS` are tried as ``k'``; on
the built-in speaker this keeps about a quarter of the predecessors, and the tests leave
room for the float round-off of the product form). The result is the minimum, not an
approximation.
Steps with fewer than :data:`DIRECT_ELEMENTS` pairs are computed whole in one block instead,
where the bookkeeping would cost more than it saves.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

#: Elements of one block of the all-pairs computation (512 KB in float32, within a core's
#: 1 MB L2 cache here). With the direct bound below (1 << 16 and 1 << 17 before), the steps
#: of a 20000-sample search ran 10 to 30 % faster in three interleaved replays; at 60000 the
#: difference was within the noise.
BLOCK_ELEMENTS = 1 << 17
#: Below this many pairs a Viterbi step is computed whole, unpruned: fewer numpy calls.
DIRECT_ELEMENTS = 1 << 19
#: Steps with more predecessors than this first drop the dominated ones.
DOMINANCE_MIN = 384
#: How many of the cheapest predecessors are tried as dominators of the others (192
#: before: in interleaved replays of a 60000-sample search 128 was 11 % faster at the
#: minimum, twice; at 20000 the same within the noise).
DOMINATORS = 128


class PairVectors(NamedTuple):
    """Augmented feature vectors whose products are squared distances, in one dtype.

    Attributes
    ----------
    U : ndarray of shape (n_samples, d + 2)
        ``[q, |q|^2, 1]`` of the centred features ``q``.
    V0 : ndarray of shape (n_samples, d + 2)
        ``[-2q, 1, |q|^2]``: ``U[b] . V0[a] = |q_a - q_b|^2``.
    Vc : ndarray of shape (n_samples, d + 2)
        ``alpha_c^2 * V0``: ``U[b] . Vc[a] = (alpha_c f)^2``.
    Q : ndarray of shape (n_samples, d)
        The centred features, for exact differences.
    """

    U: np.ndarray
    V0: np.ndarray
    Vc: np.ndarray
    Q: np.ndarray


def pair_vectors(features, alpha_c: float, dtype=np.float32, rows=None) -> PairVectors:
    """The :class:`PairVectors` of ``features`` (n_samples, d) for weight ``alpha_c``,
    centred on their mean.

    With ``rows`` (sorted sample indices), only those rows are computed, centred on their
    own mean; every other row is zero and must not be read (a lattice reads its
    candidates' rows only, so its cost does not grow with the database).
    """
    dtype = np.dtype(dtype)
    features = np.asarray(features)
    n, d = features.shape
    q = np.asarray(features if rows is None else features[rows], dtype=np.float64)
    q = q - q.mean(axis=0) if len(q) else q
    sq = np.einsum("ij,ij->i", q, q)
    # the four side by side in one array, returned as column views: filled in place, and
    # scattered to the sample indices in one step
    w = d + 2
    C = np.empty((len(q), 3 * w + d), dtype=dtype)
    C[:, :d], C[:, d], C[:, d + 1] = q, sq, 1.0
    C[:, w:w + d], C[:, w + d], C[:, w + d + 1] = -2.0 * q, 1.0, sq
    np.multiply(C[:, w:2 * w], dtype.type(alpha_c * alpha_c), out=C[:, 2 * w:3 * w])
    C[:, 3 * w:] = q
    if rows is None or (len(rows) == n and (n == 0 or int(rows[-1]) - int(rows[0]) == n - 1)):
        # every sample a candidate (sorted rows spanning n - 1): nothing to scatter
        out = C
    else:
        # the rows' values at their sample indices, zero elsewhere
        out = np.zeros((n, 3 * w + d), dtype=dtype)
        out[rows] = C
    return PairVectors(out[:, :w], out[:, w:2 * w], out[:, 2 * w:3 * w], out[:, 3 * w:])


def distances(vectors: PairVectors, rows, cols) -> np.ndarray:
    """Raw feature distances ``f`` between samples ``rows`` and ``cols``, all pairs.

    Returns
    -------
    ndarray of shape (len(rows), len(cols)), in the vectors' dtype
    """
    return _root(vectors.V0[rows] @ vectors.U[cols].T)


def _root(s):
    """``sqrt(|s|)`` in place: the distance from the product form's squared distance.

    The product can fall a little below zero for (nearly) equal vectors, by less than its
    round-off (:func:`_tolerance`); folding that back with ``abs`` instead of clamping to
    zero moves ``f`` by no more than the same bound, and ``np.abs`` runs about five times
    faster than ``np.maximum(s, 0)`` (which handles NaN), the costliest pass of a step.
    """
    np.abs(s, out=s)
    return np.sqrt(s, out=s)


def step_arguments(A, acc, prev):
    """The checked arguments of a ``best_transitions(i, acc, prev)`` query over the previous
    step's candidates ``A``: ``(acc as float64, prev positions or None, the predecessors'
    sample indices)``."""
    acc = np.asarray(acc, dtype=np.float64)
    prev_pos = None if prev is None else np.asarray(prev, dtype=np.int64)
    n_prev = len(A) if prev_pos is None else len(prev_pos)
    if acc.shape != (n_prev,):
        raise ValueError(f"acc must have shape ({n_prev},), got {acc.shape}")
    if not np.isfinite(acc).all():
        raise ValueError("acc must be finite")
    return acc, prev_pos, (A if prev_pos is None else A[prev_pos])


def best_transitions(vectors: PairVectors, rows, cols, acc, wp: float, nb, n_prev: int,
                     prev=None):
    """``best[j] = min_k acc[k] + alpha_c CC(rows[k], cols[j])``, and the minimising ``k``.

    Parameters
    ----------
    vectors : PairVectors
        With ``alpha_c`` folded in (its ``Vc``).
    rows : ndarray of shape (K,), int
        Sample indices of the predecessors ``acc`` refers to (a step's candidates, or the
        subset ``prev`` of them).
    cols : ndarray of shape (L,), int
        Sample indices of the step's candidates.
    acc : ndarray of shape (K,), float64
        Accumulated costs (finite).
    wp : float
        ``alpha_c * w_p``, the weighted cost of a jump.
    nb : StepNeighbours
        The step's same-sequence neighbour tables (positions among all ``n_prev``
        predecessors).
    n_prev : int
        Number of candidates of the previous step.
    prev : ndarray of shape (K,), int, optional
        Positions (among the ``n_prev``) of ``rows``; None when ``rows`` is all of them.

    Returns
    -------
    best : ndarray of shape (L,), float64
    arg : ndarray of shape (L,), int64
        Position of the best predecessor among all ``n_prev`` (not in ``prev``).
    """
    Lb = len(cols)
    # work relative to the smallest accumulated cost, so float32 keeps its precision
    off = float(acc.min())
    a = acc - off
    if len(rows) * Lb <= DIRECT_ELEMENTS:
        best, arg = _direct(vectors, rows, cols, a, wp, nb, n_prev, prev)
        return best + off, arg
    ar = np.arange(Lb)
    # sparse part: the same-sequence neighbours, with their exact g and f
    # one slot past the end holds inf, for "no neighbour" (-1) and for outside ``prev``
    a_pad = np.full(n_prev + 1, np.inf)
    if prev is None:
        a_pad[:-1] = a
    else:
        a_pad[prev] = a
    vals = a_pad[nb.pos] + nb.cost
    c = vals.argmin(axis=1)
    sbest = vals[ar, c]
    sarg = nb.pos[ar, c]

    # dense part over the predecessors no other one dominates, sorted by acc
    tol = _tolerance(vectors, rows)
    keep = _undominated(vectors, rows, a, tol) if len(rows) > DOMINANCE_MIN else None
    order = np.argsort(a if keep is None else a[keep], kind="stable")
    if keep is not None:
        order = keep[order]
    dbest, darg = _dense_prefix(vectors, rows[order], a[order], cols, wp, sbest, tol)
    darg = order[darg]
    if prev is not None:
        darg = prev[darg]
    better = sbest <= dbest
    best = np.where(better, sbest, dbest) + off
    arg = np.where(better, sarg, darg)
    return best, arg


def _tolerance(vectors, rows) -> float:
    """A bound on the error of ``alpha_c f`` from the matrix product, for these rows.

    ``|q_a - q_b|^2`` from the product errs by about ``(d + 2) eps (|q_a|^2 + |q_b|^2)``,
    which near ``f = 0`` becomes ``sqrt`` of that in ``f``: the pruning tests leave that
    much room, so that they never drop a pair the all-pairs computation would pick.
    """
    U = vectors.U
    d = U.shape[1] - 2
    if not len(rows):
        return 0.0
    alpha2 = float(vectors.Vc[rows[0], d])  # V0[:, d] is 1: this column is alpha_c^2
    qmax2 = float(U[rows, d].max())
    eps = float(np.finfo(U.dtype).eps)
    return float(np.sqrt(alpha2 * 4.0 * (d + 2) * eps * 2.0 * qmax2)) + 1e-12


def _undominated(vectors, rows, a, tol: float) -> np.ndarray:
    """Positions of the predecessors not dominated by one of the cheapest few.

    ``k`` is dominated by ``k'`` when ``a[k'] + alpha_c f(k', k) <= a[k]``: by the triangle
    inequality ``a[k'] + alpha_c f(k', j) <= a[k] + alpha_c f(k, j)`` for every ``j``, so
    ``k`` can never price a pair below ``k'`` (both as jumps, ``w_p + f``) and is left out
    of the dense part. The dominators tried are the :data:`DOMINATORS` cheapest; ties in
    ``a`` with ``f = 0`` keep both (the test leaves room for round-off).
    """
    K = len(a)
    m = min(DOMINATORS, K)
    p = np.argpartition(a, m - 1)[:m] if m < K else np.arange(K)
    p = p[np.argsort(a[p], kind="stable")]
    keep = np.arange(K)
    # two rounds: the cheapest few against everyone, then all the dominators against the
    # survivors (most are dropped by the first round, for a fraction of the work)
    for q in (p[:max(1, m // 6)], p):
        F = _root(vectors.U[rows[keep]] @ vectors.Vc[rows[q]].T)  # alpha_c f
        F += a[q].astype(F.dtype)
        # a predecessor does not dominate itself
        self_ = np.flatnonzero(np.isin(keep, q))
        col = np.full(K, -1, dtype=np.int64)
        col[q] = np.arange(len(q))
        F[self_, col[keep[self_]]] = np.inf
        low = F.min(axis=1).astype(np.float64)
        ak = a[keep]
        keep = keep[~(low + tol + 1e-6 * (1.0 + np.abs(ak)) <= ak)]
    return keep


def _dense_prefix(vectors, rows, a_sorted, cols, wp, sbest, tol: float):
    """``min_k a[k] + w_p + alpha_c f(rows[k], cols[j])`` over predecessors sorted by ``a``,
    each ``j`` compared only with the prefix that can beat its upper bound; returns the
    minimum and its position in ``rows``."""
    Lb = len(cols)
    Va = np.ascontiguousarray(vectors.Vc[rows].T)
    Ub = vectors.U[cols]
    f0 = _root(Ub @ Va[:, 0])  # alpha_c f to the cheapest predecessor
    u = np.minimum(sbest, a_sorted[0] + wp + f0)
    # room for float round-off; the cheapest predecessor is always kept
    slack = 1e-6 * (1.0 + np.abs(u)) + tol
    need = np.searchsorted(a_sorted, u - wp + slack, side="right")
    np.maximum(need, 1, out=need)
    jorder = np.argsort(need, kind="stable")
    n_sorted = need[jorder]
    acc32 = a_sorted.astype(vectors.U.dtype)
    dbest = np.empty(Lb)
    darg = np.empty(Lb, dtype=np.int64)
    s = 0
    while s < Lb:
        # rows with similar prefix lengths share a block, so little work is wasted
        n0 = int(n_sorted[s])
        e = int(np.searchsorted(n_sorted, max(2 * n0, n0 + 64), side="right"))
        e = min(e, s + max(1, BLOCK_ELEMENTS // int(n_sorted[e - 1])))
        m = int(n_sorted[e - 1])
        jj = jorder[s:e]
        S = _root(Ub[jj] @ Va[:, :m])
        S += acc32[:m]
        k = S.argmin(axis=1)
        dbest[jj] = S[np.arange(e - s), k]
        darg[jj] = k
        s = e
    dbest += wp
    return dbest, darg


def _direct(vectors, rows, cols, a, wp, nb, n_prev, prev):
    """Unpruned min-plus step in one block, for small candidate sets (few numpy calls)."""
    S = _root(vectors.U[cols] @ vectors.Vc[rows].T)
    S += a.astype(vectors.U.dtype)
    # the same-sequence neighbours: their true cost instead of w_p + f
    jj, pp, ww = nb.rows, nb.prev, nb.weighted
    if prev is not None:
        inv = np.full(n_prev, -1, dtype=np.int64)
        inv[prev] = np.arange(len(prev))
        q = inv[pp]
        keep = q >= 0
        jj, pp, ww = jj[keep], q[keep], ww[keep]
    S[jj, pp] = a[pp] + ww - wp
    k = S.argmin(axis=1)
    best = S[np.arange(len(cols)), k].astype(np.float64) + wp
    return best, (k if prev is None else prev[k])
