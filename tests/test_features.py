"""Fitted feature spaces: the natural-step scaling, the train/held-out split, the disk cache,
and the errors a user can get from fit_feature_space."""

from __future__ import annotations

import dataclasses
import json
import pickle
import warnings

import numpy as np
import pytest
from sklearn.exceptions import NotFittedError
from toolkit_plugins.lle import LLEFeatures
from toolkit_plugins.pca import PCAFeatures

from toolkit.data.database import Database
from toolkit.errors import ConfigError, PluginError, ToolkitError
from toolkit.features import (
    FeatureSpace,
    check_images,
    consecutive_pairs,
    fit_and_transform,
    fit_feature_space,
    median_step,
)
from toolkit.testing import random_database


def _steps(x, i, j):
    return np.linalg.norm(x[i] - x[j], axis=1)


@pytest.fixture
def db():
    return random_database(n_sequences=4, frames=40, size=16)


@pytest.fixture
def space(db, tmp_path):
    return fit_feature_space(db, "pca", exclude_os=(3,), cache_dir=tmp_path)


# --- the fitted space -----------------------------------------------------------------


def test_space_has_one_scaled_row_per_sample_with_geometry_last(space, db):
    assert space.features.shape == (len(db), 14)
    assert space.features.dtype == np.float64
    assert space.column_names == [f"pca{k}" for k in range(12)] + ["mouth_height",
                                                                   "mouth_width"]
    assert space.params == PCAFeatures().get_params()
    assert space.plugin_version == PCAFeatures.version
    assert space.n_components == 12 and space.dim == 14


def test_median_consecutive_training_step_is_one(space, db):
    i, j = consecutive_pairs(db.os, db.fn, space.train_mask)
    assert np.median(_steps(space.features, i, j)) == pytest.approx(1.0, rel=1e-12)


def test_extractor_and_geometry_blocks_are_each_scaled_before_the_join(space, db):
    raw = space.features * space.scale_total
    i, j = consecutive_pairs(db.os, db.fn, space.train_mask)
    # each block, undone from the joint scale, has median step 1 on its own
    assert np.median(_steps(raw[:, :12], i, j)) == pytest.approx(1.0, rel=1e-12)
    assert np.median(_steps(raw[:, 12:], i, j)) == pytest.approx(1.0, rel=1e-12)
    np.testing.assert_allclose(raw[:, 12:] * space.scale_geometry, db.geometry, rtol=1e-6)


def test_held_out_sequences_are_not_seen_by_the_fit(space, db):
    train = db.os != 3
    np.testing.assert_array_equal(space.train_mask, train)
    alone = PCAFeatures().fit(db.images[train])
    np.testing.assert_allclose(space.extractor.mean_, alone.mean_)
    everything = PCAFeatures().fit(db.images)
    assert not np.allclose(space.extractor.mean_, everything.mean_)


def test_held_out_rows_equal_the_transform_of_new_images(space, db):
    test = db.os == 3
    np.testing.assert_allclose(space.transform(db.images[test], db.geometry[test]),
                               space.features[test], rtol=1e-10, atol=1e-10)


def test_scale_is_decided_by_training_samples_only(db, tmp_path):
    # Making the held-out sequence wildly jumpy must not change the scale
    images = db.images.copy()
    test = np.flatnonzero(db.os == 3)
    images[test[::2]] = 255 - images[test[::2]]
    jumpy = dataclasses.replace(db, images=images)
    a = fit_feature_space(db, "pca", exclude_os=(3,), cache_dir=tmp_path)
    b = fit_feature_space(jumpy, "pca", exclude_os=(3,), cache_dir=tmp_path)
    assert not b.cache_hit
    assert b.scale_extractor == pytest.approx(a.scale_extractor)
    assert b.scale_total == pytest.approx(a.scale_total)


def test_transform_checks_the_geometry_shape(space, db):
    with pytest.raises(ValueError, match=r"geometry must have shape \(3, 2\)"):
        space.transform(db.images[:3], db.geometry[:2])


