"""A feature plugin that lives outside the toolkit works exactly like a built-in one.

The plugins are modules written into a temporary folder (so they are certainly not part of
the toolkit), put on sys.path and registered through an ``importlib.metadata.EntryPoint``
(what installing a package with an entry point does). `toolkit plugins` must list them, the
conformance checks must pass on them, and fit_feature_space and a comparison must use them
by name: a FeatureExtractor subclass, and a bare scikit-learn style transformer with `fit`
and `transform` only (no `fit_transform`, no toolkit base class). A broken plugin is listed
with its error while the others keep working.
"""

from __future__ import annotations

import sys
import textwrap
import unittest
import warnings

import numpy as np
import pytest
from sklearn.exceptions import SkipTestWarning

from toolkit import FEATURES_GROUP, registry
from toolkit.cli import main
from toolkit.config import load_config
from toolkit.errors import PluginError
from toolkit.evaluation.compare import run_compare
from toolkit.features import fit_feature_space
from toolkit.testing import check_feature_extractor, check_name, random_database
from toolkit.testing.features import CHECKS, feature_checks

PLUGIN = textwrap.dedent('''
    """A third party's feature space: mean colour of a grid of image blocks."""
    import numpy as np

    from toolkit.features import FeatureExtractor


    class BlockColours(FeatureExtractor):
        name = "blocks"
        version = "0.1"

        def __init__(self, n_components=6, random_state=0):
            self.n_components = n_components
            self.random_state = random_state

        def _fit(self, images):
            x = self._blocks(images)
            self.mean_ = x.mean(axis=0)
            # the leading directions of the block colours, as a tiny PCA
            _, _, vt = np.linalg.svd(x - self.mean_, full_matrices=False)
            self.components_ = vt[: self.n_components]
            return self

        def _transform(self, images):
            return (self._blocks(images) - self.mean_) @ self.components_.T

        @staticmethod
        def _blocks(images):
            n, h, w, _ = images.shape
            b = images[:, : h // 4 * 4, : w // 4 * 4].reshape(n, 4, h // 4, 4, w // 4, 3)
            return b.mean(axis=(2, 4)).reshape(n, -1) / 255.0
''')


# A bare scikit-learn transformer: BaseEstimator gives get_params/set_params (and so
# clone); there is no TransformerMixin, hence no fit_transform.
PLAIN = textwrap.dedent('''
    """A third party's feature space: mean grey level of each image row, on its leading
    directions."""
    import numpy as np
    from sklearn.base import BaseEstimator
    from sklearn.exceptions import NotFittedError

    from toolkit.features import check_images


    class RowMeans(BaseEstimator):
        name = "rows"
        version = "1.0"

        def __init__(self, n_components=4):
            self.n_components = n_components

        def fit(self, images, y=None):
            images = check_images(images)
            x = self._rows(images)
            self.mean_ = x.mean(axis=0)
            _, _, vt = np.linalg.svd(x - self.mean_, full_matrices=False)
            self.components_ = vt[: self.n_components]
            self.image_shape_ = images.shape[1:]
            return self

        def transform(self, images):
            if not hasattr(self, "components_"):
                raise NotFittedError("RowMeans is not fitted; call fit(images) first")
            images = check_images(images)
            if images.shape[1:] != self.image_shape_:
                raise ValueError(f"fitted on images of shape {self.image_shape_}, "
                                 f"got {images.shape[1:]}")
            return (self._rows(images) - self.mean_) @ self.components_.T

        @staticmethod
        def _rows(images):
            return images.mean(axis=(2, 3)) / 255.0
''')


