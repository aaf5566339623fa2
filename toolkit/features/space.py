"""Fitted feature spaces: a plugin's coordinates plus mouth geometry, scaled to natural steps.

:func:`fit_feature_space` fits a plugin on the training sequences of a database, transforms
every sample (held-out test sequences out of sample), joins the mouth geometry and scales
the result so that the median distance between consecutive recorded frames is 1 (SYSTEM.md
section 3). The result, a :class:`FeatureSpace`, is cached on disk.

The cache (``$TOOLKIT_CACHE/features/<name>-<key>.npz``) holds numbers and text only: the
features, the training mask, the scaling, the key and the parameters as JSON, and the
extractor's fitted state where it declares one as arrays and JSON values
(:mod:`toolkit.features.state`). It is read with ``numpy.load(allow_pickle=False)``, so a
file someone else planted in a shared cache folder can at worst be refused: nothing in it is
unpickled or run. A file that is not a valid cache entry (a pickle, another key, arrays of
the wrong shape) is ignored with a warning and the space is fitted again.

The join of extractor output and geometry (a decision SYSTEM.md leaves open): the extractor
block and the geometry block are *each* scaled to a median consecutive step of 1, then
concatenated, and the whole vector is rescaled to a median step of 1. So neither block can
swamp the other whatever its units (LLE coordinates are ~1e-2, PCA coordinates are in pixel
units, geometry is in pixels), and the distances the costs add up stay in natural frame
steps.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import toolkit
import toolkit.features  # this stage's package, whose source is part of the cache key
from toolkit.cache import cache_dir, source_fingerprint
from toolkit.errors import ConfigError, ToolkitError
from toolkit.features.state import (
    dumps,
    extractor_state,
    join_state,
    restore_extractor,
    split_state,
)
from toolkit.files import atomic_path
from toolkit.progress import progress as bar
from toolkit.registry import get_feature_extractor

__all__ = ["FeatureSpace", "code_fingerprint", "consecutive_pairs", "fit_and_transform",
           "fit_feature_space", "median_step", "CACHE_FORMAT"]

#: Bumped whenever the cached file layout or the scaling rule changes (part of the key).
CACHE_FORMAT = 2

# --------------------------------------------------------------------------------------
# scaling to natural frame steps


def consecutive_pairs(os_, fn, mask=None) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(i, j)`` of consecutive recorded frames: same ``os``, ``fn[j] = fn[i] + 1``.

    Parameters
    ----------
    os_, fn : ndarray of shape (n_samples,), int
    mask : ndarray of shape (n_samples,), bool, optional
        Only samples where ``mask`` is true take part.

    Returns
    -------
    i, j : ndarray of shape (n_pairs,), int
    """
    os_ = np.asarray(os_)
    fn = np.asarray(fn)
    idx = np.arange(len(os_)) if mask is None else np.flatnonzero(mask)
    order = idx[np.lexsort((fn[idx], os_[idx]))]
    a, b = order[:-1], order[1:]
    keep = (os_[a] == os_[b]) & (fn[b] - fn[a] == 1)
    return a[keep], b[keep]


def median_step(x, i, j, *, what: str = "features") -> float:
    """Median Euclidean distance between rows ``x[i]`` and ``x[j]``.

    A zero median (more than half the steps are exact repeats) falls back to the mean of
    the non-zero steps, with a warning; no motion at all gives 1.0 (nothing to scale).
    """
    if len(i) == 0:
        raise ToolkitError(
            f"cannot scale {what}: the training samples contain no consecutive frames (same "
            "os, fn differing by 1); the database needs recorded sequences, not single frames"
        )
    d = np.linalg.norm(np.asarray(x, dtype=np.float64)[i] - np.asarray(x, dtype=np.float64)[j],
                       axis=1)
    med = float(np.median(d))
    if med > 0 and np.isfinite(med):
        return med
    nz = d[d > 0]
    if nz.size == 0:
        warnings.warn(f"{what} do not change between any consecutive frames; not scaled",
                      RuntimeWarning, stacklevel=2)
        return 1.0
    warnings.warn(f"{what}: more than half the consecutive frames are identical; scaling by "
                  "the mean non-zero step instead of the median", RuntimeWarning, stacklevel=2)
    return float(nz.mean())


