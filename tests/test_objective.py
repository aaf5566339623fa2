"""The selection objective on the built-in speaker (SYSTEM.md section 3): natural
continuations are free, so the concatenation weight rewards recorded runs instead of frozen
frames, and Viterbi is smoother than a selector that ignores concatenation, at no loss of
lip sync."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.stats import wilcoxon
from toolkit_plugins.viterbi import ViterbiSelector

from toolkit.selection import Selector, build_lattice, run_selector, synthesise
from toolkit.selection.costs import CostParams
from toolkit.selection.targets import Targets

RATIOS = (0.1, 1.0, 10.0)


class TargetCostOnly(Selector):
    """Each frame's lowest target cost, concatenation ignored (ties: lowest position)."""

    name = "target_cost_only"
    exact = False

    def __init__(self):
        pass

    def search(self, lattice):
        return np.array([int(np.argmin(lattice.target_costs(i, weighted=False)))
                         for i in range(lattice.n_steps)], dtype=np.int64)


@pytest.fixture(scope="module")
def heldout(small_corpus_path):
    """The one-minute speaker, half its sequences held out (8 of 15), PCA fitted without
    them."""
    from toolkit.data.database import load_database
    from toolkit.evaluation.protocol import split_sequences
    from toolkit.features import fit_feature_space

    db = load_database(small_corpus_path)
    test = split_sequences(db, 0.5, 0)
    space = fit_feature_space(db, "pca", exclude_os=tuple(test))
    return db, space.features, test


def _scores(heldout, selector, params):
    """Per test sequence: jumps/s, mean run, lip-sync error (geometry), total raw CC."""
    from toolkit.evaluation.protocol import score_path

    db, X, test = heldout
    rows = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # phones the held-out split removes
        for o in test:
            path = synthesise(db, X, o, selector=selector, params=params,
                              exclude_os=[x for x in test if x != o])
            m = score_path(db, X, o, np.asarray(path.indices), 0.0)
            rows.append([m["jumps_per_s"], m["mean_run"],
                         0.5 * (m["height_rmse"] + m["width_rmse"]), float(path.cc.sum())])
    return np.array(rows)


@pytest.fixture(scope="module")
def by_ratio(heldout):
    return {(cont, r): _scores(heldout, ViterbiSelector(), CostParams(alpha_c=r,
                                                                      continuation=cont))
            for cont in ("free", "literal") for r in RATIOS}


#: Tolerance of "no jerkier": the mean jumps per second may rise, and the mean run fall, by
#: at most this fraction per tenfold increase of alpha_c / alpha_t. Why not zero: a repeat
#: of the same frame costs g = w_1 = 0.63 and no f, less than any jump (w_p + f >= 0.99),
#: so at high ratios Viterbi stretches a recorded phone by repeating a frame where a jump to
#: a better-matching recording would join worse; the metric counts such a repeat as a jump.
#: Measured with free continuations, from ratio 1 to 10: +10% jumps/s on this corpus, +16%
#: on the default 10-minute speaker (repeats 4.4% -> 7.4% of frames), and flat beyond; the
#: literal formula, which freezes, gives +27% here and +67% there (repeats 12% -> 30%).
TOLERANCE = 0.2


def _jerkier(lo, hi):
    """Whether ``hi`` (the larger ratio) has more jumps/s or shorter runs than ``lo`` beyond
    :data:`TOLERANCE` (means over the test sequences)."""
    a, b = lo.mean(axis=0), hi.mean(axis=0)
    return bool(b[0] > (1 + TOLERANCE) * a[0] or b[1] < (1 - TOLERANCE) * a[1])


