"""Streaming animation (issue 17): frames with their sound as they are ready, a live
fragmented MP4, ``toolkit animate --stream``."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from toolkit.errors import ToolkitError
from toolkit.video import FragmentedMP4Writer, VideoError, read_mp4

TEXT = "We are working on facial animation. Is it nice?"


@pytest.fixture(scope="module")
def animator(small_corpus_path):
    from toolkit.animate.streaming import StreamingAnimator

    return StreamingAnimator(small_corpus_path, features="pca", lag=10)


def _offline(anim, phones, durations):
    """The offline pipeline's selection and rendering of the same phones."""
    from toolkit.animate.render import render_frames
    from toolkit.selection import synthesise, targets_from_phones

    tg = targets_from_phones(phones, durations, anim.db.fps, anim.db.inventory)
    path = synthesise(anim.db, anim.space.features, targets=tg, selector="viterbi",
                      params=anim.params, exclude_os=())
    return path.indices, render_frames(anim.db, path.indices)


def _phones(db, os_=(2, 3)):
    phones, durs = [], []
    for o in os_:
        al = db.alignment(o)
        phones += list(al.phones)
        durs += list(al.ends - al.starts)
    return phones, np.array(durs)


@pytest.mark.parametrize("lag", [None, 4, 10])
def test_streamed_frames_equal_the_offline_animation_where_exact(animator, lag):
    phones, durs = _phones(animator.db)
    animator.lag = lag
    try:
        frames = list(animator.frames(phones=phones, durations=durs))
    finally:
        animator.lag = 10
    idx, images = _offline(animator, phones, durs)
    assert [f.k for f in frames] == list(range(len(idx)))
    offline = [f for f in frames if f.offline]
    if lag is None:
        assert len(offline) == len(frames) and not animator.last["forced"]
    for f in frames:
        assert f.image.shape == images[f.k].shape and f.image.dtype == np.uint8
        assert f.exact == (f.reason != "lag") and len(f.audio) == 0
        if f.offline:
            assert f.index == idx[f.k]
            assert np.array_equal(f.image, images[f.k]), f"frame {f.k} differs from offline"
    # where the stream chose the offline sample, the image is the offline one too
    same = [f for f in frames if f.index == idx[f.k]]
    assert same and all(np.array_equal(f.image, images[f.k]) for f in same)
    assert animator.last["frames"] == len(idx)
    assert [f.seconds for f in frames] == sorted(f.seconds for f in frames)


def test_unrestricted_stream_frames_equal_offline_wherever_exact(small_corpus_path):
    from toolkit.animate.streaming import StreamingAnimator

    anim = StreamingAnimator(small_corpus_path, features="pca", lag=3, voice=None,
                             selector_params={"restrict": False})
    phones, durs = _phones(anim.db)
    frames = list(anim.frames(phones=phones, durations=durs))
    idx, images = _offline(anim, phones, durs)
    exact = [f for f in frames if f.exact]
    assert exact and anim.last["forced"] > 0
    for f in exact:
        assert f.offline and f.index == idx[f.k]
        assert np.array_equal(f.image, images[f.k]), f"frame {f.k} differs from offline"


def test_text_stream_gives_every_frame_its_sound(animator):
    frames = list(animator.frames(TEXT))
    s = animator.last
    sr = s["sample_rate"]
    audio = np.concatenate([f.audio for f in frames])
    assert np.array_equal(audio, s["audio"])  # all of it, once, in order
    assert s["durations"].sum() == pytest.approx(len(audio) / sr, abs=1e-9)
    assert len(frames) == int(round(s["durations"].sum() * animator.fps))
    # frame k carries the speech of [k, k + 1) / fps
    for f in frames[:-1]:
        assert len(f.audio) == int(round((f.k + 1) * sr / animator.fps)) - int(
            round(f.k * sr / animator.fps))
    assert s["first_frame_seconds"] is not None and s["first_frame_seconds"] <= s["seconds"]
    assert "AA" in s["phones"] or "AE" in s["phones"]
    with pytest.raises(ToolkitError, match="nothing to say"):
        list(animator.frames("   "))
    with pytest.raises(ToolkitError, match="either text or phones"):
        list(animator.frames())


