"""Conformance checks for selector plugins, and the brute-force reference they use.

Every guarantee a :class:`~toolkit.selection.Selector` plugin must keep is one ``check_*``
function here, which starts from a clone of the selector, runs it the way the toolkit does
(:func:`toolkit.selection.run_selector`) and opens with a comment stating what it guarantees.
:func:`selector_checks` yields them bound to one selector (``functools.partial``; call it with
no arguments), :func:`check_selector` runs them all and reports every failure together, and
:func:`toolkit.testing.parametrize_with_checks` makes one pytest test of each.

A selector declares ``exact = True`` when it claims the minimum-cost path; it is then held
to brute-force enumeration. An approximate one must never report a cost below brute force.
A check that does not apply to a selector (equality with brute force for an approximate
one, the lower bound for an exact one, which equality already implies) raises
``unittest.SkipTest``: pytest reports it as skipped, :func:`check_selector` as ``"skipped"``.
"""

from __future__ import annotations

import functools
import inspect
import unittest
import warnings

import numpy as np
from sklearn.base import clone

from toolkit import SELECTORS_GROUP
from toolkit.errors import ToolkitError
from toolkit.registry import discover
from toolkit.selection import Path, run_selector
from toolkit.selection.build import build_lattice
from toolkit.selection.costs import CONTINUATIONS, CostParams, concat_cost
from toolkit.selection.targets import Targets
from toolkit.testing._common import CheckResult, run_checks
from toolkit.testing.features import (
    check_entry_point_name,
    check_init_stores_params,
    check_module_imports_no_heavy_library,
    check_name_and_version,
    check_set_params_round_trip,
)

#: Relative tolerance of cost comparisons (the lattice's search precision is float32).
RTOL = 1e-5
ATOL = 1e-6


def random_lattice(rng, n_steps=None, n_sequences=None, frames=None, n_phones=None, d=None,
                   params=None, max_candidates=None, dtype=np.float64, follow=None,
                   continuation=None):
    """A small random lattice with realistic structure, for brute-force comparisons.

    Features are random walks along each sequence (consecutive frames are close), phones
    come in runs, and the targets usually copy a stretch of one sequence's labels so that
    same-sequence neighbours (the cheap ``g`` cases) are often candidates of consecutive
    steps.

    Parameters
    ----------
    rng : numpy.random.Generator or int
    n_steps, n_sequences, frames, n_phones, d : int, optional
        Drawn at random (small) when not given.
    params : CostParams, optional
        Drawn at random over every option (w forms, backward steps, free or literal
        continuations, p, n, weights) if None.
    max_candidates : int, optional
    dtype : numpy dtype
        Precision of the lattice's all-pairs computations.
    follow : bool, optional
        Targets copy a recorded stretch (default: drawn, mostly True).
    continuation : {"free", "literal"}, optional
        Replaces the drawn (or given) ``params.continuation``.

    Returns
    -------
    Lattice
        With at most a few thousand paths, so that enumeration is instant.
    """
    rng = np.random.default_rng(rng)
    n_steps = int(rng.integers(1, 6)) if n_steps is None else n_steps
    n_sequences = int(rng.integers(1, 4)) if n_sequences is None else n_sequences
    frames = int(rng.integers(4, 10)) if frames is None else frames
    n_phones = int(rng.integers(2, 5)) if n_phones is None else n_phones
    d = int(rng.integers(1, 5)) if d is None else d
    if params is None:
        params = CostParams(
            alpha_t=float(rng.choice([0.0, 0.3, 1.0, 3.0])),
            alpha_c=float(rng.choice([0.0, 0.5, 1.0, 2.0])),
            beta1=float(rng.uniform(0, 2)), beta2=float(rng.uniform(0.2, 2)),
            p=int(rng.integers(2, 6)), n=int(rng.integers(0, 4)),
            w_form=str(rng.choice(["bounded", "exponential"])),
            backward_natural=bool(rng.integers(2)),
            continuation=str(rng.choice(CONTINUATIONS)), max_candidates=max_candidates)
    if continuation is not None:
        params = params.replace(continuation=continuation)
    inventory = tuple(f"P{k}" for k in range(n_phones - 1)) + ("SIL",)
    os_, fn, ph, X = [], [], [], []
    for s in range(n_sequences):
        labels = []
        while len(labels) < frames:
            labels += [int(rng.integers(n_phones))] * int(rng.integers(1, 4))
        os_.append(np.full(frames, s))
        # occasional gaps in fn (dropped frames) exercise the frame-number arithmetic
        fn.append(np.cumsum(rng.choice([1, 1, 1, 2], size=frames)))
        ph.append(labels[:frames])
        X.append(np.cumsum(rng.normal(scale=0.7, size=(frames, d)), axis=0)
                 + rng.normal(scale=2.0, size=d))
    os_, fn, ph = np.concatenate(os_), np.concatenate(fn), np.concatenate(ph)
    X = np.concatenate(X)
    follow = bool(rng.random() < 0.75) if follow is None else follow
    if follow:
        s = int(rng.integers(n_sequences))
        idx = np.flatnonzero(os_ == s)
        start = int(rng.integers(0, max(1, len(idx) - n_steps + 1)))
        tp = ph[idx[start:start + n_steps]]
        if len(tp) < n_steps:
            tp = np.concatenate([tp, rng.integers(n_phones, size=n_steps - len(tp))])
    else:
        tp = rng.integers(n_phones, size=n_steps)
    targets = Targets(tp, 25.0, inventory, "random_lattice")
    # keep enumeration small: few candidates per step
    cap = params.max_candidates
    if cap is None or cap > 4:
        per = 4 if n_steps > 3 else 6
        params = params.replace(max_candidates=per if cap is None else min(cap, per))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # fallbacks of absent phones
        return build_lattice(X, os_, fn, ph, targets, params, inventory=inventory,
                             dtype=dtype)


