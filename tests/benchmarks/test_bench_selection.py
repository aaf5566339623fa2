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
file is absent, the built-in speaker is generated at 20000 frames (once, in
``~/.cache/toolkit/bench``). ``$TOOLKIT_BENCH_DBS``, a comma-separated list, runs every
benchmark on each database (issue 19: 20000, 60000 and 90000 samples) and prints the
figures side by side at the end (real-time factor per size).

Selectors run through ``toolkit.selection.run_selector``, as in a comparison (its one-BLAS-thread
limit included).

Run: ``pytest tests/benchmarks/test_bench_selection.py --benchmarks -s``.
"""

from __future__ import annotations

import os
import tracemalloc

import numpy as np
import pytest

from toolkit.selection import (
    CostParams,
    Targets,
    build_lattice,
    run_selector,
    targets_from_alignment,
)

pytest.importorskip("pytest_benchmark")

N_SAMPLES = 20000
FPS = 25.0
SECONDS = 10.0
D = 14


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


def _paths():
    many = os.environ.get("TOOLKIT_BENCH_DBS")
    if many:
        return [p.strip() for p in many.split(",") if p.strip()]
    return [os.environ.get("TOOLKIT_BENCH_DB", "/tmp/bi20k.h5")]


#: (benchmark, database) -> printed figure, for the side-by-side table
_TABLE: dict = {}


@pytest.fixture(scope="module", autouse=True)
def _side_by_side():
    yield
    if not _TABLE:
        return
    dbs = list(dict.fromkeys(d for _, d in _TABLE))
    names = list(dict.fromkeys(n for n, _ in _TABLE))
    w = max(len(n) for n in names)
    lines = ["", "real time factor (speech seconds per second), side by side:",
             " " * w + "".join(f"  {d:>16}" for d in dbs)]
    for n in names:
        lines.append(n.ljust(w) + "".join(f"  {_TABLE.get((n, d), ''):>16}" for d in dbs))
    print("\n".join(lines))


@pytest.fixture(scope="module", params=_paths(), ids=lambda p: os.path.basename(p))
def case(request):
    from toolkit.data.database import load_database
    from toolkit.features import fit_feature_space

    path = request.param
    if not os.path.exists(path):
        # the built-in speaker at 20000 frames, generated once (shared with the feature benchmark)
        from pathlib import Path

        from toolkit.speaker import make_corpus

        path = str(Path.home() / ".cache" / "toolkit" / "bench" / "speaker20k.h5")
        if not os.path.exists(path):
            make_corpus(path, minutes=N_SAMPLES / FPS / 60, fps=FPS, size=64, seed=0)
    db = load_database(path)

    def al(o):
        return targets_from_alignment(db.alignment(o), db.fps, db.inventory,
                                      n_frames=len(db.sequence_indices(o)))

    targets, held = _held_out_targets(db.os, db.fn, db.phone, db.inventory, al)
    space = fit_feature_space(db, "pca", {"n_components": D - 2}, exclude_os=held)
    X, os_, fn, ph, inv = space.features, db.os, db.fn, db.phone, db.inventory
    what = f"{path} ({len(db)} samples, pca)"
    print(f"\nbenchmark database: {what}; {len(targets)} targets ({targets.duration:g} s), "
          f"held out {len(held)} sequences")
    return {"X": X, "os": os_, "fn": fn, "ph": ph, "inv": inv, "targets": targets,
            "held": held, "name": f"{os.path.basename(path)} ({len(db)})"}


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


def _report(benchmark, what, speech, peak, lat=None, case=None):
    mean = benchmark.stats.stats.mean
    if case is not None:
        _TABLE[(what, case["name"])] = f"{speech / mean:.0f}x"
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
    _report(benchmark, f"lattice k={k}", case["targets"].duration, peak, case=case)


@pytest.mark.parametrize("name,params", [("viterbi", {}), ("beam", {"width": 64}),
                                         ("greedy", {})])
@pytest.mark.parametrize("k", [None, 300], ids=["full", "k300"])
def test_bench_select(benchmark, case, name, params, k):
    from toolkit.registry import get_selector

    sel = get_selector(name)(**params)
    with _one_thread():
        lat = _lattice(case, k)
        rounds = 3 if (k is None and name == "viterbi") else 7
        benchmark.pedantic(run_selector, args=(sel, lat), rounds=rounds, iterations=1,
                           warmup_rounds=1)
        peak = _peak_mb(lambda: run_selector(sel, lat))
    _report(benchmark, f"{name} k={k}", case["targets"].duration, peak, lat, case=case)


@pytest.mark.parametrize("k", [None, 300], ids=["full", "k300"])
def test_bench_lattice_plus_viterbi(benchmark, case, k):
    from toolkit_plugins.viterbi import ViterbiSelector

    def run():
        return run_selector(ViterbiSelector(), _lattice(case, k))

    with _one_thread():
        benchmark.pedantic(run, rounds=3, iterations=1, warmup_rounds=1)
        peak = _peak_mb(run)
    _report(benchmark, f"lattice + viterbi k={k}", case["targets"].duration, peak, case=case)
