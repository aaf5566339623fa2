"""Candidates of every target and their target costs: one rule for the offline lattice and
the stream.

Candidates of a target are its source phone's available samples (outside the held-out
sequences), sorted by sample index; their target costs ``TC = sum_t v_t M(T_{i+t}, ctx_t)``
come from :func:`toolkit.selection.costs.target_costs`, once for all the targets of one
phone. With ``max_candidates = K`` a target keeps the first K of them in (target cost,
sample index) order, then sorted by sample index like the full lists: ties at the K-th cost
go to the lower sample indices, so the choice never depends on a selection algorithm's
internal order. Both the offline lattice (:func:`toolkit.selection.build_lattice`) and the
stream (:mod:`toolkit.selection.streaming`) choose candidates here, so they choose the same
ones.

The samples' contexts and their order by phone are per-database tables, cached by content
like the neighbour table (:func:`toolkit.selection.neighbours.cached_table`): a lattice
only filters them by the held-out sequences.
"""

from __future__ import annotations

import numpy as np

from toolkit.selection import costs as _costs
from toolkit.selection.neighbours import cached_table, digest


def database_tables(os, fn, phone, n: int, silence: int, n_phones: int):
    """The sample contexts (N, 2n+1), the samples sorted by (phone, sample index) and the
    start of each phone's run in that order (n_phones + 1,), cached per database (by the
    content of ``os``, ``fn``, ``phone``)."""
    key = digest(os, fn, phone)  # hashed once, for the three tables
    sctx = cached_table("contexts", lambda: _costs.sample_context(os, fn, phone, n, silence),
                        (), (key, n, silence))

    def order():
        by = np.argsort(np.asarray(phone), kind="stable").astype(np.int64)
        start = np.searchsorted(np.asarray(phone)[by], np.arange(n_phones + 1)).astype(np.int64)
        return by, start

    by_phone, start = cached_table("phone order", order, (), (key, n_phones))
    return sctx, by_phone, start


class PhoneCandidates:
    """The available samples of every phone, for one set of held-out sequences: what a
    lattice chooses its candidates from (:meth:`choose`).

    Parameters
    ----------
    sctx : ndarray of shape (N, 2n+1), int
        The samples' contexts (:func:`toolkit.selection.costs.sample_context`).
    order, start : ndarray of int
        The samples sorted by (phone, sample index), and where each phone's run starts
        (:func:`database_tables`).
    avail : ndarray of shape (N,), bool
        The samples that may be candidates (outside the held-out sequences).
    """

    def __init__(self, sctx, order, start, avail):
        self.sctx = sctx
        self.avail = np.asarray(avail, dtype=bool)
        self._order, self._start = order, start
        self._phone: dict = {}

    def by_phone(self, b: int) -> np.ndarray:
        """Phone ``b``'s available samples, sorted by sample index (read-only)."""
        hit = self._phone.get(b)
        if hit is None:
            seg = self._order[self._start[b]:self._start[b + 1]]
            hit = self._phone[b] = seg[self.avail[seg]]
            hit.flags.writeable = False
        return hit

    def choose(self, b: int, M, target_ctx, v, K=None):
        """Candidates and raw target costs of targets whose candidates are phone ``b``'s.

        Parameters
        ----------
        b : int
            The source phone.
        M : ndarray of shape (n_phones, n_phones)
        target_ctx : ndarray of shape (R, 2n+1), int
            The targets' context rows (:func:`toolkit.selection.costs.target_context`).
        v : ndarray of shape (2n+1,)
            Normalised context weights.
        K : int, optional
            ``max_candidates``; None (or at least the phone's sample count): all of them.

        Returns
        -------
        full : bool
            True when every target keeps all of phone ``b``'s samples (one shared array).
        sets : list of R ndarrays of int64
            Each target's candidates, sorted by sample index (``by_phone(b)`` when full).
        tcs : ndarray of shape (R, L), or list of R ndarrays
            Their raw target costs.
        """
        C = self.by_phone(b)
        TC = _costs.target_costs(M, target_ctx, self.sctx[C], v)
        if K is None or K >= len(C):
            return True, [C] * len(TC), TC
        sets, tcs = [], []
        for row in TC:
            keep = first_k(row, K)
            sets.append(C[keep])
            tcs.append(row[keep])
        return False, sets, tcs


def first_k(cost, K: int) -> np.ndarray:
    """Positions of the first ``K`` entries of ``cost`` in (cost, position) order, sorted by
    position; ``0 < K < len(cost)``. Linear time: one partition finds the K-th cost, and of
    the entries equal to it the lowest positions are kept (the partition's own choice
    stands when it took them all)."""
    part = np.argpartition(cost, K - 1)
    first = part[:K]
    level = cost[part[K - 1]]
    if np.count_nonzero(cost == level) == np.count_nonzero(cost[first] == level):
        keep = first  # every entry at the K-th cost is in: no tie to break
    else:
        below = first[cost[first] < level]
        keep = np.concatenate([below, np.flatnonzero(cost == level)[:K - len(below)]])
    keep.sort()
    return keep
