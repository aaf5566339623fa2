"""The lattice: candidates, fallbacks, caps, the weighting rule of its accessors, and its fast
cost paths (min-plus kernel, neighbour tables) against the definitions."""

import warnings

import numpy as np
import pytest

from toolkit.data.phones import DEFAULT_INVENTORY as INV
from toolkit.errors import DatabaseError
from toolkit.selection import (
    build_lattice,
    costs,
    lattice_from_database,
    minplus,
    neighbours,
    run_selector,
)
from toolkit.selection.costs import CostParams
from toolkit.selection.targets import Targets, targets_from_phones
from toolkit.testing.selectors import random_lattice, reference_concat_costs


def _arrays(seed=0, n_seq=6, frames=30, phones=("SIL", "AA", "M", "IY"), d=4):
    rng = np.random.default_rng(seed)
    os_, fn, ph, X = [], [], [], []
    for s in range(n_seq):
        lab = []
        while len(lab) < frames:
            lab += [INV.index(phones[rng.integers(len(phones))])] * int(rng.integers(2, 5))
        os_.append(np.full(frames, s))
        fn.append(np.arange(frames))
        ph.append(lab[:frames])
        X.append(np.cumsum(rng.normal(size=(frames, d)), 0))
    return np.concatenate(X), np.concatenate(os_), np.concatenate(fn), np.concatenate(ph)


def _targets(labels):
    return Targets([INV.index(p) for p in labels], 25.0, INV)


def test_candidates_are_same_phone_samples_of_kept_sequences():
    X, os_, fn, ph = _arrays()
    t = _targets(["SIL", "M", "M", "AA", "IY"])
    lat = build_lattice(X, os_, fn, ph, t, exclude_os=[2, 4])
    assert lat.n_steps == 5
    for i, lab in enumerate(t.labels):
        c = lat.candidates(i)
        want = np.flatnonzero((ph == INV.index(lab)) & ~np.isin(os_, [2, 4]))
        assert np.array_equal(c, want)
        assert lat.target_costs(i).shape == c.shape
        assert lat.target_costs(i, weighted=False).shape == c.shape
    # consecutive same-phone targets share one candidate array
    assert lat.candidates(1) is lat.candidates(2)
    assert lat.candidate_set_id(1) == lat.candidate_set_id(2) != lat.candidate_set_id(3)


def test_every_accessor_is_weighted_by_default_and_raw_on_request():
    X, os_, fn, ph = _arrays()
    lat = build_lattice(X, os_, fn, ph, _targets(["AA", "M"]),
                        CostParams(alpha_t=2.5, alpha_c=0.4), dtype=np.float64)
    raw_tc = lat.target_costs(1, weighted=False)
    np.testing.assert_allclose(lat.target_costs(1), 2.5 * raw_tc)
    raw_cc, g, f = lat.concat_costs(1, weighted=False, parts=True)
    np.testing.assert_allclose(raw_cc, g + f)
    np.testing.assert_allclose(lat.concat_costs(1), 0.4 * raw_cc)
    # best_transitions has no raw form: it adds the weighted CC to a weighted acc
    acc = lat.target_costs(0)
    best, arg = lat.best_transitions(1, acc)
    np.testing.assert_allclose(best, (acc[:, None] + 0.4 * raw_cc).min(0))
    # a path's breakdown is raw per step and weighted in total, like a Path
    c = lat.path_costs([0, 0])
    assert c["tc"][1] == raw_tc[0]
    assert c["total"] == pytest.approx(2.5 * c["tc"].sum() + 0.4 * c["cc"].sum())


def test_arrays_a_selector_reads_are_read_only():
    # shared by every step and every selector: an in-place change must fail, not leak
    X, os_, fn, ph = _arrays()
    lat = build_lattice(X, os_, fn, ph, _targets(["AA", "AA"]))
    for arr in (lat.candidates(0), lat.target_costs(0), lat.target_costs(0, weighted=False)):
        with pytest.raises(ValueError, match="read-only"):
            arr += 1


def test_target_costs_equal_the_formula():
    X, os_, fn, ph = _arrays(seed=3)
    prm = CostParams(n=3, beta1=0.5)
    t = _targets(["SIL", "AA", "M", "IY", "SIL"])
    lat = build_lattice(X, os_, fn, ph, t, prm, exclude_os=[0])
    M = costs.phone_distance_matrix(X[os_ != 0], ph[os_ != 0], len(INV), INV)
    np.testing.assert_allclose(lat.M, M)
    sil = INV.index("SIL")
    ctx = costs.sample_context(os_, fn, ph, 3, sil)
    v = costs.context_weights(3, 0.5)
    tctx = t.context(3)
    for i in range(5):
        c = lat.candidates(i)
        want = (v[None] * M[tctx[i][None, :], ctx[c]]).sum(1)
        np.testing.assert_allclose(lat.target_costs(i, weighted=False), want)


