"""Conformance checks for metric plugins, modelled on scikit-learn's ``check_estimator``.

Every guarantee a metric (:class:`toolkit.evaluation.metrics.Metric` or any class keeping
its contract) must keep is one ``check_metric_*`` function here, which works on a copy of
the metric and opens with a comment stating what it guarantees. :func:`metric_checks`
yields them bound to one metric (``functools.partial``; call with no arguments),
:func:`check_metric` runs them all and reports every failure, and
:func:`toolkit.testing.parametrize_with_checks` makes one pytest test of each. A check that
does not apply to a metric (the preference check of an informational metric, the
missing-input check of a metric that needs nothing) raises ``unittest.SkipTest``: pytest
shows it as skipped, :func:`check_metric` leaves it out of the passed list.

The checks score :func:`make_check_pairs`: a small recording against itself and against a
plausible synthesis of it (stretches of other recordings, skips, repeats), with every input
of :data:`toolkit.evaluation.metrics.NEEDS` present.
"""

from __future__ import annotations

import copy
import dataclasses
import unittest
import warnings

import numpy as np

from toolkit import METRICS_GROUP
from toolkit.errors import PluginError
from toolkit.evaluation.metrics import NEED_FIELDS, NEEDS, SequencePair
from toolkit.registry import discover, validate_metric
from toolkit.testing._common import bind_checks, heavy_imports_of, instance, run_checks
from toolkit.testing.fixtures import random_database

#: Mouth landmarks per frame in the check pairs (the 20 mouth points of the 68-point scheme).
N_LANDMARKS = 20
#: Audio rate of the check pairs' recording.
AUDIO_RATE = 16000


def _check_database(seed):
    db = random_database(n_sequences=3, frames=40, size=16, seed=seed)
    rng = np.random.default_rng(seed + 1)
    flat = db.images.reshape(len(db), -1).astype(np.float64) / 255.0
    art = np.column_stack([db.geometry / [10.0, 20.0], flat.mean(axis=1)])
    return dataclasses.replace(db, articulation=art.astype(np.float32)), \
        flat @ rng.normal(size=(flat.shape[1], 4)) / 8.0


def _landmarks(geometry, phones, size):
    """The 20 mouth points (48-67) of each frame: outer contour on the ellipse of the mouth
    height and width, inner contour 0.8 as wide, its gap the height less 3 pixels (at least
    2), and the lips closed (gap 0) on bilabials, as in speech."""
    h, w = geometry[:, :1], geometry[:, 1:2]
    u = np.array([-1, -2 / 3, -1 / 3, 0, 1 / 3, 2 / 3, 1, 2 / 3, 1 / 3, 0, -1 / 3, -2 / 3])
    v = np.array([-1, -0.5, 0, 0.5, 1, 0.5, 0, -0.5])
    side_o = np.where(np.arange(12) <= 6, -1.0, 1.0)
    side_i = np.where(np.arange(8) <= 4, -1.0, 1.0)
    gap = np.maximum(h - 3.0, 2.0) * ~np.isin(np.asarray(phones), ("P", "B", "M"))[:, None]
    c = size / 2
    outer = np.stack([c + u * w / 2, c + side_o * h / 2 * np.sqrt(1 - u ** 2)], axis=2)
    inner = np.stack([c + 0.8 * v * w / 2, c + side_i * gap / 2 * np.sqrt(1 - v ** 2)], axis=2)
    return np.concatenate([outer, inner], axis=1)


def _audio(geometry, fps):
    """A 150 Hz voice whose loudness follows the mouth height, sampled at AUDIO_RATE."""
    t = np.arange(int(len(geometry) / fps * AUDIO_RATE)) / AUDIO_RATE
    envelope = np.interp(t * fps, np.arange(len(geometry)), geometry[:, 0])
    return (envelope / envelope.max() * np.sin(2 * np.pi * 150 * t)).astype(np.float32)


