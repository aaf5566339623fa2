"""Speed of unit selection on a full-size database (DESIGN.md, Performance; issue 4).

A 20000-sample database, a 10-second utterance at 25 fps (250 targets, the phone labels of
held-out recorded sequences laid end to end), d = 14 features, one thread. Targets of the
issue: Viterbi over full same-phone candidate lists at least 10x faster than real time,
with ``max_candidates=300`` at least 200x. Beam and greedy run beside them. Nothing here
asserts a time: the numbers go to pytest-benchmark's table and to ``extra_info``
(``rtf`` = seconds of speech per second of computation, ``peak_mb`` = peak Python-tracked
memory of one run).

The database is the built-in speaker at ``$TOOLKIT_BENCH_DB`` (default ``/tmp/bi20k.h5``)
with 12 PCA components plus the mouth geometry, scaled to natural frame steps; when that
file is absent, synthetic arrays of the same size with a speech-like phone distribution.

Run: ``pytest tests/benchmarks/test_bench_selection.py --benchmarks -s``.
"""

from __future__ import annotations

import os
import tracemalloc

import numpy as np
import pytest

from toolkit.costs import CostParams
from toolkit.lattice import build_lattice
from toolkit.phones import DEFAULT_INVENTORY
from toolkit.targets import Targets, targets_from_alignment

pytest.importorskip("pytest_benchmark")

N_SAMPLES = 20000
FPS = 25.0
SECONDS = 10.0
D = 14


def _synthetic(n=N_SAMPLES, d=D, seed=0, frames=133):
    """Arrays shaped like the built-in speaker: sentences with silences, Zipf-like phones."""
    rng = np.random.default_rng(seed)
    inv = DEFAULT_INVENTORY
    sil, sp = inv.index("SIL"), inv.index("SP")
    w = 1.0 / np.arange(1, 40) ** 0.8
    w /= w.sum()
    speech = rng.permutation(39)
    os_, fn, ph = [], [], []
    s = total = 0
    while total < n:
        lab = [sil] * int(rng.integers(6, 14))
        while len(lab) < frames - 8:
            lab += [int(speech[rng.choice(39, p=w)])] * int(rng.integers(2, 6))
            if rng.random() < 0.05:
                lab += [sp] * 3
        lab += [sil] * int(rng.integers(6, 14))
        lab = lab[: n - total]
        os_.append(np.full(len(lab), s))
        fn.append(np.arange(len(lab)))
        ph.append(lab)
        s += 1
        total += len(lab)
    os_, fn, ph = map(np.concatenate, (os_, fn, ph))
    X = rng.normal(scale=3.0, size=(len(inv), d))[ph] + rng.normal(size=(n, d))
    k = np.ones(5) / 5  # smooth along time, so consecutive frames are close
    X = np.stack([np.convolve(X[:, c], k, mode="same") for c in range(d)], axis=1)
    step = np.linalg.norm(np.diff(X, axis=0), axis=1)[np.diff(os_) == 0]
    X /= np.median(step)
    return X, os_, fn, ph, inv, "synthetic arrays"


def _held_out_targets(os_, fn, ph, inv, alignments=None):
    """250 targets: labels of the first sequences, end to end; those sequences are held out."""
    labels, held = [], []
    o = 0
    while len(labels) < SECONDS * FPS:
        if alignments is not None:
            t = alignments(o)
            labels += list(t.phone)
        else:
            idx = np.flatnonzero(os_ == o)
            labels += list(ph[idx[np.argsort(fn[idx])]])
        held.append(o)
        o += 1
    return Targets(np.array(labels[: int(SECONDS * FPS)]), FPS, inv, "held-out sequences"), held


@pytest.fixture(scope="module")
def case():
    path = os.environ.get("TOOLKIT_BENCH_DB", "/tmp/bi20k.h5")
    if os.path.exists(path):
        from toolkit.database import load_database
        from toolkit.features import fit_feature_space

        db = load_database(path)

        def al(o):
            return targets_from_alignment(db.alignment(o), db.fps, db.inventory,
                                          n_frames=len(db.sequence_indices(o)))

        targets, held = _held_out_targets(db.os, db.fn, db.phone, db.inventory, al)
        space = fit_feature_space(db, "pca", {"n_components": D - 2}, exclude_os=held)
        arrays = (space.features, db.os, db.fn, db.phone, db.inventory,
                  f"{path} ({len(db)} samples, pca)")
    else:
        arrays = _synthetic()
        targets, held = _held_out_targets(*arrays[1:5])
    X, os_, fn, ph, inv, what = arrays
    print(f"\nbenchmark database: {what}; {len(targets)} targets ({targets.duration:g} s), "
          f"held out {len(held)} sequences")
    return {"X": X, "os": os_, "fn": fn, "ph": ph, "inv": inv, "targets": targets,
            "held": held}


def _lattice(case, k):
    return build_lattice(case["X"], case["os"], case["fn"], case["ph"], case["targets"],
                         CostParams(max_candidates=k), exclude_os=case["held"],
                         inventory=case["inv"])


def _peak_mb(fn):
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


def _one_thread():
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1)


def _report(benchmark, what, speech, peak, lat=None):
    mean = benchmark.stats.stats.mean
    benchmark.extra_info.update({"rtf": speech / mean, "peak_mb": peak, "speech_s": speech})
    extra = ""
    if lat is not None:
        L = np.array([lat.n_candidates(i) for i in range(lat.n_steps)])
        pairs = float((L[1:] * L[:-1]).sum())
        benchmark.extra_info.update({"mean_candidates": float(L.mean()), "pairs": pairs})
        extra = f", mean {L.mean():.0f} candidates, {pairs / 1e6:.0f} M pairs"
    print(f"\n{what}: {mean * 1000:.1f} ms for {speech:g} s of speech = {speech / mean:.0f}x "
          f"real time, peak {peak:.0f} MiB{extra}")


@pytest.mark.parametrize("k", [None, 300], ids=["full", "k300"])
def test_bench_lattice(benchmark, case, k):
    with _one_thread():
        benchmark.pedantic(_lattice, args=(case, k), rounds=5, iterations=1, warmup_rounds=1)
        peak = _peak_mb(lambda: _lattice(case, k))
    _report(benchmark, f"lattice k={k}", case["targets"].duration, peak)


@pytest.mark.parametrize("name,params", [("viterbi", {}), ("beam", {"width": 64}),
                                         ("greedy", {})])
@pytest.mark.parametrize("k", [None, 300], ids=["full", "k300"])
def test_bench_select(benchmark, case, name, params, k):
    from toolkit.registry import get_selector

    sel = get_selector(name)(**params)
    with _one_thread():
        lat = _lattice(case, k)
        rounds = 3 if (k is None and name == "viterbi") else 7
        benchmark.pedantic(sel.select, args=(lat,), rounds=rounds, iterations=1,
                           warmup_rounds=1)
        peak = _peak_mb(lambda: sel.select(lat))
    _report(benchmark, f"{name} k={k}", case["targets"].duration, peak, lat)


@pytest.mark.parametrize("k", [None, 300], ids=["full", "k300"])
def test_bench_lattice_plus_viterbi(benchmark, case, k):
    from toolkit_plugins.viterbi import ViterbiSelector

    def run():
        return ViterbiSelector().select(_lattice(case, k))

    with _one_thread():
        benchmark.pedantic(run, rounds=3, iterations=1, warmup_rounds=1)
        peak = _peak_mb(run)
    _report(benchmark, f"lattice + viterbi k={k}", case["targets"].duration, peak)
