"""Cached results are keyed by the code that computed them (toolkit version and plugin
source), and held-out samples never change the numbers the lattice computes for candidates."""

from __future__ import annotations

import importlib
import sys
import textwrap

import numpy as np
import pytest

import toolkit
from toolkit.cache import source_files, source_fingerprint
from toolkit.data.phones import DEFAULT_INVENTORY as INV
from toolkit.evaluation.protocol import code_fingerprint
from toolkit.evaluation.train import Evaluator
from toolkit.features import fit_feature_space
from toolkit.features.space import code_fingerprint as space_code
from toolkit.registry import get_feature_extractor
from toolkit.selection import build_lattice, make_selector, run_selector
from toolkit.selection.targets import Targets
from toolkit.testing import random_database

PLUGIN = '''
import numpy as np
from toolkit.features import FeatureExtractor


class Means(FeatureExtractor):
    name = "means"
    version = "1"

    def __init__(self, n_components=2):
        self.n_components = n_components

    def fit(self, images):
        self.fitted_ = True
        return self

    def transform(self, images):
        x = images.reshape(len(images), -1, 3).mean(axis=1).astype(float)
        return x[:, :self.n_components] {op}
'''


@pytest.fixture
def plugin_module(tmp_path, monkeypatch):
    """A feature plugin in a file of its own, edited by the test."""
    path = tmp_path / "means_plugin.py"
    path.write_text(textwrap.dedent(PLUGIN.format(op="")))
    monkeypatch.syspath_prepend(str(tmp_path))
    mod = importlib.import_module("means_plugin")
    yield path, mod
    sys.modules.pop("means_plugin", None)


def test_a_feature_space_cache_key_changes_with_the_plugin_source(plugin_module, tmp_path):
    path, mod = plugin_module
    db = random_database()
    cache = tmp_path / "cache"
    first = fit_feature_space(db, mod.Means(), cache_dir=cache)
    again = fit_feature_space(db, mod.Means(), cache_dir=cache)
    assert not first.cache_hit and again.cache_hit
    before = space_code(mod.Means)
    path.write_text(textwrap.dedent(PLUGIN.format(op="* 2.0")))
    assert space_code(mod.Means) != before
    edited = fit_feature_space(db, mod.Means(), cache_dir=cache)
    assert not edited.cache_hit  # the old file is never served for the new code


def test_a_feature_space_cache_key_changes_with_the_toolkit_version(plugin_module, tmp_path,
                                                                   monkeypatch):
    _, mod = plugin_module
    db = random_database()
    cache = tmp_path / "cache"
    fit_feature_space(db, mod.Means(), cache_dir=cache)
    before = space_code(mod.Means)
    monkeypatch.setattr(toolkit, "__version__", toolkit.__version__ + ".post1")
    assert space_code(mod.Means) != before
    assert not fit_feature_space(db, mod.Means(), cache_dir=cache).cache_hit


def test_a_package_plugin_is_fingerprinted_by_all_of_its_package_files():
    lle = get_feature_extractor("lle")
    files = {p.name for p in source_files(lle)}
    pkg = sys.modules[lle.__module__.rpartition(".")[0]]
    assert {p.name for p in source_files(pkg)} <= files
    assert len(files) > 1
    pca_files = source_files(get_feature_extractor("pca"))
    assert [p.name for p in pca_files] == ["pca.py"]


def test_source_fingerprint_follows_the_file_contents(tmp_path, monkeypatch):
    (tmp_path / "fp_mod.py").write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    mod = importlib.import_module("fp_mod")
    try:
        a = source_fingerprint(mod)
        assert source_fingerprint(mod) == a
        (tmp_path / "fp_mod.py").write_text("X = 22\n")
        assert source_fingerprint(mod) != a
    finally:
        sys.modules.pop("fp_mod", None)


def _evaluator(db, space):
    return Evaluator(db, space, [1], [1], "greedy", {}, "geometry")