def make_check_pairs(seed: int = 0) -> tuple[SequencePair, SequencePair]:
    """A recording scored against itself and against a perturbed synthesis of it.

    The recording is 40 frames (16 x 16 mouths, 25 fps) of a small random database; the
    synthesis takes stretches of the other recordings and of this one shifted, with skips
    and repeated frames, as a selection does. Both pairs carry every input: images,
    geometry, mouth landmarks (lips closed on bilabials), articulation, audio, features, a
    selection time and the recorded frames' phones.

    Returns
    -------
    same, perturbed : SequencePair
    """
    db, features = _check_database(seed)
    rec = db.sequence_indices(0)
    T = len(rec)
    rng = np.random.default_rng(seed + 2)
    syn = []
    while len(syn) < T:
        s = int(rng.integers(db.n_sequences))
        idx = db.sequence_indices(s)
        start = int(rng.integers(0, len(idx) - 10))
        piece = list(idx[start:start + int(rng.integers(4, 10))])
        if rng.random() < 0.3:
            piece = piece[:2] + [piece[1]] + piece[2:]  # a repeated frame
        syn += piece
    syn = np.asarray(syn[:T])

    def pair(selected):
        p = SequencePair.from_database(db, rec, selected, features=features,
                                       select_seconds=0.05)
        return dataclasses.replace(
            p, rec_landmarks=_landmarks(p.rec_geometry, db.phones[rec], 16),
            syn_landmarks=_landmarks(p.syn_geometry, db.phones[selected], 16),
            audio=_audio(p.rec_geometry, db.fps), audio_rate=float(AUDIO_RATE))

    return pair(rec), pair(syn)


def _copy(metric):
    return copy.deepcopy(metric)



def _score(metric, pair):
    return _copy(metric).score(pair)


def _arrays(pair):
    return {f.name: copy.deepcopy(getattr(pair, f.name)) for f in dataclasses.fields(pair)}


# --------------------------------------------------------------------------------------
# the checks


def check_metric_entry_point_name(metric, entry_point_name=None):
    # Guarantee: the metric's `name` equals the name of the entry point it is registered
    # under (what users type in --metrics and what the results record).
    cls = type(metric)
    if entry_point_name is None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            found = [n for n, info in discover(METRICS_GROUP).items() if info.cls is cls]
        if not found:
            raise unittest.SkipTest(f"{cls.__qualname__} is not registered in {METRICS_GROUP}"
                                    " and no entry_point_name was given")
        entry_point_name = found[0]
    assert metric.name == entry_point_name, (
        f"{cls.__qualname__}.name is {metric.name!r} but its entry point is named "
        f"{entry_point_name!r}; they must be equal")


def check_metric_declares_its_contract(metric):
    # Guarantee: name (a lower-case str), direction (+1, -1 or 0), label (non-empty str),
    # needs (names from NEEDS) and version (non-empty str) are declared, so the harness
    # can choose, rank and record the metric without scoring anything.
    cls = type(metric).__qualname__
    name = getattr(metric, "name", None)
    assert isinstance(name, str) and name, f"{cls}.name must be a non-empty str, got {name!r}"
    assert name == name.lower(), f"{cls}.name {name!r} must be lower case"
    version = getattr(metric, "version", None)
    assert isinstance(version, str) and version, \
        f"{cls}.version must be a non-empty str, got {version!r}"
    try:
        validate_metric(metric)  # what the registry checks when the metric is registered
    except PluginError as e:
        raise AssertionError(str(e)) from None


def check_metric_module_imports_no_heavy_library(metric):
    # Guarantee: importing the metric's module imports no heavy library (torch, cv2,
    # matplotlib, ...: toolkit.testing._common.HEAVY_MODULES; they are imported inside the
    # method that scores), so `toolkit plugins` and `toolkit --help` stay fast and work
    # without the metric's optional dependencies.
    module = type(metric).__module__
    heavy = heavy_imports_of(module)
    assert not heavy, f"importing {module} imports {heavy}; import them inside the method"


def check_metric_returns_a_finite_float(metric):
    # Guarantee: score(pair) is a float (Python or NumPy), finite, for a recording against
    # a plausible synthesis and against itself.
    for what, pair in zip(("a synthesis", "itself"), make_check_pairs()[::-1]):
        v = _score(metric, pair)
        assert isinstance(v, (float, np.floating)), (
            f"score of a recording against {what} is {type(v).__name__} {v!r}, not a float")
        assert np.isfinite(v), f"score of a recording against {what} is {v}, not finite"


def check_metric_is_deterministic(metric):
    # Guarantee: the same pair gives the same score, on repeated calls, on a copy of the
    # metric and on a copy of the pair (no hidden state, no unseeded randomness).
    _, pair = make_check_pairs()
    m = _copy(metric)
    a, b = m.score(pair), m.score(pair)
    c = _copy(metric).score(copy.deepcopy(pair))
    for other, how in ((b, "a second call"), (c, "a copy")):
        assert np.isclose(a, other, rtol=1e-12, atol=0, equal_nan=True), (
            f"score {a!r} but {other!r} on {how}")


