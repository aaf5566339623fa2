"""Ingest the built-in speaker back from video: compare results must stay close.

Every sequence of a small built-in corpus is rendered as a full-face H.264 video (its mouth
samples pasted into the background frames with the stored pose), with its phone alignment
as a TextGrid and an OpenFace-style landmark CSV; `toolkit ingest --append` builds a new
database from them, and the comparison harness must score it like the original.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("av")

from tests.test_ingest import face_frame_transforms, openface_csv, render_face_video  # noqa: E402
from toolkit.config import load_config  # noqa: E402
from toolkit.data.database import load_database  # noqa: E402
from toolkit.evaluation.compare import run_compare  # noqa: E402
from toolkit.ingest.pipeline import ingest  # noqa: E402
from toolkit.video import write_mp4  # noqa: E402


@pytest.fixture(scope="module")
def ingested(small_corpus, tmp_path_factory):
    db = small_corpus
    tmp = tmp_path_factory.mktemp("reingest")
    out = tmp / "ingested.h5"
    for o in range(db.n_sequences):
        idx = db.sequence_indices(o)
        frames, poses, lips = render_face_video(db, idx)
        name = db.sequence_names[o]
        video = tmp / f"{name}.mp4"
        write_mp4(video, frames, db.fps, crf=8)
        (tmp / f"{name}.TextGrid").write_text(db.alignment(o).to_textgrid())
        c, t = face_frame_transforms(poses, db.image_shape[0])
        csv = openface_csv(tmp / f"{name}.csv", (c, t), lips, np.full(len(idx), 0.97),
                           np.ones(len(idx)))
        ingest(video, tmp / f"{name}.TextGrid", out, landmarks=csv, size=db.image_shape[0],
               append=o > 0, smooth=0, background=o == 0, text=db.sequence_texts[o])
    return load_database(out)


def test_ingested_database_matches_the_original_sample_for_sample(small_corpus, ingested):
    db, new = small_corpus, ingested
    assert new.sequence_names == db.sequence_names
    assert len(new) == len(db)
    np.testing.assert_array_equal(new.phone, db.phone)
    np.testing.assert_array_equal(new.fn, db.fn)
    assert np.abs(new.geometry - db.geometry).max() < 0.05
    assert new.synthetic is False


def test_compare_results_of_the_ingested_database_are_close_to_the_original(small_corpus,
                                                                             ingested):
    db = small_corpus
    test = [db.sequence_names[i] for i in (1, 4, 7, 10)]
    cfg = load_config(overrides={"features": {"names": ["pca"]},
                                 "selectors": {"names": ["viterbi"]},
                                 "split": {"test_sequences": test},
                                 "metrics": {"bootstrap": 100, "scatter_samples": 200}})
    a = run_compare(cfg, db=db, log=lambda *x: None)["summary"]["means"]["pca/viterbi"]
    b = run_compare(cfg, db=ingested, log=lambda *x: None)["summary"]["means"]["pca/viterbi"]
    for m in ("height_rmse", "width_rmse"):
        assert abs(a[m]["mean"] - b[m]["mean"]) < 0.3 * a[m]["mean"] + 0.3, m
    for m in ("height_corr", "width_corr"):
        assert abs(a[m]["mean"] - b[m]["mean"]) < 0.1, m
    assert abs(a["mean_run"]["mean"] - b["mean_run"]["mean"]) < 0.35 * a["mean_run"]["mean"]
    print({m: (round(a[m]["mean"], 3), round(b[m]["mean"], 3)) for m in a if m in b})
    # the re-cut images differ from the originals by resampling and H.264 coding only
    assert b["pixel_rmse"]["mean"] < a["pixel_rmse"]["mean"] + 6
