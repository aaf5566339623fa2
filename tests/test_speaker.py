"""The built-in speaker: text, timing, coarticulation, appearance, nuisances, the database."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from toolkit.data.alignment import Alignment
from toolkit.data.database import load_database
from toolkit.data.phones import ARPABET, DEFAULT_INVENTORY
from toolkit.data.pose import pose_matrix
from toolkit.errors import ConfigError, ToolkitError
from toolkit.speaker import (
    ARTICULATION_NAMES,
    NEUTRAL,
    make_corpus,
    phone_targets,
    render_mouth,
    trajectory,
)
from toolkit.speaker import text as text_mod
from toolkit.speaker.durations import LEADING_SILENCE, TRAILING_SILENCE, time_sentence
from toolkit.speaker.render import render_clean

SIZE = 32


@pytest.fixture(scope="session")
def corpus():
    """One minute of the built-in speaker at 32x32 (shared by the tests of this file)."""
    return make_corpus(None, minutes=1.0, fps=25.0, size=SIZE, seed=0)


def lip_extent(img, threshold=0.6):
    """Outer lip height and width measured from an image: extent of the lip-coloured mask.

    Lips, cavity and tongue are red (green/red below ``threshold``); skin, its shadows and the
    teeth are not. The rows of the nostrils at the top are ignored.
    """
    f = img.astype(float)
    mask = f[..., 1] / np.maximum(f[..., 0], 1.0) < threshold
    mask[: int(0.26 * img.shape[0])] = False
    ys, xs = np.nonzero(mask)
    return ys.max() - ys.min() + 1, xs.max() - xs.min() + 1


def medians(db, phones, column):
    sel = np.isin(db.phones, phones)
    return float(np.median(db.geometry[sel, column])) if sel.any() else np.nan


# --- text --------------------------------------------------------------------------------
def test_every_vocabulary_word_is_in_cmudict():
    d = text_mod._cmudict()
    missing = [w for w in text_mod.VOCABULARY if w not in d]
    assert missing == []


def test_vocabulary_covers_every_arpabet_phone():
    assert text_mod.phone_coverage() == set(ARPABET)


def test_every_corpus_word_is_in_cmudict_and_texts_differ(corpus):
    d = text_mod._cmudict()
    words = {w for t in corpus.sequence_texts for w in t.replace(",", " ").split()}
    assert words and all(w in d for w in words)
    assert len(set(corpus.sequence_texts)) == corpus.n_sequences


def test_pronunciations_come_from_cmudict():
    tokens = text_mod.phrase_tokens("the boy")
    assert [t.phone for t in tokens] == ["DH", "AH", "B", "OY"]
    assert tokens[-1].phrase_final and tokens[-1].stress == 1 and not tokens[0].phrase_final


def test_unknown_word_is_an_error_naming_it():
    with pytest.raises(ToolkitError, match="'qzxv' is not in the CMU pronouncing dictionary"):
        text_mod.pronounce("qzxv")


# --- durations ---------------------------------------------------------------------------
def test_sentences_start_and_end_with_silence_and_pause_between_phrases(corpus):
    seg = corpus.segments
    for os_ in range(corpus.n_sequences):
        sel = seg["os"] == os_
        labels = [DEFAULT_INVENTORY[i] for i in seg["phone"][sel]]
        dur = seg["end"][sel] - seg["start"][sel]
        assert labels[0] == labels[-1] == "SIL"
        assert dur[0] >= LEADING_SILENCE[0] and dur[-1] >= TRAILING_SILENCE[0] > 0.2
        assert labels.count("SP") == corpus.sequence_texts[os_].count(",")
        assert "SIL" not in labels[1:-1]


def test_speaking_rate_varies_between_sentences():
    rng = np.random.default_rng(1)
    _, phrases = text_mod.random_text(rng)
    rates = [time_sentence(phrases, rng, 25.0).rate for _ in range(40)]
    assert np.std(rates) / np.mean(rates) > 0.08
    # The same phones at a faster rate are shorter.
    a, b = sorted((time_sentence(phrases, np.random.default_rng(s), 25.0) for s in range(20)),
                  key=lambda t: t.rate)[::19]
    speech = lambda t: t.ends[-2] - t.starts[1]  # noqa: E731
    assert speech(b) < speech(a)


def test_corpus_speech_rate_differs_between_sequences(corpus):
    seg = corpus.segments
    rates = []
    for os_ in range(corpus.n_sequences):
        sel = seg["os"] == os_
        ph = seg["phone"][sel]
        speech = (ph != DEFAULT_INVENTORY.index("SIL")) & (ph != DEFAULT_INVENTORY.index("SP"))
        rates.append(speech.sum() / (seg["end"][sel] - seg["start"][sel])[speech].sum())
    assert np.std(rates) / np.mean(rates) > 0.05


# --- coarticulation ----------------------------------------------------------------------
def _traj(phones, durs, fps=100.0):
    ends = np.cumsum(durs)
    starts = np.concatenate([[0.0], ends[:-1]])
    t = (np.arange(int(ends[-1] * fps)) + 0.5) / fps
    stress = [1 if p in ("AA", "UW", "IY") else -1 for p in phones]
    return t, starts, ends, trajectory(phones, stress, starts, ends, t)


def _at(t, starts, ends, k):
    return np.argmin(np.abs(t - (starts[k] + ends[k]) / 2))


def test_bilabials_close_the_lips_between_open_vowels():
    t, s, e, x = _traj(["SIL", "AA", "M", "AA", "SIL"], [0.3, 0.15, 0.08, 0.15, 0.3])
    closure, jaw = ARTICULATION_NAMES.index("lip_closure"), ARTICULATION_NAMES.index("jaw_open")
    assert x[_at(t, s, e, 2), closure] > 0.95
    assert x[_at(t, s, e, 1), closure] < 0.2 and x[_at(t, s, e, 1), jaw] > 0.8


def test_labiodentals_tuck_the_lower_lip():
    t, s, e, x = _traj(["SIL", "AA", "F", "AA", "SIL"], [0.3, 0.15, 0.09, 0.15, 0.3])
    tuck = ARTICULATION_NAMES.index("lower_lip_tuck")
    assert x[_at(t, s, e, 2), tuck] > 0.9 and x[_at(t, s, e, 1), tuck] < 0.1


def test_rounding_is_anticipated_across_consonants():
    pr = ARTICULATION_NAMES.index("protrusion")
    t1, s1, e1, x_uw = _traj(["SIL", "S", "T", "UW", "SIL"], [0.3, 0.1, 0.07, 0.12, 0.3])
    t2, s2, e2, x_iy = _traj(["SIL", "S", "T", "IY", "SIL"], [0.3, 0.1, 0.07, 0.12, 0.3])
    # The /t/ before /uw/ is rounded, the /t/ before /iy/ is not.
    assert x_uw[_at(t1, s1, e1, 2), pr] > x_iy[_at(t2, s2, e2, 2), pr] + 0.3


def test_diphthongs_move_between_two_targets():
    assert phone_targets("AY").shape == (2, 6)
    t, s, e, x = _traj(["SIL", "AY", "SIL"], [0.3, 0.3, 0.3])
    spread = ARTICULATION_NAMES.index("lip_spread")
    early = x[np.argmin(np.abs(t - (s[1] + 0.07))), spread]
    late = x[np.argmin(np.abs(t - (e[1] - 0.07))), spread]
    assert late > early + 0.2


def test_corpus_articulation_is_physically_sensible(corpus):
    a = corpus.articulation
    col = {n: i for i, n in enumerate(corpus.articulation_names)}
    ph = corpus.phones
    assert tuple(corpus.articulation_names) == ARTICULATION_NAMES
    assert a.dtype == np.float32 and a.min() >= 0 and a.max() <= 1
    assert np.median(a[np.isin(ph, ["P", "B", "M"]), col["lip_closure"]]) > 0.9
    assert np.median(a[np.isin(ph, ["F", "V"]), col["lower_lip_tuck"]]) > 0.7
    assert (np.median(a[ph == "UW", col["protrusion"]])
            > np.median(a[ph == "IY", col["protrusion"]]) + 0.3)
    assert np.median(a[ph == "AA", col["jaw_open"]]) > np.median(a[ph == "IY", col["jaw_open"]])


def test_mouth_height_is_near_its_minimum_at_bilabials(corpus):
    height = corpus.geometry[:, 0]
    pbm = medians(corpus, ["P", "B", "M"], 0)
    assert pbm <= np.percentile(height, 5)
    for vowel in ("AA", "AE", "AH", "IY", "UW", "OW", "EH"):
        assert pbm < medians(corpus, [vowel], 0)


def test_height_larger_at_aa_than_iy_and_width_smaller_at_uw_than_iy(corpus):
    assert medians(corpus, ["AA"], 0) > medians(corpus, ["IY"], 0) + 2.0
    assert medians(corpus, ["UW"], 1) < medians(corpus, ["IY"], 1) - 2.0


# --- appearance --------------------------------------------------------------------------
def test_stored_geometry_matches_the_rendered_image(corpus):
    measured = np.array([lip_extent(img) for img in corpus.images])
    err = measured - corpus.geometry
    assert np.median(np.abs(err), axis=0).max() < 0.6
    assert np.percentile(np.abs(err), 95, axis=0).max() < 1.5
    for c in range(2):
        assert np.corrcoef(measured[:, c], corpus.geometry[:, c])[0, 1] > 0.95


def test_render_mouth_geometry_matches_image_and_follows_scale():
    params = np.stack([phone_targets(p)[-1] for p in ("M", "AA", "IY", "UW", "F", "TH")])
    images, geo = render_mouth(params, 64)
    assert images.shape == (6, 64, 64, 3) and images.dtype == np.uint8
    measured = np.array([lip_extent(i) for i in images])
    assert np.abs(measured - geo).max() < 1.5
    jitter = np.tile([0.0, 0.0, 1.1, 0.0], (6, 1))
    _, geo_big = render_mouth(params, 64, jitter=jitter)
    np.testing.assert_allclose(geo_big, geo * 1.1, rtol=1e-5)


def _dark(img):
    return int((img.max(axis=-1) < 70).sum())


def _teeth(img):
    f = img.astype(int)
    return int(((f.min(axis=-1) > 180) & (f.max(axis=-1) - f.min(axis=-1) < 40)).sum())


def test_cavity_and_teeth_show_with_opening_only():
    (m, aa, iy, f), _ = render_mouth(np.stack([phone_targets(p)[-1]
                                               for p in ("M", "AA", "IY", "F")]), 64)
    assert _dark(m) == 0 and _teeth(m) == 0
    assert _dark(aa) > 40 and _teeth(aa) > 40
    assert _teeth(iy) > 10 and _teeth(f) > 10      # spread lips and a tucked lip bare teeth


def test_tongue_tip_shows_at_dentals():
    base = phone_targets("TH")[0].copy()
    no_tip = base.copy()
    no_tip[ARTICULATION_NAMES.index("tongue_tip")] = 0.0
    (th, none), _ = render_mouth(np.stack([base, no_tip]), 64)
    tongue = lambda im: int(((im[..., 0] > 150) & (im[..., 1] < 110)  # noqa: E731
                             & (np.arange(64)[:, None] > 26)).sum())
    assert tongue(th) > tongue(none) + 10


def test_appearance_is_a_nonlinear_function_of_articulation():
    rng = np.random.default_rng(0)
    params = rng.uniform(0, 1, size=(300, 6))
    images, _ = render_mouth(params, 24)
    x = np.hstack([params, np.ones((300, 1))])
    y = images.reshape(300, -1).astype(float)
    coef, *_ = np.linalg.lstsq(x, y, rcond=None)
    resid = y - x @ coef
    explained = 1 - resid.var(axis=0).sum() / y.var(axis=0).sum()
    # A linear model of the pixels leaves a large part of the variance unexplained.
    assert explained < 0.8
    # And the mouth half-way between closed and open is not the blend of the two images.
    a, b = phone_targets("M")[0], phone_targets("AA")[0]
    (ia, ib, im), _ = render_mouth(np.stack([a, b, (a + b) / 2]), 64)
    blend = (ia.astype(float) + ib) / 2
    assert np.abs(im - blend).mean() > 5


def test_render_mouth_rejects_wrong_parameter_shape():
    with pytest.raises(ValueError, match=r"params must have shape \(n, 6\)"):
        render_mouth(np.zeros((3, 5)), 32)


# --- nuisances ---------------------------------------------------------------------------
def test_pose_jitter_and_sensor_noise_vary_identical_articulation():
    params = np.tile(NEUTRAL, (20, 1))
    clean, _ = render_mouth(params, 32)
    noisy, geo = render_mouth(params, 32, np.random.default_rng(0))
    assert (clean == clean[0]).all()
    d = np.abs(noisy.astype(float) - clean).mean(axis=(1, 2, 3))
    assert (d > 0.5).all()
    assert geo[:, 1].std() > 0.05          # the residual scale error changes the size


def test_illumination_drifts_between_sequences(corpus):
    # Mean colour of a skin patch (bottom left corner) per sequence.
    patch = corpus.images[:, -6:, :6].reshape(len(corpus), -1, 3).mean(axis=1)
    per_seq = np.array([patch[corpus.os == s].mean(axis=0) for s in range(corpus.n_sequences)])
    assert per_seq[:, 0].std() > 3.0
    ratio = per_seq[:, 2] / per_seq[:, 1]
    assert ratio.std() > 0.01               # colour balance, not only brightness


# --- the database ------------------------------------------------------------------------
def test_corpus_has_the_requested_length_and_fields(corpus):
    db = corpus
    assert len(db) == 1500 and db.fps == 25.0 and db.images.shape == (1500, SIZE, SIZE, 3)
    assert db.images.dtype == np.uint8 and db.geometry.shape == (1500, 2)
    assert db.sequence_names[0] == "syn0001"
    assert db.background.shape == (250, 4 * SIZE, 4 * SIZE, 3)
    assert db.background.dtype == np.uint8 and db.background_mouth.shape == (250, 4)
    p = db.provenance
    assert p["synthetic"] is True and p["seed"] == 0 and p["generator"] == "toolkit.speaker"
    assert (p["minutes"], p["fps"], p["size"]) == (1.0, 25.0, SIZE) and "toolkit_version" in p
    assert not any("time" in k or "date" in k for k in p)
    db.validate()


def test_frame_labels_match_the_segments(corpus):
    for os_ in range(corpus.n_sequences):
        idx = corpus.sequence_indices(os_)
        assert (corpus.fn[idx] == np.arange(idx.size)).all()
        al = corpus.alignment(os_)
        assert isinstance(al, Alignment) and al.source.endswith("(database)")
        assert al.n_frames(corpus.fps) == idx.size
        assert al.sample(corpus.fps) == list(corpus.phones[idx])
        assert al.starts[0] == 0 and np.allclose(al.starts[1:], al.ends[:-1])


def test_every_phone_of_the_inventory_occurs_in_ten_minutes_of_text():
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(150):  # about ten minutes of sentences
        for tokens in text_mod.random_text(rng)[1]:
            seen |= {t.phone for t in tokens}
    assert seen == set(ARPABET)


def test_same_seed_same_arrays_and_file_bytes(tmp_path):
    a = make_corpus(tmp_path / "a.h5", minutes=0.1, size=16, seed=3)
    b = make_corpus(tmp_path / "b.h5", minutes=0.1, size=16, seed=3)
    c = make_corpus(None, minutes=0.1, size=16, seed=4)
    for name in ("images", "os", "fn", "phone", "geometry", "articulation", "background",
                 "background_mouth"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.sequence_texts == b.sequence_texts and a.provenance == b.provenance
    digest = lambda p: hashlib.sha256(p.read_bytes()).hexdigest()  # noqa: E731
    assert digest(tmp_path / "a.h5") == digest(tmp_path / "b.h5")
    assert c.sequence_texts != a.sequence_texts
    assert not np.array_equal(c.images[:10], a.images[:10])


def test_round_trip_through_the_file(corpus, tmp_path):
    path = corpus.save(tmp_path / "c.h5")
    back = load_database(path)
    for name in ("images", "os", "fn", "phone", "geometry", "articulation", "background",
                 "background_mouth"):
        np.testing.assert_array_equal(getattr(back, name), getattr(corpus, name))
    for k in ("os", "start", "end", "phone"):
        np.testing.assert_array_equal(back.segments[k], corpus.segments[k])
    assert back.sequence_names == corpus.sequence_names
    assert back.sequence_texts == corpus.sequence_texts
    assert back.provenance == corpus.provenance and back.synthetic
    assert back.articulation_names == ARTICULATION_NAMES
    assert back.content_hash == corpus.content_hash


def test_out_none_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    db = make_corpus(None, minutes=0.05, size=16)
    assert len(db) == 75 and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("kwargs, message", [
    (dict(size=8), "size=8: the mouth image size must be an integer from 16"),
    (dict(size=32.5), "size=32.5"),
    (dict(minutes=0.01), "minutes=0.01: the built-in speaker needs at least"),
    (dict(fps=0), "fps=0: the frame rate must be between 1 and 240"),
    (dict(seed=-1), "seed=-1: the seed must be a non-negative integer"),
])
def test_bad_arguments_are_rejected_with_the_fix(kwargs, message, tmp_path):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(")):
        make_corpus(tmp_path / "x.h5", **{"minutes": 0.1, "size": 16, **kwargs})
    assert not (tmp_path / "x.h5").exists()


# --- the background ----------------------------------------------------------------------
def test_background_mouth_pose_is_exact(corpus):
    import cv2

    clean, _ = render_clean(np.tile(NEUTRAL, (1, 1)), SIZE)
    F = corpus.background.shape[1]
    for i in (0, 77, 249):
        m = pose_matrix(corpus.background_mouth[i], SIZE)
        warped = cv2.warpAffine(clean[0], m, (F, F), flags=cv2.INTER_LINEAR)
        inside = cv2.warpAffine(np.full((SIZE, SIZE), 255, np.uint8), m, (F, F)) == 255
        lips_bg = (corpus.background[i, ..., 1].astype(float)
                   / np.maximum(corpus.background[i, ..., 0], 1) < 0.6) & inside
        lips_w = (warped[..., 1].astype(float) / np.maximum(warped[..., 0], 1) < 0.6) & inside
        lips_bg[: int(m[1, 2] + 0.3 * SIZE * m[0, 0])] = False   # lips only, not nostrils
        lips_w[: int(m[1, 2] + 0.3 * SIZE * m[0, 0])] = False
        iou = (lips_bg & lips_w).sum() / (lips_bg | lips_w).sum()
        assert iou > 0.9
        c_bg = np.argwhere(lips_bg).mean(axis=0)
        c_w = np.argwhere(lips_w).mean(axis=0)
        assert np.abs(c_bg - c_w).max() < 0.3     # a one-pixel error moves it by ~1


def test_background_has_head_motion_and_blinks(corpus):
    pose = corpus.background_mouth
    assert np.ptp(pose[:, 0]) > 2 and np.ptp(pose[:, 1]) > 1          # translation (px)
    assert np.ptp(pose[:, 3]) > np.deg2rad(1.0)                        # rotation
    assert np.ptp(pose[:, 2]) > 0.01 * pose[:, 2].mean()               # scale
    assert np.abs(np.diff(pose[:, 0])).max() < 2.0                     # smooth
    # Blinks: the eye region's brightness dips briefly when the lids close.
    F = corpus.background.shape[1]
    eyes = corpus.background[:, int(0.31 * F):int(0.39 * F), int(0.3 * F):int(0.7 * F)]
    whites = (eyes.min(axis=-1) > 200).sum(axis=(1, 2))
    assert whites.max() > 0 and (whites < 0.3 * whites.max()).sum() >= 2