def test_held_out_sequences_do_not_shape_m():
    X, os_, fn, ph = _arrays()
    t = _targets(["AA", "M"])
    a = build_lattice(X, os_, fn, ph, t, exclude_os=[1])
    X2 = X.copy()
    X2[os_ == 1] += 100.0
    b = build_lattice(X2, os_, fn, ph, t, exclude_os=[1])
    np.testing.assert_allclose(a.M, b.M)


def test_max_candidates_keeps_the_lowest_target_costs():
    X, os_, fn, ph = _arrays()
    t = _targets(["SIL", "AA", "AA", "M"])
    full = build_lattice(X, os_, fn, ph, t)
    cap = build_lattice(X, os_, fn, ph, t, CostParams(max_candidates=7))
    for i in range(4):
        c, tc = cap.candidates(i), cap.target_costs(i, weighted=False)
        assert len(c) == 7 and np.all(np.diff(c) > 0)
        fc, ftc = full.candidates(i), full.target_costs(i, weighted=False)
        assert np.isin(c, fc).all()
        assert tc.max() <= np.sort(ftc)[7]  # nothing cheaper was dropped
        np.testing.assert_allclose(tc, ftc[np.searchsorted(fc, c)])


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("K", [1, 5, 12, 40])
def test_max_candidates_are_the_first_k_by_target_cost_then_sample_index(seed, K):
    # the rule of toolkit.selection.candidates, against a plain sort of every available
    # sample: many samples share a context row (long phones, n = 1), so the K-th cost is
    # often tied, and ties go to the lower sample index
    X, os_, fn, ph = _arrays(seed=seed, n_seq=8, frames=40)
    prm = CostParams(n=1, max_candidates=K)
    t = _targets(["SIL", "AA", "M", "M", "IY", "AA", "SIL"])
    lat = build_lattice(X, os_, fn, ph, t, prm, exclude_os=[2, 5])
    sil = INV.index("SIL")
    ctx = costs.sample_context(os_, fn, ph, 1, sil)
    tctx, v = t.context(1), prm.context_weights()
    for i in range(len(t.phone)):
        pool = np.flatnonzero((ph == t.phone[i]) & ~np.isin(os_, [2, 5]))
        tc = costs.target_costs(lat.M, tctx[i:i + 1], ctx[pool], v)[0]
        want = np.sort(pool[np.lexsort((pool, tc))[:K]])
        np.testing.assert_array_equal(lat.candidates(i), want)
        np.testing.assert_array_equal(lat.target_costs(i, weighted=False),
                                      tc[np.searchsorted(pool, want)])
    # full lists: every available sample, its cost bit for bit the formula's
    full = build_lattice(X, os_, fn, ph, t, prm.replace(max_candidates=None), exclude_os=[2, 5])
    for i in range(len(t.phone)):
        c = full.candidates(i)
        np.testing.assert_array_equal(full.target_costs(i, weighted=False),
                                      costs.target_costs(full.M, tctx[i:i + 1], ctx[c], v)[0])


def test_phone_without_samples_falls_back_to_nearest_with_a_warning():
    X, os_, fn, ph = _arrays(phones=("SIL", "AA", "M", "IY"))
    # B has no samples; its viseme class mate M does, so M is its nearest phone
    t = _targets(["SIL", "B", "B", "AA"])
    with pytest.warns(UserWarning, match=r"phone 'B' has no samples.*candidates of 'M'"):
        lat = build_lattice(X, os_, fn, ph, t, inventory=INV)
    assert np.array_equal(lat.candidates(1), np.flatnonzero(ph == INV.index("M")))
    assert lat.source_phone[1] == INV.index("M")
    # the phone held out entirely: still a candidate set, never empty
    ph2 = np.where(ph == INV.index("AA"), INV.index("SIL"), ph)
    with pytest.warns(UserWarning, match="phone 'AA'"):
        lat2 = build_lattice(X, os_, fn, ph2, _targets(["AA"]))
    used = lat2.source_phone[0]
    assert used != INV.index("AA") and lat2.n_candidates(0) == np.count_nonzero(ph2 == used)


def test_everything_held_out_is_a_clear_error():
    X, os_, fn, ph = _arrays(n_seq=2)
    with pytest.raises(DatabaseError, match=r"held-out sequences \[0, 1\]"):
        build_lattice(X, os_, fn, ph, _targets(["AA"]), exclude_os=[0, 1])


