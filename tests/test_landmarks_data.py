"""Mouth landmarks in the database (schema 2, version 1 still read), the built-in speaker's
exact lip landmarks, and the landmark metrics (LMD, bilabial lip-closure timing)."""

from __future__ import annotations

import dataclasses

import h5py
import numpy as np
import pytest

from toolkit.data.database import SCHEMA_VERSION, load_database
from toolkit.data.landmarks import MOUTH_POINTS, inner_gap, mouth_row, mouth_width
from toolkit.errors import DatabaseError
from toolkit.evaluation import metrics
from toolkit.registry import make_metric
from toolkit.testing import random_database


def _with_landmarks(db, seed=0):
    rng = np.random.default_rng(seed)
    return dataclasses.replace(db, landmarks=rng.random((len(db), 20, 2)).astype(np.float32) * 16)


# --------------------------------------------------------------------------------------
# The database
# --------------------------------------------------------------------------------------
def test_landmarks_round_trip_with_their_point_numbers(tmp_path):
    db = _with_landmarks(random_database())
    db.landmarks[3] = np.nan  # unknown for one sample
    db.save(tmp_path / "db.h5")
    back = load_database(tmp_path / "db.h5")
    assert back.landmarks.dtype == np.float32 and back.landmarks.shape == (len(db), 20, 2)
    np.testing.assert_array_equal(back.landmarks, db.landmarks)
    with h5py.File(tmp_path / "db.h5") as f:
        assert f.attrs["schema_version"] == SCHEMA_VERSION == 2
        assert f["landmarks"].attrs["points"] == str(list(MOUTH_POINTS))
    assert back.summary()["landmarks"] == len(db) - 1
    assert metrics.provided_inputs(back) >= {"landmarks", "phones"}
    assert "landmarks" not in metrics.provided_inputs(random_database())


def test_a_version_1_file_is_still_read_without_landmarks(tmp_path):
    db = _with_landmarks(random_database())
    db.save(tmp_path / "v1.h5")
    with h5py.File(tmp_path / "v1.h5", "a") as f:  # what version 1 wrote: no /landmarks
        f.attrs["schema_version"] = 1
        del f["landmarks"]
    back = load_database(tmp_path / "v1.h5")
    assert back.landmarks is None
    np.testing.assert_array_equal(back.images, db.images)


def test_a_newer_version_names_it_and_says_to_upgrade(tmp_path):
    random_database().save(tmp_path / "v3.h5")
    with h5py.File(tmp_path / "v3.h5", "a") as f:
        f.attrs["schema_version"] = 3
    with pytest.raises(DatabaseError, match=r"v3\.h5: schema version 3 is newer than this "
                                            r"toolkit reads \(versions 1, 2\); upgrade the "
                                            "toolkit"):
        load_database(tmp_path / "v3.h5")


def test_landmarks_of_the_wrong_shape_or_length_are_refused():
    db = random_database()
    with pytest.raises(DatabaseError, match=r"landmarks must have shape \(n, 20, 2\)"):
        dataclasses.replace(db, landmarks=np.zeros((len(db), 68, 2)))
    with pytest.raises(DatabaseError, match="landmarks=3"):
        dataclasses.replace(db, landmarks=np.zeros((3, 20, 2)))


def test_the_pair_of_a_selection_carries_landmarks_and_phones():
    db = _with_landmarks(random_database())
    rec, syn = db.sequence_indices(0), db.sequence_indices(1)
    pair = metrics.SequencePair.from_database(db, rec, syn)
    np.testing.assert_array_equal(pair.rec_landmarks, db.landmarks[rec])
    np.testing.assert_array_equal(pair.syn_landmarks, db.landmarks[syn])
    assert list(pair.phones) == list(db.phones[rec])
    assert {"landmarks", "phones"} <= pair.provides()


# --------------------------------------------------------------------------------------
# The built-in speaker's lips
# --------------------------------------------------------------------------------------
def test_the_builtin_speaker_stores_its_lip_model_as_landmarks(small_corpus):
    db = small_corpus
    lm = db.landmarks
    assert lm.shape == (len(db), 20, 2) and np.isfinite(lm).all()
    # Outer height at the midline (57 - 51) and corner-to-corner width (54 - 48) are the
    # stored geometry, jitter included.
    h = np.linalg.norm(lm[:, mouth_row(57)] - lm[:, mouth_row(51)], axis=1)
    np.testing.assert_allclose(h, db.geometry[:, 0], atol=1e-3)
    np.testing.assert_allclose(mouth_width(lm), db.geometry[:, 1], atol=1e-3)
    # Lips are closed on bilabials, open on open vowels.
    ratio = inner_gap(lm) / mouth_width(lm)
    bil = np.isin(db.phones, ("P", "B", "M"))
    vowel = np.isin(db.phones, ("AA", "AE", "AO"))
    assert np.median(ratio[bil]) < 0.02 < 0.08 < np.median(ratio[vowel])
    assert metrics.lip_closed(lm)[bil].mean() > 0.9


