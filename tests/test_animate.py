"""Text to video, end to end: the video decodes, lasts as long as the speech, and the mouth
closes on /p b m/ and opens on /aa/."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.errors import ToolkitError

TEXT = "Bob and Pam bought a mop. Papa, mama, Bob."


@pytest.fixture(scope="module")
def small_db(tmp_path_factory):
    """A half-minute built-in speaker with 32x32 mouths and background frames."""
    from toolkit.data.database import load_database
    from toolkit.speaker import make_corpus

    path = tmp_path_factory.mktemp("animate") / "small.h5"
    make_corpus(path, minutes=0.5, size=32, seed=0)
    return load_database(path)


@pytest.fixture(scope="module")
def result(small_db, tmp_path_factory):
    from toolkit.animate.pipeline import animate

    out = tmp_path_factory.mktemp("video")
    return animate(TEXT, out / "demo.mp4", db=small_db, features="pca",
                   strip=out / "strip.png", progress=False)


@pytest.fixture(scope="module")
def decoded(result):
    from toolkit.video import read_mp4

    return read_mp4(result["out"])


def test_video_decodes_and_frame_count_is_duration_times_fps(result, decoded, small_db):
    fps = small_db.fps
    assert decoded["fps"] == pytest.approx(fps)
    assert decoded["n_frames"] == result["frames"] == len(result["indices"])
    assert decoded["n_frames"] == round(result["audio_duration"] * fps)
    assert decoded["video_codec"] == "h264"
    bg = small_db.background
    assert decoded["frames"].shape[1:3] == (bg.shape[1] + bg.shape[1] % 2,
                                           bg.shape[2] + bg.shape[2] % 2)


def test_audio_length_matches_video_length_within_one_frame(result, decoded, small_db):
    audio_s = len(decoded["audio"]) / decoded["sample_rate"]
    assert abs(audio_s - decoded["duration"]) < 1.0 / small_db.fps
    assert abs(result["audio_duration"] - decoded["duration"]) < 1.0 / small_db.fps
    assert decoded["audio_start"] == pytest.approx(0.0, abs=1e-3)
    assert np.abs(decoded["audio"]).max() > 0.05  # it is speech, not silence


def test_mouth_is_closed_on_bilabials_and_open_on_aa(result, small_db):
    # with the published parameters (alpha_c / alpha_t = 1): natural continuations are
    # free, so Viterbi plays a recorded /aa/ through its open middle instead of repeating
    # its nearly closed first frame
    height = small_db.geometry[np.asarray(result["indices"]), 0]
    labels = np.asarray(result["frame_phones"])
    closed = height[np.isin(labels, ["P", "B", "M"])]
    open_ = height[labels == "AA"]
    assert len(closed) >= 5 and len(open_) >= 5
    # the speaker's own range: closed lips near its smallest heights, /aa/ near its largest
    lo, hi = np.percentile(small_db.geometry[:, 0], [5, 95])
    assert np.median(closed) < lo + 0.25 * (hi - lo)
    assert np.median(open_) > lo + 0.5 * (hi - lo)
    assert np.median(closed) < 0.5 * np.median(open_)


def test_selected_samples_carry_the_target_phone(result, small_db):
    sel = small_db.phones[np.asarray(result["indices"])]
    labels = np.asarray(result["frame_phones"])
    present = np.isin(labels, list(set(small_db.phones)))
    assert (sel[present] == labels[present]).all()


def test_blended_region_has_no_hard_edge_in_the_video(result, small_db):
    """At the rim of the mask the picture departs from the face gently, without a step."""
    import cv2

    from toolkit.animate.render import (
        background_index,
        database_mask,
        render_frames,
    )
    from toolkit.data.pose import pose_matrix

    idx = np.asarray(result["indices"])
    soft_mask = database_mask(small_db)
    hard_mask = (soft_mask > 0.01).astype(np.float32)  # the same ellipse, cut out sharply
    h, w = small_db.image_shape[:2]
    H, W = small_db.background.shape[1:3]

    def rim_gradient(frames):
        """Largest gradient of (frame - face) on the mask's outer rim, grey levels/pixel."""
        worst = 0.0
        for k in range(0, len(frames), 5):
            b = int(background_index(k, len(small_db.background)))
            M = pose_matrix(small_db.background_mouth[b], (h, w))
            alpha = cv2.warpAffine(soft_mask, M, (W, H), flags=cv2.INTER_LINEAR)
            rim = (alpha > 0.01) & (alpha < 0.5)  # skin around the mouth, no lips
            diff = frames[k].astype(float) - small_db.background[b].astype(float)
            gy, gx = np.gradient(diff.mean(axis=2))
            worst = max(worst, float(np.hypot(gx, gy)[rim].max()))
        return worst

    soft = rim_gradient(render_frames(small_db, idx))
    hard = rim_gradient(render_frames(small_db, idx, mask=hard_mask, match_colour=False))
    assert soft < 15.0  # the cut is ~85 with this speaker; what is left is mouth shading
    assert soft < 0.25 * hard  # the measure sees a step when there is one