def test_lle_space_fits_and_maps_held_out_frames(db, tmp_path):
    s = fit_feature_space(db, "lle", {"n_components": 4}, exclude_os=(0,), cache_dir=tmp_path)
    assert s.features.shape == (len(db), 6)
    assert np.all(np.isfinite(s.features))
    np.testing.assert_allclose(s.features[s.train_mask][:, :4] * s.scale_total
                               * s.scale_extractor, s.extractor.embedding_, atol=1e-12)


# --- extractors given as objects, and what their output must be --------------------------


def test_an_extractor_instance_gives_the_space_its_name_and_parameters_give(db, tmp_path):
    by_name = fit_feature_space(db, "pca", {"n_components": 5}, exclude_os=(3,),
                                cache_dir=tmp_path)
    mine = PCAFeatures(n_components=5)
    by_object = fit_feature_space(db, mine, exclude_os=(3,), cache_dir=tmp_path)
    assert by_object.cache_hit  # the same key: the same space
    np.testing.assert_array_equal(by_object.features, by_name.features)
    assert not hasattr(mine, "mean_"), "the caller's extractor must stay unfitted"
    # a class, or an instance whose parameters `params` update
    for spec in (PCAFeatures, PCAFeatures(n_components=2)):
        s = fit_feature_space(db, spec, {"n_components": 3}, exclude_os=(3,),
                              use_cache=False)
        assert s.name == "pca" and s.params["n_components"] == 3 and s.dim == 5


class _Nameless(PCAFeatures):
    name = ""


def test_an_extractor_without_a_name_is_refused(db):
    with pytest.raises(ConfigError, match="_Nameless has no `name`"):
        fit_feature_space(db, _Nameless(), use_cache=False)


class _Wide(PCAFeatures):
    """Claims n_components but returns one column more (from fit, or only from transform)."""

    def __init__(self, n_components=3, when="fit"):
        super().__init__(n_components=n_components)
        self.when = when

    def fit_transform(self, images, y=None, **fit_params):
        y = PCAFeatures._transform(self.fit(images), images)
        return np.concatenate([y, y[:, :1]], axis=1) if self.when == "fit" else y

    def _transform(self, images):
        y = super()._transform(images)
        return np.concatenate([y, y[:, :1]], axis=1) if self.when == "transform" else y


@pytest.mark.parametrize("when, message", [
    ("fit", r"returned shape \(120, 4\) from fitting of 120 images; expected \(120, 3\)"),
    ("transform", r"returned shape \(40, 4\) from transform of 40 images; expected \(40, 3\)"),
])
def test_output_of_another_width_than_n_components_is_refused(db, when, message):
    with pytest.raises(ToolkitError, match=message):
        fit_feature_space(db, _Wide(when=when), exclude_os=(3,), use_cache=False)


class _FitAndTransformOnly:
    """A transformer with fit and transform only, recording what was called."""

    def __init__(self):
        self.calls = []

    def fit(self, images):
        self.calls.append(("fit", len(images)))
        return self

    def transform(self, images):
        self.calls.append(("transform", len(images)))
        return images.reshape(len(images), -1)[:, :2].astype(np.int64)


def test_fit_and_transform_uses_fit_transform_where_there_is_one():
    images = random_database(n_sequences=1, frames=30).images
    plain = _FitAndTransformOnly()
    y = fit_and_transform(plain, images)
    assert plain.calls == [("fit", 30), ("transform", 30)]
    assert y.dtype == np.float64 and y.shape == (30, 2)
    lle = LLEFeatures(n_components=2, n_neighbors=5)
    np.testing.assert_array_equal(fit_and_transform(lle, images), lle.embedding_)


# --- the cache ------------------------------------------------------------------------