@dataclass(eq=False)
class FeatureSpace:
    """A fitted feature space: one scaled feature vector per database sample.

    Attributes
    ----------
    name : str
        Plugin (entry-point) name.
    params : dict
        All hyperparameters of the extractor, defaults included.
    plugin_version : str
    features : ndarray of shape (n_samples, d), float64
        Scaled features, rows aligned with the database samples; ``d = n_components + 2``
        (extractor coordinates, then mouth height and width).
    column_names : list of str, length d
    train_mask : ndarray of shape (n_samples,), bool
        Samples the extractor was fitted on (the others were transformed out of sample).
    scale_extractor, scale_geometry, scale_total : float
        Median consecutive steps used: ``features = concat(E / scale_extractor,
        G / scale_geometry) / scale_total``.
    fit_seconds : float
        Time of the fit and transform when the space was first computed.
    cache_hit : bool
        True when this object came from the on-disk cache.
    extractor : FeatureExtractor or None
        The fitted extractor (needed by :meth:`transform`). None on a space read from the
        cache whose plugin declares no array state (``get_state()`` returned None): the
        first :meth:`transform` (or :meth:`fitted_extractor`) then refits it on the same
        training images.
    db_hash : str
        ``content_hash`` of the database it was fitted on.
    exclude_os : tuple of int
        Held-out sequences.
    cache_path : str or None
    fit_notes : tuple of str
        What the fit did beyond the usual, from the extractor's ``fit_notes_`` (LLE: how a
        disconnected neighbour graph was joined); kept in the cache with the space.
    """

    name: str
    params: dict
    plugin_version: str
    features: np.ndarray
    column_names: list
    train_mask: np.ndarray
    scale_extractor: float
    scale_geometry: float
    scale_total: float
    fit_seconds: float
    extractor: object = field(repr=False)
    db_hash: str = ""
    exclude_os: tuple = ()
    cache_hit: bool = False
    cache_path: str | None = None
    fit_notes: tuple = ()
    _refit: object = field(default=None, repr=False)

    @property
    def dim(self) -> int:
        return int(self.features.shape[1])

    @property
    def n_components(self) -> int:
        """Number of extractor coordinates (``dim - 2``)."""
        return self.dim - 2

    def scale(self, extracted, geometry) -> np.ndarray:
        """Apply the stored scaling to raw extractor output and geometry.

        Parameters
        ----------
        extracted : ndarray of shape (n, n_components)
        geometry : ndarray of shape (n, 2)
            Mouth height and width in pixels.

        Returns
        -------
        features : ndarray of shape (n, n_components + 2), float64
        """
        extracted = np.asarray(extracted, dtype=np.float64)
        geometry = np.asarray(geometry, dtype=np.float64)
        if geometry.ndim != 2 or geometry.shape != (len(extracted), 2):
            raise ValueError(
                f"geometry must have shape ({len(extracted)}, 2) (mouth height, width per "
                f"image), got {geometry.shape}"
            )
        joined = np.concatenate([extracted / self.scale_extractor,
                                 geometry / self.scale_geometry], axis=1)
        return joined / self.scale_total

    def transform(self, images, geometry) -> np.ndarray:
        """Scaled features of new images (ingested, or held out), with their geometry.

        Parameters
        ----------
        images : ndarray of shape (n, h, w, 3), uint8
        geometry : ndarray of shape (n, 2)

        Returns
        -------
        features : ndarray of shape (n, d), float64
        """
        return self.scale(self.fitted_extractor().transform(images), geometry)

    def fitted_extractor(self):
        """The fitted extractor; on a cached space without a stored state it is refitted on
        the space's training images first (once), with a warning if the refit does not
        reproduce the cached training features.

        Raises
        ------
        ToolkitError
            When there is no extractor and nothing to refit it from.
        """
        if self.extractor is None:
            if self._refit is None:
                raise ToolkitError(
                    f"feature space {self.name!r} has no fitted extractor (its plugin stores "
                    "no array state and the space was not read by fit_feature_space); call "
                    "fit_feature_space(db, ..., refit=True) to fit it again")
            self.extractor = self._refit(self)
            self._refit = None
        return self.extractor


