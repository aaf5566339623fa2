"""The selection lattice a selector reads: candidates per target frame, their target costs,
and the concatenation costs between the candidates of consecutive frames, computed on demand.

A selector sees only this object; it never computes a cost itself, so every selector
optimises exactly the same objective (DESIGN.md, Contracts). Candidates are addressed by
*position*: ``lattice.candidates(i)[k]`` is the sample index of candidate ``k`` of step ``i``.
One rule holds for every cost a selector reads: it is the term the objective adds, weighted
(``alpha_t * TC``, ``alpha_c * CC``), unless asked for ``weighted=False``, the raw definition.

Speed (DESIGN.md, Performance). ``CC = g + f`` for all pairs of two candidate sets is
computed as ``w_p + f`` with ``f`` from one matrix product of augmented feature vectors
(``[q, |q|^2, 1] . [-2q, 1, |q|^2] = |q_a - q_b|^2``), and then lowered for the few
same-sequence neighbours (frame offsets ``-(p-1) .. p-1``), found through a per-sample
neighbour table rather than a loop over pairs; their ``g`` and charged ``f`` come from
:func:`toolkit.selection.costs.offset_costs` (``f`` from the feature differences, exactly;
none on a free natural continuation). This is correct because ``0 <= g <= w_p`` and
``0 <= charged f <= f``: no pair costs more than ``w_p + f``. The Viterbi step
(:meth:`Lattice.best_transitions`) is also pruned exactly: a predecessor that a cheaper one
dominates (``acc[k'] + alpha_c f(k', k) <= acc[k]``: by the triangle inequality it can never
price a jump lower) is dropped, and a predecessor whose accumulated cost plus ``w_p``
already exceeds a known upper bound cannot win, so each candidate is compared only with a
prefix of the remaining predecessors sorted by accumulated cost. Consecutive targets with
the same phone share one candidate set (without ``max_candidates``).

The parts: :mod:`~toolkit.selection.minplus` (the matrix-product distances and the pruned
min-plus step), :mod:`~toolkit.selection.neighbours` (the same-sequence fix-up) and
:mod:`~toolkit.selection.build` (candidates and target costs: :func:`build_lattice`).
"""

from __future__ import annotations

import numpy as np

from toolkit.selection import costs as _costs
from toolkit.selection import minplus
from toolkit.selection.neighbours import NeighbourTables


def _frozen(a: np.ndarray) -> np.ndarray:
    # arrays handed to selectors are shared by every step and every selector: read-only, so
    # that a selector adding to one in place fails instead of changing the others' costs
    a.flags.writeable = False
    return a


def _candidate_rows(sets, n: int) -> np.ndarray:
    # the pair vectors are computed on the candidates alone and centred on their mean (every
    # other row is zero and never read): the all-pairs vectors of the candidates, float
    # rounding included, then depend on the candidates alone, and their cost does not grow
    # with the rest of the database
    if not len(sets):
        return np.zeros(0, np.int64)
    if len(sets) == 1:
        return np.asarray(sets[0], dtype=np.int64)
    mask = np.zeros(n, bool)
    for s in sets:
        mask[s] = True
    return np.flatnonzero(mask)


