"""Same-sequence neighbour tables: the sparse fix-up of the all-pairs concatenation costs.

The all-pairs computation (:mod:`toolkit.selection.minplus`) prices every pair of candidates
of two consecutive steps as a jump, ``w_p + f``. Only a candidate's same-sequence neighbours
(frame offsets ``-(p-1) .. p-1``, the only pairs with ``g < w_p``) cost less; these tables
list them per step, with their exact ``g`` and charged ``f``
(:func:`toolkit.selection.costs.offset_costs`: none on a free natural continuation, else
from the feature differences, with no cancellation, unlike the matrix-product form), so
that overwriting or adding those few pairs gives the exact cost of every pair.

Speed. The neighbours of every sample are found once through a per-sample table
(:func:`neighbour_table`), not a loop over pairs, and the tables of many steps are built
together in a few vectorised passes; memory stays bounded by dropping the oldest tables of
long utterances (searches go forward).
"""

from __future__ import annotations

import hashlib
from typing import NamedTuple

import numpy as np

#: Steps whose neighbour tables are built together, and the most table rows kept.
SPARSE_STEPS = 256
SPARSE_ROWS = 1 << 19


class StepNeighbours(NamedTuple):
    """The same-sequence neighbours, among the candidates of step ``i - 1``, of each candidate
    of step ``i`` (``L`` candidates, ``2p - 1`` frame offsets, ``n`` neighbour pairs).

    Attributes
    ----------
    pos : ndarray of shape (L, 2p - 1), int64
        Position in ``candidates(i - 1)`` of the neighbour at each offset; -1 where there is
        none.
    cost : ndarray of shape (L, 2p - 1), float64
        Its weighted cost ``alpha_c * (g + f)`` (``f`` as charged); inf where there is none.
    rows : ndarray of shape (n,), int64
        The existing pairs, as lists: the position ``j`` in ``candidates(i)`` ...
    prev : ndarray of shape (n,), int64
        ... the position ``k`` in ``candidates(i - 1)`` ...
    weighted : ndarray of shape (n,), float64
        ... the weighted cost ``alpha_c * (g + f)`` ...
    g, f : ndarray of shape (n,)
        ... and the raw ``g`` and charged ``f``.
    """

    pos: np.ndarray
    cost: np.ndarray
    rows: np.ndarray
    prev: np.ndarray
    weighted: np.ndarray
    g: np.ndarray
    f: np.ndarray


#: Per-database tables kept by :func:`cached_table` (the most recent ones: three kinds per
#: database and context width, for a few databases at once).
TABLE_CACHE_SIZE = 16
_TABLES: dict = {}


def digest(*arrays) -> str:
    """A hash of the arrays' dtypes, shapes and contents."""
    h = hashlib.blake2b(digest_size=16)
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(memoryview(a).cast("B"))
    return h.hexdigest()


def cached_table(kind: str, make, arrays, extra=()):
    """``make()`` (an array, or a tuple of arrays), remembered by the content of ``arrays``
    (and ``extra``, hashable).

    The per-database tables (sample contexts, neighbour tables) depend on the database's
    ``os``, ``fn`` and ``phone`` only, not on the targets or the held-out sequences: a
    training run or a comparison builds hundreds of lattices over one database and reuses
    them. Keyed by a hash of the array contents (about a millisecond at 90000 samples; a
    caller that looks up several tables of one database passes its :func:`digest` in
    ``extra`` and no arrays), so a changed array never serves a stale table; the result is
    read-only and shared.
    """
    key = (kind, digest(*arrays), tuple(extra))
    hit = _TABLES.get(key)
    if hit is None:
        hit = make()
        for a in (hit if isinstance(hit, tuple) else (hit,)):
            a.flags.writeable = False
        _TABLES[key] = hit
        while len(_TABLES) > TABLE_CACHE_SIZE:
            _TABLES.pop(next(iter(_TABLES)))
    else:  # most recently used last
        _TABLES[key] = _TABLES.pop(key)
    return hit


def neighbour_table(os, fn, deltas) -> np.ndarray:
    """``nbr[j, c]``: the sample of sequence ``os[j]`` with frame ``fn[j] - deltas[c]``.

    Returns an int64 array of shape (n_samples, len(deltas)); ``n_samples`` where there is
    no such sample (an index one past the end, so it can address a padded lookup table).
    """
    os = np.asarray(os, dtype=np.int64)
    fn = np.asarray(fn, dtype=np.int64)
    deltas = np.asarray(deltas, dtype=np.int64)
    N = len(os)
    if N == 0:
        return np.zeros((0, len(deltas)), dtype=np.int64)
    span = int(fn.max() - fn.min()) + 2 * int(np.max(np.abs(deltas))) + 2
    key = os * span + (fn - fn.min())
    order = np.argsort(key, kind="stable")
    skey = key[order]
    want = skey[:, None] - deltas[None, :]
    # frames are nearly always consecutive, so the neighbour usually sits delta places away
    # in sorted order; binary search only for the rest (gaps, sequence ends)
    k = np.clip(np.arange(N)[:, None] - deltas[None, :], 0, N - 1)
    hit = skey[k] == want
    miss = np.nonzero(~hit)
    if miss[0].size:
        kk = np.minimum(np.searchsorted(skey, want[miss]), N - 1)
        k[miss] = kk
        hit[miss] = skey[kk] == want[miss]
    out = np.empty((N, len(deltas)), dtype=np.int64)
    out[order] = np.where(hit, order[k], N)
    return out


