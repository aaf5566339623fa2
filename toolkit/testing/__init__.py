"""Conformance checks for plugin authors, modelled on scikit-learn's ``check_estimator``.

``check_feature_extractor``, ``check_selector`` (``check_streaming_selector`` for streaming
selectors: the selector checks and the streaming ones), ``check_metric`` and
``check_landmark_source`` run every guarantee a plugin must keep; ``parametrize_with_checks``
turns them into one pytest test per check, whose id is the check's name, so a failing
guarantee can be rerun alone. A third-party package runs exactly the checks the built-in
plugins pass.
"""

from __future__ import annotations

_LAZY = {
    "check_feature_extractor": "toolkit.testing.features",
    "feature_checks": "toolkit.testing.features",
    "check_selector": "toolkit.testing.selectors",
    "selector_checks": "toolkit.testing.selectors",
    "brute_force_path": "toolkit.testing.selectors",
    "random_lattice": "toolkit.testing.selectors",
    "check_metric": "toolkit.testing.metrics",
    "metric_checks": "toolkit.testing.metrics",
    "make_check_pairs": "toolkit.testing.metrics",
    "check_landmark_source": "toolkit.testing.landmarks",
    "landmark_source_checks": "toolkit.testing.landmarks",
    "check_video": "toolkit.testing.landmarks",
    "check_video_points": "toolkit.testing.landmarks",
    "check_streaming_selector": "toolkit.testing.streaming",
    "streaming_selector_checks": "toolkit.testing.streaming",
    "parametrize_with_checks": "toolkit.testing._parametrize",
    "CheckResult": "toolkit.testing._common",
    "check_name": "toolkit.testing._common",
    "random_database": "toolkit.testing.fixtures",
}

__all__ = sorted(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'toolkit.testing' has no attribute {name!r}")
