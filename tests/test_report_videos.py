"""The reports' videos: rendered from results.json and the database alone, the sequences
the ranking names, every combination beside the recording, stated sizes that are the files',
and a report that says why when the database is not at hand."""

from __future__ import annotations

import json

import numpy as np
import pytest

from toolkit.animate.render import Tile, iter_tiles, tile_geometry
from toolkit.cli import main
from toolkit.config import load_config
from toolkit.errors import ConfigError
from toolkit.evaluation.compare import run_compare
from toolkit.evaluation.results import load_results, path_indices, write_results
from toolkit.report.compare import render_report
from toolkit.report.videos import results_database, settings, spread
from toolkit.video import read_mp4

QUIET = {"progress": False, "log": lambda *a, **k: None}


@pytest.fixture(scope="module")
def compare_run(small_corpus_path, tmp_path_factory):
    """A compare run on the small corpus with 4 test sequences and 2-second videos."""
    cfg = load_config(overrides={
        "corpus": {"db": str(small_corpus_path)}, "features": {"names": ["pca"]},
        "selectors": {"names": ["viterbi", "greedy"]},
        "metrics": {"bootstrap": 50, "scatter_samples": 200, "strip_frames": 4},
        "split": {"test_fraction": 0.25}, "report": {"video_seconds": 2.0}})
    res = run_compare(cfg, jobs=1, **QUIET)
    out = tmp_path_factory.mktemp("compare-videos")
    write_results(res, out)
    return out / "results.json"


@pytest.fixture(scope="module")
def report(compare_run, small_corpus):
    res = load_results(compare_run)
    paths = render_report(res, compare_run.parent, small_corpus)
    return res, paths


def test_spread_names_the_best_the_median_and_the_worst():
    values = {"a": 3.0, "b": 1.0, "c": 2.0, "d": None, "e": 5.0, "f": 4.0}
    assert spread(values, 3, -1) == [("best", "b", 1.0), ("median", "a", 3.0),
                                     ("worst", "e", 5.0)]
    assert [p[1] for p in spread(values, 3, +1)] == ["e", "a", "b"]
    assert [p[0] for p in spread(values, 4, -1)] == ["best", "rank 2 of 5", "rank 4 of 5",
                                                     "worst"]
    even = {k: float(i) for i, k in enumerate("abcdefghijklmn")}  # 14: the 7th is a median
    assert [p[0] for p in spread(even, 3, -1)] == ["best", "median", "worst"]
    assert spread(values, 10, -1)[-1] == ("worst", "e", 5.0) and len(spread(values, 10, -1)) == 5
    assert spread(values, 0, -1) == [] and spread({}, 3, -1) == []


def test_videos_show_the_ranked_sequences_of_the_best_combination(report):
    res, paths = report
    vids = paths["videos"]
    metric = "height_rmse"
    best = res["summary"]["best"][metric]
    per = res["combinations"][best]["sequences"]
    ranked = sorted(per, key=lambda s: (per[s][metric], s))
    assert len(ranked) == 4
    # 4 sequences, 3 videos: ranks 1, 3 (the upper median) and 4
    assert [(v.rank, v.sequence) for v in vids.videos] == \
        [("best", ranked[0]), ("median", ranked[2]), ("worst", ranked[3])]
    assert [v.value for v in vids.videos] == [per[v.sequence][metric] for v in vids.videos]
    for v in vids.videos:
        assert v.tiles == ["recording"] + list(res["combinations"])
        assert v.path.is_file() and v.bytes == v.path.stat().st_size
        assert v.frames == 50 and v.fps == 25.0  # video_seconds = 2.0
    assert best in vids.note and "mouth height RMSE" in vids.note


def test_a_video_is_the_tiles_of_the_stored_selections(report, small_corpus):
    res, paths = report
    from toolkit.report.videos import short_titles

    db = small_corpus
    v = paths["videos"].videos[0]
    back = read_mp4(v.path)
    assert back["n_frames"] == v.frames and back["video_codec"] == "vp9"
    assert back["audio"] is None  # the small corpus keeps no sound
    o = db.sequence_id(v.sequence)
    tiles = [Tile("recording", db.sequence_indices(o)[:v.frames])]
    for k, title in zip(res["combinations"], short_titles(res["combinations"])):
        idx = path_indices(db, res["combinations"][k]["sequences"][v.sequence]["selected"])
        tiles.append(Tile(title, idx[:v.frames]))
    want = np.stack(list(iter_tiles(db, tiles, size=256)))
    assert back["frames"].shape == want.shape
    some = [0, 17, 33, 49]
    want = want[some].astype(np.int16)
    err = np.abs(back["frames"][some].astype(np.int16) - want)
    assert err.mean() < 3  # the same pictures, up to VP9's loss
    # and not those of another sequence: where the two differ (the mouths, the captions),
    # this video is the first
    other = read_mp4(paths["videos"].videos[-1].path)["frames"][some].astype(np.int16)
    apart = np.abs(other - want).max(axis=-1)
    differ = apart > 40
    assert differ.sum() > 1000
    assert err.max(axis=-1)[differ].mean() < 0.25 * apart[differ].mean()


def test_the_pages_embed_or_link_the_videos_and_state_their_size(report, compare_run):
    res, paths = report
    vids = paths["videos"]
    page = paths["html"].read_text()
    assert page.count("<video ") == len(vids.videos) == 3
    assert page.count('src="data:video/webm;base64,') == 3
    mb = f"{vids.bytes / 1e6:.2f} MB"
    assert f"add {mb}, embedded in this page" in page
    md = paths["md"].read_text()
    for v in vids.videos:
        assert f"]({v.file})" in md and (paths["md"].parent / v.file).is_file()
    assert f"add {mb}, beside this page in videos/" in md
    # --no-embed: the page links the same files
    out = compare_run.parent / "linked"
    linked = render_report(res, out, load_db(compare_run), embed=False)
    page = linked["html"].read_text()
    assert "data:video" not in page
    for v in linked["videos"].videos:
        assert f'src="{v.file}"' in page and (out / v.file).is_file()