def test_strip_is_written_with_labelled_frames(result):
    import cv2

    img = cv2.imread(result["strip"])
    assert img is not None
    shown = result["strip_frames"]
    assert 2 <= len(shown) <= 12 and shown[0] == 0 and shown[-1] == result["frames"] - 1
    # text in the label band: dark pixels under each tile
    band = img[-40:]
    assert (band < 100).any()


def test_long_text_is_spoken_in_chunks_with_progress_and_stays_in_sync(small_db, tmp_path,
                                                                      capsys):
    from toolkit.animate.pipeline import animate
    from toolkit.animate.tts import CHUNK_CHARS
    from toolkit.video import read_mp4

    text = " ".join(["Bob bought a map for mama."] * 16)
    assert len(text) > CHUNK_CHARS
    s = animate(text, tmp_path / "long.mp4", db=small_db, features="pca", progress=True)
    err = capsys.readouterr().err
    assert "speech" in err and "video" in err  # the progress bars of both long stages
    v = read_mp4(tmp_path / "long.mp4", with_frames=False)
    assert v["n_frames"] == s["frames"] == round(s["audio_duration"] * small_db.fps)
    assert abs(len(v["audio"]) / v["sample_rate"] - v["duration"]) < 1 / small_db.fps
    assert s["phones"].count("M") >= 16


def test_no_db_uses_the_cached_builtin_speaker(small_db, tmp_path, monkeypatch):
    import toolkit.speaker.builtin
    from toolkit.animate.pipeline import animate

    calls = []

    def fake_builtin(*a, **k):
        calls.append(a)
        return small_db

    monkeypatch.setattr(toolkit.speaker.builtin, "builtin_database", fake_builtin)
    s = animate("mama", tmp_path / "m.mp4", features="pca", progress=False)
    assert calls and s["synthetic"] and (tmp_path / "m.mp4").exists()


@pytest.mark.parametrize("text, message", [("", "nothing to say"),
                                           (" . , ", "no pronounceable words")])
def test_bad_text_is_a_clear_error_and_writes_nothing(small_db, tmp_path, text, message):
    from toolkit.animate.pipeline import animate

    with pytest.raises(ToolkitError, match=message):
        animate(text, tmp_path / "x.mp4", db=small_db, features="pca", progress=False)
    assert not (tmp_path / "x.mp4").exists()


def test_unknown_selector_lists_the_installed_ones(small_db, tmp_path):
    from toolkit.animate.pipeline import animate

    with pytest.raises(ToolkitError, match="viterbi"):
        animate("mama", tmp_path / "x.mp4", db=small_db, selector="nosuch", progress=False)


def test_animate_command(small_db, tmp_path, capsys):
    from toolkit.cli import main

    out = tmp_path / "c.mp4"
    rc = main(["animate", "--text", "Pam bought a map", "--out", str(out), "--db",
               small_db.path, "--features", "pca", "--strip", str(tmp_path / "s.png")])
    printed = capsys.readouterr().out
    assert rc == 0, printed
    assert out.exists() and (tmp_path / "s.png").exists()
    assert "frames at 25 fps" in printed and "real time" in printed
    assert main(["animate", "--text", "", "--out", str(out), "--db", small_db.path]) == 2
    assert "nothing to say" in capsys.readouterr().err


