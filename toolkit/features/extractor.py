"""The feature-extractor contract: the base class of feature-space plugins.

:class:`FeatureExtractor` follows scikit-learn's transformer conventions (DESIGN.md,
"Contracts"): hyperparameters are keyword arguments of ``__init__`` stored unchanged, ``fit``
returns ``self``, learned state lives in attributes ending in ``_``, ``transform`` before
``fit`` raises :class:`NotFittedError`. Images arrive as uint8 ``(n, h, w, 3)`` arrays; each
extractor does its own preprocessing (:mod:`toolkit.features.preprocessing` has the shared
pieces). Plugins need not inherit from it (any scikit-learn style transformer with ``fit``
and ``transform`` will do), but it gives them parameter handling, image validation and
chunked transforms for free.

The output width is the hyperparameter ``n_components`` (see :class:`FeatureExtractor`,
Notes): ``transform`` returns ``(n_samples, n_components)``, and the fitted feature space
appends mouth height and width to those columns.

Importing this module imports numpy and scikit-learn's base classes only.
"""

from __future__ import annotations

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.exceptions import NotFittedError

__all__ = ["FeatureExtractor", "NotFittedError", "check_images"]


def check_images(images, *, what: str = "images") -> np.ndarray:
    """Check that ``images`` is a uint8 array of shape (n_samples, h, w, 3) and return it.

    Parameters
    ----------
    images : array-like of shape (n_samples, height, width, 3), uint8

    Returns
    -------
    images : ndarray of shape (n_samples, height, width, 3), uint8

    Raises
    ------
    ValueError
        naming the shape or dtype that was given and what is expected.
    """
    arr = np.asarray(images)
    if arr.ndim != 4 or arr.shape[-1] != 3:
        raise ValueError(
            f"{what} must be an array of shape (n_samples, height, width, 3) (RGB), got shape "
            f"{arr.shape}; a single image needs a leading axis: images[None]"
        )
    if arr.dtype != np.uint8:
        raise ValueError(
            f"{what} must be uint8 (0..255), got dtype {arr.dtype}; convert with "
            "np.clip(x, 0, 255).astype(np.uint8)"
        )
    if arr.shape[0] == 0:
        raise ValueError(f"{what} is empty (0 samples); at least one image is needed")
    return arr