def load_db(results_path):
    db, why = results_database(load_results(results_path))
    assert why is None
    return db


def test_without_its_database_the_report_says_why_there_are_no_videos(compare_run, tmp_path,
                                                                      capsys, small_corpus_path):
    res = json.loads(compare_run.read_text())
    res["config"]["corpus"]["db"] = str(tmp_path / "moved.h5")
    moved = tmp_path / "r" / "results.json"
    moved.parent.mkdir()
    moved.write_text(json.dumps(res))
    assert main(["report", str(moved)]) == 0
    said = capsys.readouterr().out
    assert f"the database {tmp_path / 'moved.h5'} is not there; pass it with --db" in said
    page = (moved.parent / "report.html").read_text()
    assert "No videos: the database" in page and "<video" not in page
    assert "No videos: the database" in (moved.parent / "report.md").read_text()
    # --db names it: the videos come back (here linked, not embedded)
    assert main(["report", str(moved), "--db", str(small_corpus_path), "--no-embed"]) == 0
    said = capsys.readouterr().out
    assert "wrote 3 videos to" in said and "linked from report.html" in said
    assert len(list((moved.parent / "videos").glob("*.webm"))) == 3
    assert '<video ' in (moved.parent / "report.html").read_text()


def test_another_database_is_refused_by_its_content_hash(compare_run, tmp_path):
    from toolkit.speaker import make_corpus

    other = tmp_path / "other.h5"
    make_corpus(other, minutes=0.3, fps=25.0, size=32, seed=9)
    db, why = results_database(load_results(compare_run), other)
    assert db is None and "is not the database the results were made from" in why
    assert "pass that one with --db" in why


def test_report_settings_are_checked(compare_run):
    res = load_results(compare_run)
    assert settings(res)["videos"] == 3
    res["config"]["report"]["videos"] = -1
    with pytest.raises(ConfigError, match="report.videos must be a whole number >= 0"):
        settings(res)
    res["config"]["report"] = {"videos": 0}
    paths = render_report(res, compare_run.parent / "none", load_db(compare_run))
    assert paths["videos"].videos == []
    assert "No videos ([report] videos = 0)." in paths["html"].read_text()
    del res["config"]["report"]  # an older results file: the defaults
    assert settings(res)["video_metric"] == "height_rmse"


def test_the_train_report_shows_trained_and_default_beside_the_recording(tmp_path,
                                                                        small_corpus_path,
                                                                        small_corpus):
    from tests.test_train import tiny_cfg
    from toolkit.evaluation.train import run_train
    from toolkit.report.train import render_train_report

    cfg = tiny_cfg(small_corpus_path, refine_evals=0)
    cfg["report"]["video_seconds"] = 1.0
    res = run_train(cfg, "pca", "greedy", tmp_path, log=lambda *a: None)
    write_results(res, tmp_path)
    res = load_results(tmp_path / "results.json")
    trained = res["test"]["per_sequence"]["trained"]
    assert all("selected" in m for m in trained.values())  # train stores its selections
    paths = render_train_report(res, tmp_path, small_corpus)
    vids = paths["videos"]
    ranked = sorted(trained, key=lambda s: (trained[s]["lip"], s))
    assert vids.videos[0].sequence == ranked[0] and vids.videos[-1].sequence == ranked[-1]
    for v in vids.videos:
        assert v.tiles[0] == "recording" and v.tiles[1].startswith("trained (ratio ")
        assert v.tiles[2].startswith("default (ratio ") and v.frames == 25
        assert v.file.startswith("videos/train-") and v.path.is_file()
        # the trained tile is the stored trained selection
        idx = path_indices(small_corpus, res["test"]["per_sequence"]["trained"][v.sequence]
                           ["selected"])[:v.frames]
        want = next(iter_tiles(small_corpus, [Tile("r", idx[:1])], size=256, labels=False))
        got = read_mp4(v.path)["frames"][0]
        geo = tile_geometry(small_corpus, 3, size=256)
        x, y = geo["origins"][1]
        face = got[y:y + geo["tile_height"], x:x + geo["tile_width"]].astype(np.int16)
        assert np.abs(face - want.astype(np.int16)).mean() < 3
    page = paths["html"].read_text()
    assert page.count("<video ") == len(vids.videos) and "trained and the default" in page
    assert all(f"]({v.file})" in paths["md"].read_text() for v in vids.videos)


def test_tile_titles_drop_what_every_combination_shares():
    """A sweep's names differ only at their end; the tiles show that end, nothing is merged."""
    from toolkit.report.videos import short_titles

    sweep = ["lle/viterbi/alpha_c=0.1,continuation=free",
             "lle/viterbi/alpha_c=0.1,continuation=literal", "lle/viterbi/alpha_c=1,continuation=free"]
    assert short_titles(sweep) == ["0.1,free", "0.1,literal", "1,free"]
    assert short_titles(["lle/viterbi", "pca/viterbi"]) == ["lle/viterbi", "pca/viterbi"]
    assert short_titles(["lle/viterbi", "lle/greedy"]) == ["viterbi", "greedy"]
    assert short_titles(["lle/viterbi"]) == ["lle/viterbi"]
    # other keys, or titles that would become equal, are kept whole
    assert short_titles(["a/k=1", "a/j=1"]) == ["k=1", "j=1"]
    assert short_titles(["x/a", "x/a"]) == ["x/a", "x/a"]