# --------------------------------------------------------------------------------------
# fitting and caching


def _jsonable(params: dict) -> str:
    return json.dumps(params, sort_keys=True, default=repr)


def code_fingerprint(cls) -> str:
    """The code a feature space of plugin class ``cls`` is computed by: the toolkit's
    version, and the source of the plugin (its module, or its subpackage) and of
    :mod:`toolkit.features` (:func:`toolkit.cache.source_fingerprint`)."""
    return f"{toolkit.__version__}:{source_fingerprint(cls, toolkit.features)}"


def cache_key(db_hash: str, name: str, version: str, params: dict, exclude_os,
              code: str = "") -> str:
    """SHA-256 of everything a fitted space depends on.

    ``code`` is :func:`code_fingerprint` of the plugin class, so that a changed plugin or
    toolkit never serves a space the old code fitted.
    """
    blob = json.dumps({"format": CACHE_FORMAT, "db": db_hash, "plugin": name,
                       "version": str(version), "params": _jsonable(params),
                       "exclude_os": sorted(int(o) for o in exclude_os), "code": code},
                      sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def _default_cache_dir() -> Path:
    return cache_dir("features")


#: ``schema`` of a cached feature-space file.
CACHE_SCHEMA = "toolkit.featurespace"


def _cache_meta(key: str, space: "FeatureSpace", state_json) -> bytes:
    return dumps({
        "schema": CACHE_SCHEMA, "format": CACHE_FORMAT, "key": key, "name": space.name,
        "params": json.loads(_jsonable(space.params)), "plugin_version": space.plugin_version,
        "db_hash": space.db_hash, "exclude_os": [int(o) for o in space.exclude_os],
        "column_names": list(space.column_names),
        "scale_extractor": float(space.scale_extractor),
        "scale_geometry": float(space.scale_geometry), "scale_total": float(space.scale_total),
        "fit_seconds": float(space.fit_seconds), "state": state_json,
        "fit_notes": [str(n) for n in space.fit_notes],
    })


def _save_cached(path: Path, key: str, space: "FeatureSpace") -> None:
    """Write ``space`` as arrays and JSON (``numpy.savez``; no pickled object anywhere)."""
    try:
        state = extractor_state(space.extractor)
    except Exception as e:  # noqa: BLE001 - a plugin's get_state bug costs a refit, no more
        warnings.warn(f"feature space {space.name!r}: its extractor's state is not stored "
                      f"({type(e).__name__}: {e}); a cached copy refits it for transform",
                      RuntimeWarning, stacklevel=3)
        state = None
    arrays, state_json = split_state(state) if state is not None else ({}, None)
    meta = _cache_meta(key, space, state_json)
    with atomic_path(path, suffix=".npz.tmp") as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, features=np.asarray(space.features, np.float64),
                     train_mask=np.asarray(space.train_mask, bool),
                     meta=np.frombuffer(meta, np.uint8), **arrays)


class _Refit:
    """Fits the extractor of a cached space again on its training images, on demand."""

    def __init__(self, cls, params, db, train_idx):
        self.cls, self.params, self.db, self.train_idx = cls, params, db, train_idx

    def __call__(self, space: "FeatureSpace"):
        extractor = self.cls(**self.params)
        idx = self.train_idx
        e_train = fit_and_transform(extractor, self.db.images[idx])
        again = space.scale(e_train, self.db.geometry[idx])
        off = float(np.max(np.abs(again - space.features[idx]))) if len(idx) else 0.0
        if not off <= 1e-6:
            warnings.warn(f"feature space {space.name!r}: the extractor refitted for transform "
                          f"places the training images up to {off:.3g} natural frame steps "
                          "from the cached features (the plugin is not deterministic); "
                          "pass refit=True to fit the space again", RuntimeWarning,
                          stacklevel=3)
        return extractor


