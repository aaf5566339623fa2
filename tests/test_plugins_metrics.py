"""Metric plugins: the built-ins pass the conformance checks, the checks catch what they
promise to catch, the registry validates metrics, and the harness chooses and runs them."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from toolkit import METRICS_GROUP, registry
from toolkit.errors import ConfigError, PluginError
from toolkit.evaluation.metrics import (
    DEFAULT_ORDER,
    Metric,
    MetricInputError,
    provided_inputs,
    score_sequence,
    select_metrics,
)
from toolkit.testing import (
    check_metric,
    make_check_pairs,
    metric_checks,
    parametrize_with_checks,
    random_database,
)

BUILTIN = [registry.get_metric(n) for n in DEFAULT_ORDER]


@parametrize_with_checks(BUILTIN)
def test_builtin_metrics_pass_the_conformance_checks(obj, check):
    check()


def test_every_builtin_metric_is_registered_and_in_the_default_order():
    names = {n for n, info in registry.discover(METRICS_GROUP).items()
             if info.value.startswith("toolkit_plugins.")}
    assert names == set(DEFAULT_ORDER)


# --------------------------------------------------------------------------------------
# the checks can fail: one broken metric per guarantee

class Good(Metric):
    name = "good"
    direction = -1
    label = "mouth height RMSE (px)"
    needs = ("geometry",)
    version = "1"

    def _score(self, pair):
        return float(np.sqrt(np.mean((pair.rec_geometry - pair.syn_geometry) ** 2)))


class PrefersPerturbed(Good):
    direction = +1  # an error is called better: the recording loses against a synthesis


class ModifiesInput(Good):
    def _score(self, pair):
        pair.syn_geometry[:] = 0
        return super()._score(pair)


class HiddenState(Good):
    calls = 0

    def _score(self, pair):  # every call on the same object drifts
        self.calls += 1
        return super()._score(pair) + self.calls


class UndeclaredNeed(Good):
    def _score(self, pair):  # uses the images without declaring them
        return super()._score(pair) + float(pair.rec_images.mean()) * 0


class NoCheckOfNeeds(Good):
    def score(self, pair):  # skips the base class's check of the needs
        return self._score(pair)


class ReturnsInt(Good):
    def score(self, pair):
        pair.require(self.needs, self.name)
        return len(pair.syn_os)


class BadDeclarations(Good):
    name = "Bad"
    direction = -2
    label = ""


BROKEN = {
    PrefersPerturbed: "check_metric_prefers_the_recording",
    ModifiesInput: "check_metric_does_not_modify_its_inputs",
    HiddenState: "check_metric_is_deterministic",
    UndeclaredNeed: "check_metric_uses_only_its_needs",
    NoCheckOfNeeds: "check_metric_missing_input_is_a_clear_error",
    ReturnsInt: "check_metric_returns_a_finite_float",
}


def test_a_metric_keeping_the_contract_passes_every_check_that_applies():
    passed = check_metric(Good, "good")
    assert passed == [c.func.__name__ for c in metric_checks(Good, "good")]


@pytest.mark.parametrize("cls", list(BROKEN), ids=lambda c: c.__name__)
def test_each_broken_metric_fails_its_check(cls):
    checks = {c.func.__name__: c for c in metric_checks(cls, "good")}
    with pytest.raises(AssertionError):
        checks[BROKEN[cls]]()
    with pytest.raises(AssertionError, match=BROKEN[cls]):
        check_metric(cls, "good")
    # declared as known, the failure is not an error
    passed = check_metric(cls, "good", expected_failed_checks={BROKEN[cls]: "known"})
    assert BROKEN[cls] not in passed


def test_check_metric_reports_every_failure_at_once():
    with pytest.raises(AssertionError) as e:
        check_metric(BadDeclarations, "good")
    msg = str(e.value)
    assert msg.startswith("BadDeclarations fails 2 conformance check(s):")
    assert "check_metric_entry_point_name: AssertionError: BadDeclarations.name is 'Bad'" in msg
    assert "check_metric_declares_its_contract: AssertionError: " in msg


def test_checks_that_do_not_apply_are_skipped_not_passed():
    class Informational(Good):
        direction = 0
        needs = ()

        def _score(self, pair):
            return float(len(pair.syn_os))

    passed = check_metric(Informational, "good")
    assert "check_metric_prefers_the_recording" not in passed
    assert "check_metric_missing_input_is_a_clear_error" not in passed
    assert "check_metric_is_deterministic" in passed
    # not registered and no name given: the entry-point check does not apply either
    assert "check_metric_entry_point_name" not in check_metric(Informational)


def test_parametrize_with_checks_dispatches_metrics_and_marks_expected_failures():
    mark = parametrize_with_checks([PrefersPerturbed()], expected_failed_checks={
        "check_metric_prefers_the_recording": "direction is wrong on purpose"})
    params = mark.args[1]
    ids = [p.id for p in params]
    assert ids == [c.func.__name__ for c in metric_checks(PrefersPerturbed())]
    xfail = [p for p in params if p.marks]
    assert [p.id for p in xfail] == ["check_metric_prefers_the_recording"]


def test_the_check_pairs_are_a_recording_and_a_plausible_synthesis():
    same, perturbed = make_check_pairs()
    assert same.provides() == perturbed.provides() == frozenset(
        ("images", "geometry", "landmarks", "articulation", "audio", "features", "timing",
         "phones"))
    assert np.array_equal(same.rec_images, same.syn_images)
    assert not np.array_equal(perturbed.rec_os * 1000 + perturbed.rec_fn,
                              perturbed.syn_os * 1000 + perturbed.syn_fn)
    assert perturbed.rec_landmarks.shape == (40, 20, 2)
    assert len(perturbed.audio) == int(40 / 25 * perturbed.audio_rate)


# --------------------------------------------------------------------------------------
# the contract and the harness's use of it

def test_a_missing_input_is_an_error_naming_it():
    _, pair = make_check_pairs()
    with pytest.raises(MetricInputError, match="'ssim' needs images.*rec_images, syn_images"):
        registry.make_metric("ssim").score(pair.without("images"))


def test_a_metric_that_raises_is_recorded_as_failed_and_the_others_go_on():
    class Broken(Good):
        name = "broken"

        def _score(self, pair):
            raise RuntimeError("no network weights")

    _, pair = make_check_pairs()
    scores, failed = score_sequence(pair, [Good(), Broken(), registry.make_metric("mean_run")])
    assert set(scores) == {"good", "mean_run"}
    assert failed == {"broken": "RuntimeError: no network weights"}


def test_select_metrics_follows_the_needs_the_database_meets():
    db = random_database()  # no articulation, no landmarks
    have = provided_inputs(db)
    assert have == {"images", "geometry", "features", "timing", "phones"}
    chosen = [m.name for m in select_metrics((), have)]
    assert chosen == [n for n in DEFAULT_ORDER
                      if n not in ("articulation_rmse", "lmd", "lip_closure_error")]
    assert [m.name for m in select_metrics(["ssim", "pixel_rmse", "ssim"], have)] == \
        ["ssim", "pixel_rmse"]
    with pytest.raises(ConfigError, match="metric 'articulation_rmse' needs articulation, "
                                          "which db.h5 does not have"):
        select_metrics(["articulation_rmse"], have, where="db.h5")
    with pytest.raises(PluginError, match="unknown metric 'ssmi'; installed: .*ssim"):
        select_metrics(["ssmi"], have)


@pytest.fixture
def bad_metrics():
    """Registered metrics that break the contract in their declarations."""
    entries = {"bad_direction": "BadDirection", "bad_needs": "BadNeeds",
               "no_score": "NoScore"}
    for name, cls in entries.items():
        registry.register_entry_point(METRICS_GROUP, name, f"tests.fake_metrics:{cls}")
    yield
    for name in entries:
        registry.unregister_entry_point(METRICS_GROUP, name)
    registry.clear_cache()


def test_registry_rejects_metrics_that_break_their_declarations(bad_metrics):
    registry.clear_cache()
    with pytest.warns(RuntimeWarning) as w:
        found = registry.discover(METRICS_GROUP)
    text = " ".join(str(x.message) for x in w)
    assert "direction is 2; it must be +1" in text
    assert "needs has unknown input(s) ['pixels']" in text
    assert "lacks the method(s) ['score']" in text
    assert not found["bad_direction"].ok and found["pixel_rmse"].ok
    # a broken metric is never chosen by default, and naming it is a clear error
    assert "bad_needs" not in [m.name for m in select_metrics((), provided_inputs(
        random_database()))]
    with pytest.raises(PluginError, match="metric 'bad_needs' is installed but failed"):
        registry.get_metric("bad_needs")


def test_the_heavy_import_check_fails_for_a_module_that_imports_matplotlib(tmp_path,
                                                                         monkeypatch):
    (tmp_path / "heavy_metric.py").write_text(
        "import matplotlib\n\nfrom toolkit.evaluation.metrics import Metric\n\n\n"
        "class Heavy(Metric):\n"
        "    name = 'heavy'\n    direction = 0\n    label = 'frames'\n    needs = ()\n"
        "    version = '1'\n\n"
        "    def _score(self, pair):\n        return float(pair.frames)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    from heavy_metric import Heavy

    try:
        checks = {c.func.__name__: c for c in metric_checks(Heavy, "heavy")}
        with pytest.raises(AssertionError, match=r"imports \['matplotlib'\]"):
            checks["check_metric_module_imports_no_heavy_library"]()
    finally:
        sys.modules.pop("heavy_metric", None)
