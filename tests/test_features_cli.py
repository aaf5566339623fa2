"""`toolkit features fit|plot` on a small saved database."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.cli import main
from toolkit.testing import random_database


@pytest.fixture
def db_path(tmp_path):
    path = tmp_path / "tiny.h5"
    random_database(n_sequences=5, frames=40, size=16).save(path)
    return path


def test_fit_reports_each_space_then_reuses_the_cache(db_path, tmp_path, capsys):
    cache = tmp_path / "cache"
    args = ["features", "fit", "--db", str(db_path), "--features", "pca,lle",
            "--cache-dir", str(cache)]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "held out: seq" in out  # the default split holds one of five sequences out
    assert "pca          d=14  train 160 / held out 40 samples  fitted in" in out
    assert "lle          d=14  train 160 / held out 40 samples  fitted in" in out
    assert len(list(cache.glob("*.npz"))) == 2
    assert main(args) == 0
    out = capsys.readouterr().out
    assert out.count("cached (fitted in") == 2
    assert main(args + ["--refit"]) == 0
    assert "cached" not in capsys.readouterr().out


def test_fit_with_explicit_exclusions_and_all(db_path, tmp_path, capsys):
    base = ["features", "fit", "--db", str(db_path), "--features", "pca",
            "--cache-dir", str(tmp_path / "c")]
    assert main(base + ["--exclude", "seq001,3"]) == 0
    out = capsys.readouterr().out
    assert "held out: seq001, seq003" in out and "train 120 / held out 80" in out
    assert main(base + ["--all"]) == 0
    assert "train 200 / held out 0" in capsys.readouterr().out


def test_fit_unknown_feature_space_is_a_one_line_error(db_path, capsys):
    assert main(["features", "fit", "--db", str(db_path), "--features", "pca,nope"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("toolkit: error: unknown feature space 'nope'; installed:")


def test_fit_unknown_sequence_is_a_one_line_error(db_path, capsys):
    assert main(["features", "fit", "--db", str(db_path), "--features", "pca",
                 "--exclude", "seq999"]) == 2
    assert "no sequence 'seq999'" in capsys.readouterr().err


def test_plot_writes_one_panel_per_space(db_path, tmp_path, capsys):
    import matplotlib.image as mpimg

    out = tmp_path / "fig.png"
    assert main(["features", "plot", "--db", str(db_path), "--features", "lle,pca",
                 "--out", str(out), "--cache-dir", str(tmp_path / "c")]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    img = mpimg.imread(out)
    assert img.shape[1] > 1.8 * img.shape[0]  # two panels side by side
    assert np.std(img[..., :3]) > 0.05  # not blank


def test_bare_features_prints_its_verbs(capsys):
    assert main(["features"]) == 2
    out = capsys.readouterr().out
    assert "fit" in out and "plot" in out


def test_fit_summary_says_how_a_disconnected_lle_graph_was_joined(small_corpus, tmp_path,
                                                                   capsys):
    """A corpus built to be disconnected: the later sequences in other lighting."""
    import dataclasses

    db = small_corpus.take(np.arange(600))
    images = np.array(db.images)
    second = db.os >= db.os[-1] // 2 + 1
    images[second] = (images[second] * 0.5 + 10).astype(np.uint8)
    path = tmp_path / "two-sessions.h5"
    dataclasses.replace(db, images=images, path=None).save(path)
    args = ["features", "fit", "--db", str(path), "--features", "lle", "--all",
            "--cache-dir", str(tmp_path / "cache")]
    with pytest.warns(RuntimeWarning, match="disconnected parts"):
        assert main(args) == 0
    out = capsys.readouterr().out
    assert "note: the 20-nearest-neighbour graph of the 600 (landmark) images has" in out
    assert "joined by" in out and "part indicator" in out
    # the cached space keeps its notes
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "cached (fitted in" in out and "joined by" in out
    # refusing instead: a one-line error naming the fix
    cfg = tmp_path / "refuse.toml"
    cfg.write_text('[features.params.lle]\ndisconnected = "raise"\n')
    assert main(args + ["--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("toolkit: error:") and "disconnected parts" in err
