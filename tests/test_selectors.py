"""Selectors: conformance (against brute force), the checks failing when they should,
run_selector's fairness, their relations, synthesise, and the CLI."""

import functools
import time
import unittest

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from toolkit_plugins.beam import BeamSelector
from toolkit_plugins.greedy import GreedySelector
from toolkit_plugins.viterbi import ViterbiSelector

from toolkit import SELECTORS_GROUP, registry
from toolkit.errors import ConfigError, PluginError
from toolkit.registry import get_selector
from toolkit.selection import (
    Path,
    Selector,
    lattice_from_database,
    neighbours,
    run_selector,
    synthesise,
)
from toolkit.selection import costs
from toolkit.testing import parametrize_with_checks
from toolkit.testing import selectors as check_module
from toolkit.testing.selectors import (
    brute_force_path,
    check_selector,
    check_selector_entry_point_name,
    check_selector_imports_no_heavy_library,
    check_selector_init_stores_params,
    check_selector_matches_brute_force,
    check_selector_never_beats_brute_force,
    check_selector_reports_lattice_costs,
    random_lattice,
    selector_checks,
)


@parametrize_with_checks([ViterbiSelector(), BeamSelector(), GreedySelector()])
def test_builtin_selectors_pass_the_conformance_checks(obj, check):
    check()


@pytest.mark.parametrize("check", list(selector_checks(BeamSelector(width=2))),
                         ids=lambda c: c.func.__name__)
def test_a_narrow_beam_passes_the_checks_for_approximate_selectors(check):
    check()


@pytest.mark.parametrize("name,cls", [("viterbi", ViterbiSelector), ("beam", BeamSelector),
                                      ("greedy", GreedySelector)])
def test_selectors_are_registered_under_their_name(name, cls):
    assert get_selector(name) is cls and cls.name == name


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_viterbi_matches_brute_force_on_random_lattices(seed):
    lat = random_lattice(seed)
    path = ViterbiSelector().select(lat)
    bpos, _ = brute_force_path(lat)
    best = lat.path_costs(bpos)["total"]
    assert path.total == pytest.approx(best, rel=1e-7, abs=1e-9)


@pytest.mark.parametrize("continuation", ["free", "literal"])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_viterbi_and_beam_match_brute_force_with_either_continuation(continuation, dtype):
    # the fast paths (all-pairs product, neighbour fix-up, pruned min-plus) follow the one
    # definition of CC in costs.py in both settings, not only the default
    rng = np.random.default_rng(21)
    tol = 1e-7 if dtype == np.float64 else 1e-4
    for _ in range(60):
        lat = random_lattice(rng, dtype=dtype, continuation=continuation)
        assert lat.params.continuation == continuation
        bpos, _ = brute_force_path(lat)
        best = lat.path_costs(bpos)["total"]
        for sel in (ViterbiSelector(), BeamSelector(width=64)):
            assert sel.select(lat).total == pytest.approx(best, rel=tol, abs=1e-9)


def test_wide_beam_equals_viterbi_and_width_one_equals_greedy():
    rng = np.random.default_rng(11)
    for _ in range(30):
        lat = random_lattice(rng, n_steps=int(rng.integers(2, 7)))
        v = ViterbiSelector().select(lat)
        wide = BeamSelector(width=max(lat.n_candidates(i) for i in range(lat.n_steps))).select(lat)
        assert wide.total == pytest.approx(v.total, rel=1e-9, abs=1e-9)
        one = BeamSelector(width=1).select(lat)
        greedy = GreedySelector().select(lat)
        assert one.total == pytest.approx(greedy.total, rel=1e-9, abs=1e-9)
        assert greedy.total >= v.total - 1e-9


def test_beam_width_is_validated():
    with pytest.raises(Exception, match=r"width=0 is out of range"):
        BeamSelector(width=0).select(random_lattice(0))


class _FirstCandidate(Selector):
    """A wrong 'exact' selector: always the first candidate."""

    name = "first"
    exact = True

    def __init__(self):
        pass

    def search(self, lattice):
        return np.zeros(lattice.n_steps, dtype=np.int64)


class _Liar(ViterbiSelector):
    """Finds the optimum but reports a lower cost than it has."""

    name = "liar"

    def select(self, lattice):
        p = super().select(lattice)
        p.total -= 1.0
        return p


