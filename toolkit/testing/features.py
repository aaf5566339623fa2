"""Conformance checks for feature-space plugins, modelled on scikit-learn's ``check_estimator``.

Every guarantee a :class:`~toolkit.features.FeatureExtractor` plugin must keep is one
``check_*`` function here, which starts from a clone of the extractor and opens with a
comment stating what it guarantees. :func:`feature_checks` yields them bound to one
extractor (``functools.partial``; call it with no arguments), :func:`check_feature_extractor`
runs them all, and :func:`toolkit.testing.parametrize_with_checks` makes one pytest test of
each. A plugin need not inherit from ``FeatureExtractor`` to pass, only keep the contract.

The checks use small images (16 x 16 RGB, 80 of them, varying smoothly as a recording
does), so that running them costs seconds, not minutes.
"""

from __future__ import annotations

import functools
import inspect
import json
import os
import pickle
import subprocess
import sys

import numpy as np

#: Libraries a plugin module must not import at module level (``toolkit plugins`` and
#: ``toolkit --help`` import every plugin module; these cost seconds or need a GPU stack).
HEAVY_MODULES = ("torch", "tensorflow", "jax", "umap", "numba", "pynndescent", "matplotlib",
                 "cv2", "h5py", "av", "skimage")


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
    from sklearn.base import clone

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


def check_entry_point_name(extractor, entry_point_name=None):
    # Guarantees: the class has a lower-case `name` equal to its entry-point name (the name
    # users type) and a string `version` (part of the feature-space cache key).
    cls = type(_clone(extractor))
    name = getattr(cls, "name", None)
    assert isinstance(name, str) and name, f"{cls.__qualname__}.name must be a non-empty str"
    assert name == name.lower(), f"{cls.__qualname__}.name {name!r} must be lower case"
    version = getattr(cls, "version", None)
    assert isinstance(version, str) and version, \
        f"{cls.__qualname__}.version must be a non-empty str, got {version!r}"
    if entry_point_name is None:
        import warnings

        from toolkit import FEATURES_GROUP
        from toolkit.registry import discover

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            found = [n for n, info in discover(FEATURES_GROUP).items() if info.cls is cls]
        entry_point_name = found[0] if found else None
    if entry_point_name is not None:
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
    from sklearn.exceptions import NotFittedError

    ext = _clone(extractor)
    _raises((NotFittedError,), lambda: ext.transform(make_check_images(10)),
            what="transform before fit")


def check_output_shape_and_dtype(extractor):
    # Guarantees: transform and fit_transform return float arrays of shape
    # (n_samples, n_components), one row per image, for the training images and for one
    # single new image.
    images = make_check_images()
    ext = _clone(extractor)
    y = ext.fit(images).transform(images)
    n_out = _n_out(ext, y.shape[1] if np.ndim(y) == 2 else None)
    assert isinstance(y, np.ndarray), f"transform returned {type(y).__name__}, not ndarray"
    assert y.shape == (len(images), n_out), f"transform shape {y.shape}, expected " \
                                            f"{(len(images), n_out)}"
    assert np.issubdtype(y.dtype, np.floating), f"transform dtype {y.dtype} is not float"
    y2 = _clone(extractor).fit_transform(images)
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
    a = _clone(extractor).set_params(**params).fit_transform(images)
    b = _clone(extractor).set_params(**params).fit_transform(images)
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-9,
                               err_msg="same random_state, different features")


def check_pickle_round_trip(extractor):
    # Guarantees: a fitted extractor survives pickle (the feature-space cache stores it):
    # the copy has the same parameters and gives the same features.
    images = make_check_images()
    ext = _clone(extractor).fit(images[:60])
    copy = pickle.loads(pickle.dumps(ext, protocol=pickle.HIGHEST_PROTOCOL))
    assert copy.get_params() == ext.get_params()
    np.testing.assert_allclose(copy.transform(images[60:]), ext.transform(images[60:]),
                               rtol=1e-9, atol=1e-12, err_msg="pickled copy differs")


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
    code = ("import json, sys; import importlib; importlib.import_module(%r); "
            "print(json.dumps([m for m in %r if m in sys.modules]))" % (module, HEAVY_MODULES))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([p for p in sys.path if p]
                                        + [env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, timeout=120)
    assert out.returncode == 0, f"importing {module} failed: {out.stderr.strip()[-500:]}"
    heavy = json.loads(out.stdout.strip().splitlines()[-1])
    assert not heavy, f"importing {module} imports {heavy}; import them inside the methods"


#: Every check, in the order they run (cheap API checks first).
CHECKS = (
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
    check_transform_new_images,
    check_rejects_bad_images,
    check_fit_does_not_modify_input,
    check_transform_is_deterministic,
)


def _instance(extractor_or_class):
    return extractor_or_class() if isinstance(extractor_or_class, type) else extractor_or_class


def feature_checks(extractor, entry_point_name=None):
    """Yield every check bound to ``extractor``, as ``functools.partial`` objects.

    Parameters
    ----------
    extractor : FeatureExtractor instance or class
        A class is instantiated with its defaults. Each check works on a clone.
    entry_point_name : str, optional
        The name the plugin is registered under (default: looked up in the registry).

    Yields
    ------
    functools.partial
        Call with no arguments; ``check.func.__name__`` is the check's name.
    """
    extractor = _instance(extractor)
    for check in CHECKS:
        if check is check_entry_point_name:
            yield functools.partial(check, extractor, entry_point_name=entry_point_name)
        else:
            yield functools.partial(check, extractor)


def check_name(check) -> str:
    """The name of a check yielded by :func:`feature_checks` (its function's name)."""
    return getattr(check, "func", check).__name__


def check_feature_extractor(extractor_or_class, entry_point_name=None, *,
                            expected_failed_checks=None) -> list[str]:
    """Run every conformance check on a feature extractor.

    Parameters
    ----------
    extractor_or_class : FeatureExtractor instance or class
    entry_point_name : str, optional
    expected_failed_checks : dict of {check name: reason}, optional
        Checks that are known to fail; they are run, and their failure is not an error.

    Returns
    -------
    list of str
        Names of the checks that passed.

    Raises
    ------
    AssertionError
        Listing every unexpected failure, with its message.
    """
    expected = dict(expected_failed_checks or {})
    passed, failed = [], []
    for check in feature_checks(extractor_or_class, entry_point_name):
        name = check_name(check)
        try:
            check()
        except Exception as e:  # noqa: BLE001 - collect every failure, report them together
            if name not in expected:
                failed.append(f"{name}: {type(e).__name__}: {e}")
        else:
            passed.append(name)
    if failed:
        raise AssertionError(f"{type(_instance(extractor_or_class)).__name__} fails "
                             f"{len(failed)} conformance check(s):\n  " + "\n  ".join(failed))
    return passed
