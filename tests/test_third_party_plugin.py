"""A feature plugin that lives outside the toolkit works exactly like a built-in one.

The plugin is a module written into a temporary folder (so it is certainly not part of the
toolkit), put on sys.path and registered through an ``importlib.metadata.EntryPoint`` (what
installing a package with an entry point does). `toolkit plugins` must list it, the
conformance checks must pass on it, and fit_feature_space must use it by name. A broken
plugin is listed with its error while the others keep working.
"""

from __future__ import annotations

import textwrap
import warnings

import numpy as np
import pytest

from toolkit import FEATURES_GROUP, registry
from toolkit.cli import main
from toolkit.errors import PluginError
from toolkit.features import fit_feature_space
from toolkit.testing import check_feature_extractor, random_database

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


@pytest.fixture
def third_party(tmp_path, monkeypatch):
    (tmp_path / "blocks_plugin.py").write_text(PLUGIN)
    (tmp_path / "broken_plugin.py").write_text("import a_library_that_is_not_installed\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    registry.register_entry_point(FEATURES_GROUP, "blocks", "blocks_plugin:BlockColours")
    registry.register_entry_point(FEATURES_GROUP, "broken", "broken_plugin:Whatever")
    yield
    registry.unregister_entry_point(FEATURES_GROUP, "blocks")
    registry.unregister_entry_point(FEATURES_GROUP, "broken")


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


def test_third_party_plugin_passes_the_conformance_checks(third_party):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the broken neighbour
        cls = registry.get_feature_extractor("blocks")
        passed = check_feature_extractor(cls, entry_point_name="blocks")
    assert "check_pickle_round_trip" in passed and len(passed) == 14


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


@pytest.mark.filterwarnings("ignore:plugin 'broken'")
def test_a_plugin_whose_name_differs_from_its_entry_point_is_rejected(third_party):
    registry.register_entry_point(FEATURES_GROUP, "other", "blocks_plugin:BlockColours")
    try:
        with pytest.warns(RuntimeWarning, match="name is 'blocks' but its entry point is "
                                                "named 'other'"):
            registry.discover(FEATURES_GROUP)
    finally:
        registry.unregister_entry_point(FEATURES_GROUP, "other")
