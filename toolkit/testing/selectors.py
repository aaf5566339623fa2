"""Conformance checks for selector plugins, and the brute-force reference they use.

``check_selector(selector)`` runs every check; ``selector_checks(selector)`` yields them one
by one (``functools.partial`` objects whose ``func.__name__`` is the check's name) for
``toolkit.testing.parametrize_with_checks``. Every check starts from a fresh clone of the
selector (same class, same ``get_params()``) and opens with a comment stating its guarantee.

A selector declares ``exact = True`` when it claims the minimum-cost path; it is then held
to brute-force enumeration. Every selector must never report a cost below brute force.
"""

from __future__ import annotations

import functools

import numpy as np

#: Relative tolerance of cost comparisons (the lattice's search precision is float32).
RTOL = 1e-5
ATOL = 1e-6


def random_lattice(rng, n_steps=None, n_sequences=None, frames=None, n_phones=None, d=None,
                   params=None, max_candidates=None, dtype=np.float64, follow=None):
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
        Drawn at random over every option (w forms, backward steps, p, n, weights) if None.
    max_candidates : int, optional
    dtype : numpy dtype
        Precision of the lattice's all-pairs computations.
    follow : bool, optional
        Targets copy a recorded stretch (default: drawn, mostly True).

    Returns
    -------
    Lattice
        With at most a few thousand paths, so that enumeration is instant.
    """
    from toolkit.selection.costs import CostParams
    from toolkit.selection.lattice import build_lattice
    from toolkit.selection.targets import Targets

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
            backward_natural=bool(rng.integers(2)), max_candidates=max_candidates)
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
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # fallbacks of absent phones
        return build_lattice(X, os_, fn, ph, targets, params, inventory=inventory,
                             dtype=dtype)


def reference_concat_costs(lattice, i) -> np.ndarray:
    """``alpha_c * (g + f)`` between all candidates of steps ``i-1`` and ``i``, float64.

    Straight from :func:`toolkit.selection.costs.g_cost` and :func:`toolkit.selection.costs.f_cost` on every
    pair, independent of the lattice's fast paths: the reference they are checked against.
    """
    from toolkit.selection.costs import f_cost, g_cost

    a = lattice.candidates(i - 1)[:, None]
    b = lattice.candidates(i)[None, :]
    X = np.asarray(lattice.features, dtype=np.float64)
    g = g_cost(lattice.os[a], lattice.fn[a], lattice.os[b], lattice.fn[b], lattice.params)
    f = f_cost(X[a], X[b])
    return lattice.params.alpha_c * (g + f)


def brute_force_path(lattice):
    """The minimum-cost path by enumerating every path (small lattices only).

    Concatenation costs come from :func:`reference_concat_costs` (the definitions in
    :mod:`toolkit.selection.costs` applied pair by pair), not from the lattice's vectorised methods,
    so a selector using those is checked against an independent computation. Ties go to the
    lexicographically smallest positions.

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
    a_t = lattice.params.alpha_t
    E = a_t * lattice.target_costs(0).astype(np.float64)
    for i in range(1, T):
        cc = reference_concat_costs(lattice, i)
        E = (E[..., None] + cc.reshape((1,) * (i - 1) + cc.shape)
             + a_t * lattice.target_costs(i).astype(np.float64))
    flat = int(np.argmin(E))
    return np.array(np.unravel_index(flat, E.shape), dtype=np.int64).reshape(T), E


def _clone(selector):
    if isinstance(selector, type):
        return selector()
    return type(selector)(**selector.get_params())


def _is_exact(selector, exact):
    return bool(getattr(selector, "exact", False)) if exact is None else bool(exact)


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


# ------------------------------------------------------------------------------------------
# The checks
# ------------------------------------------------------------------------------------------
def check_selector_returns_valid_path(selector, exact=None):
    # Guarantee: select() returns a Path with one sample per target, each a candidate of its
    # step, per-step arrays of length T, cc[0] = g[0] = f[0] = 0, the selector's name and a
    # non-negative time.
    from toolkit.selection import Path

    for lat in _lattices(1, 25):
        path = _clone(selector).select(lat)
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
        assert path.seconds >= 0