def test_bad_arrays_are_refused():
    X, os_, fn, ph = _arrays(n_seq=2)
    with pytest.raises(ValueError, match="features must be"):
        build_lattice(X[:-1], os_, fn, ph, _targets(["AA"]))
    X[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        build_lattice(X, os_, fn, ph, _targets(["AA"]))


@pytest.mark.parametrize("dtype,tol", [(np.float64, 1e-9), (np.float32, 2e-4)])
def test_concat_costs_equal_the_definition(dtype, tol):
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(40):
        lat = random_lattice(rng, n_steps=int(rng.integers(2, 6)), dtype=dtype)
        for i in range(1, lat.n_steps):
            ref = reference_concat_costs(lat, i)
            cc, g, f = lat.concat_costs(i, parts=True)
            np.testing.assert_allclose(cc, ref, atol=tol, rtol=tol)
            a, b = lat.candidates(i - 1)[:, None], lat.candidates(i)[None, :]
            X = lat.features
            g_ref, f_ref = costs.concat_cost(lat.os[a], lat.fn[a], X[a], lat.os[b], lat.fn[b],
                                             X[b], lat.params)
            np.testing.assert_allclose(g, g_ref, atol=1e-6)
            np.testing.assert_allclose(f, f_ref, atol=tol * 10, rtol=tol)
            seen.add(lat.params.continuation)
            sub = np.flatnonzero(rng.random(lat.n_candidates(i - 1)) < 0.6)
            if sub.size:
                np.testing.assert_allclose(lat.concat_costs(i, prev=sub), ref[sub], atol=tol,
                                           rtol=tol)
    assert seen == {"free", "literal"}  # both definitions were exercised


@pytest.mark.parametrize("dtype,tol", [(np.float64, 1e-9), (np.float32, 2e-4)])
def test_best_transitions_equal_the_dense_min_plus_product(dtype, tol):
    rng = np.random.default_rng(1)
    for _ in range(40):
        lat = random_lattice(rng, n_steps=int(rng.integers(2, 6)), dtype=dtype)
        for i in range(1, lat.n_steps):
            ref = reference_concat_costs(lat, i)
            acc = rng.uniform(0, 5, size=lat.n_candidates(i - 1)) + 1000.0
            best, arg = lat.best_transitions(i, acc)
            S = acc[:, None] + ref
            np.testing.assert_allclose(best, S.min(0), rtol=1e-7, atol=tol * 10)
            # the argument attains the minimum (ties may pick either)
            np.testing.assert_allclose(S[arg, np.arange(S.shape[1])], S.min(0), atol=tol * 10,
                                       rtol=1e-7)
            sub = np.flatnonzero(rng.random(lat.n_candidates(i - 1)) < 0.5)
            if sub.size:
                b2, a2 = lat.best_transitions(i, acc[sub], prev=sub)
                np.testing.assert_allclose(b2, S[sub].min(0), rtol=1e-7, atol=tol * 10)
                assert np.isin(a2, sub).all()


def test_pruned_blocked_transitions_equal_the_dense_product(monkeypatch):
    # bigger sets than random_lattice's, and tiny blocks, so pruning and blocking both act
    X, os_, fn, ph = _arrays(seed=5, n_seq=12, frames=40)
    t = _targets(["AA"] * 4 + ["M"] * 3 + ["SIL"] * 2)
    lat = build_lattice(X, os_, fn, ph, t, CostParams(n=2), dtype=np.float64)
    rng = np.random.default_rng(0)
    monkeypatch.setattr(minplus, "DIRECT_ELEMENTS", 0)
    for block in (7, 300, 1 << 16):
        monkeypatch.setattr(minplus, "BLOCK_ELEMENTS", block)
        for i in range(1, lat.n_steps):
            S = reference_concat_costs(lat, i)
            for spread in (0.1, 30.0):  # tight and wide accumulated costs: little / much pruning
                acc = rng.uniform(0, spread, size=lat.n_candidates(i - 1))
                best, arg = lat.best_transitions(i, acc)
                full = acc[:, None] + S
                np.testing.assert_allclose(best, full.min(0), rtol=1e-10, atol=1e-10)
                np.testing.assert_allclose(full[arg, np.arange(full.shape[1])], full.min(0),
                                           rtol=1e-10, atol=1e-10)
                sub = np.flatnonzero(rng.random(len(acc)) < 0.4)
                b2, a2 = lat.best_transitions(i, acc[sub], prev=sub)
                np.testing.assert_allclose(b2, full[sub].min(0), rtol=1e-10, atol=1e-10)
                assert np.isin(a2, sub).all()


def test_path_costs_by_hand():
    # two sequences; path: (s0 f0) -> (s0 f1) natural -> (s1 f0) jump
    X = np.array([[0.0, 0], [3, 4], [3, 5], [0, 0]])
    os_ = np.array([0, 0, 1, 1])
    fn = np.array([0, 1, 0, 1])
    ph = np.array([INV.index("AA")] * 4)
    prm = CostParams(alpha_t=2.0, alpha_c=0.5, n=0)
    lat = build_lattice(X, os_, fn, ph, _targets(["AA"] * 3), prm, dtype=np.float64)
    c = lat.path_costs(lat.positions_of([0, 1, 2]))
    np.testing.assert_allclose(c["g"], [0, 0, prm.w_jump])
    np.testing.assert_allclose(c["f"], [0, 0, 1])  # the natural continuation is free
    np.testing.assert_allclose(c["tc"], [0, 0, 0])  # n=0, same phone: M(AA, AA) = 0
    assert c["total"] == pytest.approx(0.5 * (1 + prm.w_jump))
    # the source's literal formula charges f = 5 on the natural continuation too
    lit = build_lattice(X, os_, fn, ph, _targets(["AA"] * 3),
                        prm.replace(continuation="literal"), dtype=np.float64)
    c = lit.path_costs(lit.positions_of([0, 1, 2]))
    np.testing.assert_allclose(c["f"], [0, 5, 1])
    np.testing.assert_allclose(c["cc"], [0, 5, 1 + prm.w_jump])
    assert c["total"] == pytest.approx(0.5 * (6 + prm.w_jump))
    with pytest.raises(ValueError, match="not a candidate"):
        lat.positions_of([0, 1, 9])
    with pytest.raises(ValueError, match="one position per step"):
        lat.path_costs([0, 1])


def test_from_database_remaps_and_checks_fps(random_db):
    X = np.asarray(random_db.geometry, dtype=float)
    t = targets_from_phones(["AA", "M", "IY"], [0.08, 0.08, 0.08], random_db.fps, INV)
    lat = lattice_from_database(random_db, X, t, exclude_os=[0])
    assert lat.n_steps == 6
    assert not np.isin(random_db.os[lat.candidates(0)], [0]).any()
    t2 = targets_from_phones(["AA"], [0.2], 50.0, INV)
    with pytest.raises(DatabaseError, match="50 fps"):
        lattice_from_database(random_db, X, t2)
    with pytest.raises(DatabaseError, match=f"{len(X) - 1} feature vectors for the {len(X)}"):
        lattice_from_database(random_db, X[:-1], t)


def test_float32_lattice_reports_exact_path_costs():
    # search precision is float32, but the reported breakdown comes from float64 differences
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lat = random_lattice(3, n_steps=4, dtype=np.float32)
    pos = np.zeros(4, int)
    c = lat.path_costs(pos)
    idx = c["indices"]
    np.testing.assert_allclose(c["f"][1:], np.linalg.norm(np.diff(lat.features[idx], axis=0),
                                                          axis=1), rtol=1e-12)


def test_neighbour_tables_built_in_chunks_and_evicted_give_the_same_path(monkeypatch):
    # long utterances build the tables a few steps at a time and drop old ones
    from toolkit_plugins.viterbi import ViterbiSelector

    X, os_, fn, ph = _arrays(seed=2, n_seq=8, frames=40)
    t = Targets(ph[os_ == 0], 25.0, INV)
    prm = CostParams(max_candidates=6)
    ref = run_selector(ViterbiSelector(), build_lattice(X, os_, fn, ph, t, prm, exclude_os=[0]))
    monkeypatch.setattr(neighbours, "SPARSE_STEPS", 3)
    monkeypatch.setattr(neighbours, "SPARSE_ROWS", 10)
    lat = build_lattice(X, os_, fn, ph, t, prm, exclude_os=[0])
    got = run_selector(ViterbiSelector(), lat)
    assert np.array_equal(got.indices, ref.indices) and got.total == ref.total
    tables = lat._neighbours
    assert tables.n_rows <= 10 + 3 * 6 and len(tables) < lat.n_steps - 1
    # tables dropped earlier are rebuilt on demand, identically
    cc = lat.concat_costs(1)
    np.testing.assert_allclose(cc, reference_concat_costs(lat, 1), rtol=2e-4, atol=2e-4)


def test_neighbour_table_finds_every_same_sequence_frame_offset():
    rng = np.random.default_rng(4)
    os_ = np.repeat(np.arange(4), 12)
    fn = np.concatenate([np.cumsum(rng.choice([1, 1, 2], size=12)) for _ in range(4)])
    perm = rng.permutation(len(os_))  # samples in no particular order
    os_, fn = os_[perm], fn[perm]
    deltas = np.array([-2, -1, 0, 1, 2, 3])
    nbr = neighbours.neighbour_table(os_, fn, deltas)
    N = len(os_)
    for j in range(N):
        for c, dl in enumerate(deltas):
            hit = np.flatnonzero((os_ == os_[j]) & (fn == fn[j] - dl))
            assert nbr[j, c] == (hit[0] if hit.size else N)
