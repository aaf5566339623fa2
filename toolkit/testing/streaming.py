"""Conformance checks for streaming selectors (:class:`toolkit.selection.StreamingSelector`).

A streaming selector is first a selector: it passes every check of
:mod:`toolkit.testing.selectors` (held to brute force when ``exact`` and ``lag`` is None).
These checks add what streaming guarantees, each a ``check_*`` function opening with a
comment stating it:

* with a large lag (None, or longer than the utterance) it emits the offline Viterbi path,
  position for position, whatever the chunks the targets arrive in;
* it never emits a frame twice or out of order, never later than ``lag`` frames after the
  frame became known (until the input ends), and reads no step it was told is released;
* its memory is bounded for long inputs: the state it holds stays within a bound set by the
  lag, and the peak memory of a ten times longer stream is not larger.

:func:`streaming_selector_checks` yields them bound to one selector;
:func:`toolkit.testing.parametrize_with_checks` adds them for any selector with ``advance``.
"""

from __future__ import annotations

import functools
import tracemalloc
import warnings

import numpy as np
from sklearn.base import clone

from toolkit.selection import run_selector
from toolkit.testing._common import run_checks
from toolkit.testing.selectors import random_lattice


class GrowingLattice:
    """A whole :class:`~toolkit.selection.Lattice` revealed a chunk of steps at a time, as a
    stream reveals it: ``n_known``, ``ended``, the query API for known, unreleased steps.

    :meth:`reveal` makes more steps known; :meth:`release` forgets steps (reading one after
    is an ``IndexError``, so a selector that reads released steps fails the checks).
    """

    def __init__(self, lattice):
        self.lattice = lattice
        self.params = lattice.params
        self.os, self.fn, self.features = lattice.os, lattice.fn, lattice.features
        self.n_known = 0
        self.ended = False
        self.first = 0

    @property
    def n_steps(self) -> int:
        return self.lattice.n_steps if self.ended else self.n_known

    def reveal(self, n: int) -> None:
        self.n_known = min(self.lattice.n_steps, self.n_known + int(n))
        self.ended = self.n_known == self.lattice.n_steps

    def release(self, before: int) -> None:
        self.first = max(self.first, min(before, self.n_known))

    def _check(self, i):
        if not self.first <= i < self.n_known:
            raise IndexError(f"step {i} read, but only steps {self.first} .. "
                             f"{self.n_known - 1} are held")

    def candidates(self, i):
        self._check(i)
        return self.lattice.candidates(i)

    def n_candidates(self, i):
        return len(self.candidates(i))

    def candidate_set_id(self, i):
        self._check(i)
        return self.lattice.candidate_set_id(i)

    def target_costs(self, i, *, weighted=True):
        self._check(i)
        return self.lattice.target_costs(i, weighted=weighted)

    def best_transitions(self, i, acc, prev=None):
        self._check(i)
        self._check(i - 1)
        return self.lattice.best_transitions(i, acc, prev)


def run_stream(selector, lattice, chunks):
    """Stream ``lattice`` through ``selector`` in chunks of the given step counts (cycled);
    returns the decided frames, checking order and the release contract on the way."""
    g = GrowingLattice(lattice)
    selector.reset()
    out, k = [], 0
    while not g.ended:
        g.reveal(chunks[k % len(chunks)])
        k += 1
        got = list(selector.advance(g))
        for d in got:
            assert d.step == len(out), (
                f"emitted step {d.step} where step {len(out)} was due (frames must come "
                "once each, in order)")
            out.append(d)
        # released as a SelectionStream releases: emitted steps, except the newest known
        g.release(min(len(out), g.n_known - 1))
    assert not selector.advance(g), "advance() after the end emitted more frames"
    return out, g


def _clone(selector):
    return selector() if isinstance(selector, type) else clone(selector)


def _viterbi_positions(lattice):
    from toolkit.registry import get_selector

    return run_selector(get_selector("viterbi")(), lattice).positions


def _lattices(seed, count, **kw):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        kw.setdefault("n_steps", None)
        n = int(rng.integers(1, 40)) if kw["n_steps"] is None else kw["n_steps"]
        yield rng, random_lattice(rng, **{**kw, "n_steps": n})


def check_streaming_equals_offline_for_large_lag(selector):
    # Guarantees: with lag None, or a lag longer than the utterance, the stream emits the
    # offline Viterbi path (the same candidate positions, ties broken alike), whatever the
    # chunks the steps arrive in, with nothing forced.
    for k, (rng, lat) in enumerate(_lattices(11, 40)):
        want = _viterbi_positions(lat)
        for lag in (None, lat.n_steps + 1):
            sel = _clone(selector).set_params(lag=lag)
            chunks = [int(c) for c in rng.integers(1, 6, size=4)]
            frames, _ = run_stream(sel, lat, chunks)
            got = np.array([d.position for d in frames])
            assert np.array_equal(got, want), (
                f"lattice {k}, lag {lag}, chunks {chunks}: stream {got.tolist()} but offline "
                f"Viterbi {want.tolist()}")
            assert not any(d.reason == "lag" for d in frames), f"lag {lag} forced a frame"


