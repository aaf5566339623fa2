"""Streaming selection (issue 17): targets as they arrive, frames as they are decided.

    phones with durations, chunk by chunk (a TTS)      StreamLattice.push
        -> frame labels by the frame-centre rule         TargetStream
        -> steps whose target cost is known              StreamLattice.n_known
        -> a StreamingSelector's advance()               DecidedFrame per frame, in order

A frame's target cost reads the target labels ``n`` frames either side of it
(:func:`toolkit.selection.costs.target_context`), so step ``i`` is *known* once the labels of
frames up to ``i + n`` have arrived, or the input has ended (silence beyond it). A label is
known once the phones cover the frame's centre, ``(i + 0.5) / fps``.

Everything is priced with the offline definitions, so natural continuations are free exactly
as offline: candidates are the same-phone samples (:func:`build_lattice`'s fallback to the
nearest phone by ``M``, ``max_candidates`` with its ties), chosen with their target costs by
the offline lattice's :class:`toolkit.selection.candidates.PhoneCandidates`, and the
min-plus step is
:func:`toolkit.selection.minplus.best_transitions` with the same-sequence neighbours priced
from :func:`toolkit.selection.costs.offset_costs`. The text-independent part (``M``, the
samples' contexts, the pair vectors, the neighbour table) is computed once per database by
:class:`StreamingDatabase` and shared by every utterance.

Bit-exactness. The all-pairs distances are computed in float32 on features centred on the
candidates; offline, on the candidates of the utterance's phones. A stream does not know
its phones in advance, so it centres on every phone's samples, unless told the phones
(``phones=``): with the utterance's phone set the stream's lattice is the offline lattice,
number for number (the tests check paths bit for bit). Without it, costs agree to float32
round-off and paths agree except at near-ties.

Memory is bounded for long inputs: steps a selector has finished with are released
(:meth:`StreamLattice.release`), labels and phones before the oldest step still needed are
dropped, and neighbour tables are kept for a bounded number of candidate-set pairs.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from toolkit.data.phones import normalise_label
from toolkit.errors import AlignmentError, ConfigError, DatabaseError
from toolkit.selection import costs as _costs
from toolkit.selection import minplus
from toolkit.selection.costs import CostParams
from toolkit.selection.candidates import PhoneCandidates, database_tables
from toolkit.selection.neighbours import StepNeighbours, neighbour_table

#: Candidate-set pairs whose neighbour tables a stream keeps (least recently used dropped).
PAIR_CACHE = 256


class TargetStream:
    """Frame labels from phones with durations as they arrive (the frame-centre rule of
    :func:`toolkit.selection.targets_from_phones`, frame for frame).

    Parameters
    ----------
    fps : float
    inventory : tuple of str
    source : str
        Named in error messages.
    """

    def __init__(self, fps: float, inventory, source: str = "<stream>"):
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        self.fps = float(fps)
        self.inventory = tuple(inventory)
        self.source = source
        self.ended = False
        self.n_phones = 0         # phones received
        self._end = 0.0           # running sum of durations (np.cumsum's order)
        self._ends: list = []     # ends of the phones not yet passed by the labelling
        self._labels_of: list = []
        self._labels: list = []   # label indices of frames first .. n_labelled - 1
        self._first = 0           # frame number of self._labels[0]
        self.n_frames = None      # total frames once ended

    @property
    def n_labelled(self) -> int:
        """Frames whose label is known."""
        return self._first + len(self._labels)

    @property
    def duration(self) -> float:
        """Seconds of speech received."""
        return self._end

    def push(self, phones, durations_s) -> int:
        """Add phones (labels as a TTS writes them) with their durations in seconds.

        Returns the number of frames labelled now. Errors name the phone and the fix, as
        :func:`toolkit.selection.targets_from_phones` does.
        """
        if self.ended:
            raise AlignmentError(f"{self.source}: phones pushed after the end of the input; "
                                 "open a new stream for a new utterance")
        phones = [phones] if isinstance(phones, str) else list(phones)
        d = np.atleast_1d(np.asarray(durations_s, dtype=float)).reshape(-1)
        if len(phones) != len(d):
            raise AlignmentError(f"{self.source}: {len(phones)} phones but {len(d)} durations")
        labels = []
        for k, (p, dur) in enumerate(zip(phones, d)):
            j = self.n_phones + k
            if not (np.isfinite(dur) and dur > 0):
                raise AlignmentError(f"{self.source}: phone {j} ({p!r}) has duration "
                                     f"{float(dur)!r} s; durations must be positive seconds")
            try:
                labels.append(self.inventory.index(normalise_label(p, self.inventory)))
            except KeyError:
                raise AlignmentError(f"{self.source}: phone {j} {p!r} is not in the phone "
                                     f"inventory {list(self.inventory)}") from None
        for lab, dur in zip(labels, d):
            self._end = self._end + float(dur)
            self._ends.append(self._end)
            self._labels_of.append(lab)
        self.n_phones += len(labels)
        return self._label()

    def end(self) -> int:
        """Mark the input complete: ``round(duration * fps)`` frames in all."""
        if self.ended:
            return 0
        if not self.n_phones:
            raise AlignmentError(f"{self.source}: no phones")
        self.ended = True
        self.n_frames = int(round(self._end * self.fps))
        if self.n_frames == 0:
            raise AlignmentError(f"{self.source}: no target frames (the utterance is shorter "
                                 f"than half a frame at {self.fps:g} fps)")
        return self._label()

    def _label(self) -> int:
        before = self.n_labelled
        i = self.n_labelled
        stop = self.n_frames if self.ended else None
        while stop is None or i < stop:
            c = (i + 0.5) / self.fps
            if not self.ended and not c < self._end:
                break
            # searchsorted(ends, c, side="right"), clipped to the last phone
            while len(self._ends) > 1 and self._ends[0] <= c:
                self._ends.pop(0)
                self._labels_of.pop(0)
            self._labels.append(self._labels_of[0])
            i += 1
        if self.ended and self.n_labelled > self.n_frames:  # float round-off at the very end
            del self._labels[self.n_frames - self._first:]
        return self.n_labelled - before

    def labels(self, start: int, stop: int, silence: int) -> np.ndarray:
        """Label indices of frames ``start .. stop - 1``; ``silence`` outside the utterance
        (before frame 0, and after the last frame once the input ended)."""
        out = np.full(stop - start, silence, dtype=np.int32)
        lo, hi = max(start, 0), stop
        if self.ended:
            hi = min(hi, self.n_frames)
        if hi > lo:
            if lo < self._first or hi > self.n_labelled:
                raise IndexError(f"frames {lo} .. {hi - 1} are not all held (held: "
                                 f"{self._first} .. {self.n_labelled - 1})")
            out[lo - start:hi - start] = self._labels[lo - self._first:hi - self._first]
        return out

    def release(self, before: int) -> None:
        """Forget the labels of frames before ``before``."""
        k = min(max(0, before - self._first), len(self._labels))
        if k:
            del self._labels[:k]
            self._first += k


class StreamingDatabase:
    """The text-independent part of streaming selection over one database, computed once.

    Parameters
    ----------
    features : ndarray of shape (n_samples, d), or a fitted FeatureSpace
    os, fn, phone : ndarray of shape (n_samples,), int
    inventory : tuple of str
    fps : float
    params : CostParams or dict, optional
    exclude_os : iterable of int
        Sequences whose samples are never candidates.
    M : ndarray, optional
        Phone distance matrix (default: as :func:`toolkit.selection.build_lattice`).
    phones : iterable of str, optional
        The phones utterances may use; the pair vectors are centred on their samples'
        candidates (default: every phone), see the module docstring.
    dtype : numpy dtype
    """

    def __init__(self, features, os, fn, phone, inventory, fps, params=None, *,
                 exclude_os=(), M=None, phones=None, dtype=np.float32):
        params = params if isinstance(params, CostParams) else (
            CostParams() if params is None else CostParams.from_dict(params))
        features = np.asarray(getattr(features, "features", features))
        os = np.asarray(os, dtype=np.int64)
        fn = np.asarray(fn, dtype=np.int64)
        phone = np.asarray(phone, dtype=np.int64)
        N = len(os)
        if features.ndim != 2 or len(features) != N or len(fn) != N or len(phone) != N:
            raise ValueError(f"features must be (n_samples, d) and os, fn, phone (n_samples,); "
                             f"got features {features.shape}, os {os.shape}")
        if not np.isfinite(features).all():
            raise ValueError("features contain NaN or infinite values")
        self.params, self.fps, self.dtype = params, float(fps), np.dtype(dtype)
        self.inventory = tuple(inventory)
        self.features, self.os, self.fn, self.phone = features, os, fn, phone
        n_phones = len(self.inventory)
        exclude = np.asarray(sorted({int(o) for o in (exclude_os or ())}), dtype=np.int64)
        avail = ~np.isin(os, exclude) if exclude.size else np.ones(N, bool)
        if not avail.any():
            raise DatabaseError(f"no candidate samples: all {N} samples belong to held-out "
                                f"sequences {exclude.tolist()}")
        self._held = f" (held out: sequences {exclude.tolist()})" if exclude.size else ""
        self.M = (_costs.phone_distance_matrix(features[avail], phone[avail], n_phones,
                                               self.inventory)
                  if M is None else np.asarray(M, dtype=float))
        self.silence = _costs.silence_index(self.inventory)
        #: the candidates offline lattices choose from (the same choice, the same ties)
        self.pool = PhoneCandidates(*database_tables(os, fn, phone, params.n, self.silence,
                                                     n_phones), avail)
        self.by_phone = [self.pool.by_phone(b) for b in range(n_phones)]
        self._has = np.array([len(c) > 0 for c in self.by_phone])
        self._fallback: dict = {}
        self.v = params.context_weights()
        # the pair vectors, centred as the offline lattice centres them on its candidates
        if phones is None:
            centre = [self.source_phone(a, warn=False) for a in range(n_phones)]
        else:
            centre = [self.source_phone(self.inventory.index(normalise_label(p, self.inventory)),
                                        warn=False) for p in phones]
        rows = np.unique(np.concatenate([self.by_phone[b] for b in sorted(set(centre))]))
        self.vectors = minplus.pair_vectors(features, params.alpha_c, self.dtype, rows=rows)
        deltas, self._g_col, f_col = _costs.offset_costs(params)
        self._f_col = np.asarray(f_col, dtype=self.dtype)
        self._nbr = neighbour_table(os, fn, deltas)
        self._pairs: OrderedDict = OrderedDict()  # (set, set) -> StepNeighbours, LRU

    @classmethod
    def from_database(cls, db, features, params=None, *, exclude_os=(), **kw):
        """From a :class:`~toolkit.data.database.Database` and its feature space."""
        features = getattr(features, "features", features)
        if len(features) != len(db):
            raise DatabaseError(f"{len(features)} feature vectors for the {len(db)} samples "
                                f"of {db.path or 'the database'}; fit the feature space on it")
        return cls(features, db.os, db.fn, db.phone, db.inventory, db.fps, params,
                   exclude_os=exclude_os, **kw)

    def source_phone(self, a: int, warn: bool = True) -> int:
        """The phone whose samples are the candidates of target phone ``a`` (the nearest
        phone by ``M`` when ``a`` has none, warned once per stream like offline)."""
        if self._has[a]:
            return int(a)
        b = self._fallback.get(a)
        if b is None:
            b = self._fallback[a] = _costs.nearest_phone(self.M, int(a), self._has,
                                                         self.inventory)
        if warn:
            _costs.warn_fallback(self.inventory[a], self.inventory[b], self._held)
        return b

    def open(self, source: str = "<stream>") -> "StreamLattice":
        """A new, empty stream over this database."""
        return StreamLattice(self, source)

    def pair_neighbours(self, A, B) -> StepNeighbours:
        """The same-sequence neighbours in ``A`` (previous step's candidates) of each sample
        of ``B``, priced as :class:`toolkit.selection.neighbours.NeighbourTables` prices
        them."""
        N = len(self.os)
        table = np.full(N + 1, -1, dtype=np.int32)
        table[A] = np.arange(len(A))
        P = table[self._nbr[B]].astype(np.int64)
        jj, cc_ = np.nonzero(P >= 0)
        Q = self.vectors.Q
        prev = P[jj, cc_]
        diff = Q[B[jj]] - Q[A[prev]]
        fv = np.sqrt(np.einsum("ij,ij->i", diff, diff)) * self._f_col[cc_]
        gv = self._g_col[cc_]
        wv = self.params.alpha_c * (gv + fv)
        w = np.full(P.shape, np.inf)
        w[jj, cc_] = wv
        return StepNeighbours(P, w, jj, prev, wv, gv, fv)


class StreamLattice:
    """One utterance's lattice, growing as its phones arrive (see the module docstring).

    A streaming selector reads it like a :class:`~toolkit.selection.Lattice`:
    ``candidates(i)``, ``n_candidates(i)``, ``candidate_set_id(i)``, ``target_costs(i)``,
    ``best_transitions(i, acc, prev)`` for known steps ``i < n_known``, and calls
    :meth:`release` for steps it has finished with. ``n_steps`` is the total once
    ``ended``, else the steps known so far.
    """

    def __init__(self, base: StreamingDatabase, source: str = "<stream>"):
        self.base = base
        self.params = base.params
        self.inventory = base.inventory
        self.os, self.fn, self.features = base.os, base.fn, base.features
        self.targets = TargetStream(base.fps, base.inventory, source)
        self._sets: dict = {}      # step -> set id
        self._tcs: dict = {}       # step -> raw target costs
        self._tlabel: dict = {}    # step -> target phone
        self._arrays: dict = {}    # set id -> candidate array
        self._first = 0            # oldest step still held
        self._pairs: OrderedDict = OrderedDict()
        self._n_sets = len(base.by_phone)
        self._warned: set = set()
        self.n_known = 0

    @property
    def ended(self) -> bool:
        return self.targets.ended

    @property
    def n_steps(self) -> int:
        return self.targets.n_frames if self.targets.ended else self.n_known

    def __len__(self) -> int:
        return self.n_steps

    def push(self, phones, durations_s) -> int:
        """Add phones with durations; returns how many steps became known."""
        self.targets.push(phones, durations_s)
        return self._grow()

    def end(self) -> int:
        """The input is complete; returns how many steps became known."""
        self.targets.end()
        return self._grow()

    def _grow(self) -> int:
        tg, n = self.targets, self.params.n
        known = tg.n_frames if tg.ended else max(0, tg.n_labelled - n)
        start = self.n_known
        if known <= start:
            return 0
        base = self.base
        lab = tg.labels(start - n, known + n, base.silence)
        ctx = lab[np.arange(known - start)[:, None] + np.arange(2 * n + 1)[None, :]]
        tphone = lab[n:n + known - start]
        src = np.empty(len(tphone), dtype=np.int64)
        for a in np.unique(tphone):
            warn = int(a) not in self._warned
            self._warned.add(int(a))
            src[tphone == a] = base.source_phone(int(a), warn=warn)
        K = self.params.max_candidates
        for b in np.unique(src):
            rows = np.flatnonzero(src == b)
            full, chosen, TC = base.pool.choose(int(b), base.M, ctx[rows], base.v, K)
            for r, k in enumerate(rows):
                i = start + int(k)
                if full:
                    self._sets[i] = int(b)
                    self._arrays[int(b)] = chosen[r]
                else:
                    sid = self._n_sets
                    self._n_sets += 1
                    arr = chosen[r]
                    arr.flags.writeable = False
                    self._arrays[sid] = arr
                    self._sets[i] = sid
                tc = TC[r]
                tc = np.ascontiguousarray(tc)
                tc.flags.writeable = False
                self._tcs[i] = tc
                self._tlabel[i] = int(tphone[k])
        self.n_known = known
        # labels before the oldest context a future step reads are no longer needed
        tg.release(known - n)
        return known - start

    def release(self, before: int) -> None:
        """Forget steps before ``before`` (a selector has decided them)."""
        for i in range(self._first, min(before, self.n_known)):
            self._tcs.pop(i, None)
            self._tlabel.pop(i, None)
            sid = self._sets.pop(i, None)
            if sid is not None and sid >= len(self.base.by_phone):
                self._arrays.pop(sid, None)
        self._first = max(self._first, min(before, self.n_known))

    def held_steps(self) -> int:
        """Steps whose candidates and target costs are held now."""
        return len(self._tcs)

    # --- the Lattice query API for known steps ----------------------------------------
    def _check(self, i):
        if not self._first <= i < self.n_known:
            raise IndexError(f"step {i} is not held by the stream (held: {self._first} .. "
                             f"{self.n_known - 1})")

    def target_label(self, i: int) -> int:
        """Target phone (index into ``inventory``) of known step ``i``."""
        self._check(i)
        return self._tlabel[i]

    def candidate_set_id(self, i: int) -> int:
        self._check(i)
        return self._sets[i]

    def candidates(self, i: int) -> np.ndarray:
        self._check(i)
        return self._arrays[self._sets[i]]

    def n_candidates(self, i: int) -> int:
        return len(self.candidates(i))

    def target_costs(self, i: int, *, weighted: bool = True) -> np.ndarray:
        self._check(i)
        tc = self._tcs[i]
        return self.params.alpha_t * tc if weighted else tc

    def best_transitions(self, i: int, acc, prev=None):
        """As :meth:`toolkit.selection.Lattice.best_transitions`, for known steps."""
        self._check(i)
        self._check(i - 1)
        A, B = self.candidates(i - 1), self.candidates(i)
        acc, prev_pos, rows = minplus.step_arguments(A, acc, prev)
        key = (self._sets[i - 1], self._sets[i])
        n_ph = len(self.base.by_phone)
        # tables of two phones' candidate sets are shared by every stream of the database;
        # those of per-step sets (max_candidates) only within this stream
        cache = self.base._pairs if key[0] < n_ph and key[1] < n_ph else self._pairs
        nb = cache.get(key)
        if nb is None:
            nb = cache[key] = self.base.pair_neighbours(A, B)
            if len(cache) > PAIR_CACHE:
                cache.popitem(last=False)
        else:
            cache.move_to_end(key)
        wp = self.params.alpha_c * self.params.w_jump
        return minplus.best_transitions(self.base.vectors, rows, B, acc, wp, nb, len(A),
                                        prev_pos)


@dataclass
class StreamedFrame:
    """A decided frame with its cost parts (raw, as :class:`~toolkit.selection.Path` has them).

    ``decision`` is the selector's :class:`~toolkit.selection.DecidedFrame`; ``tc`` the target
    cost, ``g`` and ``f`` (charged) the concatenation with the frame before (0 for frame 0);
    ``label`` the target phone.
    """

    decision: object
    label: str
    tc: float
    g: float
    f: float

    @property
    def step(self) -> int:
        return self.decision.step

    @property
    def index(self) -> int:
        return self.decision.index

    @property
    def exact(self) -> bool:
        return self.decision.exact


class SelectionStream:
    """A streaming selector run over a :class:`StreamLattice`: push phones, get frames.

    Made by :func:`open_stream`. :meth:`push` and :meth:`end` return the
    :class:`StreamedFrame` objects decided by that input; ``total`` is the running objective
    of the frames emitted (``alpha_t * sum tc + alpha_c * sum (g + f)``), ``forced`` how many
    the lag forced. The selector runs with one BLAS thread, as :func:`run_selector` runs it.
    """

    def __init__(self, lattice: StreamLattice, selector):
        self.lattice = lattice
        self.selector = selector
        selector.reset()
        self.total = 0.0
        self.n_emitted = 0
        self.forced = 0
        self._prev = None

    def push(self, phones, durations_s) -> list:
        self.lattice.push(phones, durations_s)
        return self._advance()

    def end(self) -> list:
        self.lattice.end()
        out = self._advance()
        if self.n_emitted != self.lattice.n_steps:
            from toolkit.errors import PluginError

            raise PluginError(f"streaming selector {self.selector.name!r} emitted "
                              f"{self.n_emitted} of {self.lattice.n_steps} frames")
        return out

    def _advance(self) -> list:
        with _one_blas_thread():
            decided = self.selector.advance(self.lattice)
        if not decided:
            return []
        lat, p = self.lattice, self.lattice.params
        for k, d in enumerate(decided):
            if d.step != self.n_emitted + k:
                from toolkit.errors import PluginError

                raise PluginError(f"streaming selector {self.selector.name!r} emitted step "
                                  f"{d.step} where step {self.n_emitted + k} was due")
        idx = np.array([d.index for d in decided], dtype=np.int64)
        tc = np.array([lat.target_costs(d.step, weighted=False)[d.position] for d in decided])
        prev = np.concatenate([[self._prev if self._prev is not None else idx[0]], idx[:-1]])
        X = lat.base.features
        g, f = _costs.concat_cost(lat.os[prev], lat.fn[prev], X[prev], lat.os[idx],
                                  lat.fn[idx], X[idx], p)
        if self._prev is None:
            g[0] = f[0] = 0.0
        self.total += float(p.alpha_t * tc.sum() + p.alpha_c * (g + f).sum())
        out = [StreamedFrame(d, self.inventory[lat.target_label(d.step)], float(tc[k]),
                             float(g[k]), float(f[k])) for k, d in enumerate(decided)]
        self._prev = int(idx[-1])
        self.n_emitted += len(decided)
        self.forced += sum(d.reason == "lag" for d in decided)
        # the selector is done with the emitted steps; it still reads the newest one
        lat.release(min(self.n_emitted, lat.n_known - 1))
        return out

    @property
    def inventory(self):
        return self.lattice.inventory



_controller = None


def _one_blas_thread():
    """``threadpool_limits(1, "blas")`` through one cached controller (finding the BLAS
    libraries anew, as ``threadpool_limits`` does, takes 20 ms: too long per chunk)."""
    global _controller
    if _controller is None:
        from threadpoolctl import ThreadpoolController

        _controller = ThreadpoolController()
    return _controller.limit(limits=1, user_api="blas")


def open_stream(base: StreamingDatabase, selector="viterbi_stream", *, lag=None,
                source: str = "<stream>", **selector_params) -> SelectionStream:
    """A :class:`SelectionStream` over ``base`` with a streaming selector.

    Parameters
    ----------
    base : StreamingDatabase
    selector : str, class or StreamingSelector
        Default the built-in ``viterbi_stream``.
    lag : int or None
        Passed to the selector (None: unbounded, the offline path).
    """
    from toolkit.registry import get_selector
    from toolkit.selection.selector import StreamingSelector

    if isinstance(selector, StreamingSelector):
        sel = selector.set_params(lag=lag, **selector_params) if (
            lag is not None or selector_params) else selector
    else:
        cls = get_selector(selector) if isinstance(selector, str) else selector
        if not (isinstance(cls, type) and callable(getattr(cls, "advance", None))):
            raise ConfigError(f"selector {getattr(cls, 'name', cls)!r} cannot stream (it has "
                              "no advance()); use a streaming selector such as viterbi_stream")
        sel = cls(lag=lag, **selector_params)
    return SelectionStream(base.open(source), sel)
