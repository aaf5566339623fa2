"""A fitted extractor's state as numpy arrays and JSON values, never as code.

The feature-space cache (:func:`~toolkit.features.fit_feature_space`) stores a fitted
extractor this way, so that reading a cache file can only ever give back numbers and text:
nothing in a file is unpickled or run. The contract (public, for plugin authors):

``get_state()``
    The fitted state as a dict ``{name: value}`` where every value is a numpy array of a
    plain dtype (numbers, bools, fixed-width strings; never ``object``), a numpy scalar, or
    a JSON value (None, bool, int, float, str, and lists, tuples and str-keyed dicts of
    those). Return None when the fitted object cannot be described so (it holds a fitted
    third-party object, a network): the cache then keeps the features, the scaling, the key
    and the parameters only, and an out-of-sample ``transform`` of a space read back from
    the cache refits the extractor on the same training images first.
``set_state(state)``
    Called on a fresh instance made from the hyperparameters, with what ``get_state``
    returned (arrays come back as arrays, tuples as tuples); it makes the instance fitted
    and returns it.

:class:`~toolkit.features.FeatureExtractor` implements both generically: the state is every
instance attribute that is not a hyperparameter (``mean_``, ``components_``,
``image_shape_``), and it is None when any of them is not an array or a JSON value. A plugin
whose fitted object is rebuilt from arrays (a network from its weights) overrides the pair.
An extractor without the methods (any scikit-learn style transformer) gets the same generic
treatment through :func:`extractor_state` and :func:`restore_extractor`.
"""

from __future__ import annotations

import json
import math

import numpy as np

__all__ = ["StateError", "decode_json", "encode_json", "extractor_state", "generic_state",
           "restore_extractor", "split_state", "join_state"]


class StateError(ValueError):
    """A value that is not an array or a JSON value, or a malformed stored state."""


# --------------------------------------------------------------------------------------
# JSON values with tuples and numpy scalars kept apart from lists and floats

_TUPLE, _NUMPY, _DICT = "__tuple__", "__numpy__", "__dict__"


def encode_json(value, what: str = "value"):
    """``value`` as plain JSON data, with tuples and numpy scalars marked so that
    :func:`decode_json` gives back the same types. Raises :class:`StateError` for anything
    else (a class instance, a function, an object array)."""
    if isinstance(value, np.generic) and not isinstance(value, np.str_):
        # before float: np.float64 is a float, and would come back as one
        if value.dtype.kind not in "biufS":
            raise StateError(f"{what}: a numpy {value.dtype} scalar is not stored")
        return {_NUMPY: value.dtype.str, "value": _scalar_json(value)}
    if value is None or isinstance(value, (bool, str)):
        return str(value) if isinstance(value, np.str_) else value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        return value if math.isfinite(value) else {_NUMPY: "float", "value": repr(value)}
    if isinstance(value, tuple):
        return {_TUPLE: [encode_json(v, what) for v in value]}
    if isinstance(value, list):
        return [encode_json(v, what) for v in value]
    if isinstance(value, dict):
        if not all(isinstance(k, str) for k in value):
            raise StateError(f"{what}: a dict with keys that are not strings")
        return {_DICT: {k: encode_json(v, f"{what}[{k!r}]") for k, v in value.items()}}
    raise StateError(f"{what}: a {type(value).__qualname__} is neither an array nor a JSON "
                     "value")


def _scalar_json(value):
    if value.dtype.kind == "S":
        return value.decode("latin-1")
    item = value.item()
    return repr(item) if isinstance(item, float) and not math.isfinite(item) else item


def decode_json(data, what: str = "value"):
    """The value :func:`encode_json` encoded. Raises :class:`StateError` on anything a
    well-formed encoding cannot contain."""
    if data is None or isinstance(data, (bool, str, int, float)):
        return data
    if isinstance(data, list):
        return [decode_json(v, what) for v in data]
    if isinstance(data, dict):
        if set(data) == {_TUPLE} and isinstance(data[_TUPLE], list):
            return tuple(decode_json(v, what) for v in data[_TUPLE])
        if set(data) == {_DICT} and isinstance(data[_DICT], dict):
            return {str(k): decode_json(v, what) for k, v in data[_DICT].items()}
        if set(data) == {_NUMPY, "value"} and isinstance(data[_NUMPY], str):
            kind, v = data[_NUMPY], data["value"]
            try:
                if kind == "float":
                    return float(v)
                dtype = np.dtype(kind)
                if dtype.kind not in "biufSU":
                    raise TypeError(f"dtype {kind}")
                if dtype.kind == "S":
                    return np.bytes_(str(v).encode("latin-1"))
                return dtype.type(float(v) if isinstance(v, str) else v)
            except (TypeError, ValueError) as e:
                raise StateError(f"{what}: bad numpy scalar {data!r} ({e})") from None
    raise StateError(f"{what}: {type(data).__name__} {str(data)[:60]!r} is not part of a "
                     "stored state")


