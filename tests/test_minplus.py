"""The pruned min-plus step of the Viterbi search (issue 19): dominance filter, acc-sorted
prefixes and blocks against the dense product and exhaustive search, in both cost settings.

The pruning thresholds are lowered so that small lattices go through every pruned path."""

import numpy as np
import pytest
from toolkit_plugins.viterbi import ViterbiSelector

from toolkit.data.phones import DEFAULT_INVENTORY as INV
from toolkit.selection import build_lattice, minplus
from toolkit.selection.costs import CostParams
from toolkit.selection.targets import Targets
from toolkit.testing.selectors import (
    brute_force_path,
    check_selector,
    random_lattice,
    reference_concat_costs,
)


def _clustered(seed, n_seq=16, frames=50, d=5, phones=("SIL", "AA", "M")):
    """Random-walk features around a few cluster centres: many near duplicates, so that
    dominance and the prefixes prune a lot, and a few exact duplicate frames (f = 0)."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(scale=4.0, size=(4, d))
    os_, fn, ph, X = [], [], [], []
    for s in range(n_seq):
        lab = []
        while len(lab) < frames:
            lab += [INV.index(phones[rng.integers(len(phones))])] * int(rng.integers(2, 6))
        x = centres[rng.integers(len(centres))] + np.cumsum(rng.normal(scale=0.4,
                                                                       size=(frames, d)), 0)
        x[5] = x[4]  # an exact repeat inside a recording
        os_.append(np.full(frames, s))
        fn.append(np.arange(frames))
        ph.append(lab[:frames])
        X.append(x)
    X = np.concatenate(X)
    X[-1] = X[0]  # and across recordings
    return X, np.concatenate(os_), np.concatenate(fn), np.concatenate(ph)


def _lattice(seed, continuation, dtype, labels=("SIL",) * 3 + ("AA",) * 3 + ("M", "SIL")):
    X, os_, fn, ph = _clustered(seed)
    t = Targets([INV.index(p) for p in labels], 25.0, INV)
    return build_lattice(X, os_, fn, ph, t, CostParams(n=2, continuation=continuation),
                         dtype=dtype)


def _dense_viterbi(lat):
    """Total of the best path by dynamic programming over the reference costs (float64)."""
    acc = np.asarray(lat.target_costs(0), dtype=np.float64)
    for i in range(1, lat.n_steps):
        acc = (acc[:, None] + reference_concat_costs(lat, i)).min(0) + lat.target_costs(i)
    return float(acc.min())


@pytest.fixture
def prune_everything(monkeypatch):
    monkeypatch.setattr(minplus, "DIRECT_ELEMENTS", 0)
    monkeypatch.setattr(minplus, "DOMINANCE_MIN", 0)


@pytest.mark.parametrize("continuation", ["free", "literal"])
@pytest.mark.parametrize("dtype,tol", [(np.float64, 1e-9), (np.float32, 2e-3)])
@pytest.mark.parametrize("dominators", [1, 7, 10_000])
def test_pruned_step_equals_the_dense_min_plus_product(prune_everything, monkeypatch,
                                                       continuation, dtype, tol, dominators):
    monkeypatch.setattr(minplus, "DOMINATORS", dominators)
    rng = np.random.default_rng(dominators)
    lat = _lattice(3, continuation, dtype)
    acc_run = np.asarray(lat.target_costs(0), dtype=np.float64)
    for i in range(1, lat.n_steps):
        ref = reference_concat_costs(lat, i)
        K = lat.n_candidates(i - 1)
        # a Viterbi run's own accumulated costs, tight and wide random ones, and ties
        for acc in (acc_run, rng.uniform(0, 0.5, K), rng.uniform(0, 40, K),
                    np.round(rng.uniform(0, 3, K)) + 100.0):
            full = acc[:, None] + ref
            best, arg = lat.best_transitions(i, acc)
            np.testing.assert_allclose(best, full.min(0), rtol=1e-7, atol=tol)
            np.testing.assert_allclose(full[arg, np.arange(full.shape[1])], full.min(0),
                                       rtol=1e-7, atol=tol)
        acc_run = (acc_run[:, None] + ref).min(0) + lat.target_costs(i)


def test_dominance_drops_predecessors_but_never_a_possible_winner():
    lat = _lattice(4, "free", np.float64)
    rng = np.random.default_rng(0)
    dropped = 0
    for i in range(1, lat.n_steps):
        A = lat.candidates(i - 1)
        f = minplus.distances(lat._vectors, A, lat.candidates(i)).astype(float)
        tol = minplus._tolerance(lat._vectors, A)
        for spread in (0.5, 5.0, 50.0):
            a = rng.uniform(0, spread, len(A))
            a -= a.min()
            keep = minplus._undominated(lat._vectors, A, a, tol)
            assert np.all(np.diff(keep) > 0) and np.argmin(a) in keep
            dropped += len(A) - len(keep)
            # whatever was dropped, the kept ones still give every j its cheapest jump
            jump = a[:, None] + lat.params.alpha_c * f
            np.testing.assert_allclose(jump[keep].min(0), jump.min(0), rtol=0, atol=1e-9)
    assert dropped > 0  # the filter did something on this clustered data


@pytest.mark.parametrize("continuation", ["free", "literal"])
@pytest.mark.parametrize("dtype,rel", [(np.float64, 1e-9), (np.float32, 1e-4)])
def test_viterbi_with_every_pruning_equals_dynamic_programming(prune_everything, monkeypatch,
                                                               continuation, dtype, rel):
    monkeypatch.setattr(minplus, "DOMINATORS", 5)
    for seed in range(3):
        lat = _lattice(seed, continuation, dtype)
        path = ViterbiSelector().select(lat)
        assert path.total == pytest.approx(_dense_viterbi(lat), rel=rel, abs=1e-9)


def test_viterbi_with_every_pruning_matches_brute_force(prune_everything, monkeypatch):
    monkeypatch.setattr(minplus, "DOMINATORS", 2)
    rng = np.random.default_rng(5)
    for _ in range(30):
        lat = random_lattice(rng)
        bpos, _ = brute_force_path(lat)
        assert ViterbiSelector().select(lat).total == pytest.approx(
            lat.path_costs(bpos)["total"], rel=1e-7, abs=1e-9)
    res = check_selector(ViterbiSelector)  # raises on any failure
    assert any(r.status == "passed" for r in res)


def test_per_database_tables_are_shared_by_content_and_never_stale():
    from toolkit.selection import candidates, costs, neighbours

    X, os_, fn, ph = _clustered(6)
    t = Targets([INV.index(p) for p in ("SIL", "AA", "M")], 25.0, INV)
    a = build_lattice(X, os_, fn, ph, t, CostParams(n=2))
    b = build_lattice(X.copy(), os_.copy(), fn.copy(), ph.copy(), t, CostParams(n=2))
    assert a._neighbours._nbr is b._neighbours._nbr  # same content: one table
    assert not a._neighbours._nbr.flags.writeable
    deltas = costs.offset_costs(a.params)[0]
    fn2 = fn.copy()
    fn2[os_ == 3] += 7  # another database: a recording starting later
    c = build_lattice(X, os_, fn2, ph, t, CostParams(n=2))
    assert c._neighbours._nbr is not a._neighbours._nbr
    np.testing.assert_array_equal(c._neighbours._nbr, neighbours.neighbour_table(os_, fn2,
                                                                                 deltas))
    key = [k for k in neighbours._TABLES if k[0] == "contexts"]
    assert key  # the sample contexts (and the phone order) are cached too ...
    sil = INV.index("SIL")
    ctx, order, start = candidates.database_tables(os_, fn2, ph, 2, sil, len(INV))
    again = candidates.database_tables(os_.copy(), fn2.copy(), ph.copy(), 2, sil, len(INV))
    assert all(x is y for x, y in zip(again, (ctx, order, start)))
    assert not ctx.flags.writeable and not order.flags.writeable
    np.testing.assert_array_equal(ctx, costs.sample_context(os_, fn2, ph, 2, sil))
    # ... and the same path comes out of a lattice built on cached tables
    for lat in (a, b):
        assert ViterbiSelector().select(lat).total == pytest.approx(_dense_viterbi(lat))
