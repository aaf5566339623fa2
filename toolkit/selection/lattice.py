"""The selection lattice: candidates per target frame, their target costs, and the
concatenation costs between the candidates of consecutive frames, computed on demand.

A selector sees only this object; it never computes a cost itself, so every selector
optimises exactly the same objective (DESIGN.md, Contracts). Candidates are addressed by
*position*: ``lattice.candidates(i)[k]`` is the sample index of candidate ``k`` of step ``i``.

Speed (DESIGN.md, Performance). ``CC = g + f`` for all pairs of two candidate sets is
computed as ``w_p + f`` with ``f`` from one matrix product of augmented feature vectors
(``[q, |q|^2, 1] . [-2q, 1, |q|^2] = |q_a - q_b|^2``), and then lowered for the few
same-sequence neighbours (frame offsets ``-(p-1) .. p-1``), found through a per-sample
neighbour table rather than a loop over pairs; their ``f`` is taken from the feature
differences, exactly. This is correct because ``0 <= g <= w_p``. The Viterbi step
(:meth:`Lattice.best_transitions`) is also pruned exactly: a predecessor whose accumulated
cost plus ``w_p`` already exceeds a known upper bound cannot win, so each candidate is compared
only with a prefix of the predecessors sorted by accumulated cost. Consecutive targets with
the same phone share one candidate set (without ``max_candidates``).
"""

from __future__ import annotations

import numpy as np

from toolkit.errors import DatabaseError
from toolkit.selection import costs as _costs
from toolkit.selection.costs import CostParams

#: Elements of one block of the all-pairs computation (fits a core's L2 cache in float32).
BLOCK_ELEMENTS = 1 << 16
#: Below this many pairs a Viterbi step is computed whole, unpruned: fewer numpy calls.
DIRECT_ELEMENTS = 1 << 17
#: Steps whose neighbour tables are built together, and the most table rows kept.
SPARSE_STEPS = 256
SPARSE_ROWS = 1 << 19


