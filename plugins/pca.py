"""The ``pca`` feature space: principal components of the mouth pixels (Cosatto and Graf).

The components come from :func:`toolkit.features.preprocessing.randomized_pca`, a
randomized SVD computed in chunks straight from the uint8 images, so that a database never
exists as a float matrix; new images are mapped by
:func:`toolkit.features.preprocessing.project`.
"""

from __future__ import annotations

import numpy as np

from toolkit.features import FeatureExtractor
from toolkit.features.preprocessing import project, randomized_pca


class PCAFeatures(FeatureExtractor):
    """Principal components of the RGB pixels (scaled to [0, 1]).

    Parameters
    ----------
    n_components : int, default 12
        Number of components: the width of the output.
    n_iter : int, default 4
        Power iterations of the randomized SVD.
    random_state : int, default 0

    Attributes
    ----------
    mean_ : ndarray of shape (h*w*3,)
    components_ : ndarray of shape (n_components, h*w*3)
    explained_variance_ : ndarray of shape (n_components,)
    explained_variance_ratio_ : ndarray of shape (n_components,)
    """

    name = "pca"
    version = "1"

    def __init__(self, n_components=12, n_iter=4, random_state=0):
        self.n_components = n_components
        self.n_iter = n_iter
        self.random_state = random_state

    def _fit(self, images):
        mean, comps, var, total = randomized_pca(images, int(self.n_components),
                                                 n_iter=int(self.n_iter),
                                                 random_state=self._rng_seed())
        self.mean_, self.components_, self.explained_variance_ = mean, comps, var
        self.explained_variance_ratio_ = var / total if total > 0 else np.zeros_like(var)
        return self

    def _transform(self, images):
        return project(images, self.mean_, self.components_)