class NeighbourTables:
    """The :class:`StepNeighbours` of every step of one lattice, built on demand and cached
    per pair of candidate sets (steps with the same pair share one table).

    Parameters
    ----------
    os, fn : ndarray of shape (n_samples,), int
        Sequence and frame number of every sample.
    sets : list of ndarray of int
        The lattice's candidate arrays.
    set_of_step : ndarray of shape (T,), int
        Which of ``sets`` each step uses.
    Q : ndarray of shape (n_samples, d)
        Centred features in the search's dtype (their differences give ``f``).
    deltas, g_col, f_col : ndarray of shape (2p - 1,)
        Frame offsets ``fn[b] - fn[a]`` with ``g < w_p``, their ``g``, and 1 where ``f`` is
        charged at that offset, 0 where not (:func:`toolkit.selection.costs.offset_costs`).
    alpha_c : float
    """

    def __init__(self, os, fn, sets, set_of_step, Q, deltas, g_col, f_col, alpha_c: float):
        self._os = os
        self._sets = sets
        self._set_of_step = set_of_step
        self._Q = Q
        self._g_col = g_col
        self._f_col = np.asarray(f_col, dtype=Q.dtype)
        self._alpha_c = alpha_c
        deltas = np.asarray(deltas, dtype=np.int64)
        self._nbr = cached_table("neighbours", lambda: neighbour_table(os, fn, deltas),
                                 (os, fn, deltas))
        self._cache: dict = {}
        #: Rows (candidates of a step) held in the cached tables.
        self.n_rows = 0

    def __len__(self) -> int:
        """Number of cached tables."""
        return len(self._cache)

    def step(self, i: int) -> StepNeighbours:
        """The neighbours of step ``i``'s candidates among step ``i - 1``'s (``i >= 1``)."""
        sos = self._set_of_step
        key = (int(sos[i - 1]), int(sos[i]))
        hit = self._cache.get(key)
        if hit is None:
            self._build(i)
            hit = self._cache[key]
        return hit

    def clear(self) -> None:
        """Free the cached tables."""
        self._cache.clear()
        self.n_rows = 0

    def _build(self, i: int) -> None:
        """Tables of the distinct set pairs of steps ``i .. i + SPARSE_STEPS``.

        A few vectorised passes over all those pairs (positions found by one binary search
        in the sorted keys of all their previous sets) instead of a handful of
        small numpy calls per step, which would dominate with capped candidate lists. When
        the tables exceed ``SPARSE_ROWS`` rows the oldest are dropped (and rebuilt if asked
        for again).
        """
        sos = self._set_of_step
        stop = min(len(sos), i + SPARSE_STEPS)
        keys = [k for k in dict.fromkeys(zip(sos[i - 1:stop - 1].tolist(), sos[i:stop].tolist()))
                if k not in self._cache]
        if not keys:
            return
        N = len(self._os)
        As = [self._sets[ka] for ka, _ in keys]
        Bs = [self._sets[kb] for _, kb in keys]
        lenA = np.array([len(x) for x in As])
        lenB = np.array([len(x) for x in Bs])
        offA = np.concatenate([[0], np.cumsum(lenA)])
        offB = np.concatenate([[0], np.cumsum(lenB)])
        Acat = np.concatenate(As)
        Bcat = np.concatenate(Bs)
        pid = np.arange(len(keys))
        pa = np.repeat(pid, lenA)
        pb = np.repeat(pid, lenB)
        nb = self._nbr[Bcat]  # (rows, 2p-1); N where the frame does not exist
        # position lookup by binary search: every candidate array is sorted by sample index,
        # so the keys pair * (N + 1) + sample of all the previous sets, concatenated, are
        # sorted too; "no such frame" (N) is never a candidate. No table of size N per pair.
        akey = pa * (N + 1) + Acat
        want = pb[:, None] * (N + 1) + nb
        k = np.minimum(np.searchsorted(akey, want), len(akey) - 1)
        P = np.where(akey[k] == want, k - offA[pb][:, None], -1)
        jj, cc_ = np.nonzero(P >= 0)
        # f from the differences of the (centred) features in the search's dtype: no
        # cancellation, unlike the matrix-product form used for all pairs
        Q = self._Q
        diff = Q[Bcat[jj]] - Q[Acat[offA[pb[jj]] + P[jj, cc_]]]
        fv = np.sqrt(np.einsum("ij,ij->i", diff, diff)) * self._f_col[cc_]
        gv = self._g_col[cc_]
        wv = self._alpha_c * (gv + fv)
        w = np.full(P.shape, np.inf)
        w[jj, cc_] = wv
        # split the flat pair lists by owner (rows are grouped by pair, in order)
        cut = np.searchsorted(jj, offB)
        for q, key in enumerate(keys):
            r0, r1 = offB[q], offB[q + 1]
            e0, e1 = cut[q], cut[q + 1]
            rows = jj[e0:e1]
            self._cache[key] = StepNeighbours(P[r0:r1], w[r0:r1], rows - r0,
                                              P[rows, cc_[e0:e1]], wv[e0:e1], gv[e0:e1],
                                              fv[e0:e1])
        self.n_rows += int(offB[-1])
        fresh = set(keys)
        while self.n_rows > SPARSE_ROWS:
            old = next((k for k in self._cache if k not in fresh), None)
            if old is None:
                break
            self.n_rows -= len(self._cache.pop(old).pos)