def _check(cond: bool, what: str) -> None:
    if not cond:
        raise ValueError(what)


def _load_cached(path: Path, key: str, *, cls, params: dict, db, train: np.ndarray,
                 **facts):
    """The cached space at ``path`` for ``key``, or None (with a warning when a file is
    there but is not a valid cache entry). Only arrays and JSON are read."""
    legacy = path.with_suffix(".pkl")
    if legacy.exists():
        warnings.warn(f"ignoring {legacy}: feature-space cache files in the old pickle format "
                      "are never loaded (unpickling a file can run code); delete it",
                      RuntimeWarning, stacklevel=3)
    if not path.exists():
        return None
    n = len(db)
    try:
        with open(path, "rb") as f:
            head = f.read(4)
        # numpy would read a pickle or a lone .npy too; only a zip archive is a cache entry
        _check(head == b"PK\x03\x04",
               "a pickle, never loaded" if head[:1] == b"\x80" else "not an .npz archive")
        with np.load(path, allow_pickle=False) as z:
            missing = {"features", "train_mask", "meta"} - set(z.files)
            _check(not missing, f"missing arrays {sorted(missing)}")
            raw = z["meta"]
            _check(raw.dtype == np.uint8 and raw.ndim == 1, "meta is not JSON bytes")
            meta = json.loads(raw.tobytes().decode("utf-8"))
            _check(isinstance(meta, dict) and meta.get("schema") == CACHE_SCHEMA
                   and meta.get("format") == CACHE_FORMAT and meta.get("key") == key,
                   "key or format mismatch")
            features, mask = z["features"], z["train_mask"]
            state_arrays = {k: z[k] for k in z.files if k.startswith("state.")}
        _check(features.dtype == np.float64 and features.ndim == 2 and len(features) == n
               and features.shape[1] >= 2 and bool(np.all(np.isfinite(features))),
               f"features must be {n} rows of finite float64, got {features.dtype} "
               f"{features.shape}")
        _check(mask.dtype == bool and np.array_equal(mask, train),
               "the training mask differs from the key's held-out sequences")
        names = meta.get("column_names")
        _check(isinstance(names, list) and len(names) == features.shape[1]
               and all(isinstance(c, str) for c in names), "bad column_names")
        scales = [meta.get(k) for k in ("scale_extractor", "scale_geometry", "scale_total")]
        _check(all(isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0
                   and np.isfinite(v) for v in scales), f"bad scales {scales}")
        fit_seconds = meta.get("fit_seconds")
        _check(isinstance(fit_seconds, (int, float)), "bad fit_seconds")
        notes = meta.get("fit_notes", [])
        _check(isinstance(notes, list) and all(isinstance(n, str) for n in notes),
               "bad fit_notes")
        extractor = None
        if meta.get("state") is not None:
            state = join_state(state_arrays, meta["state"])
            extractor = restore_extractor(cls, params, state)
    except Exception as e:  # noqa: BLE001 - a bad cache file must never stop a run
        warnings.warn(f"ignoring unreadable feature-space cache file {path} "
                      f"({type(e).__name__}: {e}); refitting", RuntimeWarning, stacklevel=3)
        return None
    space = FeatureSpace(
        features=features, column_names=names, train_mask=mask, scale_extractor=scales[0],
        scale_geometry=scales[1], scale_total=scales[2], fit_seconds=float(fit_seconds),
        extractor=extractor, params=params, cache_hit=True, cache_path=str(path),
        fit_notes=tuple(notes), **facts)
    if extractor is None:
        space._refit = _Refit(cls, params, db, np.flatnonzero(train))
    return space