def test_a_train_evaluation_key_changes_with_version_code_and_feature_values(monkeypatch):
    db = random_database()
    space = fit_feature_space(db, "pca", {"n_components": 3}, exclude_os=[1], use_cache=False)
    ident = _evaluator(db, space).ident
    assert _evaluator(db, space).ident == ident
    monkeypatch.setattr(toolkit, "__version__", toolkit.__version__ + ".post1")
    assert _evaluator(db, space).ident != ident
    monkeypatch.undo()
    assert _evaluator(db, space).ident == ident
    space.features = space.features * 1.0001
    assert _evaluator(db, space).ident != ident


def test_the_selection_code_fingerprint_covers_the_selector_and_metric_plugins(monkeypatch):
    import toolkit.cache as cache_mod

    base = code_fingerprint("greedy")
    assert code_fingerprint("viterbi") != base
    real = cache_mod._file_digest

    def edited(path):
        d = real(path)
        return d + "edited" if path.endswith("greedy.py") else d
    monkeypatch.setattr(cache_mod, "_file_digest", edited)
    assert code_fingerprint("greedy") != base


# --- the lattice centres on its candidates ----------------------------------------------
def _arrays(seed=0, n_seq=6, frames=30, d=4):
    rng = np.random.default_rng(seed)
    phones = [INV.index(p) for p in ("SIL", "AA", "M", "IY")]
    os_ = np.repeat(np.arange(n_seq), frames)
    fn = np.tile(np.arange(frames), n_seq)
    ph = rng.choice(phones, size=n_seq * frames)
    X = np.cumsum(rng.normal(size=(n_seq * frames, d)), 0)
    return X, os_, fn, ph


def test_held_out_samples_do_not_change_the_lattice_numbers():
    X, os_, fn, ph = _arrays()
    t = Targets([INV.index(p) for p in ("SIL", "AA", "AA", "M", "IY", "SIL")], 25.0, INV)
    lat = build_lattice(X, os_, fn, ph, t, exclude_os=[0, 3])
    moved = X.copy()
    held = np.isin(os_, [0, 3])
    moved[held] += np.random.default_rng(1).normal(0, 1e3, size=(held.sum(), X.shape[1]))
    lat2 = build_lattice(moved, os_, fn, ph, t, exclude_os=[0, 3], M=lat.M)
    for i in range(1, lat.n_steps):
        cc, g, f = lat.concat_costs(i, parts=True)
        cc2, g2, f2 = lat2.concat_costs(i, parts=True)
        assert np.array_equal(cc, cc2) and np.array_equal(f, f2) and np.array_equal(g, g2)
        acc = np.linspace(0, 1, lat.n_candidates(i - 1))
        b1, a1 = lat.best_transitions(i, acc)
        b2, a2 = lat2.best_transitions(i, acc)
        assert np.array_equal(b1, b2) and np.array_equal(a1, a2)
    viterbi = make_selector("viterbi")
    assert np.array_equal(run_selector(viterbi, lat).indices, run_selector(viterbi, lat2).indices)


def test_centring_on_the_candidates_keeps_the_distances():
    X, os_, fn, ph = _arrays(seed=2)
    X = X + 500.0  # far from the origin: centring matters for float32 precision
    t = Targets([INV.index(p) for p in ("AA", "M", "IY")], 25.0, INV)
    lat = build_lattice(X, os_, fn, ph, t, exclude_os=[1])
    for i in (1, 2):
        a, b = lat.candidates(i - 1), lat.candidates(i)
        want = np.linalg.norm(X[a][:, None] - X[b][None], axis=-1)
        # a natural continuation is free (continuation = "free"): no f is charged there
        natural = (os_[a][:, None] == os_[b][None]) & (fn[b][None] - fn[a][:, None] == 1)
        want[natural] = 0.0
        _, _, f = lat.concat_costs(i, parts=True)
        np.testing.assert_allclose(f, want, rtol=1e-4, atol=1e-3)