class Lattice:
    """Candidates, target costs and concatenation costs of one utterance.

    Build it with :func:`~toolkit.selection.build_lattice` or
    :func:`~toolkit.selection.lattice_from_database`. Every cost accessor returns the
    weighted term of the objective unless given ``weighted=False``; arrays it returns are
    read-only (copy before changing them in place).

    Attributes
    ----------
    params : CostParams
    targets : Targets
    inventory : tuple of str
    M : ndarray of shape (n_phones, n_phones)
        The phone distance matrix used for the target costs.
    source_phone : ndarray of shape (T,), int
        The phone whose samples are the candidates of each step (the target phone, or its
        fallback when the database has no sample of it).
    os, fn, phone : ndarray of shape (n_samples,), int
        The database's per-sample arrays (all samples, held-out ones included).
    features : ndarray of shape (n_samples, d)
        Feature vectors as given (exact path costs are computed from these in float64;
        the all-pairs computations use them centred on the candidates, so held-out
        samples never change a candidate's numbers).
    dtype : numpy dtype
        Precision of the all-pairs computations (float32 by default).
    """

    def __init__(self, *, features, os, fn, phone, targets, params, inventory, M,
                 source_phone, set_of_step, sets, tcs, dtype=np.float32):
        self.features = features
        self.os, self.fn, self.phone = os, fn, phone
        self.targets = targets
        self.params = params
        self.inventory = tuple(inventory)
        self.M = M
        self.source_phone = source_phone
        self.dtype = np.dtype(dtype)
        self._set_of_step = np.asarray(set_of_step, dtype=np.int64)
        self._sets = [_frozen(s) for s in sets]
        self._tcs = [_frozen(t) for t in tcs]
        self._wtcs = [None] * len(tcs)
        self._vectors = minplus.pair_vectors(features, params.alpha_c, self.dtype,
                                             rows=_candidate_rows(self._sets, len(os)))
        deltas, g_col, f_col = _costs.offset_costs(params)
        self._neighbours = NeighbourTables(os, fn, self._sets, self._set_of_step,
                                           self._vectors.Q, deltas, g_col, f_col,
                                           params.alpha_c)

    # --- what a selector reads --------------------------------------------------------
    @property
    def n_steps(self) -> int:
        """Number of target frames T."""
        return len(self._set_of_step)

    def __len__(self) -> int:
        return self.n_steps

    def candidates(self, i: int) -> np.ndarray:
        """Sample indices of the candidates of step ``i``, shape ``(L_i,)`` (never empty),
        sorted."""
        return self._sets[self._set_of_step[i]]

    def n_candidates(self, i: int) -> int:
        """``L_i``, the number of candidates of step ``i``."""
        return len(self.candidates(i))

    def candidate_set_id(self, i: int) -> int:
        """Steps with the same id share one candidate array (the same object)."""
        return int(self._set_of_step[i])

    def target_costs(self, i: int, *, weighted: bool = True) -> np.ndarray:
        """Target costs of the candidates of step ``i``, shape ``(L_i,)``, float64.

        Weighted by default: ``alpha_t * TC``, the term the objective adds;
        ``weighted=False`` gives the raw ``TC``.
        """
        if not weighted:
            return self._tcs[i]
        w = self._wtcs[i]
        if w is None:
            w = self._wtcs[i] = _frozen(self.params.alpha_t * self._tcs[i])
        return w

    def concat_costs(self, i: int, prev=None, *, weighted: bool = True, parts: bool = False):
        """Concatenation costs from the candidates of step ``i-1`` to those of step ``i``.

        Parameters
        ----------
        i : int
            Step, ``1 <= i < n_steps``.
        prev : ndarray of shape (K,), int, optional
            Positions (into ``candidates(i-1)``, distinct) of the previous candidates to
            include; default all.
        weighted : bool
            ``alpha_c * CC``, the term the objective adds (default), or the raw ``CC``.
        parts : bool
            Also return the raw ``g`` and ``f``.

        Returns
        -------
        cc : ndarray of shape (K or L_{i-1}, L_i)
            ``alpha_c * (g + f)`` (``g + f`` with ``weighted=False``), in ``dtype``.
        g, f : ndarray of the same shape
            Raw (``f`` as charged: 0 on a free natural continuation); only with
            ``parts=True``.
        """
        self._check_step(i)
        A = self.candidates(i - 1)
        rows = A if prev is None else A[np.asarray(prev, dtype=np.int64)]
        f = minplus.distances(self._vectors, rows, self.candidates(i))
        g = np.full(f.shape, self.params.w_jump, dtype=self.dtype)
        nb = self._neighbours.step(i)
        jj, pp, gv, fv = nb.rows, nb.prev, nb.g, nb.f
        if prev is not None:
            inv = np.full(len(A), -1, dtype=np.int64)
            inv[np.asarray(prev, dtype=np.int64)] = np.arange(len(rows))
            pp = inv[pp]
            keep = pp >= 0
            jj, pp, gv, fv = jj[keep], pp[keep], gv[keep], fv[keep]
        g[pp, jj] = gv
        f[pp, jj] = fv
        cc = g + f
        if weighted:
            cc *= self.params.alpha_c
        return (cc, g, f) if parts else cc

    def best_transitions(self, i: int, acc, prev=None):
        """For every candidate of step ``i``, the best predecessor: a min-plus product.

        ``best[j] = min_k acc[k] + alpha_c * CC(k, j)`` over the previous candidates ``k``
        (all, or the positions ``prev``): always weighted, in the objective's units like
        ``acc``. Computed block by block and pruned exactly
        (:mod:`toolkit.selection.minplus`); the exact minimum, not an approximation.

        Parameters
        ----------
        i : int
            Step, ``1 <= i < n_steps``.
        acc : ndarray of shape (L_{i-1},) or (len(prev),)
            Accumulated (weighted) cost of each previous candidate (finite).
        prev : ndarray of shape (K,), int, optional
            Positions into ``candidates(i-1)`` that ``acc`` refers to.

        Returns
        -------
        best : ndarray of shape (L_i,), float64
        arg : ndarray of shape (L_i,), int64
            Position of the best predecessor in ``candidates(i-1)`` (not in ``prev``).
        """
        self._check_step(i)
        A = self.candidates(i - 1)
        acc, prev_pos, rows = minplus.step_arguments(A, acc, prev)
        wp = self.params.alpha_c * self.params.w_jump
        return minplus.best_transitions(self._vectors, rows, self.candidates(i), acc, wp,
                                        self._neighbours.step(i), len(A), prev_pos)

    # --- costs of a given path ------------------------------------------------------------
    def path_costs(self, positions) -> dict:
        """The cost breakdown of a path given as one candidate position per step.

        Exact, in float64 from the feature differences: the one definition every selector's
        :class:`~toolkit.selection.Path` and the brute-force reference report. Like a
        :class:`~toolkit.selection.Path`: raw per-step parts, weighted total.

        Returns
        -------
        dict with ``indices`` (T,) sample indices, ``tc``, ``g``, ``f`` (the charged feature
        distance: 0 on a free natural continuation), ``cc`` (T,) raw per-step values
        (``g[0] = f[0] = cc[0] = 0``) and ``total``
        (``alpha_t * sum tc + alpha_c * sum cc``).
        """
        pos = np.asarray(positions, dtype=np.int64).reshape(-1)
        T = self.n_steps
        if len(pos) != T:
            raise ValueError(f"a path needs one position per step ({T}), got {len(pos)}")
        for i in range(T):
            if not 0 <= pos[i] < self.n_candidates(i):
                raise ValueError(f"position {pos[i]} at step {i} is outside its "
                                 f"{self.n_candidates(i)} candidates")
        idx = np.array([self.candidates(i)[pos[i]] for i in range(T)], dtype=np.int64)
        tc = np.array([self._tcs[i][pos[i]] for i in range(T)], dtype=np.float64)
        g = np.zeros(T)
        f = np.zeros(T)
        if T > 1:
            a, b = idx[:-1], idx[1:]
            X = np.asarray(self.features)
            g[1:], f[1:] = _costs.concat_cost(self.os[a], self.fn[a], X[a], self.os[b],
                                              self.fn[b], X[b], self.params)
        cc = g + f
        total = self.params.alpha_t * tc.sum() + self.params.alpha_c * cc.sum()
        return {"indices": idx, "tc": tc, "g": g, "f": f, "cc": cc, "total": float(total)}

    def positions_of(self, indices) -> np.ndarray:
        """Candidate positions of a path given as sample indices (error if not candidates)."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        if len(idx) != self.n_steps:
            raise ValueError(f"a path needs one sample per step ({self.n_steps}), got {len(idx)}")
        out = np.empty(len(idx), dtype=np.int64)
        for i, s in enumerate(idx):
            c = self.candidates(i)
            k = np.searchsorted(c, s)
            if k >= len(c) or c[k] != s:
                raise ValueError(f"sample {s} is not a candidate of step {i}")
            out[i] = k
        return out

    def clear_cache(self) -> None:
        """Free the cached neighbour tables (rebuilt on demand)."""
        self._neighbours.clear()

    def _check_step(self, i):
        if not 1 <= i < self.n_steps:
            raise IndexError(f"concatenation costs need a step 1 <= i < {self.n_steps}, got {i}")