def fit_and_transform(extractor, images) -> np.ndarray:
    """Fit ``extractor`` on ``images`` and return their coordinates, as the harness does.

    A scikit-learn style transformer needs ``fit`` and ``transform`` only: where the
    extractor also has ``fit_transform`` (scikit-learn's ``TransformerMixin``,
    :class:`~toolkit.features.FeatureExtractor`) that is used, so an extractor whose fit
    places the training images itself (LLE, UMAP) returns those coordinates; otherwise
    ``fit(images)`` then ``transform(images)``.

    Parameters
    ----------
    extractor : feature extractor
        Unfitted; it is fitted in place.
    images : ndarray of shape (n_samples, height, width, 3), uint8

    Returns
    -------
    ndarray of shape (n_samples, n_components), float64
    """
    fit_transform = getattr(extractor, "fit_transform", None)
    if callable(fit_transform):
        out = fit_transform(images)
    else:
        extractor.fit(images)
        out = extractor.transform(images)
    return np.asarray(out, dtype=np.float64)


def _make_extractor(features, params: dict):
    """The extractor class, its unfitted instance and its name, from a name or an instance."""
    if isinstance(features, str):
        cls, name = get_feature_extractor(features), features
    else:
        cls = features if isinstance(features, type) else type(features)
        name = getattr(cls, "name", None)
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{cls.__qualname__} has no `name` (the entry-point name its "
                              "feature space is known by); set the class attribute `name`")
        if not isinstance(features, type):
            params = {**features.get_params(deep=False), **params}
    try:
        # a fresh instance from the parameters, as a config's [features.params] builds it
        extractor = cls(**params)
    except TypeError as e:
        allowed = [p for p in inspect.signature(cls.__init__).parameters if p != "self"]
        raise ConfigError(
            f"bad parameters for feature space {name!r}: {e}; its parameters are "
            f"{', '.join(allowed) or 'none'}"
        ) from None
    return cls, extractor, name


def _check_width(name: str, out: np.ndarray, n_images: int, n_components, what: str) -> None:
    expected = f"({n_images}, {n_components})" if n_components is not None \
        else f"({n_images}, n_components)"
    if out.ndim != 2 or len(out) != n_images or \
            (n_components is not None and out.shape[1] != n_components):
        raise ToolkitError(f"feature space {name!r} returned shape {out.shape} from {what} "
                           f"of {n_images} images; expected {expected} (one row per image, "
                           "n_components columns)")


