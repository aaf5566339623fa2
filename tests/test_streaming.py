"""Streaming selection (issue 17): targets as they arrive, decided frames as they are final."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.errors import AlignmentError, ConfigError
from toolkit.registry import get_selector
from toolkit.selection import (
    DecidedFrame,
    lattice_from_database,
    run_selector,
    targets_from_phones,
)
from toolkit.selection.streaming import StreamingDatabase, TargetStream, open_stream

HELD = (0, 1)


@pytest.fixture(scope="module")
def speaker(small_corpus):
    """The built-in speaker, PCA features, and the phones of two recorded sequences laid
    end to end (as a TTS would give them); those sequences are held out."""
    from toolkit.features import fit_feature_space

    space = fit_feature_space(small_corpus, "pca", use_cache=False)
    phones, durs = [], []
    for o in HELD:
        al = small_corpus.alignment(o)
        phones += list(al.phones)
        durs += list(al.ends - al.starts)
    return small_corpus, space.features, phones, np.array(durs)


def _offline(db, X, phones, durs):
    tg = targets_from_phones(phones, durs, db.fps, db.inventory)
    lat = lattice_from_database(db, X, tg, None, exclude_os=HELD)
    return lat, run_selector(get_selector("viterbi")(), lat)


def _stream(base, phones, durs, lag, chunk=3):
    st = open_stream(base, lag=lag)
    frames = []
    for k in range(0, len(phones), chunk):
        frames += st.push(phones[k:k + chunk], durs[k:k + chunk])
    frames += st.end()
    return st, frames


@pytest.mark.parametrize("centre", ["utterance", "all"])
def test_unbounded_lag_equals_offline_viterbi_bit_exact(speaker, centre):
    db, X, phones, durs = speaker
    lat, off = _offline(db, X, phones, durs)
    base = StreamingDatabase.from_database(
        db, X, exclude_os=HELD, phones=sorted(set(phones)) if centre == "utterance" else None)
    st, frames = _stream(base, phones, durs, None)
    assert [f.step for f in frames] == list(range(lat.n_steps))
    assert np.array_equal([f.index for f in frames], off.indices)
    assert np.array_equal([f.decision.position for f in frames], off.positions)
    assert all(f.exact and f.decision.offline and f.decision.reason in ("converged", "end")
               for f in frames)
    assert st.forced == 0
    # the stream's running cost is the lattice's exact pricing of the same path
    assert st.total == pytest.approx(off.total, rel=1e-12)
    np.testing.assert_allclose([f.tc for f in frames], off.tc, rtol=1e-12)
    np.testing.assert_allclose([f.g + f.f for f in frames], off.cc, rtol=1e-12, atol=1e-12)
    assert [f.label for f in frames] == lat.targets.labels
    # most frames are decided by convergence, long before the input ends
    assert sum(f.decision.reason == "converged" for f in frames) > lat.n_steps // 2


def test_capped_candidates_are_the_offline_lattices_ties_included(speaker):
    # max_candidates: the stream and the offline lattice choose the same K candidates
    # (toolkit.selection.candidates, ties to the lower sample index), so the unbounded
    # stream still finds the offline path
    from toolkit.selection import CostParams

    db, X, phones, durs = speaker
    prm = CostParams(max_candidates=25)
    tg = targets_from_phones(phones, durs, db.fps, db.inventory)
    lat = lattice_from_database(db, X, tg, prm, exclude_os=HELD)
    off = run_selector(get_selector("viterbi")(), lat)
    base = StreamingDatabase.from_database(db, X, prm, exclude_os=HELD)
    st = open_stream(base, lag=None)
    frames = st.push(phones, durs) + st.end()
    n = [lat.n_candidates(i) for i in range(lat.n_steps)]
    assert max(n) == 25 and sum(k == 25 for k in n) > lat.n_steps // 2  # mostly capped
    assert np.array_equal([f.index for f in frames], off.indices)
    np.testing.assert_allclose([f.tc for f in frames], off.tc, rtol=1e-12)


@pytest.mark.parametrize("lag", [0, 3, 10])
def test_lag_bounds_every_frame_and_forced_frames_are_reported(speaker, lag):
    db, X, phones, durs = speaker
    lat, off = _offline(db, X, phones, durs)
    base = StreamingDatabase.from_database(db, X, exclude_os=HELD)
    st, frames = _stream(base, phones, durs, lag, chunk=1)
    assert [f.step for f in frames] == list(range(lat.n_steps))
    for f in frames:
        d = f.decision
        assert isinstance(d, DecidedFrame)
        assert d.index == lat.candidates(d.step)[d.position]
        assert d.exact == (d.reason != "lag")
        if d.reason != "end":
            assert d.latency <= lag
        if d.offline:  # provably offline Viterbi's frame
            assert d.index == off.indices[d.step]
    assert st.forced == sum(f.decision.reason == "lag" for f in frames)
    if lag == 0:
        assert st.forced > 0
    # the path is priced like any path of the lattice, and cannot beat the optimum
    path = lat.path_costs([f.decision.position for f in frames])
    assert st.total == pytest.approx(path["total"], rel=1e-9)
    assert st.total >= off.total * (1 - 1e-9)


@pytest.mark.parametrize("lag", [0, 3, 10])
def test_unrestricted_stream_decides_exact_frames_as_offline(speaker, lag):
    db, X, phones, durs = speaker
    lat, off = _offline(db, X, phones, durs)
    base = StreamingDatabase.from_database(db, X, exclude_os=HELD,
                                           phones=sorted(set(phones)))
    st = open_stream(base, lag=lag, restrict=False)
    frames = []
    for k in range(0, len(phones), 2):
        frames += st.push(phones[k:k + 2], durs[k:k + 2])
    frames += st.end()
    assert [f.step for f in frames] == list(range(lat.n_steps))
    exact = [f for f in frames if f.exact]
    assert st.forced == len(frames) - len(exact)
    assert exact or lag == 0  # lag 0 forces every frame as soon as it is known
    for f in frames:
        assert f.decision.offline == f.exact
        if f.exact:  # the search was never restricted: exact frames are offline's
            assert f.index == off.indices[f.step], f"step {f.step} ({f.decision.reason})"
        if f.decision.reason != "end":
            assert f.decision.latency <= lag


def test_unrestricted_exact_frames_are_offline_on_random_lattices():
    from toolkit.testing.streaming import run_stream
    from toolkit.testing.selectors import random_lattice
    from toolkit_plugins.viterbi_stream import StreamingViterbiSelector

    rng = np.random.default_rng(21)
    for k in range(60):
        lat = random_lattice(rng, n_steps=int(rng.integers(1, 30)))
        want = run_selector(get_selector("viterbi")(), lat).positions
        for lag in (0, 2):
            frames, _ = run_stream(StreamingViterbiSelector(lag=lag, restrict=False), lat,
                                   [1, 3, 2])
            for d in frames:
                if d.exact:
                    assert d.position == want[d.step], (k, lag, d)


def test_streaming_selector_on_a_whole_lattice_is_viterbi(speaker):
    db, X, phones, durs = speaker
    lat, off = _offline(db, X, phones, durs)
    sel = get_selector("viterbi_stream")()
    path = run_selector(sel, lat)
    assert np.array_equal(path.indices, off.indices) and path.total == off.total
    assert path.info["forced"] == 0
    forced = run_selector(get_selector("viterbi_stream")(lag=2), lat)
    assert forced.info["forced"] > 0 and forced.total >= off.total


@pytest.mark.parametrize("seed", range(4))
def test_target_stream_labels_frames_as_targets_from_phones(seed, small_corpus):
    rng = np.random.default_rng(seed)
    inv = small_corpus.inventory
    n = int(rng.integers(1, 40))
    phones = [str(p) for p in rng.choice(inv, size=n)]
    durs = rng.choice([0.004, 0.02, 0.04, 0.1, 0.13, 0.5], size=n)
    want = targets_from_phones(phones, durs, 25.0, inv)
    ts = TargetStream(25.0, inv)
    cuts = np.sort(rng.choice(np.arange(1, n + 1), size=min(n, 5), replace=False))
    lo = 0
    for c in list(cuts) + [n]:
        ts.push(phones[lo:c], durs[lo:c])
        # a known label never changes later
        assert ts.n_labelled <= len(want)
        assert np.array_equal(ts.labels(0, ts.n_labelled, -1), want.phone[:ts.n_labelled])
        lo = c
    ts.end()
    assert ts.n_frames == len(want)
    assert np.array_equal(ts.labels(-2, ts.n_frames + 2, -1),
                          np.concatenate([[-1, -1], want.phone, [-1, -1]]))


def test_bad_input_is_refused_with_the_fix(speaker):
    db, X, phones, durs = speaker
    base = StreamingDatabase.from_database(db, X, exclude_os=HELD)
    st = open_stream(base, lag=5, source="tts: 'hello'")
    with pytest.raises(AlignmentError, match=r"tts: 'hello'.*phone 0 \('AA'\) has duration "
                                             r"-0.1 s; durations must be positive"):
        st.push(["AA"], [-0.1])
    with pytest.raises(AlignmentError, match="phone 0 'QQ' is not in the phone inventory"):
        st.push(["QQ"], [0.1])
    with pytest.raises(AlignmentError, match="2 phones but 1 durations"):
        st.push(["AA", "B"], [0.1])
    with pytest.raises(AlignmentError, match="no phones"):
        open_stream(base).end()
    st.push(["AA", "B"], [0.2, 0.2])
    st.end()
    with pytest.raises(AlignmentError, match="phones pushed after the end of the input"):
        st.push(["AA"], [0.1])
    for bad in (-1, 2.5, True):
        with pytest.raises(ConfigError, match=f"lag={bad!r} must be an integer >= 0"):
            open_stream(base, lag=bad)
    with pytest.raises(ConfigError, match="cannot stream"):
        open_stream(base, selector="viterbi")


# --- toolkit.testing checks for streaming selectors ------------------------------------
from toolkit.testing import parametrize_with_checks  # noqa: E402
from toolkit_plugins.viterbi_stream import StreamingViterbiSelector  # noqa: E402


@parametrize_with_checks([StreamingViterbiSelector(), StreamingViterbiSelector(lag=4)])
def test_streaming_selector_conformance(obj, check):
    check()


class _Twice(StreamingViterbiSelector):
    """Emits its first frame twice."""

    def advance(self, lattice):
        out = super().advance(lattice)
        return out[:1] + out if out and out[0].step == 0 else out


class _Late(StreamingViterbiSelector):
    """Ignores its lag: decides only by convergence."""

    def advance(self, lattice):
        lag, self.lag = self.lag, None
        try:
            return super().advance(lattice)
        finally:
            self.lag = lag


class _Hoarder(StreamingViterbiSelector):
    """Keeps every back-pointer it ever made."""

    def _emit(self, lattice, chain, reason):
        keep = dict(self._back)
        out = super()._emit(lattice, chain, reason)
        self._hoard = {**getattr(self, "_hoard", {}), **keep}
        return out

    def held_steps(self):
        return super().held_steps() + len(getattr(self, "_hoard", {}))


@pytest.mark.parametrize("cls,check,message", [
    (_Twice, "check_streaming_order_and_lag", "once each, in order"),
    (_Late, "check_streaming_order_and_lag", "frames late"),
    (_Hoarder, "check_streaming_bounded_memory", "held"),
])
def test_streaming_checks_catch_broken_selectors(cls, check, message):
    from toolkit.testing.streaming import streaming_selector_checks

    chk = {c.func.__name__: c for c in
           streaming_selector_checks(cls(), with_selector_checks=False)}[check]
    with pytest.raises(AssertionError, match=message):
        chk()
