"""Conformance checks for feature-space plugins, modelled on scikit-learn's ``check_estimator``.

Every guarantee a :class:`~toolkit.features.FeatureExtractor` plugin must keep is one
``check_*`` function here, which starts from a clone of the extractor and opens with a
comment stating what it guarantees. :func:`feature_checks` yields them bound to one
extractor (``functools.partial``; call it with no arguments), :func:`check_feature_extractor`
runs them all and reports every failure together, and
:func:`toolkit.testing.parametrize_with_checks` makes one pytest test of each. A plugin need
not inherit from ``FeatureExtractor`` to pass, only keep the contract: any scikit-learn
style transformer with ``fit`` and ``transform`` is fitted the way the harness fits it
(:func:`toolkit.features.fit_and_transform`), and :func:`check_fit_feature_space` runs it
through the toolkit's own :func:`toolkit.features.fit_feature_space`, so a plugin that
passes the checks works in ``toolkit compare``. A check that does not apply to a plugin
raises ``unittest.SkipTest`` (pytest reports it as skipped), never passes silently.

The checks use small images (16 x 16 RGB, 80 of them, varying smoothly as a recording
does) and a database of 4 x 40 such frames, so that running them costs seconds, not
minutes.
"""

from __future__ import annotations

import inspect
import json
import pickle
import tempfile
import unittest
import warnings

import numpy as np
from sklearn.base import clone
from sklearn.exceptions import NotFittedError

from toolkit import FEATURES_GROUP
from toolkit.features import consecutive_pairs, fit_and_transform, fit_feature_space
from toolkit.features.state import extractor_state, join_state, restore_extractor, split_state
from toolkit.registry import discover
from toolkit.testing._common import bind_checks, heavy_imports_of, instance, run_checks
from toolkit.testing.fixtures import random_database

#: Libraries a plugin module must not import at module level (``toolkit plugins`` and
#: ``toolkit --help`` import every plugin module; these cost seconds or need a GPU stack).


