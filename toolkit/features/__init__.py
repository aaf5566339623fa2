"""The feature stage: the :class:`FeatureExtractor` contract of feature-space plugins, and
fitted feature spaces (:func:`fit_feature_space`) scaled to natural frame steps.

Plugin authors subclass ``toolkit.features.FeatureExtractor`` or write any scikit-learn
style transformer (``fit`` and ``transform``); the shared preprocessing they may use (box
filters, a chunked randomized PCA) is in :mod:`toolkit.features.preprocessing`.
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