class Lattice:
    """Candidates, target costs and concatenation costs of one utterance.

    Build it with :func:`build_lattice` or :meth:`Lattice.from_database`.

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
        Feature vectors as given (exact path costs are computed from these in float64).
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
        self._sets = sets
        self._tcs = tcs
        self._wtcs = [None] * len(tcs)

        a_c = params.alpha_c
        # centre the features: distances are unchanged and the matrix-product form loses
        # less precision to cancellation
        q = np.asarray(features, dtype=np.float64)
        q = q - q.mean(axis=0) if len(q) else q
        sq = np.einsum("ij,ij->i", q, q)
        n, d = q.shape
        self._U = np.empty((n, d + 2), dtype=self.dtype)
        self._U[:, :d], self._U[:, d], self._U[:, d + 1] = q, sq, 1.0
        self._V0 = np.empty((n, d + 2), dtype=self.dtype)
        self._V0[:, :d], self._V0[:, d], self._V0[:, d + 1] = -2.0 * q, 1.0, sq
        # alpha_c^2 folded in: sqrt(alpha_c^2 d^2) = alpha_c f with no extra pass
        self._Vc = self._V0 * self.dtype.type(a_c * a_c)
        self._Q = np.ascontiguousarray(q, dtype=self.dtype)

        self._deltas, g_col = _costs.g_offsets(params)
        self._g_col = g_col
        self._nbr = _neighbour_table(os, fn, self._deltas)
        self._sparse_cache: dict = {}
        self._sparse_rows = 0
        self._X = np.asarray(features, dtype=np.float64)

    # --- construction -----------------------------------------------------------------
    @classmethod
    def from_database(cls, db, features, targets, params=None, exclude_os=(), **kw) -> "Lattice":
        """The lattice of ``targets`` over the samples of ``db`` (a :class:`Database`).

        Parameters
        ----------
        db : Database
        features : ndarray of shape (len(db), d), or a FeatureSpace
            Scaled feature vectors of every sample of ``db`` (a fitted
            :class:`~toolkit.features.FeatureSpace` stands for its ``features``).
        targets : Targets
            Sampled at ``db.fps``; remapped to ``db.inventory`` by label.
        params : CostParams or dict, optional
        exclude_os : iterable of int
            Sequences whose samples are never candidates.
        """
        if abs(float(targets.fps) - float(db.fps)) > 1e-9:
            raise DatabaseError(f"targets were sampled at {targets.fps:g} fps but "
                                f"{db.path or 'the database'} is at {db.fps:g} fps; sample "
                                "them at the database's frame rate")
        features = getattr(features, "features", features)
        if len(features) != len(db):
            raise DatabaseError(f"{len(features)} feature vectors for the {len(db)} samples of "
                                f"{db.path or 'the database'}; fit the feature space on it")
        return build_lattice(features, db.os, db.fn, db.phone, targets.remap(db.inventory),
                             params, exclude_os=exclude_os, inventory=db.inventory, **kw)

    # --- what a selector reads --------------------------------------------------------
    @property
    def n_steps(self) -> int:
        """Number of target frames T."""
        return len(self._set_of_step)

    def __len__(self) -> int:
        return self.n_steps

    def candidates(self, i: int) -> np.ndarray:
        """Sample indices of the candidates of step ``i``, shape ``(L_i,)`` (never empty)."""
        return self._sets[self._set_of_step[i]]

    def n_candidates(self, i: int) -> int:
        return len(self.candidates(i))

    def candidate_set_id(self, i: int) -> int:
        """Steps with the same id share one candidate array (the same object)."""
        return int(self._set_of_step[i])

    def target_costs(self, i: int, weighted: bool = False) -> np.ndarray:
        """Target costs of the candidates of step ``i``, shape ``(L_i,)``.

        Raw ``TC`` by default; ``weighted=True`` gives ``alpha_t * TC``, the term the
        objective adds. Both float64.
        """
        if not weighted:
            return self._tcs[i]
        w = self._wtcs[i]
        if w is None:
            w = self._wtcs[i] = self.params.alpha_t * self._tcs[i]
        return w

    def concat_costs(self, i: int, prev=None, *, parts: bool = False):
        """Concatenation costs from the candidates of step ``i-1`` to those of step ``i``.

        Parameters
        ----------
        i : int
            Step, ``1 <= i < n_steps``.
        prev : ndarray of shape (K,), int, optional
            Positions (into ``candidates(i-1)``, distinct) of the previous candidates to
            include; default all.
        parts : bool
            Also return the raw ``g`` and ``f``.

        Returns
        -------
        cc : ndarray of shape (K or L_{i-1}, L_i)
            ``alpha_c * (g + f)``.
        g, f : ndarray of the same shape
            Only with ``parts=True``.
        """
        self._check_step(i)
        A = self.candidates(i - 1)
        B = self.candidates(i)
        rows = A if prev is None else A[np.asarray(prev, dtype=np.int64)]
        f = self._V0[rows] @ self._U[B].T
        np.maximum(f, 0, out=f)
        np.sqrt(f, out=f)
        g = np.full(f.shape, self.params.w_jump, dtype=self.dtype)
        _, _, jj, pp, _, col, fv = self._sparse(i)
        if prev is not None:
            inv = np.full(len(A), -1, dtype=np.int64)
            inv[np.asarray(prev, dtype=np.int64)] = np.arange(len(rows))
            pp = inv[pp]
            keep = pp >= 0
            jj, pp, col, fv = jj[keep], pp[keep], col[keep], fv[keep]
        g[pp, jj] = self._g_col[col]
        f[pp, jj] = fv
        cc = g + f
        cc *= self.params.alpha_c
        return (cc, g, f) if parts else cc

    def best_transitions(self, i: int, acc, prev=None):
        """For every candidate of step ``i``, the best predecessor: a min-plus product.

        ``best[j] = min_k acc[k] + alpha_c * CC(k, j)`` over the previous candidates ``k``
        (all, or the positions ``prev``), computed block by block (a block of the cost matrix
        fits in cache) and pruned exactly, as explained in the notes.

        Parameters
        ----------
        i : int
            Step, ``1 <= i < n_steps``.
        acc : ndarray of shape (L_{i-1},) or (len(prev),)
            Accumulated cost of each previous candidate (finite).
        prev : ndarray of shape (K,), int, optional
            Positions into ``candidates(i-1)`` that ``acc`` refers to.

        Returns
        -------
        best : ndarray of shape (L_i,), float64
        arg : ndarray of shape (L_i,), int64
            Position of the best predecessor in ``candidates(i-1)`` (not in ``prev``).

        Notes
        -----
        Every pair is first priced ``w_p + f`` and the same-sequence neighbours, whose ``g``
        is lower, are added from the sparse table. Since ``f >= 0``, a predecessor ``k`` can
        only win the dense part for ``j`` if ``acc[k] + alpha_c w_p`` is below an upper bound
        ``u[j]`` of ``best[j]``; ``u[j]`` is the better of the best neighbour and the
        cheapest-``acc`` predecessor ``k0``. The predecessors are sorted by ``acc``, so each
        ``j`` needs only a prefix of them; rows are grouped by prefix length. The result is
        the exact minimum (no approximation), at a fraction of the pairs. Steps with fewer
        than ``DIRECT_ELEMENTS`` pairs are computed whole in one block instead, where the
        bookkeeping would cost more than it saves.
        """
        self._check_step(i)
        A = self.candidates(i - 1)
        B = self.candidates(i)
        acc = np.asarray(acc, dtype=np.float64)
        prev_pos = None if prev is None else np.asarray(prev, dtype=np.int64)
        n_prev = len(A) if prev_pos is None else len(prev_pos)
        if acc.shape != (n_prev,):
            raise ValueError(f"acc must have shape ({n_prev},), got {acc.shape}")
        if not np.isfinite(acc).all():
            raise ValueError("acc must be finite")
        rows = A if prev_pos is None else A[prev_pos]
        Lb = len(B)
        ar = np.arange(Lb)
        # work relative to the smallest accumulated cost, so float32 keeps its precision
        off = float(acc.min())
        a = acc - off
        a_c = self.params.alpha_c
        wp = a_c * self.params.w_jump

        if n_prev * Lb <= DIRECT_ELEMENTS:
            best, arg = self._transitions_direct(i, a, rows, prev_pos, wp)
            return best + off, arg
        # sparse part: the same-sequence neighbours, with their exact g and f
        P, cc_s = self._sparse(i)[:2]
        # one slot past the end holds inf, for "no neighbour" (-1) and for outside ``prev``
        a_pad = np.full(len(A) + 1, np.inf)
        if prev_pos is None:
            a_pad[:-1] = a
        else:
            a_pad[prev_pos] = a
        vals = a_pad[P] + cc_s
        c = vals.argmin(axis=1)
        sbest = vals[ar, c]
        sarg = P[ar, c]

        # upper bound per j, and the prefix of acc-sorted predecessors that can beat it
        order = np.argsort(a, kind="stable")
        a_sorted = a[order]
        Va = np.ascontiguousarray(self._Vc[rows[order]].T)
        Ub = self._U[B]
        f0 = Ub @ Va[:, 0]  # alpha_c^2 f^2 to the cheapest predecessor
        np.maximum(f0, 0, out=f0)
        np.sqrt(f0, out=f0)
        u = np.minimum(sbest, a_sorted[0] + wp + f0)
        # a little slack for float32 round-off; the cheapest predecessor is always kept
        need = np.searchsorted(a_sorted, u - wp + 1e-6 * (1.0 + np.abs(u)), side="right")
        np.maximum(need, 1, out=need)
        jorder = np.argsort(need, kind="stable")
        n_sorted = need[jorder]
        acc32 = a_sorted.astype(self.dtype)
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
            S = Ub[jj] @ Va[:, :m]
            np.maximum(S, 0, out=S)
            np.sqrt(S, out=S)
            S += acc32[:m]
            k = S.argmin(axis=1)
            dbest[jj] = S[np.arange(e - s), k]
            darg[jj] = k
            s = e
        dbest += wp
        darg = order[darg]
        if prev_pos is not None:
            darg = prev_pos[darg]
        better = sbest <= dbest
        best = np.where(better, sbest, dbest) + off
        arg = np.where(better, sarg, darg)
        return best, arg

    def _transitions_direct(self, i, a, rows, prev_pos, wp):
        """Unpruned min-plus step in one block, for small candidate sets (few numpy calls)."""
        B = self.candidates(i)
        S = self._U[B] @ self._Vc[rows].T
        np.maximum(S, 0, out=S)
        np.sqrt(S, out=S)
        S += a.astype(self.dtype)
        # the same-sequence neighbours: their true cost instead of w_p + f
        _, _, jj, pp, ww = self._sparse(i)[:5]
        if prev_pos is not None:
            inv = np.full(self.n_candidates(i - 1), -1, dtype=np.int64)
            inv[prev_pos] = np.arange(len(prev_pos))
            q = inv[pp]
            keep = q >= 0
            jj, pp, ww = jj[keep], q[keep], ww[keep]
        S[jj, pp] = a[pp] + ww - wp
        k = S.argmin(axis=1)
        best = S[np.arange(len(B)), k].astype(np.float64) + wp
        return best, (k if prev_pos is None else prev_pos[k])

    # --- costs of a given path ------------------------------------------------------------
    def path_costs(self, positions) -> dict:
        """The cost breakdown of a path given as one candidate position per step.

        Exact, in float64 from the feature differences: the one definition every selector's
        :class:`~toolkit.selection.Path` and the brute-force reference report.

        Returns
        -------
        dict with ``indices`` (T,) sample indices, ``tc``, ``g``, ``f``, ``cc`` (T,) raw
        per-step values (``g[0] = f[0] = cc[0] = 0``) and ``total``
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
            g[1:] = _costs.g_cost(self.os[a], self.fn[a], self.os[b], self.fn[b], self.params)
            X = np.asarray(self.features)
            f[1:] = _costs.f_cost(X[a], X[b])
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

    # --- internals --------------------------------------------------------------------
    def _check_step(self, i):
        if not 1 <= i < self.n_steps:
            raise IndexError(f"concatenation costs need a step 1 <= i < {self.n_steps}, got {i}")

    def _pair(self, i):
        return (int(self._set_of_step[i - 1]), int(self._set_of_step[i]))

    def _sparse(self, i):
        """Same-sequence neighbours of step i's candidates among step i-1's.

        Returns ``P`` (L_i, 2p-1) positions in candidates(i-1) (-1: none), the weighted
        ``alpha_c * (g + f)`` of the same shape (inf where there is no neighbour), and flat
        lists of the existing pairs: rows j, previous positions k, weighted costs, offset
        columns (into ``g_offsets``) and raw f.
        """
        key = self._pair(i)
        hit = self._sparse_cache.get(key)
        if hit is None:
            self._build_sparse(i)
            hit = self._sparse_cache[key]
        return hit

    def _build_sparse(self, i: int) -> None:
        """Neighbour tables of the distinct set pairs of steps ``i .. i + SPARSE_STEPS``.

        A few vectorised passes over all those pairs (positions looked up in a dense
        ``(pairs, N + 1)`` table, built a group of pairs at a time) instead of a handful of
        small numpy calls per step, which would dominate with capped candidate lists. Searches go
        forward, so when the tables exceed ``SPARSE_ROWS`` rows the oldest are dropped (and
        rebuilt if asked for again): memory stays bounded for long utterances.
        """
        sos = self._set_of_step
        stop = min(len(sos), i + SPARSE_STEPS)
        keys = [k for k in dict.fromkeys(zip(sos[i - 1:stop - 1].tolist(), sos[i:stop].tolist()))
                if k not in self._sparse_cache]
        if not keys:
            return
        N = len(self.os)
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
        # position lookup through a dense table per group of pairs: slot pair * (N + 1) +
        # sample holds the sample's position in that pair's previous set (-1: not in it);
        # slot N of every pair stays -1 for "no such frame"
        P = np.empty(nb.shape, dtype=np.int64)
        group = max(1, (1 << 22) // (N + 1))
        for g0 in range(0, len(keys), group):
            g1 = min(len(keys), g0 + group)
            table = np.full((g1 - g0) * (N + 1), -1, dtype=np.int32)
            sa = slice(offA[g0], offA[g1])
            table[(pa[sa] - g0) * (N + 1) + Acat[sa]] = np.arange(offA[g1] - offA[g0]) - (
                offA[pa[sa]] - offA[g0])
            sb = slice(offB[g0], offB[g1])
            P[sb] = table[(pb[sb] - g0)[:, None] * (N + 1) + nb[sb]]
        jj, cc_ = np.nonzero(P >= 0)
        # f from the differences of the (centred) features in the lattice's dtype: no
        # cancellation, unlike the matrix-product form used for all pairs
        Q = self._Q
        diff = Q[Bcat[jj]] - Q[Acat[offA[pb[jj]] + P[jj, cc_]]]
        fv = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        wv = self.params.alpha_c * (self._g_col[cc_] + fv)
        w = np.full(P.shape, np.inf)
        w[jj, cc_] = wv
        # split the flat pair lists by owner (rows are grouped by pair, in order)
        cut = np.searchsorted(jj, offB)
        for q, key in enumerate(keys):
            r0, r1 = offB[q], offB[q + 1]
            e0, e1 = cut[q], cut[q + 1]
            rows = jj[e0:e1]
            self._sparse_cache[key] = (P[r0:r1], w[r0:r1], rows - r0,
                                       P[rows, cc_[e0:e1]], wv[e0:e1], cc_[e0:e1],
                                       fv[e0:e1])
        self._sparse_rows += int(offB[-1])
        fresh = set(keys)
        while self._sparse_rows > SPARSE_ROWS:
            old = next((k for k in self._sparse_cache if k not in fresh), None)
            if old is None:
                break
            self._sparse_rows -= len(self._sparse_cache.pop(old)[0])

    def clear_cache(self) -> None:
        """Free the cached neighbour tables."""
        self._sparse_cache.clear()
        self._sparse_rows = 0


def _neighbour_table(os, fn, deltas) -> np.ndarray:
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


def build_lattice(features, os, fn, phone, targets, params=None, *, exclude_os=(),
                  inventory=None, M=None, dtype=np.float32) -> Lattice:
    """Candidates and target costs for every target frame.

    Parameters
    ----------
    features : ndarray of shape (n_samples, d)
        Scaled feature vectors of every sample.
    os, fn, phone : ndarray of shape (n_samples,), int
        Sequence number, frame number and phone label index of every sample.
    targets : Targets
        Indices into ``inventory``.
    params : CostParams or dict, optional
        Default: the published parameters.
    exclude_os : iterable of int
        Held-out sequences: never candidates, and not used for M.
    inventory : tuple of str, optional
        Phone names (default ``targets.inventory``); used for silence and messages.
    M : ndarray of shape (n_phones, n_phones), optional
        Phone distance matrix; default :func:`toolkit.selection.costs.phone_distance_matrix` over
        the candidate samples.
    dtype : numpy dtype
        Precision of the all-pairs concatenation costs (float32: half the memory traffic).

    Returns
    -------
    Lattice

    Notes
    -----
    Candidates of a target are the non-held-out samples with its phone label. A phone with
    no such sample uses the candidates of the nearest phone by ``M`` (with a warning naming
    both). With ``params.max_candidates = K`` each target keeps the K candidates with the
    lowest target cost. Candidate arrays are sorted by sample index.
    """
    if params is None:
        params = CostParams()
    elif isinstance(params, dict):
        params = CostParams.from_dict(params)
    features = np.asarray(features)
    os = np.asarray(os, dtype=np.int64)
    fn = np.asarray(fn, dtype=np.int64)
    phone = np.asarray(phone, dtype=np.int64)
    N = len(os)
    if features.ndim != 2 or len(features) != N or len(fn) != N or len(phone) != N:
        raise ValueError(f"features must be (n_samples, d) and os, fn, phone (n_samples,); got "
                         f"features {features.shape}, os {os.shape}, fn {fn.shape}, "
                         f"phone {phone.shape}")
    if not np.isfinite(features).all():
        raise ValueError("features contain NaN or infinite values")
    inventory = tuple(inventory) if inventory is not None else tuple(targets.inventory)
    if tuple(targets.inventory) != inventory:
        targets = targets.remap(inventory)
    n_phones = len(inventory)
    if N and (phone.min() < 0 or phone.max() >= n_phones):
        raise ValueError(f"phone indices must lie in 0..{n_phones - 1}")
    exclude = np.asarray(sorted({int(o) for o in (exclude_os or ())}), dtype=np.int64)
    avail = ~np.isin(os, exclude) if exclude.size else np.ones(N, bool)
    if not avail.any():
        raise DatabaseError(f"no candidate samples: the database has {N} samples and all of "
                            f"them belong to held-out sequences {exclude.tolist()}")
    if M is None:
        M = _costs.phone_distance_matrix(features[avail], phone[avail], n_phones, inventory)
    else:
        M = np.asarray(M, dtype=float)
        if M.shape != (n_phones, n_phones):
            raise ValueError(f"M must have shape ({n_phones}, {n_phones}), got {M.shape}")

    silence = _costs.silence_index(inventory)
    sctx = _costs.sample_context(os, fn, phone, params.n, silence)
    tctx = targets.context(params.n)
    v = params.context_weights()

    cand_idx = np.flatnonzero(avail)
    order = np.argsort(phone[cand_idx], kind="stable")
    by_phone = np.split(cand_idx[order],
                        np.cumsum(np.bincount(phone[cand_idx], minlength=n_phones))[:-1])
    has = np.array([len(c) > 0 for c in by_phone])
    src = np.arange(n_phones)
    held = f" (held out: sequences {exclude.tolist()})" if exclude.size else ""
    for a in np.unique(targets.phone):
        if not has[a]:
            src[a] = _costs.nearest_phone(M, int(a), has, inventory)
            _costs.warn_fallback(inventory[a], inventory[src[a]], held)
    source_phone = src[targets.phone]

    T = len(targets)
    K = params.max_candidates
    sets: list = []
    set_of_step = np.empty(T, dtype=np.int64)
    tcs: list = [None] * T
    for b in np.unique(source_phone):
        steps = np.flatnonzero(source_phone == b)
        C = by_phone[b]
        TC = _costs.target_costs(M, tctx[steps], sctx[C], v)
        if K is None or K >= len(C):
            set_of_step[steps] = len(sets)
            sets.append(C)
            for r, i in enumerate(steps):
                tcs[i] = TC[r]
        else:
            for r, i in enumerate(steps):
                keep = np.argpartition(TC[r], K - 1)[:K]
                keep.sort()  # sample-index order, like the full lists
                set_of_step[i] = len(sets)
                sets.append(C[keep])
                tcs[i] = TC[r, keep]
    return Lattice(features=features, os=os, fn=fn, phone=phone, targets=targets,
                   params=params, inventory=inventory, M=M, source_phone=source_phone,
                   set_of_step=set_of_step, sets=sets, tcs=tcs, dtype=dtype)