def check_selector_reports_lattice_costs(selector, exact=None):
    # Guarantee: the cost breakdown a selector reports is the lattice's own pricing of its
    # path (tc, g, f, cc per step and the weighted total), so reports compare selectors fairly.
    for lat in _lattices(2, 25):
        path = _clone(selector).select(lat)
        ref = lat.path_costs(lat.positions_of(path.indices))
        for k in ("tc", "g", "f", "cc"):
            np.testing.assert_allclose(getattr(path, k), ref[k], rtol=1e-9, atol=1e-12,
                                       err_msg=f"path.{k} differs from the lattice's")
        assert _close(path.total, ref["total"], ref["total"]), (
            f"path.total {path.total} differs from the lattice's {ref['total']}")
        want = lat.params.alpha_t * ref["tc"].sum() + lat.params.alpha_c * ref["cc"].sum()
        assert _close(path.total, want, want), "total is not alpha_t*TC + alpha_c*CC"


def check_selector_matches_brute_force(selector, exact=None):
    # Guarantee (exact selectors): on many random small lattices, covering every cost option
    # and both search precisions (float64, and float32 as real lattices use), the path's cost
    # equals the minimum over all paths (to round-off); the path itself equals the
    # brute-force path whenever that minimum is unique by a clear margin.
    if not _is_exact(selector, exact):
        return
    for k, lat in enumerate(_lattices(3, 160, mixed=True)):
        path = _clone(selector).select(lat)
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
    # Guarantee (every selector): no reported cost is below the true minimum, so an
    # approximate selector cannot appear better than it is through a cost it miscomputed.
    for k, lat in enumerate(_lattices(4, 80, mixed=True)):
        path = _clone(selector).select(lat)
        bpos, _ = brute_force_path(lat)
        best = lat.path_costs(bpos)["total"]
        assert path.total >= best - (ATOL + RTOL * max(1.0, abs(best))), (
            f"lattice {k}: reported cost {path.total} is below the minimum {best}")


def check_selector_one_step_lattice(selector, exact=None):
    # Guarantee: a one-frame utterance works; an exact selector picks the lowest target cost.
    for lat in _lattices(5, 20, n_steps=1):
        path = _clone(selector).select(lat)
        assert len(path) == 1
        if _is_exact(selector, exact):
            want = lat.params.alpha_t * lat.target_costs(0).min()
            assert _close(path.total, want, want), (
                f"one step: cost {path.total} but the lowest weighted target cost is {want}")


def check_selector_single_candidate_steps(selector, exact=None):
    # Guarantee: steps with exactly one candidate (max_candidates=1) give the forced path.
    for lat in _lattices(6, 10, max_candidates=1):
        path = _clone(selector).select(lat)
        forced = np.array([lat.candidates(i)[0] for i in range(lat.n_steps)])
        assert np.array_equal(path.indices, forced), "the only path was not returned"


def check_selector_deterministic(selector, exact=None):
    # Guarantee: the same lattice gives the same path and cost on repeated and cloned runs.
    for lat in _lattices(7, 15):
        a = _clone(selector).select(lat)
        b = _clone(selector).select(lat)
        assert np.array_equal(a.indices, b.indices), "two runs chose different paths"
        assert a.total == b.total, "two runs reported different costs"


def check_selector_params_unchanged(selector, exact=None):
    # Guarantee: keyword parameters are stored unchanged by __init__ and not changed by
    # select(), so a selector can be cloned and its configuration recorded.
    params = dict(selector.get_params()) if not isinstance(selector, type) else {}
    sel = _clone(selector)
    assert sel.get_params() == params or isinstance(selector, type)
    lat = random_lattice(8)
    sel.select(lat)
    after = sel.get_params()
    if not isinstance(selector, type):
        assert after == params, f"select() changed the parameters {params} -> {after}"


_CHECKS = (check_selector_returns_valid_path, check_selector_reports_lattice_costs,
           check_selector_matches_brute_force, check_selector_never_beats_brute_force,
           check_selector_one_step_lattice, check_selector_single_candidate_steps,
           check_selector_deterministic, check_selector_params_unchanged)


def selector_checks(selector, exact=None):
    """Yield every check as a callable with no arguments (a ``functools.partial``).

    The check's name is ``check.func.__name__``.
    """
    if isinstance(selector, type):
        selector = selector()
    for chk in _CHECKS:
        yield functools.partial(chk, selector, exact=exact)


def check_selector(selector_or_class, exact=None) -> None:
    """Run every conformance check; the first failure raises ``AssertionError``.

    Parameters
    ----------
    selector_or_class : Selector or type
    exact : bool, optional
        Whether to hold the selector to brute force (default: its ``exact`` attribute).
    """
    for chk in selector_checks(selector_or_class, exact=exact):
        chk()