def fit_feature_space(db, name, params: dict | None = None, *, exclude_os=(),
                      cache_dir=None, progress=None, use_cache: bool = True,
                      refit: bool = False) -> FeatureSpace:
    """Fit feature plugin ``name`` on a database and return its scaled feature space.

    The extractor is fitted on the samples whose sequence is not in ``exclude_os`` (the
    held-out test sequences), and every sample is transformed: the training ones by the fit
    itself (:func:`fit_and_transform`), the held-out ones out of sample. The geometry is
    joined and the result scaled to natural frame steps (see the module docstring). Only
    training samples decide the scale.

    Parameters
    ----------
    db : toolkit.data.database.Database
    name : str, or a feature extractor (class or unfitted instance)
        Entry-point name of a feature plugin (``toolkit plugins`` lists them). An extractor
        instead is used without the registry (the conformance checks do this): a fresh
        instance is made from its class and its ``get_params()``, updated with ``params``.
    params : dict, optional
        Keyword arguments of the plugin's constructor; unknown keys raise ConfigError.
    exclude_os : iterable of int
        Sequences (``os`` numbers) the extractor must not see.
    cache_dir : path, optional
        Default: ``$TOOLKIT_CACHE/features``.
    progress : bool or None
        Show a progress bar over the stages (None: only on a terminal).
    use_cache : bool
        False: neither read nor write the cache.
    refit : bool
        Fit even when the cache has this space, and overwrite the cached copy.

    Returns
    -------
    FeatureSpace
        ``features`` has shape (len(db), n_components + 2): the extractor's coordinates,
        named ``<name>0 .. <name>{n_components - 1}``, then mouth height and width.

    Raises
    ------
    ToolkitError
        If the extractor's output is not one row of ``n_components`` finite numbers per
        image (``n_components`` as in its parameters, where it has that parameter).
    """

    cls, extractor, name = _make_extractor(name, dict(params or {}))
    full_params = extractor.get_params(deep=False)
    n_components = full_params.get("n_components")
    n_components = int(n_components) if isinstance(n_components, (int, np.integer)) else None
    version = str(getattr(cls, "version", "unknown"))
    exclude = tuple(sorted({int(o) for o in exclude_os}))
    unknown = [o for o in exclude if not 0 <= o < max(db.n_sequences, int(db.os.max()) + 1)]
    if unknown:
        raise ConfigError(f"exclude_os names sequences {unknown} that the database "
                          f"{db.path or '(in memory)'} does not have")
    train = ~np.isin(db.os, exclude)
    if not train.any():
        raise ConfigError("exclude_os leaves no training samples to fit the feature space on")

    key = cache_key(db.content_hash, name, version, full_params, exclude, code_fingerprint(cls))
    path = None
    if use_cache:
        folder = Path(cache_dir) if cache_dir is not None else _default_cache_dir()
        path = folder / f"{name}-{key[:24]}.npz"
        space = None if refit else _load_cached(
            path, key, cls=cls, params=full_params, db=db, train=train, name=name,
            plugin_version=version, db_hash=db.content_hash, exclude_os=exclude)
        if space is not None:
            return space

    stages = bar(total=2, desc=f"features {name}: fit", show=progress, unit="stage")
    t0 = time.perf_counter()
    train_idx = np.flatnonzero(train)
    # the training rows come from the fit itself (LLE and UMAP place them there), the
    # held-out ones from the out-of-sample transform
    e_train = fit_and_transform(extractor, db.images[train_idx])
    stages.update(1)
    stages.set_description(f"features {name}: transform held-out")
    _check_width(name, e_train, len(train_idx), n_components, "fitting")
    extracted = np.empty((len(db), e_train.shape[1]), np.float64)
    extracted[train_idx] = e_train
    test_idx = np.flatnonzero(~train)
    if test_idx.size:
        e_test = np.asarray(extractor.transform(db.images[test_idx]), dtype=np.float64)
        _check_width(name, e_test, len(test_idx), e_train.shape[1], "transform")
        extracted[test_idx] = e_test
    stages.update(1)
    stages.close()
    if not np.all(np.isfinite(extracted)):
        raise ToolkitError(f"feature space {name!r} produced non-finite values; "
                           "check the plugin or its parameters")

    i, j = consecutive_pairs(db.os, db.fn, train)
    geometry = np.asarray(db.geometry, dtype=np.float64)
    s_e = median_step(extracted, i, j, what=f"{name} features")
    s_g = median_step(geometry, i, j, what="geometry")
    joined = np.concatenate([extracted / s_e, geometry / s_g], axis=1)
    s_t = median_step(joined, i, j, what=f"{name} + geometry")
    fit_seconds = time.perf_counter() - t0

    n_comp = extracted.shape[1]
    space = FeatureSpace(
        name=name, params=full_params, plugin_version=version, features=joined / s_t,
        column_names=[f"{name}{k}" for k in range(n_comp)] + ["mouth_height", "mouth_width"],
        train_mask=train, scale_extractor=s_e, scale_geometry=s_g, scale_total=s_t,
        fit_seconds=fit_seconds, extractor=extractor, db_hash=db.content_hash,
        exclude_os=exclude, cache_hit=False,
        fit_notes=tuple(str(n) for n in getattr(extractor, "fit_notes_", None) or ()),
    )
    if path is not None:
        space.cache_path = str(path)
        _save_cached(path, key, space)
    return space
