"""``parametrize_with_checks``: one pytest test per conformance check, for any plugin kind.

Feature extractors get :func:`toolkit.testing.features.feature_checks`; selectors (anything
with a ``select`` method) get :func:`toolkit.testing.selectors.selector_checks` (streaming
selectors, with ``advance`` too, also
:func:`toolkit.testing.streaming.streaming_selector_checks`); metrics
(a ``score`` method and ``needs``) get :func:`toolkit.testing.metrics.metric_checks`;
landmark sources (a ``locate`` method) get
:func:`toolkit.testing.landmarks.landmark_source_checks`. The test
id is the check's name (prefixed by the plugin's name when several plugins are given), so
``pytest -k check_pickle_round_trip`` reruns one guarantee alone. A check that does not apply
to a plugin (a selector check for exact selectors only, say) raises ``unittest.SkipTest``,
which pytest reports as skipped.
"""

from __future__ import annotations

from toolkit.testing._common import check_expected_names, check_name


def _label(obj) -> str:
    return str(getattr(obj, "name", None) or type(obj).__name__)


def _checks_for(obj):
    if callable(getattr(obj, "select", None)) and callable(getattr(obj, "advance", None)):
        from toolkit.testing.streaming import streaming_selector_checks

        return list(streaming_selector_checks(obj))
    if callable(getattr(obj, "select", None)):
        # imported here: the selector checks are another module's job, and plugin authors
        # who only write feature extractors need not import them
        from toolkit.testing.selectors import selector_checks

        return list(selector_checks(obj))
    if callable(getattr(obj, "score", None)) and hasattr(obj, "needs"):
        from toolkit.testing.metrics import metric_checks

        return list(metric_checks(obj))
    if callable(getattr(obj, "locate", None)):
        from toolkit.testing.landmarks import landmark_source_checks

        return list(landmark_source_checks(obj))
    if callable(getattr(obj, "transform", None)) and callable(getattr(obj, "fit", None)):
        from toolkit.testing.features import feature_checks

        return list(feature_checks(obj))
    raise TypeError(f"parametrize_with_checks: {obj!r} is neither a feature extractor "
                    "(fit/transform), a selector (select), a metric (score, needs) nor a "
                    "landmark source (locate)")


def parametrize_with_checks(objs, *, expected_failed_checks=None):
    """A ``pytest.mark.parametrize`` over ``(obj, check)`` for every check of every plugin.

    Parameters
    ----------
    objs : sequence of plugin instances or classes
        Feature extractors, selectors, metrics and/or landmark sources; a class is
        instantiated with its defaults.
    expected_failed_checks : dict or callable, optional
        ``{"check_name": "reason"}`` applied to every object, or a function of the object
        returning such a dict. Those checks are marked ``xfail`` with the reason.

    Returns
    -------
    pytest.MarkDecorator
        For a test function ``test_x(obj, check)`` whose body is ``check()`` (each check is
        already bound to ``obj``; ``obj`` is passed for reporting).

    Examples
    --------
    >>> from toolkit.testing import parametrize_with_checks
    >>> @parametrize_with_checks([MyFeatures()])          # doctest: +SKIP
    ... def test_my_plugin(obj, check):
    ...     check()
    """
    import pytest

    objs = [o() if isinstance(o, type) else o for o in objs]
    several = len(objs) > 1
    params = []
    for obj in objs:
        if callable(expected_failed_checks):
            expected = dict(expected_failed_checks(obj) or {})
        else:
            expected = dict(expected_failed_checks or {})
        checks = _checks_for(obj)
        check_expected_names(expected, [check_name(c) for c in checks])
        for check in checks:
            name = check_name(check)
            marks = [pytest.mark.xfail(reason=expected[name], strict=False)] \
                if name in expected else []
            ident = f"{_label(obj)}-{name}" if several else name
            params.append(pytest.param(obj, check, id=ident, marks=marks))
    return pytest.mark.parametrize("obj, check", params)