# --------------------------------------------------------------------------------------
# extractor state


def _hyperparameters(extractor) -> set:
    get_params = getattr(extractor, "get_params", None)
    if callable(get_params):
        try:
            return set(get_params(deep=False))
        except TypeError:
            return set(get_params())
    return set()


def _storable(value, what: str) -> bool:
    if isinstance(value, np.ndarray):
        return value.dtype.kind in "biufcSU"
    try:
        encode_json(value, what)
    except StateError:
        return False
    return True


def generic_state(extractor) -> dict | None:
    """Every instance attribute of ``extractor`` that is not a hyperparameter, or None when
    one of them is neither an array nor a JSON value (or it has none: it is not fitted)."""
    params = _hyperparameters(extractor)
    try:
        attrs = vars(extractor)
    except TypeError:
        return None
    state = {k: v for k, v in attrs.items() if k not in params}
    if not state:
        return None
    for k, v in state.items():
        if not k.isidentifier() or k.startswith("__") or not _storable(v, k):
            return None
    return state


def extractor_state(extractor) -> dict | None:
    """The fitted state of ``extractor`` by its ``get_state()`` (the generic one when it
    has none); None when it cannot be stored as arrays and JSON.

    Raises
    ------
    StateError
        When ``get_state()`` returns something that is not a dict of arrays and JSON values.
    """
    get_state = getattr(extractor, "get_state", None)
    state = get_state() if callable(get_state) else generic_state(extractor)
    if state is None:
        return None
    if not isinstance(state, dict) or not all(isinstance(k, str) for k in state):
        raise StateError(f"{type(extractor).__qualname__}.get_state() returned "
                         f"{type(state).__name__}; it must return a dict with str keys or None")
    for k, v in state.items():
        if not _storable(v, k):
            kind = type(v).__qualname__ + (" of dtype object" if isinstance(v, np.ndarray)
                                            else "")
            raise StateError(f"{type(extractor).__qualname__}.get_state()[{k!r}] is a {kind}; "
                             "state values must be arrays of numbers or JSON values")
    return state


def restore_extractor(cls, params: dict, state: dict):
    """A fitted instance of ``cls``: ``cls(**params)``, then its ``set_state(state)`` (or
    the generic one: each name set as an attribute)."""
    ext = cls(**params)
    set_state = getattr(ext, "set_state", None)
    if callable(set_state):
        out = set_state(state)
        return ext if out is None else out
    for k, v in state.items():
        if not k.isidentifier() or k.startswith("__"):
            raise StateError(f"state name {k!r} is not an attribute name")
        setattr(ext, k, v)
    return ext


def split_state(state: dict, prefix: str = "state.") -> tuple[dict, dict]:
    """A state as ``(arrays, json_data)``: arrays (numpy scalars as 0-d arrays) under
    ``prefix + name``, the rest JSON-encoded; :func:`join_state` undoes it."""
    arrays, rest = {}, {}
    for k, v in state.items():
        if isinstance(v, np.ndarray):
            arrays[prefix + k] = v
        else:
            rest[k] = encode_json(v, k)
    return arrays, rest


def join_state(arrays: dict, rest: dict, prefix: str = "state.") -> dict:
    """The state :func:`split_state` split (``arrays`` keyed with ``prefix``)."""
    state = {k[len(prefix):]: np.asarray(v) for k, v in arrays.items() if k.startswith(prefix)}
    if not isinstance(rest, dict):
        raise StateError("stored state is not an object")
    for k, v in rest.items():
        state[str(k)] = decode_json(v, k)
    return state


def dumps(data) -> bytes:
    """JSON bytes (UTF-8) of already-encoded data."""
    return json.dumps(data, sort_keys=True, allow_nan=False).encode("utf-8")