def test_raising_alpha_c_does_not_make_the_output_jerkier(by_ratio):
    for a, b in zip(RATIOS, RATIOS[1:]):
        lo, hi = by_ratio["free", a], by_ratio["free", b]
        assert not _jerkier(lo, hi), (
            f"alpha_c/alpha_t {a} -> {b}: jumps/s {lo[:, 0].mean():.2f} -> "
            f"{hi[:, 0].mean():.2f}, mean run {lo[:, 1].mean():.2f} -> {hi[:, 1].mean():.2f}")
    # the test can fail: the source's literal formula (f charged on natural continuations,
    # so a repeat costs less than the next recorded frame) freezes as alpha_c grows
    assert _jerkier(by_ratio["literal", 1.0], by_ratio["literal", 10.0])
    assert by_ratio["literal", 10.0][:, 0].mean() > 1.3 * by_ratio["free", 10.0][:, 0].mean()


def test_concatenation_cost_of_the_optimum_never_rises_with_alpha_c(by_ratio):
    # exact for an exact optimiser: optimality at both ratios r1 < r2 gives
    # (r2 - r1) (CC(P2) - CC(P1)) <= 0; the tolerance covers the float32 search only
    for cont in ("free", "literal"):
        cc = np.stack([by_ratio[cont, r][:, 3] for r in RATIOS])
        assert (np.diff(cc, axis=0) <= 1e-3 * (1 + cc[:-1])).all(), cont


def test_viterbi_is_smoother_than_target_cost_alone_at_no_loss_of_lip_sync(heldout):
    v = _scores(heldout, ViterbiSelector(), CostParams())
    t = _scores(heldout, TargetCostOnly(), CostParams())
    assert len(v) == 8  # 8 pairs: an exact one-sided Wilcoxon test can reach p = 1/256
    # paired one-sided tests over the test sequences
    assert wilcoxon(v[:, 0], t[:, 0], alternative="less").pvalue < 0.05  # fewer jumps
    assert wilcoxon(v[:, 1], t[:, 1], alternative="greater").pvalue < 0.05  # longer runs
    assert wilcoxon(v[:, 2], t[:, 2], alternative="greater").pvalue >= 0.05  # lip sync


def test_target_cost_only_selector_picks_each_steps_lowest_target_cost():
    from toolkit.testing.selectors import random_lattice

    for seed in range(10):
        lat = random_lattice(seed)
        path = run_selector(TargetCostOnly(), lat)
        want = sum(lat.target_costs(i, weighted=False).min() for i in range(lat.n_steps))
        assert path.tc.sum() == pytest.approx(want)


def _one_phone_run(continuation):
    """One recording of 12 frames of /AA/, a natural frame step of 1 apart in features, and
    8 targets /AA/: every candidate has the same target cost (n = 0, M(AA, AA) = 0)."""
    inv = ("AA", "SIL")
    rng = np.random.default_rng(0)
    steps = rng.normal(size=(12, 3))
    X = np.cumsum(steps / np.linalg.norm(steps, axis=1, keepdims=True), axis=0)
    os_, fn, ph = np.zeros(12, int), np.arange(12), np.zeros(12, int)
    targets = Targets(np.zeros(8, int), 25.0, inv)
    return build_lattice(X, os_, fn, ph, targets, CostParams(n=0, continuation=continuation),
                         inventory=inv, dtype=np.float64)


def test_inside_a_run_of_one_phone_a_natural_continuation_beats_a_repeat():
    lat = _one_phone_run("free")
    tcs = np.stack([lat.target_costs(i) for i in range(lat.n_steps)])
    assert (tcs == tcs[0, 0]).all()  # equal target costs: only the concatenation decides
    cc, g, f = lat.concat_costs(1, parts=True)
    k = np.arange(11)
    assert (cc[k, k + 1] == 0).all()  # the next recorded frame is free ...
    np.testing.assert_allclose(cc[k, k], lat.params.w(1))  # ... a repeat costs w_1
    path = run_selector(ViterbiSelector(), lat)
    assert (np.diff(path.indices) == 1).all() and path.total == 0.0  # one recorded run
    # the literal formula charges f = 1 on each natural step, more than w_1 = 0.63: the
    # optimum freezes on one frame
    lit = run_selector(ViterbiSelector(), _one_phone_run("literal"))
    assert (np.diff(lit.indices) == 0).all()