@pytest.fixture
def third_party(tmp_path, monkeypatch):
    (tmp_path / "blocks_plugin.py").write_text(PLUGIN)
    (tmp_path / "rows_plugin.py").write_text(PLAIN)
    (tmp_path / "broken_plugin.py").write_text("import a_library_that_is_not_installed\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    registry.register_entry_point(FEATURES_GROUP, "blocks", "blocks_plugin:BlockColours")
    registry.register_entry_point(FEATURES_GROUP, "rows", "rows_plugin:RowMeans")
    registry.register_entry_point(FEATURES_GROUP, "broken", "broken_plugin:Whatever")
    yield
    for name in ("blocks", "rows", "broken"):
        registry.unregister_entry_point(FEATURES_GROUP, name)


def _plugin(name):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the broken neighbour
        return registry.get_feature_extractor(name)


def test_toolkit_plugins_lists_the_third_party_plugin_and_the_broken_one(third_party, capsys):
    assert main(["plugins"]) == 0
    out = capsys.readouterr().out
    lines = {line.split()[0]: line for line in out.splitlines() if line.startswith("  ")}
    assert "blocks_plugin:BlockColours" in lines["blocks"] and lines["blocks"].endswith("ok")
    assert "FAILED: ModuleNotFoundError" in lines["broken"]
    assert "a_library_that_is_not_installed" in lines["broken"]
    for builtin in ("pca", "lle", "umap", "autoencoder"):
        assert lines[builtin].endswith("ok"), lines[builtin]


def test_discovery_warns_about_the_broken_plugin_and_keeps_the_others(third_party):
    registry.clear_cache()
    with pytest.warns(RuntimeWarning, match="plugin 'broken' .* failed to load"):
        found = registry.discover(FEATURES_GROUP)
    assert found["blocks"].ok and not found["broken"].ok
    with pytest.raises(PluginError, match="'broken' is installed but failed to load"):
        registry.get_feature_extractor("broken")


@pytest.mark.parametrize("name", ["blocks", "rows"])
def test_third_party_plugins_pass_every_conformance_check(third_party, name):
    passed = check_feature_extractor(_plugin(name), entry_point_name=name)
    assert passed == [c.__name__ for c in CHECKS]
    assert "check_fit_feature_space" in passed


def test_fit_feature_space_uses_the_third_party_plugin_by_name(third_party, tmp_path):
    db = random_database(n_sequences=3, frames=30, size=16)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        space = fit_feature_space(db, "blocks", {"n_components": 4}, exclude_os=(2,),
                                  cache_dir=tmp_path / "c")
        again = fit_feature_space(db, "blocks", {"n_components": 4}, exclude_os=(2,),
                                  cache_dir=tmp_path / "c")
    assert space.features.shape == (len(db), 6)
    assert space.column_names[:4] == ["blocks0", "blocks1", "blocks2", "blocks3"]
    assert space.plugin_version == "0.1"
    assert again.cache_hit
    np.testing.assert_array_equal(again.features, space.features)


def test_fit_feature_space_fits_a_transformer_without_fit_transform(third_party, tmp_path):
    cls = _plugin("rows")
    assert not hasattr(cls, "fit_transform")
    db = random_database(n_sequences=3, frames=30, size=16)
    space = fit_feature_space(db, "rows", {"n_components": 3}, exclude_os=(2,),
                              cache_dir=tmp_path / "c")
    assert space.features.shape == (len(db), 5)
    assert space.column_names == ["rows0", "rows1", "rows2", "mouth_height", "mouth_width"]
    # fitted on the training sequences only, then transformed: training rows included
    train = db.os != 2
    alone = cls(n_components=3).fit(db.images[train])
    np.testing.assert_allclose(space.extractor.components_, alone.components_)
    raw = space.features[:, :3] * space.scale_total * space.scale_extractor
    np.testing.assert_allclose(raw, alone.transform(db.images), rtol=1e-9, atol=1e-12)
    again = fit_feature_space(db, "rows", {"n_components": 3}, exclude_os=(2,),
                              cache_dir=tmp_path / "c")
    assert again.cache_hit
    np.testing.assert_array_equal(again.features, space.features)


@pytest.mark.filterwarnings("ignore:plugin 'broken'")
def test_compare_runs_with_a_transformer_without_fit_transform(third_party):
    db = random_database(n_sequences=4, frames=40, size=16, seed=2)
    cfg = load_config(overrides={
        "features": {"names": ["rows", "blocks"]}, "selectors": {"names": ["viterbi"]},
        "metrics": {"bootstrap": 50, "scatter_samples": 100, "strip_frames": 4},
        "split": {"test_sequences": ["seq003"]}})
    res = run_compare(cfg, db=db, jobs=1, log=lambda *a: None)
    for name, dim in (("rows", 6), ("blocks", 8)):
        assert res["features"][name]["ok"], res["features"][name]
        assert res["features"][name]["dim"] == dim
        combo = res["combinations"][f"{name}/viterbi"]
        assert combo["status"] == "ok", combo["error"]
        assert set(combo["sequences"]) == {"seq003"}
        assert combo["sequences"]["seq003"]["pixel_rmse"] > 0
    assert "rows/viterbi" in res["summary"]["means"]


@pytest.mark.filterwarnings("ignore:plugin 'broken'")
def test_a_plugin_whose_name_differs_from_its_entry_point_is_rejected(third_party):
    registry.register_entry_point(FEATURES_GROUP, "other", "blocks_plugin:BlockColours")
    try:
        with pytest.warns(RuntimeWarning, match="name is 'blocks' but its entry point is "
                                                "named 'other'"):
            registry.discover(FEATURES_GROUP)
    finally:
        registry.unregister_entry_point(FEATURES_GROUP, "other")


# --- what the conformance run reports -------------------------------------------------

FAULTY = textwrap.dedent('''
    """Feature spaces that break the contract, each in a known way."""
    import numpy as np

    from blocks_plugin import BlockColours


    class TooWide(BlockColours):
        """Converts a parameter in __init__ and returns one column too many."""
        name = "toowide"

        def __init__(self, n_components=6, random_state=0, gain=1):
            super().__init__(n_components=n_components, random_state=random_state)
            self.gain = float(gain)

        def _transform(self, images):
            y = super()._transform(images)
            return np.concatenate([y, y[:, :1]], axis=1)


    class ReversedFit(BlockColours):
        """fit_transform returns the training rows in reverse order."""
        name = "reversed"

        def fit_transform(self, images, y=None):
            return super().fit_transform(images)[::-1].copy()
''')


@pytest.fixture
def faulty(third_party, tmp_path):
    (tmp_path / "faulty_plugin.py").write_text(FAULTY)
    import faulty_plugin

    yield faulty_plugin
    sys.modules.pop("faulty_plugin", None)  # the next test writes it into another folder


def test_the_conformance_run_reports_every_failure_together(faulty):
    with pytest.raises(AssertionError) as info:
        check_feature_extractor(faulty.TooWide, entry_point_name="toowide")
    message = str(info.value)
    assert "TooWide fails 3 conformance check(s)" in message
    for name in ("check_init_stores_params", "check_output_shape_and_dtype",
                 "check_fit_feature_space"):
        assert f"\n  {name}: " in message
    assert "returned shape (120, 7)" in message  # fit_feature_space's own width check


def test_expected_failures_are_run_but_not_errors(faulty):
    expected = {"check_init_stores_params": "converts gain", "check_output_shape_and_dtype":
                "one column too many", "check_fit_feature_space": "one column too many"}
    passed = check_feature_extractor(faulty.TooWide, entry_point_name="toowide",
                                     expected_failed_checks=expected)
    assert passed == [c.__name__ for c in CHECKS if c.__name__ not in expected]
    with pytest.raises(ValueError, match="unknown checks \\['check_pikle_round_trip'\\]"):
        check_feature_extractor(faulty.TooWide, expected_failed_checks={
            "check_pikle_round_trip": "a typo"})


def test_the_feature_space_check_catches_a_fit_that_reorders_its_rows(faulty):
    # every other check passes: only fitting through fit_feature_space shows the fault
    with pytest.raises(AssertionError) as info:
        check_feature_extractor(faulty.ReversedFit, entry_point_name="reversed")
    assert "fails 1 conformance check(s):\n  check_fit_feature_space: " in str(info.value)
    assert "must return the rows of its input images, in order" in str(info.value)


def test_a_check_that_does_not_apply_is_skipped_not_passed(faulty):
    # ReversedFit is not registered under any entry point: its name cannot be compared
    checks = {check_name(c): c for c in feature_checks(faulty.ReversedFit())}
    with pytest.raises(unittest.SkipTest, match="not registered"):
        checks["check_entry_point_name"]()
    with pytest.warns(SkipTestWarning, match="check_entry_point_name skipped: .*not "
                                              "registered"):
        passed = check_feature_extractor(faulty.ReversedFit, expected_failed_checks={
            "check_fit_feature_space": "reorders its rows"})
    assert "check_entry_point_name" not in passed
    assert passed == [c.__name__ for c in CHECKS
                      if c.__name__ not in ("check_entry_point_name", "check_fit_feature_space")]