def test_second_fit_is_a_cache_hit_with_identical_features(db, tmp_path, monkeypatch):
    first = fit_feature_space(db, "pca", exclude_os=(3,), cache_dir=tmp_path)
    assert not first.cache_hit

    def no_refit(self, images):
        raise AssertionError("the cached space was refitted")

    monkeypatch.setattr(PCAFeatures, "_fit", no_refit)
    second = fit_feature_space(db, "pca", exclude_os=[3], cache_dir=tmp_path)
    assert second.cache_hit
    np.testing.assert_array_equal(second.features, first.features)
    assert second.fit_seconds == first.fit_seconds
    np.testing.assert_allclose(second.transform(db.images[:5], db.geometry[:5]),
                               first.features[:5], atol=1e-10)


def test_exclude_order_does_not_change_the_key(db, tmp_path):
    fit_feature_space(db, "pca", exclude_os=(2, 3), cache_dir=tmp_path)
    assert fit_feature_space(db, "pca", exclude_os=(3, 2), cache_dir=tmp_path).cache_hit


@pytest.mark.parametrize("change", ["param", "exclude", "database", "version"])
def test_a_changed_input_is_a_cache_miss(db, tmp_path, monkeypatch, change):
    fit_feature_space(db, "pca", exclude_os=(3,), cache_dir=tmp_path)
    kwargs = {"params": None, "exclude_os": (3,)}
    target = db
    if change == "param":
        kwargs["params"] = {"n_components": 8}
    elif change == "exclude":
        kwargs["exclude_os"] = (2,)
    elif change == "database":
        images = db.images.copy()
        images[0, 0, 0, 0] ^= 1  # one pixel of one image
        target = dataclasses.replace(db, images=images)
    else:
        monkeypatch.setattr(PCAFeatures, "version", "999")
    again = fit_feature_space(target, "pca", kwargs["params"], exclude_os=kwargs["exclude_os"],
                              cache_dir=tmp_path)
    assert not again.cache_hit
    assert len(list(tmp_path.glob("pca-*.npz"))) == 2


def test_a_corrupted_cache_file_warns_and_refits(db, tmp_path):
    first = fit_feature_space(db, "pca", cache_dir=tmp_path)
    (path,) = tmp_path.glob("pca-*.npz")
    path.write_bytes(b"not an npz archive at all")
    with pytest.warns(RuntimeWarning, match="ignoring unreadable feature-space cache file"):
        again = fit_feature_space(db, "pca", cache_dir=tmp_path)
    assert not again.cache_hit
    np.testing.assert_allclose(again.features, first.features)
    assert fit_feature_space(db, "pca", cache_dir=tmp_path).cache_hit  # rewritten, readable


def test_a_cache_file_for_another_key_is_not_trusted(db, tmp_path):
    fit_feature_space(db, "pca", cache_dir=tmp_path)
    (path,) = tmp_path.glob("pca-*.npz")
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(arrays["meta"].tobytes())
    meta["key"] = "0" * 64
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    with pytest.warns(RuntimeWarning, match="key or format mismatch"):
        assert not fit_feature_space(db, "pca", cache_dir=tmp_path).cache_hit


def test_cache_writes_leave_no_temporary_files(db, tmp_path):
    fit_feature_space(db, "pca", cache_dir=tmp_path)
    assert [p.name for p in tmp_path.iterdir() if not p.name.endswith(".npz")] == []


def test_default_cache_dir_is_under_toolkit_cache(db, tmp_path, monkeypatch):
    monkeypatch.setenv("TOOLKIT_CACHE", str(tmp_path / "tc"))
    s = fit_feature_space(db, "pca")
    assert s.cache_path.startswith(str(tmp_path / "tc" / "features"))
    assert fit_feature_space(db, "pca").cache_hit


def test_use_cache_false_writes_nothing(db, tmp_path):
    s = fit_feature_space(db, "pca", cache_dir=tmp_path, use_cache=False)
    assert s.cache_path is None and list(tmp_path.iterdir()) == []


# --- errors ---------------------------------------------------------------------------


