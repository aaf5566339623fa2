"""No code runs from a data file: the feature-space cache is arrays and JSON, read with
``allow_pickle=False``; a planted pickle is ignored with a warning and nothing runs."""

from __future__ import annotations

import io
import json
import pickle
import warnings
import zipfile

import numpy as np
import pytest
from toolkit_plugins.lle import LLEFeatures
from toolkit_plugins.pca import PCAFeatures

from toolkit.features import FeatureExtractor, fit_feature_space
from toolkit.features.state import (
    StateError,
    decode_json,
    encode_json,
    extractor_state,
    generic_state,
    join_state,
    restore_extractor,
    split_state,
)
from toolkit.testing import random_database


@pytest.fixture
def db():
    return random_database(n_sequences=4, frames=40, size=16)


class _Payload:
    """Unpickling this creates ``marker`` (as any code in a pickle could)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _evil(marker) -> bytes:
    data = pickle.dumps(("0" * 64, _Payload(marker)))
    probe = marker.with_name("probe")
    pickle.loads(pickle.dumps(_Payload(probe)))  # the payload is live: it does run code
    assert probe.exists()
    probe.unlink()
    return data


def test_a_planted_pickle_under_the_cache_name_is_ignored_and_runs_nothing(db, tmp_path):
    cache = tmp_path / "cache"
    first = fit_feature_space(db, "pca", exclude_os=(3,), cache_dir=cache)
    path = first.cache_path
    marker = tmp_path / "marker"
    with open(path, "wb") as f:
        f.write(_evil(marker))
    with pytest.warns(RuntimeWarning, match="ignoring unreadable feature-space cache file.*"
                                            "a pickle, never loaded"):
        again = fit_feature_space(db, "pca", exclude_os=(3,), cache_dir=cache)
    assert not marker.exists()
    assert not again.cache_hit  # fitted again, and the cache file rewritten
    np.testing.assert_allclose(again.features, first.features)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert fit_feature_space(db, "pca", exclude_os=(3,), cache_dir=cache).cache_hit


def test_a_pickle_under_the_old_cache_name_is_never_loaded(db, tmp_path):
    first = fit_feature_space(db, "pca", cache_dir=tmp_path)
    marker = tmp_path / "marker"
    legacy = tmp_path / (first.cache_path.rsplit("/", 1)[1][:-4] + ".pkl")
    legacy.write_bytes(_evil(marker))
    with pytest.warns(RuntimeWarning, match=r"ignoring .*\.pkl: feature-space cache files in "
                                            "the old pickle format are never loaded"):
        again = fit_feature_space(db, "pca", cache_dir=tmp_path)
    assert again.cache_hit  # the arrays file is still good
    assert not marker.exists()


def test_an_npz_holding_a_pickled_object_array_is_ignored_and_runs_nothing(db, tmp_path):
    first = fit_feature_space(db, "pca", cache_dir=tmp_path)
    marker = tmp_path / "marker"
    with np.load(first.cache_path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["state.mean_"] = np.array([_Payload(marker)], dtype=object)
    buf = io.BytesIO()
    np.savez(buf, **arrays)  # numpy pickles object arrays into the archive
    with zipfile.ZipFile(io.BytesIO(buf.getvalue())) as zf:
        assert b"marker" in zf.read("state.mean_.npy")
    with open(first.cache_path, "wb") as f:
        f.write(buf.getvalue())
    with pytest.warns(RuntimeWarning, match="ignoring unreadable feature-space cache file.*"
                                            "Object arrays cannot be loaded"):
        again = fit_feature_space(db, "pca", cache_dir=tmp_path)
    assert not marker.exists() and not again.cache_hit


@pytest.mark.parametrize("damage", ["rows", "nan", "mask", "names", "scale", "no_meta"])
def test_a_cache_file_with_wrong_arrays_is_refused(db, tmp_path, damage):
    first = fit_feature_space(db, "pca", exclude_os=(3,), cache_dir=tmp_path)
    with np.load(first.cache_path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(arrays["meta"].tobytes())
    if damage == "rows":
        arrays["features"] = arrays["features"][:-1]
    elif damage == "nan":
        arrays["features"][0, 0] = np.nan
    elif damage == "mask":
        arrays["train_mask"] = ~arrays["train_mask"]
    elif damage == "names":
        meta["column_names"] = meta["column_names"][:-1]
    elif damage == "scale":
        meta["scale_total"] = -1.0
    else:
        del arrays["meta"]
    if damage != "no_meta":
        arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    with open(first.cache_path, "wb") as f:
        np.savez(f, **arrays)
    with pytest.warns(RuntimeWarning, match="ignoring unreadable feature-space cache file"):
        again = fit_feature_space(db, "pca", exclude_os=(3,), cache_dir=tmp_path)
    assert not again.cache_hit
    np.testing.assert_allclose(again.features, first.features)


def test_the_cache_file_holds_arrays_and_json_only(db, tmp_path):
    space = fit_feature_space(db, "pca", exclude_os=(3,), cache_dir=tmp_path)
    with np.load(space.cache_path, allow_pickle=False) as z:
        files = sorted(z.files)
        meta = json.loads(z["meta"].tobytes())
        assert all(z[k].dtype != object for k in files)
    assert {"features", "train_mask", "meta", "state.mean_", "state.components_"} <= set(files)
    assert meta["key"].startswith(space.cache_path.rsplit("-", 1)[1][:24])
    assert meta["params"]["n_components"] == 12 and meta["exclude_os"] == [3]
    assert meta["column_names"] == space.column_names
    assert meta["scale_total"] == space.scale_total


def test_a_cached_pca_space_restores_its_extractor_from_arrays(db, tmp_path):
    first = fit_feature_space(db, "pca", exclude_os=(3,), cache_dir=tmp_path)
    again = fit_feature_space(db, "pca", exclude_os=(3,), cache_dir=tmp_path)
    assert again.cache_hit and isinstance(again.extractor, PCAFeatures)
    np.testing.assert_array_equal(again.extractor.components_, first.extractor.components_)
    assert again.extractor.image_shape_ == (16, 16, 3)  # a tuple again, not a list
    test = db.os == 3
    np.testing.assert_allclose(again.transform(db.images[test], db.geometry[test]),
                               first.features[test], rtol=1e-9, atol=1e-12)


def test_a_cached_space_without_array_state_refits_once_for_transform(db, tmp_path,
                                                                      monkeypatch):
    params = {"n_components": 2, "n_neighbors": 6}
    first = fit_feature_space(db, "lle", params, exclude_os=(3,), cache_dir=tmp_path)
    assert extractor_state(first.extractor) is None  # LLE keeps a fitted NearestNeighbors
    with np.load(first.cache_path, allow_pickle=False) as z:
        assert not [k for k in z.files if k.startswith("state.")]
    again = fit_feature_space(db, "lle", params, exclude_os=(3,), cache_dir=tmp_path)
    assert again.cache_hit and again.extractor is None
    np.testing.assert_array_equal(again.features, first.features)
    fits = []
    real = LLEFeatures._fit
    monkeypatch.setattr(LLEFeatures, "_fit", lambda self, x: fits.append(len(x)) or real(self, x))
    test = db.os == 3
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the refit reproduces the cached training rows
        y = again.transform(db.images[test], db.geometry[test])
        again.transform(db.images[:3], db.geometry[:3])
    assert fits == [int((~test).sum())]  # one refit, on the training images only
    np.testing.assert_allclose(y, first.features[test], rtol=1e-6, atol=1e-9)


def test_a_refit_that_does_not_reproduce_the_cache_warns(db, tmp_path, monkeypatch):
    params = {"n_components": 2, "n_neighbors": 6}
    fit_feature_space(db, "lle", params, cache_dir=tmp_path)
    again = fit_feature_space(db, "lle", params, cache_dir=tmp_path)
    again.features = again.features + 0.5
    with pytest.warns(RuntimeWarning, match="not deterministic"):
        again.fitted_extractor()


class _Opaque(FeatureExtractor):
    name = "opaque"

    def __init__(self, n_components=2):
        self.n_components = n_components

    def _fit(self, images):
        self.model_ = object()  # neither an array nor a JSON value
        self.mean_ = images.reshape(len(images), -1).mean(0)
        return self

    def _transform(self, images):
        x = images.reshape(len(images), -1) - self.mean_
        return x[:, :self.n_components]


def test_generic_state_is_none_when_an_attribute_is_not_storable():
    images = random_database(n_sequences=1, frames=10, size=8).images
    ext = _Opaque().fit(images)
    assert ext.get_state() is None and generic_state(ext) is None
    assert _Opaque().get_state() is None  # not fitted: nothing to store
    del ext.model_
    state = ext.get_state()
    assert sorted(state) == ["image_shape_", "mean_"]
    arrays, rest = split_state(state)
    back = restore_extractor(_Opaque, {"n_components": 2},
                             join_state(arrays, json.loads(json.dumps(rest))))
    np.testing.assert_array_equal(back.transform(images), ext.transform(images))


def test_json_state_values_keep_their_types():
    value = {"t": (1, 2.5, "x"), "l": [1, [2, (3,)]], "f": np.float32(0.25), "i": np.int64(7),
             "b": np.bool_(True), "n": None, "inf": float("inf"), "s": "text"}
    back = decode_json(json.loads(json.dumps(encode_json(value))))
    assert back == value
    assert type(back["t"]) is tuple and type(back["l"][1][1]) is tuple
    assert type(back["f"]) is np.float32 and type(back["i"]) is np.int64
    for bad in (object(), {1: 2}, np.array([1], dtype=object), len):
        with pytest.raises(StateError):
            encode_json(bad)
    for bad in ({"__numpy__": "O", "value": 1}, {"x": 1}, {"__tuple__": 3}):
        with pytest.raises(StateError):
            decode_json(bad)


def test_a_get_state_returning_objects_is_refused():
    class Bad(PCAFeatures):
        def get_state(self):
            return {"x": np.array([object()], dtype=object)}

    with pytest.raises(StateError, match=r"get_state\(\)\['x'\].*dtype object"):
        extractor_state(Bad())


# --- every other file the toolkit reads back: parsers, never unpickling ------------------


def test_train_evaluations_are_parsed_and_a_planted_pickle_line_runs_nothing(tmp_path):
    from toolkit.evaluation.results import read_evaluations

    marker = tmp_path / "marker"
    scores = {"lip": 1.5, "smooth": 0.2, "jumps_per_s": 3.0, "mean_run": 4}
    good = {"ident": "abc", "key": "k1", "tag": "grid", "params": {},
            "per_sequence": {"seq001": scores}}
    other = dict(good, ident="zzz", key="k9")
    store = tmp_path / "evaluations.jsonl"
    store.write_bytes(b"\n".join([
        json.dumps(good).encode(), _evil(marker), json.dumps([1, 2]).encode(),
        json.dumps(dict(good, key="k2", per_sequence={"s": {"lip": "x"}})).encode(),
        json.dumps(other).encode(), b'{"ident": "abc", "key": "k3", "per_seq',  # cut short
        # a selected path's digest is kept; anything else in its place is not a record
        json.dumps(dict(good, key="k4", per_sequence={"s": dict(scores, path="0123456789abcdef")})
                   ).encode(),
        json.dumps(dict(good, key="k5", per_sequence={"s": dict(scores, path="../../x")})).encode(),
    ]))
    with pytest.warns(RuntimeWarning, match=r"ignored 4 line\(s\) that are not train "
                                            "evaluation records"):
        done, tags = read_evaluations(store, "abc")
    assert done == {"k1": {"seq001": scores}, "k4": {"s": dict(scores, path="0123456789abcdef")}}
    assert tags == {"k1": "grid", "k4": "grid"}
    assert not marker.exists()
    assert read_evaluations(tmp_path / "none.jsonl", "abc") == ({}, {})


@pytest.mark.parametrize("protocol", [0, pickle.HIGHEST_PROTOCOL])
def test_a_results_file_that_is_a_pickle_is_refused_and_runs_nothing(tmp_path, protocol):
    from toolkit.errors import ToolkitError
    from toolkit.evaluation.results import load_results

    marker = tmp_path / "marker"
    _evil(marker)
    path = tmp_path / "results.json"
    path.write_bytes(pickle.dumps(_Payload(marker), protocol=protocol))
    with pytest.raises(ToolkitError, match=r"results.json: not a JSON results file"):
        load_results(path)
    path.write_text("[1, 2]")
    with pytest.raises(ToolkitError, match=r"not a toolkit results file \(a JSON list"):
        load_results(path)
    assert not marker.exists()


def test_no_module_unpickles_or_evaluates_what_it_reads():
    # a static guard: the ways Python turns file contents into running code
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    risky = re.compile(r"pickle\.loads?\(|joblib\.load\(|dill\.|cloudpickle\.loads?\(|"
                       r"marshal\.loads?\(|shelve\.open\(|yaml\.load\(|"
                       r"allow_pickle\s*=\s*True|"
                       r"torch\.load\((?![^)]*weights_only\s*=\s*True)|"
                       r"(?<![.\w])eval\(|(?<![.\w])exec\(")
    found = []
    for folder in ("toolkit", "plugins"):
        for path in sorted((root / folder).rglob("*.py")):
            for no, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
                code = line.split("#", 1)[0]
                if risky.search(code):
                    found.append(f"{path.relative_to(root)}:{no}: {line.strip()}")
    # the one exception: a conformance check pickles a live extractor in memory and back
    allowed = ["toolkit/testing/features.py"]
    assert [f for f in found if not any(f.startswith(a + ":") for a in allowed)] == []
    assert any(f.startswith("toolkit/testing/features.py") for f in found)  # guard works