class FeatureExtractor(TransformerMixin, BaseEstimator):
    """Base class of feature-space plugins: images in, ``n_components`` coordinates out.

    Subclasses set the class attributes ``name`` (the entry-point name, lower case) and
    ``version``, declare their hyperparameters as keyword arguments of ``__init__`` stored
    unchanged, and implement ``_fit(images)`` (set attributes ending in ``_``, return
    ``self``) and ``_transform(images)`` (return ``(n, n_components)`` floats). The base
    validates the images, checks fitting, transforms in chunks and records ``image_shape_``.

    Attributes
    ----------
    image_shape_ : tuple of int
        ``(height, width, 3)`` of the images seen in ``fit``; ``transform`` requires it.

    Notes
    -----
    ``n_components`` is the hyperparameter that sets the output width. Every built-in
    plugin has it (default 12: the source's 12 embedding coordinates, SYSTEM.md section 1)
    and a plugin should have it wherever its width can be chosen:

    * ``transform(images)`` and ``fit_transform(images)`` return float arrays of shape
      ``(n_samples, n_components)``, for training and new images alike; the conformance
      checks hold them to it.
    * :meth:`get_feature_names_out` names the columns ``<name>0 .. <name>{n_components-1}``
      (``pca0 .. pca11``).
    * The harness treats it like any other hyperparameter: it comes from the experiment
      config (``n_components = 8`` in a ``[features.params.lle]`` table), and it is part
      of the feature-space cache key. :func:`~toolkit.features.fit_feature_space`
      refuses output of another width, then appends mouth height and width, so a feature
      space has ``n_components + 2`` columns named ``<name>0 ..``, ``mouth_height``,
      ``mouth_width``. The extractor block is scaled to natural frame steps as a whole, so
      ``n_components`` decides how much detail the concatenation cost sees, not how much
      the extractor weighs against the geometry.

    A plugin whose width its method fixes may do without the parameter; the harness then
    takes the width from the output, and a subclass of this base overrides
    :meth:`get_feature_names_out`.
    """

    #: Entry-point name (what users type); subclasses must override.
    name: str = ""
    #: Plugin version; part of the feature-space cache key, bump it when results change.
    version: str = "0"
    #: Images per chunk in ``transform`` (bounds the memory of the float copies).
    transform_chunk: int = 2048

    # --- the public API ---------------------------------------------------------------
    def fit(self, images, y=None):
        """Learn the feature space from ``images``.

        Parameters
        ----------
        images : ndarray of shape (n_samples, h, w, 3), uint8
        y : ignored

        Returns
        -------
        self
        """
        images = check_images(images)
        self._fit(images)
        self.image_shape_ = tuple(images.shape[1:])
        return self

    def transform(self, images) -> np.ndarray:
        """Coordinates of ``images`` in the fitted space (out of sample where they are new).

        Parameters
        ----------
        images : ndarray of shape (n_samples, h, w, 3), uint8
            Same ``(h, w, 3)`` as in ``fit``.

        Returns
        -------
        features : ndarray of shape (n_samples, n_components), float64
        """
        self._check_fitted()
        images = check_images(images)
        if tuple(images.shape[1:]) != self.image_shape_:
            raise ValueError(
                f"{type(self).__name__} was fitted on images of shape {self.image_shape_} "
                f"but transform got {tuple(images.shape[1:])}; resize them or refit"
            )
        step = max(1, int(self.transform_chunk))
        parts = [np.asarray(self._transform(images[i:i + step]), dtype=np.float64)
                 for i in range(0, len(images), step)]
        return np.concatenate(parts, axis=0)

    def fit_transform(self, images, y=None, **fit_params) -> np.ndarray:
        """``fit(images)`` then the coordinates of the training images.

        An extractor whose fit places the training images itself (LLE, UMAP) stores them as
        ``embedding_``; those are returned instead of re-mapping the training images out of
        sample, which would give slightly different coordinates.

        Returns
        -------
        features : ndarray of shape (n_samples, n_components), float64
        """
        self.fit(images)
        embedding = getattr(self, "embedding_", None)
        if embedding is not None:
            return np.array(embedding, dtype=np.float64, copy=True)
        return self.transform(images)

    def get_feature_names_out(self, input_features=None):
        """Names of the output columns: ``<name>0 .. <name>{n_components - 1}``.

        The fitted feature space names the extractor's columns the same way.

        Returns
        -------
        ndarray of shape (n_components,), object
        """
        self._check_fitted()
        n = getattr(self, "n_components", None)
        if n is None:
            raise NotImplementedError(
                f"{type(self).__name__} has no n_components parameter; override "
                "get_feature_names_out to name its output columns")
        return np.asarray([f"{self.name}{i}" for i in range(int(n))], dtype=object)

    # --- fitted state as arrays and JSON (the feature-space cache) ----------------------
    def get_state(self) -> dict | None:
        """The fitted state as numpy arrays and JSON values, for the feature-space cache.

        This generic version returns every instance attribute that is not a
        hyperparameter (``image_shape_`` and the attributes ``_fit`` set), or None when one
        of them is neither an array of numbers nor a JSON value (a fitted third-party
        object, a network): then a cached space refits the extractor before an
        out-of-sample transform. Override it together with :meth:`set_state` to store such
        state as arrays (see :mod:`toolkit.features.state`). Nothing stored is ever
        unpickled.

        Returns
        -------
        dict of str to (ndarray or JSON value), or None
        """
        from toolkit.features.state import generic_state

        return generic_state(self) if self.__sklearn_is_fitted__() else None

    def set_state(self, state: dict):
        """Make this fresh instance (built from the hyperparameters) fitted from what
        :meth:`get_state` returned; returns ``self``."""
        for k, v in state.items():
            if not k.isidentifier() or k.startswith("__") or k in self.get_params(deep=False):
                raise ValueError(f"{type(self).__name__}: state name {k!r} is not a fitted "
                                 "attribute")
            setattr(self, k, v)
        if not self.__sklearn_is_fitted__():
            raise ValueError(f"{type(self).__name__}: the stored state has no image_shape_")
        return self

    # --- for subclasses ---------------------------------------------------------------
    def _fit(self, images):  # pragma: no cover - abstract
        raise NotImplementedError(f"{type(self).__name__} must implement _fit(images)")

    def _transform(self, images):  # pragma: no cover - abstract
        raise NotImplementedError(f"{type(self).__name__} must implement _transform(images)")

    def _check_fitted(self):
        if not hasattr(self, "image_shape_"):
            raise NotFittedError(
                f"this {type(self).__name__} ('{self.name}') is not fitted yet; call "
                "fit(images) before transform(images)"
            )

    def __sklearn_is_fitted__(self):
        return hasattr(self, "image_shape_")

    def _rng_seed(self) -> int:
        """An int seed from ``random_state`` (None means 0: results are reproducible)."""
        rs = getattr(self, "random_state", None)
        if rs is None:
            return 0
        if isinstance(rs, np.random.RandomState):
            return int(rs.randint(0, 2**31 - 1))
        return int(rs)
