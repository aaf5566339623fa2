"""The feature stage: the :class:`FeatureExtractor` contract of feature-space plugins, and
fitted feature spaces (:func:`fit_feature_space`) scaled to natural frame steps.

Plugin authors subclass ``toolkit.features.FeatureExtractor`` or write any scikit-learn
style transformer (``fit`` and ``transform``); the shared preprocessing they may use (box
filters, a chunked randomized PCA) is in :mod:`toolkit.features.preprocessing`. The
feature-space cache stores arrays and JSON only, never a pickle: an extractor's fitted state
travels through ``get_state()`` / ``set_state()`` (the contract is in
:mod:`toolkit.features.state`), and one that declares none is refitted when a cached space
must map new images.
"""

from toolkit.features.extractor import FeatureExtractor, NotFittedError, check_images
from toolkit.features.space import (
    CACHE_FORMAT,
    FeatureSpace,
    cache_key,
    consecutive_pairs,
    fit_and_transform,
    fit_feature_space,
    median_step,
)

__all__ = ["CACHE_FORMAT", "FeatureExtractor", "FeatureSpace", "NotFittedError", "cache_key",
           "check_images", "consecutive_pairs", "fit_and_transform", "fit_feature_space",
           "median_step"]