def make_check_images(n: int = 80, size: int = 16, seed: int = 0) -> np.ndarray:
    """Smoothly varying test images: a 2-D latent path rendered through random patterns.

    Returns
    -------
    ndarray of shape (n, size, size, 3), uint8
    """
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 4 * np.pi, n)
    latent = np.stack([np.sin(t), np.cos(0.7 * t), np.sin(0.3 * t + 1)], axis=1)
    basis = rng.normal(size=(3, size, size, 3))
    img = 128 + 40 * np.tanh(np.tensordot(latent, basis, axes=(1, 0)))
    img += rng.normal(scale=3.0, size=img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def _clone(extractor):
    return clone(extractor)


def _n_out(extractor, default=None):
    n = extractor.get_params().get("n_components", default)
    return None if n is None else int(n)


def _raises(exc_types, fn, *, what: str):
    try:
        fn()
    except exc_types as e:
        return e
    except Exception as e:  # noqa: BLE001
        raise AssertionError(f"{what}: expected {[t.__name__ for t in exc_types]}, got "
                             f"{type(e).__name__}: {e}") from e
    raise AssertionError(f"{what}: no error was raised")


# --------------------------------------------------------------------------------------
# the checks


def check_name_and_version(extractor):
    # Guarantees: the class has a lower-case `name` (the name users type, and the prefix of
    # its column names) and a string `version` (part of the feature-space cache key).
    cls = type(extractor)
    name = getattr(cls, "name", None)
    assert isinstance(name, str) and name, f"{cls.__qualname__}.name must be a non-empty str"
    assert name == name.lower(), f"{cls.__qualname__}.name {name!r} must be lower case"
    version = getattr(cls, "version", None)
    assert isinstance(version, str) and version, \
        f"{cls.__qualname__}.version must be a non-empty str, got {version!r}"


def check_entry_point_name(extractor, entry_point_name=None):
    # Guarantees: the class's `name` equals the name of its entry point in the
    # `toolkit.features` group (given, or looked up among the installed plugins), so the
    # name in `toolkit plugins` is the name that `--features` accepts. Skipped when the
    # plugin is not installed and no entry-point name is given.
    cls = type(extractor)
    if entry_point_name is None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # other, broken plugins
            found = [n for n, info in discover(FEATURES_GROUP).items() if info.cls is cls]
        if not found:
            raise unittest.SkipTest(
                f"{cls.__qualname__} is not registered in the {FEATURES_GROUP!r} entry-point "
                "group and no entry_point_name was given")
        entry_point_name = found[0]
    name = getattr(cls, "name", None)
    assert name == entry_point_name, (
        f"{cls.__qualname__}.name is {name!r} but its entry point is named "
        f"{entry_point_name!r}; they must be equal")


def check_init_stores_params(extractor):
    # Guarantees: __init__ takes explicit keyword hyperparameters (no *args / **kwargs),
    # stores each unchanged under its own name, learns nothing (no attribute ending in
    # '_'), and get_params returns exactly them, so that clone() reproduces the extractor.
    cls = type(extractor)
    sig = inspect.signature(cls.__init__)
    params = [p for p in sig.parameters.values() if p.name != "self"]
    bad = [p.name for p in params if p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
    assert not bad, f"{cls.__qualname__}.__init__ must not take *args/**kwargs: {bad}"
    fresh = cls()
    learned = [a for a in vars(fresh) if a.endswith("_") and not a.startswith("_")]
    assert not learned, f"{cls.__qualname__}.__init__ sets learned attributes {learned}"
    got = fresh.get_params(deep=False)
    assert set(got) == {p.name for p in params}, (
        f"get_params() keys {sorted(got)} differ from the __init__ parameters "
        f"{sorted(p.name for p in params)}")
    for p in params:
        assert p.default is not p.empty, f"parameter {p.name!r} needs a default"
        assert getattr(fresh, p.name) is p.default, (
            f"__init__ must store {p.name!r} unchanged (got {getattr(fresh, p.name)!r}, "
            f"default {p.default!r})")
    theirs = _clone(extractor).get_params(deep=False)
    mine = extractor.get_params(deep=False)
    assert theirs.keys() == mine.keys() and all(theirs[k] is mine[k] or theirs[k] == mine[k]
                                                for k in mine), "clone() changed parameters"


def check_set_params_round_trip(extractor):
    # Guarantees: set_params(**get_params()) changes nothing and returns the extractor, and a
    # parameter set with set_params is what get_params then returns.
    ext = _clone(extractor)
    params = ext.get_params(deep=False)
    assert ext.set_params(**params) is ext, "set_params must return self"
    assert ext.get_params(deep=False) == params
    if "random_state" in params:
        ext.set_params(random_state=12345)
        assert ext.get_params()["random_state"] == 12345


def check_fit_returns_self(extractor):
    # Guarantees: fit(images) returns the extractor itself (so fit(...).transform(...) works).
    ext = _clone(extractor)
    assert ext.fit(make_check_images()) is ext, "fit(images) must return self"


def check_transform_before_fit_raises(extractor):
    # Guarantees: transform on an unfitted extractor raises scikit-learn's NotFittedError
    # (or a subclass), never returns garbage.
    ext = _clone(extractor)
    _raises((NotFittedError,), lambda: ext.transform(make_check_images(10)),
            what="transform before fit")


def check_output_shape_and_dtype(extractor):
    # Guarantees: transform, and fitting as the harness does (fit_transform where the
    # extractor has it), return float arrays of shape (n_samples, n_components), one row
    # per image, for the training images and for one single new image.
    images = make_check_images()
    ext = _clone(extractor)
    y = ext.fit(images).transform(images)
    n_out = _n_out(ext, y.shape[1] if np.ndim(y) == 2 else None)
    assert isinstance(y, np.ndarray), f"transform returned {type(y).__name__}, not ndarray"
    assert y.shape == (len(images), n_out), f"transform shape {y.shape}, expected " \
                                            f"{(len(images), n_out)}"
    assert np.issubdtype(y.dtype, np.floating), f"transform dtype {y.dtype} is not float"
    y2 = fit_and_transform(_clone(extractor), images)
    assert np.shape(y2) == (len(images), n_out), f"fit_transform shape {np.shape(y2)}"
    one = ext.transform(make_check_images(3, seed=7)[:1])
    assert np.shape(one) == (1, n_out), f"transform of one image has shape {np.shape(one)}"


def check_finite_output(extractor):
    # Guarantees: no NaN or infinity in the coordinates of training or new images.
    images = make_check_images()
    ext = _clone(extractor).fit(images[:60])
    for what, y in (("training", ext.transform(images[:60])),
                    ("new", ext.transform(images[60:]))):
        assert np.all(np.isfinite(y)), f"non-finite values in the features of {what} images"


def check_same_seed_same_output(extractor):
    # Guarantees: two extractors with the same parameters (the same random_state) fitted on
    # the same images give the same features: results are reproducible.
    images = make_check_images()
    params = {"random_state": 0} if "random_state" in extractor.get_params() else {}
    a = fit_and_transform(_clone(extractor).set_params(**params), images)
    b = fit_and_transform(_clone(extractor).set_params(**params), images)
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-9,
                               err_msg="same random_state, different features")


def check_pickle_round_trip(extractor):
    # Guarantees: a fitted extractor survives pickle in memory (parallel workers receive
    # it so): the copy has the same parameters and gives the same features. (Files are
    # never unpickled: the cache stores the state of check_state_round_trip.)
    images = make_check_images()
    ext = _clone(extractor).fit(images[:60])
    copy = pickle.loads(pickle.dumps(ext, protocol=pickle.HIGHEST_PROTOCOL))
    assert copy.get_params() == ext.get_params()
    np.testing.assert_allclose(copy.transform(images[60:]), ext.transform(images[60:]),
                               rtol=1e-9, atol=1e-12, err_msg="pickled copy differs")


def check_state_round_trip(extractor):
    # Guarantees: where the extractor declares its fitted state as arrays and JSON values
    # (get_state(), toolkit.features.state), that state survives the way the feature-space
    # cache stores it (arrays as they are, the rest through JSON text) and set_state() on
    # a fresh instance gives an extractor that maps new images as the fitted one does. An
    # extractor whose get_state() returns None is skipped: a cached space refits it.
    images = make_check_images()
    ext = _clone(extractor).fit(images[:60])
    state = extractor_state(ext)
    if state is None:
        raise unittest.SkipTest(f"{type(ext).__qualname__} declares no array state "
                                "(get_state() is None); a cached space refits it")
    arrays, rest = split_state(state)
    assert all(a.dtype != object for a in arrays.values()), "object arrays in the state"
    rest = json.loads(json.dumps(rest, allow_nan=False))
    copy = restore_extractor(type(ext), ext.get_params(deep=False), join_state(arrays, rest))
    assert copy.get_params() == ext.get_params()
    np.testing.assert_allclose(copy.transform(images[60:]), ext.transform(images[60:]),
                               rtol=1e-9, atol=1e-12,
                               err_msg="the extractor restored from its state differs")


def check_transform_new_images(extractor):
    # Guarantees: images not seen in fit (held-out sequences, ingested frames) are mapped
    # out of sample, close to where similar training images are.
    images = make_check_images()
    train, new = images[::2], images[1::2]
    ext = _clone(extractor).fit(train)
    y_train, y_new = ext.transform(train), ext.transform(new)
    assert y_new.shape == (len(new), y_train.shape[1])
    # every new image is a neighbour in time of two training images: its features must be
    # nearer to theirs than the typical distance between two training images
    near = np.linalg.norm(y_new - y_train[: len(y_new)], axis=1)
    spread = np.linalg.norm(y_train[:, None] - y_train[None], axis=2)
    assert np.median(near) < np.median(spread), (
        "new images land far from their nearest training images: median distance "
        f"{np.median(near):.3g} vs median training spread {np.median(spread):.3g}")


def check_rejects_bad_images(extractor):
    # Guarantees: fit refuses what is not a uint8 (n, h, w, 3) array with a ValueError or
    # TypeError (not a crash deep inside a library), and transform refuses images of
    # another size than those it was fitted on.
    images = make_check_images(40)
    bad = {
        "float images": images.astype(np.float64) / 255,
        "grey images (n, h, w)": images[..., 0],
        "RGBA images": np.concatenate([images, images[..., :1]], axis=-1),
        "no images": images[:0],
    }
    for what, x in bad.items():
        _raises((ValueError, TypeError), lambda x=x: _clone(extractor).fit(x),
                what=f"fit on {what}")
    ext = _clone(extractor).fit(images)
    bigger = np.repeat(np.repeat(images[:5], 2, axis=1), 2, axis=2)
    _raises((ValueError, TypeError), lambda: ext.transform(bigger),
            what="transform of images larger than the fitted ones")


def check_fit_does_not_modify_input(extractor):
    # Guarantees: fit and transform leave the caller's images untouched (the database
    # arrays are passed in directly).
    images = make_check_images()
    before = images.copy()
    ext = _clone(extractor).fit(images)
    ext.transform(images)
    assert np.array_equal(images, before), "fit or transform modified its input images"


def check_transform_is_deterministic(extractor):
    # Guarantees: transforming the same images twice gives the same features (transform
    # has no hidden state or randomness).
    images = make_check_images()
    ext = _clone(extractor).fit(images[:60])
    np.testing.assert_allclose(ext.transform(images[60:]), ext.transform(images[60:]),
                               rtol=1e-9, atol=1e-12, err_msg="transform is not repeatable")


def check_module_imports_no_heavy_library(extractor):
    # Guarantees: importing the plugin's module imports none of HEAVY_MODULES (they are
    # imported inside the methods that need them), so listing plugins and `toolkit --help`
    # stay fast and work without the optional dependencies.
    module = type(extractor).__module__
    if module == "__main__":
        raise unittest.SkipTest(f"{type(extractor).__qualname__} is defined in __main__, "
                                "which another process cannot import")
    heavy = heavy_imports_of(module)
    assert not heavy, f"importing {module} imports {heavy}; import them inside the methods"


def check_fit_feature_space(extractor):
    # Guarantees: the toolkit's own fit_feature_space (what `toolkit compare`, `train` and
    # `features fit` call) builds the extractor from its parameters, fits it on the
    # training sequences of a small database, maps the held-out sequence out of sample and
    # scales the result. The space has one row of n_components + 2 finite, scaled numbers
    # per sample; the training rows (from the fit) agree with the out-of-sample map of the
    # same images to within a natural frame step; its cached copy (arrays and JSON) is read
    # back with the same features, and the cached extractor (restored from its state, or
    # refitted) maps new images as the fresh one does.
    db = random_database(n_sequences=4, frames=40, size=16, seed=3)
    held_out = (3,)
    with tempfile.TemporaryDirectory(prefix="toolkit-check-") as folder:
        space = fit_feature_space(db, _clone(extractor), exclude_os=held_out,
                                  cache_dir=folder, progress=False)
        again = fit_feature_space(db, _clone(extractor), exclude_os=held_out,
                                  cache_dir=folder, progress=False)
    n_out = _n_out(extractor, space.n_components)
    assert space.features.shape == (len(db), n_out + 2), (
        f"feature space shape {space.features.shape}, expected {(len(db), n_out + 2)}")
    assert np.all(np.isfinite(space.features)), "non-finite values in the feature space"
    name = type(extractor).name
    assert space.column_names == [f"{name}{k}" for k in range(n_out)] + \
        ["mouth_height", "mouth_width"], f"column names {space.column_names}"
    np.testing.assert_array_equal(space.train_mask, ~np.isin(db.os, held_out))
    i, j = consecutive_pairs(db.os, db.fn, space.train_mask)
    step = np.median(np.linalg.norm(space.features[i] - space.features[j], axis=1))
    assert abs(step - 1) < 1e-6, f"median consecutive training step {step}, not 1"
    # the fit's own rows may differ from the out-of-sample map (LLE and UMAP place the
    # training images themselves), but by less than one natural frame step (the median
    # consecutive step, 1 here), or held-out frames would not be comparable with the
    # candidates; rows in another order, or another space, fail this
    train = np.flatnonzero(space.train_mask)
    own = space.transform(db.images[train], db.geometry[train])
    near = np.median(np.linalg.norm(own - space.features[train], axis=1))
    assert near < 1, (
        "the training rows of the fit lie far from the transform of the same images: "
        f"median distance {near:.3g} natural frame steps; fit_transform must return the "
        "rows of its input images, in order, in the space that transform maps to")
    assert again.cache_hit, "the second fit_feature_space did not read the cached space"
    np.testing.assert_array_equal(again.features, space.features,
                                  err_msg="the cached space has other features")
    test = db.os == held_out[0]
    np.testing.assert_allclose(
        again.transform(db.images[test], db.geometry[test]), space.features[test],
        rtol=1e-6, atol=1e-9,
        err_msg="the cached extractor maps the held-out images elsewhere than the fit did")


#: Every check, in the order they run (cheap API checks first).
CHECKS = (
    check_name_and_version,
    check_entry_point_name,
    check_init_stores_params,
    check_set_params_round_trip,
    check_transform_before_fit_raises,
    check_module_imports_no_heavy_library,
    check_fit_returns_self,
    check_output_shape_and_dtype,
    check_finite_output,
    check_same_seed_same_output,
    check_pickle_round_trip,
    check_state_round_trip,
    check_transform_new_images,
    check_rejects_bad_images,
    check_fit_does_not_modify_input,
    check_transform_is_deterministic,
    check_fit_feature_space,
)



def feature_checks(extractor, entry_point_name=None):
    """Yield every check bound to ``extractor``, as ``functools.partial`` objects.

    Parameters
    ----------
    extractor : FeatureExtractor instance or class
        A class is instantiated with its defaults. Each check works on a clone.
    entry_point_name : str, optional
        The name the plugin is registered under (default: looked up among the installed
        plugins; ``check_entry_point_name`` skips when it is not installed).

    Yields
    ------
    functools.partial
        Call with no arguments; ``check.func.__name__`` is the check's name. A check that
        does not apply raises ``unittest.SkipTest``.
    """
    yield from bind_checks(CHECKS, instance(extractor), check_entry_point_name, entry_point_name)


def check_feature_extractor(extractor_or_class, entry_point_name=None, *,
                            expected_failed_checks=None, on_skip="warn") -> list[str]:
    """Run every conformance check on a feature extractor and report all failures together.

    Parameters
    ----------
    extractor_or_class : feature extractor instance or class
        A class is instantiated with its defaults.
    entry_point_name : str, optional
        The name the plugin is registered under (default: looked up among the installed
        plugins; when it is not installed, ``check_entry_point_name`` is skipped).
    expected_failed_checks : dict of {check name: reason}, optional
        Checks that are known to fail; they are run, and their failure is not an error.
    on_skip : {'warn', None}, default 'warn'
        'warn': a ``sklearn.exceptions.SkipTestWarning`` names each check that did not
        apply, with the reason; None: skip silently.

    Returns
    -------
    list of str
        Names of the checks that passed (skipped checks are not among them).

    Raises
    ------
    ValueError
        If ``expected_failed_checks`` names a check that does not exist.
    AssertionError
        Listing every unexpected failure, with its message.
    """
    results = run_checks(feature_checks(extractor_or_class, entry_point_name),
                         type(instance(extractor_or_class)).__name__, expected_failed_checks,
                         on_skip=on_skip)
    return [r.name for r in results if r.status == "passed"]