def check_metric_does_not_modify_its_inputs(metric):
    # Guarantee: scoring leaves every array of the pair untouched (the harness passes
    # slices of the database and scores the same pair with every metric).
    _, pair = make_check_pairs()
    before = _arrays(pair)
    _score(metric, pair)
    changed = [k for k, v in before.items()
               if not np.array_equal(np.asarray(getattr(pair, k)), np.asarray(v))]
    assert not changed, f"score() modified the pair's {', '.join(changed)}"


def check_metric_prefers_the_recording(metric):
    # Guarantee (ranked metrics, direction != 0): a recording scored against itself is at
    # least as good, in the metric's direction, as against a perturbed synthesis of it.
    if metric.direction == 0:
        raise unittest.SkipTest(f"{metric.name} is informational (direction 0): no best value")
    same, perturbed = make_check_pairs()
    a, b = _score(metric, same), _score(metric, perturbed)
    worse = a < b if metric.direction > 0 else a > b
    tol = 1e-9 * max(1.0, abs(a), abs(b))
    assert not (worse and abs(a - b) > tol), (
        f"{'higher' if metric.direction > 0 else 'lower'} is better, but the recording "
        f"against itself scores {a!r} and against a perturbed synthesis {b!r}")


def check_metric_uses_only_its_needs(metric):
    # Guarantee: the metric scores a pair that has only the inputs it declares (every
    # other optional field None) and gives the same score as with every input, so the
    # harness may run it wherever its needs are met.
    others = [n for n in NEEDS if n not in metric.needs]
    if not others:
        raise unittest.SkipTest(f"{metric.name} needs every input")
    _, pair = make_check_pairs()
    try:
        v = _score(metric, pair.without(*others))
    except Exception as e:  # noqa: BLE001 - turned into a failure that says what to declare
        raise AssertionError(
            f"without {', '.join(others)} (not in its needs) score() raised "
            f"{type(e).__name__}: {e}; declare every input it uses in `needs`") from e
    full = _score(metric, pair)
    assert np.isclose(v, full, rtol=1e-12, atol=0, equal_nan=True), (
        f"without {', '.join(others)} (not in its needs) the score is {v!r}, with them "
        f"{full!r}; declare every input it uses in `needs`")


def check_metric_missing_input_is_a_clear_error(metric):
    # Guarantee: a pair that lacks an input the metric needs raises an error naming that
    # input (the need or its field), never a wrong number or a TypeError about None.
    if not metric.needs:
        raise unittest.SkipTest(f"{metric.name} needs no optional input")
    _, pair = make_check_pairs()
    for need in metric.needs:
        try:
            v = _score(metric, pair.without(need))
        except Exception as e:  # noqa: BLE001 - any error type, as long as it says what
            words = (need,) + NEED_FIELDS[need]
            assert any(w in str(e) for w in words), (
                f"without {need} the error does not name it: {type(e).__name__}: {e}")
        else:
            raise AssertionError(f"without {need} (in its needs) score() returned {v!r} "
                                 "instead of raising")


#: Every check, in the order they run (cheap declarations first).
CHECKS = (
    check_metric_entry_point_name,
    check_metric_declares_its_contract,
    check_metric_module_imports_no_heavy_library,
    check_metric_returns_a_finite_float,
    check_metric_is_deterministic,
    check_metric_does_not_modify_its_inputs,
    check_metric_prefers_the_recording,
    check_metric_uses_only_its_needs,
    check_metric_missing_input_is_a_clear_error,
)


def metric_checks(metric, entry_point_name=None):
    """Yield every check bound to ``metric``, as ``functools.partial`` objects.

    Parameters
    ----------
    metric : Metric instance or class
        A class is instantiated without arguments. Each check works on a copy.
    entry_point_name : str, optional
        The name the metric is registered under (default: looked up in the registry).

    Yields
    ------
    functools.partial
        Call with no arguments; ``check.func.__name__`` is the check's name.
    """
    yield from bind_checks(CHECKS, instance(metric), check_metric_entry_point_name,
                           entry_point_name)


def check_metric(metric_or_class, entry_point_name=None, *,
                 expected_failed_checks=None) -> list[str]:
    """Run every conformance check on a metric.

    Parameters
    ----------
    metric_or_class : Metric instance or class
    entry_point_name : str, optional
    expected_failed_checks : dict of {check name: reason}, optional
        Checks that are known to fail; they are run, and their failure is not an error.

    Returns
    -------
    list of str
        Names of the checks that passed (skipped checks are not among them).

    Raises
    ------
    AssertionError
        Listing every unexpected failure, with its message.
    """
    results = run_checks(metric_checks(metric_or_class, entry_point_name),
                         type(instance(metric_or_class)).__name__, expected_failed_checks)
    return [r.name for r in results if r.status == "passed"]