def test_checks_catch_a_selector_that_is_not_exact():
    with pytest.raises(AssertionError, match="brute force finds"):
        check_selector_matches_brute_force(_FirstCandidate())
    # declared approximate, the same selector passes: it never claims a lower cost
    check_selector_never_beats_brute_force(_FirstCandidate(), exact=False)


def test_checks_catch_a_misreported_cost():
    with pytest.raises(AssertionError, match="total"):
        check_selector_reports_lattice_costs(_Liar())
    with pytest.raises(AssertionError, match="below the minimum"):
        check_selector_never_beats_brute_force(_Liar(), exact=False)


def test_breaking_the_neighbour_fix_up_makes_the_exact_check_fail(monkeypatch):
    # without the same-sequence neighbours every pair is priced as a jump: the lattice's
    # Viterbi then optimises the wrong objective, and brute force (which prices pairs from
    # the definitions) finds cheaper paths
    def no_neighbours(os, fn, deltas):
        return np.full((len(os), len(deltas)), len(os), dtype=np.int64)

    monkeypatch.setattr(neighbours, "neighbour_table", no_neighbours)
    with pytest.raises(AssertionError, match="brute force finds"):
        check_selector_matches_brute_force(ViterbiSelector())


def test_charging_f_on_free_continuations_in_the_fast_path_makes_the_exact_check_fail(
        monkeypatch):
    # the lattice's neighbour fix-up takes g and the charged f of each frame offset from
    # costs.offset_costs; the brute-force reference prices pairs with costs.concat_cost.
    # Charging f on natural continuations in the fix-up alone (the literal formula under a
    # "free" parameter set) must be caught: the reference is independent of the fast path
    def charged_everywhere(params):
        deltas, g, charged = offset_costs_of_costs(params)
        return deltas, g, np.ones_like(charged)

    offset_costs_of_costs = costs.offset_costs
    monkeypatch.setattr(costs, "offset_costs", charged_everywhere)
    monkeypatch.setattr(check_module, "random_lattice",
                        functools.partial(random_lattice, continuation="free"))
    with pytest.raises(AssertionError, match="brute force finds"):
        check_selector_matches_brute_force(ViterbiSelector())


def test_check_selector_accepts_a_class_and_skips_what_does_not_apply():
    res = {r.name: r for r in check_selector(GreedySelector)}
    assert res["check_selector_matches_brute_force"].status == "skipped"
    assert "approximate" in res["check_selector_matches_brute_force"].message
    assert res["check_selector_never_beats_brute_force"].status == "passed"
    assert sum(r.status == "passed" for r in res.values()) == len(res) - 1
    exact = {r.name: r.status for r in check_selector(ViterbiSelector(), "viterbi")}
    assert exact["check_selector_matches_brute_force"] == "passed"
    assert exact["check_selector_never_beats_brute_force"] == "skipped"


def test_a_check_that_does_not_apply_raises_skip_test():
    checks = {c.func.__name__: c for c in selector_checks(BeamSelector())}
    with pytest.raises(unittest.SkipTest, match="approximate"):
        checks["check_selector_matches_brute_force"]()
    checks = {c.func.__name__: c for c in selector_checks(ViterbiSelector())}
    with pytest.raises(unittest.SkipTest, match="exact"):
        checks["check_selector_never_beats_brute_force"]()


class _Loose(Selector):
    """Claims to be exact, takes the first candidate, and changes its parameter in __init__."""

    name = "Loose"
    exact = True

    def __init__(self, width=4.0):
        self.width = int(width)

    def search(self, lattice):
        return np.zeros(lattice.n_steps, dtype=np.int64)


def test_check_selector_reports_every_failure_together():
    with pytest.raises(AssertionError) as err:
        check_selector(_Loose())
    msg = str(err.value)
    assert "_Loose fails 4 conformance check(s)" in msg
    for name in ("check_selector_entry_point_name", "check_selector_init_stores_params",
                 "check_selector_matches_brute_force", "check_selector_one_step_lattice"):
        assert name in msg
    assert "must be lower case" in msg and "unchanged" in msg and "brute force finds" in msg
    assert "lowest weighted target cost" in msg