def check_streaming_order_and_lag(selector):
    # Guarantees: every frame is emitted exactly once, in step order, as a candidate of its
    # step, no later than `lag` frames after it became known (until the input ends), with
    # `exact` true exactly when it was not forced; and the selector reads no released step.
    for k, (rng, lat) in enumerate(_lattices(12, 40)):
        for lag in (0, 1, 3):
            sel = _clone(selector).set_params(lag=lag)
            chunks = [int(c) for c in rng.integers(1, 4, size=3)]
            frames, _ = run_stream(sel, lat, chunks)
            assert len(frames) == lat.n_steps, (
                f"lattice {k}: {len(frames)} frames for {lat.n_steps} steps")
            for d in frames:
                assert lat.candidates(d.step)[d.position] == d.index, (
                    f"step {d.step}: index {d.index} is not candidate {d.position}")
                assert d.exact == (d.reason != "lag"), f"step {d.step}: exact/reason disagree"
                if d.reason != "end":
                    assert d.latency <= lag, (
                        f"lattice {k}, lag {lag}: step {d.step} emitted {d.latency} frames late")


def _stream_base():
    """A streaming database over a small random database (4 x 40 frames, 6 phones)."""
    from toolkit.selection.streaming import StreamingDatabase
    from toolkit.testing.fixtures import random_database

    db = random_database(seed=5)
    X = np.random.default_rng(5).normal(size=(len(db), 4))
    return db, StreamingDatabase.from_database(db, X)


def _chunks(phones, seconds, seed=6):
    """Chunks of five random phones with random durations, ``seconds`` of speech."""
    rng = np.random.default_rng(seed)
    out, done = [], 0.0
    while done < seconds:
        d = rng.uniform(0.03, 0.25, size=5)
        out.append(([str(p) for p in rng.choice(phones, size=5)], d))
        done += float(d.sum())
    return out


def _peak(selector, base, chunks, lag):
    """Stream ``chunks``; the most steps of state held and the peak memory."""
    from toolkit.selection.streaming import SelectionStream

    sel = _clone(selector).set_params(lag=lag)
    st = SelectionStream(base.open("memory check"), sel)
    most = 0
    tracemalloc.start()
    try:
        for phones, d in chunks:
            st.push(phones, d)
            most = max(most, sel.held_steps(), st.lattice.held_steps() - 1)
        st.end()
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    return most, peak, st.n_emitted


def check_streaming_bounded_memory(selector):
    # Guarantees: memory is bounded for long inputs: streaming random phones through a
    # StreamLattice with a finite lag, the steps of state the selector (held_steps()) and
    # its lattice hold never exceed lag + 2, and the peak memory of a stream ten times
    # longer (the same 4 s ten times over) is not larger (within 25 % + 64 KiB): a stream
    # can run for hours.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # phones the random database lacks
        _, base = _stream_base()
        phones = ("SIL", "AA", "M", "IY", "UW", "S")
        lag = 8
        short = _chunks(phones, 4.0)
        _peak(selector, base, short, lag)  # warm up the shared caches and imports
        held_s, peak_s, n_s = _peak(selector, base, short, lag)
        # the same speech ten times over: the same candidate sets meet, only longer
        held_l, peak_l, n_l = _peak(selector, base, short * 10, lag)
    assert n_l > 9 * n_s, f"the long stream had only {n_l} frames"
    assert max(held_s, held_l) <= lag + 2, (
        f"the selector or its lattice held {max(held_s, held_l)} steps with lag {lag}")
    assert peak_l <= 1.25 * peak_s + (64 << 10), (
        f"peak memory grew from {peak_s} bytes ({n_s} frames) to {peak_l} ({n_l} frames)")


#: The streaming checks, in the order they run.
CHECKS = (
    check_streaming_equals_offline_for_large_lag,
    check_streaming_order_and_lag,
    check_streaming_bounded_memory,
)


def streaming_selector_checks(selector, *, with_selector_checks: bool = True):
    """Yield the checks of a streaming selector, bound to it (``functools.partial``).

    With ``with_selector_checks`` first every selector check
    (:func:`toolkit.testing.selectors.selector_checks`), held to brute force when the class
    says ``exact`` and the instance's ``lag`` is None.
    """
    from toolkit.testing.selectors import selector_checks

    if isinstance(selector, type):
        selector = selector()
    if with_selector_checks:
        exact = bool(getattr(type(selector), "exact", False)) and selector.lag is None
        yield from selector_checks(selector, exact=exact)
    for chk in CHECKS:
        yield functools.partial(chk, selector)


def check_streaming_selector(selector_or_class, *, expected_failed_checks=None) -> list:
    """Run every check of a streaming selector (the selector checks too); report all
    failures together (see :func:`toolkit.testing.selectors.check_selector`)."""
    cls = selector_or_class if isinstance(selector_or_class, type) else type(selector_or_class)
    return run_checks(streaming_selector_checks(selector_or_class), cls.__name__,
                      expected_failed_checks)