def reference_concat_costs(lattice, i) -> np.ndarray:
    """``alpha_c * CC`` between all candidates of steps ``i-1`` and ``i``, float64.

    Straight from :func:`toolkit.selection.costs.concat_cost` (the definition) applied to
    every pair, independent of the lattice's fast paths (matrix-product distances, neighbour
    tables and their offset table, pruning): the reference they are checked against.
    """
    a = lattice.candidates(i - 1)[:, None]
    b = lattice.candidates(i)[None, :]
    X = np.asarray(lattice.features, dtype=np.float64)
    g, f = concat_cost(lattice.os[a], lattice.fn[a], X[a], lattice.os[b], lattice.fn[b], X[b],
                       lattice.params)
    return lattice.params.alpha_c * (g + f)


def brute_force_path(lattice):
    """The minimum-cost path by enumerating every path (small lattices only).

    Concatenation costs come from :func:`reference_concat_costs` (the definitions in
    :mod:`toolkit.selection.costs` applied pair by pair), not from the lattice's vectorised
    methods, so a selector using those is checked against an independent computation; the
    raw target costs are weighted here. Ties go to the lexicographically smallest positions.

    Returns
    -------
    positions : ndarray of shape (T,), int
    costs : ndarray of shape (L_0, ..., L_{T-1})
        Objective of every path.
    """
    T = lattice.n_steps
    sizes = [lattice.n_candidates(i) for i in range(T)]
    if int(np.prod(sizes, dtype=float)) > 2_000_000:
        raise ValueError(f"lattice too large to enumerate ({sizes} candidates)")
    # weighted here from the raw TC, not by the lattice: the reference shares no fast path
    a_t = lattice.params.alpha_t
    E = a_t * np.asarray(lattice.target_costs(0, weighted=False), dtype=np.float64)
    for i in range(1, T):
        cc = reference_concat_costs(lattice, i)
        E = (E[..., None] + cc.reshape((1,) * (i - 1) + cc.shape)
             + a_t * np.asarray(lattice.target_costs(i, weighted=False), dtype=np.float64))
    flat = int(np.argmin(E))
    return np.array(np.unravel_index(flat, E.shape), dtype=np.int64).reshape(T), E


def _clone(selector):
    if isinstance(selector, type):
        return selector()
    return clone(selector)