def test_expected_failed_checks_are_run_and_recorded_not_raised():
    expected = {"check_selector_entry_point_name": "upper-case on purpose",
                "check_selector_init_stores_params": "casts its width",
                "check_selector_matches_brute_force": "a deliberately wrong selector",
                "check_selector_one_step_lattice": "as wrong on one step"}
    res = {r.name: r.status for r in check_selector(_Loose(), expected_failed_checks=expected)}
    assert {k for k, v in res.items() if v == "xfail"} == set(expected)
    assert res["check_selector_never_beats_brute_force"] == "skipped"
    marks = parametrize_with_checks([_Loose()], expected_failed_checks=expected)
    params = {p.id: p for p in marks.args[1]}
    assert [m.name for m in params["check_selector_init_stores_params"].marks] == ["xfail"]
    assert params["check_selector_init_stores_params"].marks[0].kwargs["reason"] == \
        "casts its width"
    assert not params["check_selector_deterministic"].marks


def test_entry_point_name_check_compares_with_the_registration():
    check_selector_entry_point_name(GreedySelector())  # registered as "greedy"
    with pytest.raises(AssertionError, match="entry point is named 'greed'"):
        check_selector_entry_point_name(GreedySelector(), entry_point_name="greed")
    # registered under another name: discovery refuses it, the check still finds and names it
    registry.register_entry_point(SELECTORS_GROUP, "renamed", f"{__name__}:_FirstCandidate")
    try:
        with pytest.warns(RuntimeWarning, match="renamed"):
            registry.discover(SELECTORS_GROUP)
        with pytest.raises(AssertionError, match="name is 'first' but its entry point is "
                                                 "named 'renamed'"):
            check_selector_entry_point_name(_FirstCandidate())
    finally:
        registry.unregister_entry_point(SELECTORS_GROUP, "renamed")


def test_init_check_catches_a_changed_parameter():
    with pytest.raises(AssertionError, match="must store 'width' unchanged"):
        check_selector_init_stores_params(_Loose())