def test_the_landmarks_lie_on_the_rendered_lips():
    from toolkit.speaker import render

    # Open mouth (jaw open, no closure), clean rendering, and the same mouth turned.
    params = np.array([[0.8, 0.3, 0.1, 0.0, 0.0, 0.2]])
    size = 128
    img, _ = render.render_clean(params, size)
    lm = render.mouth_landmarks(params, size)[0]
    rgb = img[0].astype(float)
    red = rgb[..., 0] - rgb[..., 1]  # lips are redder than skin, the opening is dark
    grey = rgb.mean(axis=2)
    skin = red[5, size // 2]

    def at(a, p):
        x, y = np.rint(p).astype(int)
        return a[y, x]

    # Halfway between the outer and the inner contour is lip; outside the outer contour is
    # skin; between the inner midline points is the (dark) mouth opening.
    r = mouth_row
    for outer, inner in ((51, 62), (57, 66), (50, 61), (56, 65)):
        assert at(red, (lm[r(outer)] + lm[r(inner)]) / 2) > skin + 20, (outer, inner)
    for p, step in ((51, -3), (57, 4), (48, 0), (54, 0)):
        side = [0, step] if step else [-3 if p == 48 else 3, 0]
        assert abs(at(red, lm[r(p)] + side) - skin) < 15, p
    assert at(grey, (lm[r(62)] + lm[r(66)]) / 2) < 90
    # With a residual pose the points move with the image: the jittered points are the
    # clean ones through the same pose matrix.
    jitter = np.array([[1.5, -2.0, 1.1, np.deg2rad(8.0)]])
    moved = render.mouth_landmarks(params, size, jitter)[0]
    m = render.pose_matrix(render.jitter_pose(jitter, size), size)[0]
    np.testing.assert_allclose(moved, np.c_[lm, np.ones(20)] @ m.T, atol=1e-3)


# --------------------------------------------------------------------------------------
# The metrics
# --------------------------------------------------------------------------------------
def _pair(rec_lm, syn_lm, phones, fps=25.0):
    t = len(rec_lm)
    z = np.zeros(t, int)
    return metrics.SequencePair(fps=fps, rec_os=z, rec_fn=np.arange(t), syn_os=z + 1,
                                syn_fn=np.arange(t), rec_landmarks=rec_lm,
                                syn_landmarks=syn_lm, phones=np.asarray(phones))


def test_lmd_is_the_mean_point_distance_and_skips_unknown_frames():
    rng = np.random.default_rng(0)
    a = rng.random((10, 20, 2)) * 30
    b = a + [3.0, 4.0]
    assert make_metric("lmd").score(_pair(a, b, ["AA"] * 10)) == pytest.approx(5.0)
    b[2] = np.nan
    b[5, 0] += [6.0, 8.0]  # one point 10 px further off in one frame
    want = (9 * 20 * 5.0 - 5.0 + np.hypot(9.0, 12.0)) / (9 * 20)
    assert metrics.landmark_distance(a, b) == pytest.approx(want)
    assert np.isnan(metrics.landmark_distance(a[:1], b[2:3]))


def _mouth(gaps, width=30.0):
    """20 mouth points of frames with the given inner-lip gaps (pixels)."""
    gaps = np.asarray(gaps, float)
    n = len(gaps)
    out = np.zeros((n, 20, 2))
    u = np.array([-1, -2 / 3, -1 / 3, 0, 1 / 3, 2 / 3, 1, 2 / 3, 1 / 3, 0, -1 / 3, -2 / 3])
    v = np.array([-1, -0.5, 0, 0.5, 1, 0.5, 0, -0.5])
    out[:, :12, 0] = 32 + u * width / 2
    out[:, :12, 1] = 32 + np.where(np.arange(12) <= 6, -6, 6)
    out[:, 12:, 0] = 32 + v * width / 3
    out[:, 12:, 1] = 32 + np.where(np.arange(8) <= 4, -0.5, 0.5)[None] * gaps[:, None]
    return out


def test_lip_closure_error_times_the_synthesis_against_the_recorded_bilabials():
    phones = ["SIL"] * 4 + ["AA"] * 6 + ["M"] * 3 + ["AA"] * 8 + ["B"] * 2 + ["IY"] * 7
    rec_gap = np.full(30, 8.0)
    rec_gap[10:13] = 0.0  # closure on M
    rec_gap[20:23] = 0.0  # closure one frame before B (21-22)
    syn_gap = np.full(30, 8.0)
    syn_gap[12:15] = 0.0  # 2 frames late
    syn_gap[19:22] = 0.0  # 1 frame early
    metric = make_metric("lip_closure_error")
    pair = _pair(_mouth(rec_gap), _mouth(syn_gap), phones)
    offsets, misses = metrics.lip_closure_offsets(pair.rec_landmarks, pair.syn_landmarks,
                                                  phones, 25.0)
    assert list(offsets) == [2, -1] and misses == 0
    assert metric.score(pair) == pytest.approx(1.5)
    assert metric.score(_pair(_mouth(rec_gap), _mouth(rec_gap), phones)) == 0.0
    # A synthesis that never closes misses both: each costs the window (5 frames) + 1.
    assert metric.score(_pair(_mouth(rec_gap), _mouth(np.full(30, 8.0)), phones)) == 6.0
    # Closures away from bilabials are not timed; with none at a bilabial there is nothing
    # to score.
    no_bil = ["AA"] * 30
    assert np.isnan(metric.score(_pair(_mouth(rec_gap), _mouth(syn_gap), no_bil)))
    # A closed gap is relative to the mouth width: 1 px on a 30 px mouth is closed.
    assert metrics.lip_closed(_mouth([1.0, 2.0])).tolist() == [True, False]


def test_the_landmark_metrics_run_on_the_builtin_speaker(small_corpus):
    db = small_corpus
    rec = db.sequence_indices(0)
    other = db.sequence_indices(1)[:len(rec)]
    same = metrics.SequencePair.from_database(db, rec, rec)
    shifted = metrics.SequencePair.from_database(db, rec[:len(other)], other)
    for name in ("lmd", "lip_closure_error"):
        m = make_metric(name)
        assert m.score(same) == 0.0
        assert m.score(shifted) > 0.0