def _is_exact(selector, exact):
    return bool(getattr(selector, "exact", False)) if exact is None else bool(exact)


def _label(selector) -> str:
    return str(getattr(selector, "name", "") or type(selector).__name__)


def _lattices(seed, count, mixed=False, **kw):
    """Random lattices; with ``mixed`` every other one searches in float32 (the default
    precision of real lattices), the rest in float64."""
    rng = np.random.default_rng(seed)
    for k in range(count):
        if mixed:
            kw["dtype"] = np.float32 if k % 2 else np.float64
        yield random_lattice(rng, **kw)


def _close(a, b, scale, rtol=RTOL):
    return abs(a - b) <= ATOL + rtol * max(1.0, abs(scale))


def _rtol(lattice):
    # float32 search: costs agree to float32 round-off of the accumulated sums
    return 1e-4 if lattice.dtype == np.float32 else RTOL


def _same_params(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(a[k] is b[k] or a[k] == b[k] for k in a)


def _entry_point_of(cls):
    """The name ``cls`` is registered under in ``toolkit.selectors`` (None if it is not),
    matched by class or, for a registration that failed validation, by ``module:Class``."""
    value = f"{cls.__module__}:{cls.__qualname__}"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # other plugins' load failures
        found = discover(SELECTORS_GROUP)
    for name, info in found.items():
        if info.cls is cls or info.value == value:
            return name
    return None


# ------------------------------------------------------------------------------------------
# The checks: the API first (cheap), then the search against brute force
# ------------------------------------------------------------------------------------------
def check_selector_entry_point_name(selector, entry_point_name=None):
    # Guarantees: the class has a lower-case `name` equal to its entry-point name in
    # toolkit.selectors (the name users type in --selectors), a string `version` (recorded
    # with every result) and a bool `exact` (what the search checks hold it to).
    cls = type(_clone(selector))
    registered = entry_point_name or _entry_point_of(cls)
    # the feature plugins' rules for name and version; a selector registered nowhere (yet)
    # is compared with its own name
    check_name_and_version(selector)
    check_entry_point_name(selector, entry_point_name=registered or getattr(cls, "name", None))
    exact = getattr(cls, "exact", None)
    assert isinstance(exact, bool), f"{cls.__qualname__}.exact must be True or False, " \
                                    f"got {exact!r}"


def check_selector_init_stores_params(selector):
    # Guarantees: __init__ takes explicit keyword hyperparameters with defaults (no *args /
    # **kwargs), stores each unchanged under its own name and does nothing else, and
    # get_params(deep=False) returns exactly them, so that sklearn.base.clone reproduces the
    # selector and a comparison can rebuild it from its name and parameters (the feature
    # plugins' check: both kinds follow scikit-learn's estimator conventions).
    sel = _clone(selector)
    if type(sel).__init__ is object.__init__:  # no __init__ at all: no hyperparameters
        assert sel.get_params(deep=False) == {}, "get_params() of a class without __init__"
        return
    check_init_stores_params(sel)


def check_selector_set_params_round_trip(selector):
    # Guarantees: set_params(**get_params()) changes nothing and returns the selector, and
    # an unknown parameter name is refused with an error (not silently stored).
    check_set_params_round_trip(selector)
    try:
        _clone(selector).set_params(no_such_parameter_xyz=1)
    except (ValueError, TypeError, ToolkitError):
        pass
    else:
        raise AssertionError("set_params accepted an unknown parameter 'no_such_parameter_xyz'")


def check_selector_imports_no_heavy_library(selector):
    # Guarantees: importing the selector's module imports none of the heavy libraries
    # (toolkit.testing.features.HEAVY_MODULES: torch, matplotlib, ...), so listing plugins
    # and `toolkit --help` stay fast and work without the optional dependencies.
    check_module_imports_no_heavy_library(_clone(selector))


def check_selector_returns_valid_path(selector):
    # Guarantees: select() returns a Path with one sample per target, each a candidate of its
    # step, per-step arrays of length T, cc[0] = g[0] = f[0] = 0 and the selector's name.
    for lat in _lattices(1, 25):
        path = run_selector(_clone(selector), lat)
        assert isinstance(path, Path), f"select() returned {type(path).__name__}, not a Path"
        T = lat.n_steps
        for k in ("indices", "tc", "g", "f", "cc"):
            arr = np.asarray(getattr(path, k))
            assert arr.shape == (T,), f"path.{k} has shape {arr.shape}, expected ({T},)"
        assert np.issubdtype(np.asarray(path.indices).dtype, np.integer), "indices must be int"
        for i in range(T):
            assert path.indices[i] in lat.candidates(i), (
                f"step {i}: sample {path.indices[i]} is not one of its candidates")
        assert path.cc[0] == 0 and path.g[0] == 0 and path.f[0] == 0, "step 0 has no CC"
        assert path.selector == selector.name, (
            f"path.selector is {path.selector!r}, the selector is named {selector.name!r}")


def check_selector_reports_lattice_costs(selector):
    # Guarantees: the cost breakdown a selector reports is the lattice's own pricing of its
    # path (tc, g, f, cc per step and the weighted total), so reports compare selectors fairly.
    for lat in _lattices(2, 25):
        path = run_selector(_clone(selector), lat)
        ref = lat.path_costs(lat.positions_of(path.indices))
        for k in ("tc", "g", "f", "cc"):
            np.testing.assert_allclose(getattr(path, k), ref[k], rtol=1e-9, atol=1e-12,
                                       err_msg=f"path.{k} differs from the lattice's")
        assert _close(path.total, ref["total"], ref["total"]), (
            f"path.total {path.total} differs from the lattice's {ref['total']}")
        want = lat.params.alpha_t * ref["tc"].sum() + lat.params.alpha_c * ref["cc"].sum()
        assert _close(path.total, want, want), "total is not alpha_t*TC + alpha_c*CC"


def check_selector_matches_brute_force(selector, exact=None):
    # Guarantees (exact selectors): on many random small lattices, covering every cost option
    # and both search precisions (float64, and float32 as real lattices use), the path's cost
    # equals the minimum over all paths (to round-off); the path itself equals the
    # brute-force path whenever that minimum is unique by a clear margin.
    if not _is_exact(selector, exact):
        raise unittest.SkipTest(f"{_label(selector)} is approximate (exact = False); "
                                "check_selector_never_beats_brute_force applies instead")
    for k, lat in enumerate(_lattices(3, 160, mixed=True)):
        path = run_selector(_clone(selector), lat)
        bpos, E = brute_force_path(lat)
        best = lat.path_costs(bpos)["total"]
        assert _close(path.total, best, best, _rtol(lat)), (
            f"lattice {k} ({lat.dtype}): cost {path.total} but brute force finds {best} "
            f"(path {lat.positions_of(path.indices).tolist()} vs {bpos.tolist()})")
        srt = np.sort(E.ravel())
        margin = 1e-3 if lat.dtype == np.float64 else 1e-2
        if len(srt) == 1 or srt[1] - srt[0] > margin * max(1.0, abs(srt[0])):
            got = lat.positions_of(path.indices)
            assert np.array_equal(got, bpos), (
                f"lattice {k}: path {got.tolist()} but the unique optimum is {bpos.tolist()}")


def check_selector_never_beats_brute_force(selector, exact=None):
    # Guarantees (approximate selectors): no reported cost is below the true minimum, so an
    # approximate selector cannot appear better than it is through a cost it miscomputed.
    if _is_exact(selector, exact):
        raise unittest.SkipTest(f"{_label(selector)} is exact; "
                                "check_selector_matches_brute_force holds it to equality")
    for k, lat in enumerate(_lattices(4, 80, mixed=True)):
        path = run_selector(_clone(selector), lat)
        bpos, _ = brute_force_path(lat)
        best = lat.path_costs(bpos)["total"]
        assert path.total >= best - (ATOL + RTOL * max(1.0, abs(best))), (
            f"lattice {k}: reported cost {path.total} is below the minimum {best}")


def check_selector_one_step_lattice(selector, exact=None):
    # Guarantees: a one-frame utterance works; an exact selector picks the lowest target cost.
    for lat in _lattices(5, 20, n_steps=1):
        path = run_selector(_clone(selector), lat)
        assert len(path) == 1
        if _is_exact(selector, exact):
            want = lat.params.alpha_t * lat.target_costs(0, weighted=False).min()
            assert _close(path.total, want, want), (
                f"one step: cost {path.total} but the lowest weighted target cost is {want}")


def check_selector_single_candidate_steps(selector):
    # Guarantees: steps with exactly one candidate (max_candidates=1) give the forced path.
    for lat in _lattices(6, 10, max_candidates=1):
        path = run_selector(_clone(selector), lat)
        forced = np.array([lat.candidates(i)[0] for i in range(lat.n_steps)])
        assert np.array_equal(path.indices, forced), "the only path was not returned"


def check_selector_deterministic(selector):
    # Guarantees: the same lattice gives the same path and cost on repeated and cloned runs.
    for lat in _lattices(7, 15):
        a = run_selector(_clone(selector), lat)
        b = run_selector(_clone(selector), lat)
        assert np.array_equal(a.indices, b.indices), "two runs chose different paths"
        assert a.total == b.total, "two runs reported different costs"


def check_selector_params_unchanged(selector):
    # Guarantees: select() leaves the parameters as they were, so a comparison that records
    # them and reuses one instance for every sequence records what ran.
    sel = _clone(selector)
    before = dict(sel.get_params(deep=False))
    run_selector(sel, random_lattice(8))
    after = sel.get_params(deep=False)
    assert _same_params(after, before), f"select() changed the parameters {before} -> {after}"


#: Every check, in the order they run (cheap API checks first).
CHECKS = (
    check_selector_entry_point_name,
    check_selector_init_stores_params,
    check_selector_set_params_round_trip,
    check_selector_imports_no_heavy_library,
    check_selector_returns_valid_path,
    check_selector_reports_lattice_costs,
    check_selector_matches_brute_force,
    check_selector_never_beats_brute_force,
    check_selector_one_step_lattice,
    check_selector_single_candidate_steps,
    check_selector_deterministic,
    check_selector_params_unchanged,
)


def selector_checks(selector, entry_point_name=None, *, exact=None):
    """Yield every check bound to ``selector``, as ``functools.partial`` objects.

    Parameters
    ----------
    selector : Selector instance or class
        A class is instantiated with its defaults. Each check works on a clone.
    entry_point_name : str, optional
        The name the selector is registered under (default: looked up in the registry).
    exact : bool, optional
        Whether to hold the selector to brute force (default: its ``exact`` attribute).

    Yields
    ------
    functools.partial
        Call with no arguments; ``check.func.__name__`` is the check's name. A check that
        does not apply raises ``unittest.SkipTest``.
    """
    if isinstance(selector, type):
        selector = selector()
    options = {"exact": exact, "entry_point_name": entry_point_name}
    for chk in CHECKS:
        accepted = inspect.signature(chk).parameters
        yield functools.partial(chk, selector, **{k: v for k, v in options.items()
                                                  if k in accepted})


def check_selector(selector_or_class, entry_point_name=None, *, exact=None,
                   expected_failed_checks=None) -> list[CheckResult]:
    """Run every conformance check on a selector and report all failures together.

    Parameters
    ----------
    selector_or_class : Selector instance or class
    entry_point_name : str, optional
        The name it is registered under (default: looked up in the registry).
    exact : bool, optional
        Whether to hold the selector to brute force (default: its ``exact`` attribute).
    expected_failed_checks : dict of {check name: reason}, optional
        Checks that are known to fail; they are run, and their failure is not an error.

    Returns
    -------
    list of CheckResult
        One per check, in order: passed, skipped (with the reason) or xfail.

    Raises
    ------
    AssertionError
        Listing every unexpected failure, with its message.
    """
    sel = selector_or_class if isinstance(selector_or_class, type) else type(selector_or_class)
    return run_checks(selector_checks(selector_or_class, entry_point_name, exact=exact),
                      sel.__name__, expected_failed_checks)