def test_heavy_import_check_catches_a_module_level_heavy_import(tmp_path, monkeypatch):
    (tmp_path / "heavy_selector.py").write_text(
        "import matplotlib\n"
        "from toolkit_plugins.greedy import GreedySelector\n\n\n"
        "class Heavy(GreedySelector):\n"
        "    name = 'heavy'\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    import heavy_selector

    with pytest.raises(AssertionError, match=r"imports \['matplotlib'\]"):
        check_selector_imports_no_heavy_library(heavy_selector.Heavy())
    check_selector_imports_no_heavy_library(GreedySelector())


# --- run_selector: the conditions of every comparison -----------------------------------
class _Sleepy(GreedySelector):
    """Overrides select, sleeps, and claims it took no time."""

    name = "sleepy"

    def select(self, lattice):
        from threadpoolctl import threadpool_info

        time.sleep(0.05)
        self.seen_threads = [i["num_threads"] for i in threadpool_info()
                             if i["user_api"] == "blas"]
        path = super().select(lattice)
        path.seconds = 0.0
        return path


def test_run_selector_times_and_limits_threads_whatever_select_does():
    sel = _Sleepy()
    path = run_selector(sel, random_lattice(0, n_steps=3))
    assert path.seconds >= 0.05
    assert sel.seen_threads and set(sel.seen_threads) == {1}


def test_run_selector_refuses_what_is_not_a_path():
    class NotAPath(GreedySelector):
        name = "notapath"

        def select(self, lattice):
            return self.search(lattice)

    class Short(GreedySelector):
        name = "short"

        def select(self, lattice):
            p = super().select(lattice)
            p.indices = p.indices[:-1]
            return p

    lat = random_lattice(0, n_steps=3)
    with pytest.raises(PluginError, match="'notapath': select\\(\\) returned ndarray"):
        run_selector(NotAPath(), lat)
    with pytest.raises(PluginError, match="path of 2 samples for 3 target frames"):
        run_selector(Short(), lat)


def test_selector_without_init_has_no_params_and_args_are_refused():
    class Bare(Selector):
        name = "bare"

    class Star(Selector):
        name = "star"

        def __init__(self, **kw):
            pass

    assert Bare().get_params() == {}
    with pytest.raises(TypeError, match="explicit keyword arguments"):
        Star().get_params()


def test_selectors_are_scikit_learn_estimators():
    from sklearn.base import BaseEstimator, clone

    b = BeamSelector(width=7)
    assert isinstance(b, BaseEstimator)
    assert b.get_params() == b.get_params(deep=False) == {"width": 7}
    assert repr(b) == "BeamSelector(width=7)"
    c = clone(b)
    assert c is not b and c.width == 7 and type(c) is BeamSelector
    assert b.set_params(width=3) is b and b.width == 3
    with pytest.raises(ConfigError, match="unknown parameter 'depth' for selector 'beam'; "
                                          "valid: width"):
        b.set_params(depth=3)


def test_path_runs_follow_recorded_frames():
    lat = random_lattice(0, n_steps=3)
    p = Path(indices=np.arange(6), tc=np.zeros(6), g=np.zeros(6), f=np.zeros(6),
             cc=np.zeros(6), total=0.0, os=np.array([0, 0, 0, 1, 1, 0]),
             fn=np.array([3, 4, 4, 7, 8, 9]))
    runs = p.runs()
    assert [(r["start"], r["stop"], r["os"], r["first_fn"], r["last_fn"]) for r in runs] == [
        (0, 2, 0, 3, 4), (2, 3, 0, 4, 4), (3, 5, 1, 7, 8), (5, 6, 0, 9, 9)]
    q = ViterbiSelector().select(lat)
    assert sum(r["stop"] - r["start"] for r in q.runs()) == 3
    assert q.breakdown()["total"] == q.total


# --- synthesise -------------------------------------------------------------------------
def _features(db):
    # smooth per-sequence features: the images' mean colour plus the geometry
    return np.hstack([db.images.reshape(len(db), -1, 3).mean(1) / 10.0, db.geometry])


def test_synthesise_holds_out_the_target_sequence(random_db):
    X = _features(random_db)
    path = synthesise(random_db, X, "seq001", selector="viterbi", exclude_os=[2])
    n = len(random_db.sequence_indices(1))
    assert len(path) == n and path.selector == "viterbi"
    assert not np.isin(random_db.os[path.indices], [1, 2]).any()
    assert path.info["target_os"] == 1 and path.info["exclude_os"] == [1, 2]
    # the phones of the chosen samples follow the targets (all phones have samples)
    own = random_db.phone[random_db.sequence_indices(1)]
    assert np.array_equal(random_db.phone[path.indices], own)


def test_synthesise_with_own_frames_is_at_most_the_recording_cost(random_db):
    X = _features(random_db)
    path = synthesise(random_db, X, 1, allow_own=True)
    from toolkit.selection.targets import targets_from_alignment

    t = targets_from_alignment(random_db.alignment(1), random_db.fps, random_db.inventory,
                               n_frames=len(random_db.sequence_indices(1)))
    lat = lattice_from_database(random_db, X, t)
    own = lat.path_costs(lat.positions_of(random_db.sequence_indices(1)))
    assert path.total <= own["total"] + 1e-6
    assert own["g"].sum() == 0.0  # the recording itself is one natural run


def test_synthesise_targets_selector_instance_and_errors(random_db):
    from toolkit.selection.targets import targets_from_phones

    X = _features(random_db)
    t = targets_from_phones(["SIL", "M", "AA", "SIL"], [0.1, 0.1, 0.2, 0.1], random_db.fps,
                            random_db.inventory)
    p = synthesise(random_db, X, targets=t, selector=BeamSelector(width=3),
                   params={"max_candidates": 5})
    assert len(p) == len(t) and p.selector == "beam"
    assert max(p.info["n_candidates"]) == 5
    with pytest.raises(PluginError, match="unknown selector 'nope'"):
        synthesise(random_db, X, 0, selector="nope")
    with pytest.raises(ValueError, match="exactly one"):
        synthesise(random_db, X, 0, targets=t)


# --- CLI --------------------------------------------------------------------------------
def test_select_command_prints_runs_and_costs(tmp_path, capsys, monkeypatch):
    pytest.importorskip("toolkit.features")
    from toolkit.cli import main
    from toolkit.testing import random_database

    db = random_database(n_sequences=4, frames=30)
    path = tmp_path / "db.h5"
    db.save(path)
    params = tmp_path / "p.toml"
    params.write_text("[costs]\nalpha_c = 2.0\n")
    rc = main(["select", "--db", str(path), "--sequence", "seq002", "--features", "pca",
               "--selector", "viterbi", "--params", str(params), "--max-candidates", "8"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "seq002 (held out)" in out and "alpha_c 2" in out
    assert "total" in out and "real time" in out
    assert "seq002 " not in out.split("\n", 2)[2]  # no run comes from the held-out sequence
    params.write_text("[costs]\np = 1\n")
    rc = main(["select", "--db", str(path), "--sequence", "seq002", "--features", "pca",
               "--params", str(params)])
    err = capsys.readouterr().err
    assert rc == 2 and "p.toml" in err and "p=1" in err