def test_unknown_plugin_lists_the_installed_ones(db, tmp_path):
    with pytest.raises(PluginError, match=r"unknown feature space 'nope'; installed: .*pca"):
        fit_feature_space(db, "nope", cache_dir=tmp_path)


def test_unknown_parameter_names_the_valid_ones(db, tmp_path):
    with pytest.raises(ConfigError, match=r"bad parameters for feature space 'pca'.*"
                                          r"n_components, n_iter, random_state"):
        fit_feature_space(db, "pca", {"n_comp": 3}, cache_dir=tmp_path)


def test_excluding_a_missing_sequence_is_an_error(db, tmp_path):
    with pytest.raises(ConfigError, match=r"exclude_os names sequences \[9\]"):
        fit_feature_space(db, "pca", exclude_os=(9,), cache_dir=tmp_path)


def test_excluding_every_sequence_is_an_error(db, tmp_path):
    with pytest.raises(ConfigError, match="leaves no training samples"):
        fit_feature_space(db, "pca", exclude_os=range(4), cache_dir=tmp_path)


def test_a_database_without_consecutive_frames_cannot_be_scaled(db, tmp_path):
    sparse = dataclasses.replace(db, fn=db.fn * 2)
    with pytest.raises(ToolkitError, match="no consecutive frames"):
        fit_feature_space(sparse, "pca", cache_dir=tmp_path)


# --- helpers --------------------------------------------------------------------------


def test_consecutive_pairs_stay_inside_sequences_and_skip_gaps():
    os_ = np.array([0, 0, 0, 1, 1, 0])
    fn = np.array([0, 1, 3, 0, 1, 4])
    i, j = consecutive_pairs(os_, fn)
    assert sorted(zip(i.tolist(), j.tolist())) == [(0, 1), (2, 5), (3, 4)]
    i, j = consecutive_pairs(os_, fn, mask=np.array([1, 1, 1, 0, 1, 1], bool))
    assert sorted(zip(i.tolist(), j.tolist())) == [(0, 1), (2, 5)]


def test_median_step_falls_back_when_most_frames_repeat():
    x = np.array([[0.0], [0.0], [0.0], [0.0], [2.0]])
    i, j = np.arange(4), np.arange(1, 5)
    with pytest.warns(RuntimeWarning, match="mean non-zero step"):
        assert median_step(x, i, j) == 2.0
    with pytest.warns(RuntimeWarning, match="not scaled"):
        assert median_step(np.zeros((5, 1)), i, j) == 1.0


@pytest.mark.parametrize("images, message", [
    (np.zeros((2, 8, 8), np.uint8), r"shape \(n_samples, height, width, 3\)"),
    (np.zeros((2, 8, 8, 4), np.uint8), r"got shape \(2, 8, 8, 4\)"),
    (np.zeros((2, 8, 8, 3), np.float32), "must be uint8"),
    (np.zeros((0, 8, 8, 3), np.uint8), "is empty"),
])
def test_check_images_names_what_is_wrong(images, message):
    with pytest.raises(ValueError, match=message):
        check_images(images)


def test_transform_before_fit_raises_not_fitted():
    with pytest.raises(NotFittedError, match=r"not fitted yet; call fit\(images\)"):
        PCAFeatures().transform(np.zeros((1, 8, 8, 3), np.uint8))


def test_transform_of_another_image_size_is_refused(db):
    pca = PCAFeatures(n_components=3).fit(db.images)
    with pytest.raises(ValueError, match=r"fitted on images of shape \(16, 16, 3\)"):
        pca.transform(np.zeros((1, 8, 8, 3), np.uint8))


def test_feature_space_is_a_plain_picklable_dataclass(space):
    copy = pickle.loads(pickle.dumps(space))
    assert isinstance(copy, FeatureSpace)
    np.testing.assert_array_equal(copy.features, space.features)


def test_database_fixture_is_valid(db):
    # guards the assumptions the tests above make about random_database
    assert isinstance(db, Database) and db.n_sequences == 4
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert len(consecutive_pairs(db.os, db.fn)[0]) == 4 * 39