def test_live_mp4_plays_while_it_is_written_and_matches_the_frames(animator, tmp_path):
    from toolkit.animate.streaming import animate_stream

    out = tmp_path / "live.mp4"
    partial = tmp_path / "partial.mp4"
    rendered = []

    def copy_midway(f):
        rendered.append(f.image)
        if f.k == 40:
            shutil.copy(out, partial)  # what a player sees while the file grows

    s = animate_stream(TEXT, out, animator=animator, on_frame=copy_midway)
    assert s["frames"] == len(rendered) > 40
    early = read_mp4(partial)
    assert 0 < len(early["frames"]) <= 41
    full = read_mp4(out)
    assert len(full["frames"]) == s["frames"]
    assert full["sample_rate"] and full["audio"].size > 0
    # the decoded video is the rendered frames (lossy H.264: close, not equal)
    for k in (0, len(rendered) // 2, len(rendered) - 1):
        diff = np.abs(full["frames"][k].astype(int) - rendered[k].astype(int)).mean()
        assert diff < 3.0, f"decoded frame {k} is {diff:.1f} levels from the rendered one"
    # the partial file's frames are the same as the complete file's
    np.testing.assert_array_equal(early["frames"][0], full["frames"][0])
    assert s["first_frame_seconds"] < s["seconds"]
    assert s["exact_frames"] + s["forced"] == s["frames"]


def test_fragmented_writer_refuses_bad_input(tmp_path):
    with pytest.raises(VideoError, match="uint8"):
        with FragmentedMP4Writer(tmp_path / "a.mp4", 25) as w:
            w.add_frame(np.zeros((8, 8, 3), np.float32))
    assert not (tmp_path / "a.mp4").exists()  # a failed live file is removed
    w = FragmentedMP4Writer(tmp_path / "b.mp4", 25)
    with pytest.raises(VideoError, match="without a sample_rate"):
        w.add_audio(np.zeros(10, np.int16))
    with pytest.raises(VideoError, match="no video frames"):
        w.close()
    with pytest.raises(VideoError, match="does not exist"):
        FragmentedMP4Writer(tmp_path / "no" / "c.mp4", 25)


def test_cli_animate_stream(small_corpus_path, tmp_path, capsys):
    from toolkit.cli import main

    out = tmp_path / "live.mp4"
    rc = main(["animate", "--stream", "--text", "Hello there, how are you?", "--out",
               str(out), "--db", str(small_corpus_path), "--features", "pca", "--lag", "5"])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "time to first frame" in text and "fragmented MP4" in text
    assert len(read_mp4(out)["frames"]) > 10
    rc = main(["animate", "--stream", "--text", "Hi", "--out", str(out), "--strip", "s.png"])
    assert rc != 0
    assert "--stream cannot be combined with --strip" in capsys.readouterr().err
    rc = main(["animate", "--stream", "--text", "Hi", "--out", str(out), "--lag", "-1"])
    assert rc != 0 and "--lag -1" in capsys.readouterr().err


def test_speech_stream_gives_the_phones_of_synthesize_incrementally():
    from toolkit.speech.tts import synthesize, synthesize_stream

    text = "We are working on facial animation. " * 2 + "Is it nice, or not?"
    chunks = list(synthesize_stream(text))
    assert chunks[-1].final and not any(c.final for c in chunks[:-1])
    with_phones = [k for k, c in enumerate(chunks) if c.phones]
    assert len(with_phones) > 3 and with_phones[0] < len(chunks) - 1  # not all at the end
    phones = [p for c in chunks for p in c.phones]
    durs = np.concatenate([c.durations for c in chunks])
    audio = np.concatenate([c.audio for c in chunks])
    off = synthesize(text)
    assert phones == off.phones
    # espeak-ng's timing of one text varies by well under a millisecond between calls
    np.testing.assert_allclose(durs, off.durations, atol=2e-3)
    assert durs.sum() == pytest.approx(len(audio) / chunks[0].sample_rate, abs=1e-9)
    assert all(p != q for p, q in zip(phones, phones[1:]))  # equal neighbours merged
    with pytest.raises(ToolkitError, match="no voice 'xx-none'"):
        list(synthesize_stream("hello", voice="xx-none"))
    with pytest.raises(ToolkitError, match="outside 80..450"):
        list(synthesize_stream("hello", rate=20))
