"""The recordings' sound: read from video and audio files, kept by ingest in the database
(schema version 2), offered to metrics and survey clips, and animated with `--audio`."""

from __future__ import annotations

import hashlib
import wave

import h5py
import numpy as np
import pytest

pytest.importorskip("av")

from tests.test_ingest import moved_points, named_csv  # noqa: E402
from toolkit.data.database import Database, load_database  # noqa: E402
from toolkit.errors import DatabaseError  # noqa: E402
from toolkit.evaluation.metrics import provided_inputs  # noqa: E402
from toolkit.ingest.pipeline import IngestError, ingest  # noqa: E402
from toolkit.survey.clips import recording_audio  # noqa: E402
from toolkit.video import VideoError, read_audio, read_mp4, write_mp4  # noqa: E402

FPS = 25.0


def with_audio(db, lengths, rate=16000, seed=0):
    """``db`` with a random sound of ``lengths[os]`` samples per sequence (0: none)."""
    rng = np.random.default_rng(seed)
    parts = [(rng.normal(scale=0.1, size=k)).astype(np.float32) for k in lengths]
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    return Database(images=db.images, os=db.os, fn=db.fn, phone=db.phone,
                    geometry=db.geometry, fps=db.fps, inventory=db.inventory,
                    sequence_names=db.sequence_names, sequence_texts=db.sequence_texts,
                    provenance=db.provenance, audio=np.concatenate(parts),
                    audio_offsets=offsets, audio_rate=rate), parts


# --------------------------------------------------------------------------------------
# The database
# --------------------------------------------------------------------------------------
def test_sequence_audio_round_trips_through_the_file(random_db, tmp_path):
    db, parts = with_audio(random_db, [16000, 0, 8000, 100])
    db.save(tmp_path / "a.h5")
    back = load_database(tmp_path / "a.h5")
    assert back.audio_rate == 16000 and back.has_audio
    for os_, want in enumerate(parts):
        got = back.sequence_audio(os_)
        if not len(want):
            assert got is None
            continue
        samples, rate = got
        assert samples.dtype == np.float32 and rate == 16000
        np.testing.assert_allclose(samples, want, atol=1 / 32767)
    assert back.sequence_audio(99) is None
    assert back.summary()["audio_seconds"] == pytest.approx(24100 / 16000)
    with h5py.File(tmp_path / "a.h5") as f:
        assert f.attrs["schema_version"] == 2
        assert f["audio/samples"].dtype == np.int16 and f["audio"].attrs["rate"] == 16000
        assert f["audio/offsets"][()].tolist() == [0, 16000, 16000, 24000, 24100]


def test_a_database_without_sound_has_none(random_db, tmp_path):
    random_db.save(tmp_path / "b.h5")
    back = load_database(tmp_path / "b.h5")
    assert back.audio is None and not back.has_audio and back.sequence_audio(0) is None
    assert "audio" not in provided_inputs(back)
    assert recording_audio(back, 0) == (None, None)
    with h5py.File(tmp_path / "b.h5") as f:
        assert "audio" not in f


def test_metrics_and_survey_clips_see_the_sound(random_db):
    db, parts = with_audio(random_db, [1600, 0, 800, 100])
    assert "audio" in provided_inputs(db)
    samples, rate = recording_audio(db, 2)
    assert rate == 16000 and len(samples) == 800
    assert recording_audio(db, 1) == (None, None)


@pytest.mark.parametrize("offsets, rate, message", [
    ([0, 10, 20], 16000, "audio offsets must be 5"),
    ([0, 10, 5, 20, 30], 16000, "non-decreasing"),
    ([0, 10, 20, 30, 31], 16000, "from 0 to 30"),
    ([0, 10, 20, 25, 30], 0, "positive sample rate"),
])
def test_inconsistent_audio_is_refused(random_db, offsets, rate, message):
    with pytest.raises(DatabaseError, match=message):
        Database(images=random_db.images, os=random_db.os, fn=random_db.fn,
                 phone=random_db.phone, geometry=random_db.geometry, fps=random_db.fps,
                 sequence_names=random_db.sequence_names,
                 sequence_texts=random_db.sequence_texts, audio=np.zeros(30, np.int16),
                 audio_offsets=offsets, audio_rate=rate)


def test_a_version_1_file_reads_without_sound(random_db, tmp_path):
    # version 1 had no /audio (nor /landmarks): this toolkit still reads such files
    p = random_db.save(tmp_path / "old.h5")
    with h5py.File(p, "r+") as f:
        f.attrs["schema_version"] = 1
    db = load_database(p)
    assert not db.has_audio and db.sequence_audio(0) is None
    assert len(db) == len(random_db)


# --------------------------------------------------------------------------------------
# Reading sound
# --------------------------------------------------------------------------------------
def _wav(path, a, rate, channels=1):
    with wave.open(str(path), "wb") as w:
        w.setnchannels(channels)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(np.asarray(a, "<i2").tobytes())
    return path


def test_read_audio_gives_float_mono_at_the_files_rate(tmp_path):
    a = (np.arange(-3000, 3000, 7)).astype(np.int16)
    s, r = read_audio(_wav(tmp_path / "m.wav", a, 22050))
    assert r == 22050 and s.dtype == np.float32
    np.testing.assert_allclose(s, a / 32768, atol=1e-6)
    right = (-a.astype(np.int32) // 2).astype(np.int16)
    st = np.stack([a, right], axis=1).reshape(-1)  # interleaved stereo
    s2, r2 = read_audio(_wav(tmp_path / "s.wav", st, 8000, channels=2))
    assert r2 == 8000 and len(s2) == len(a)
    np.testing.assert_allclose(s2, (a.astype(float) + right) / 2 / 32768, atol=2e-5)


def test_the_sound_of_a_video_starts_with_its_first_frame(tmp_path):
    rate = 22050
    a = np.zeros(2 * rate, np.float32)
    clicks = (0.3, 1.0, 1.7)
    for t in clicks:
        i = int(t * rate)
        a[i:i + 200] = 0.8 * np.sin(np.arange(200) * 0.5)
    write_mp4(tmp_path / "c.mp4", np.full((50, 32, 32, 3), 90, np.uint8), 25, a, rate)
    s, r = read_audio(tmp_path / "c.mp4")
    assert r == 48000
    for t in clicks:
        lo = int((t - 0.1) * r)
        found = (lo + np.argmax(np.abs(s[lo:lo + int(0.2 * r)]) > 0.3)) / r
        assert abs(found - t) < 0.001


def test_read_audio_errors_name_the_file(tmp_path):
    write_mp4(tmp_path / "mute.mp4", np.full((5, 32, 32, 3), 90, np.uint8), 25)
    with pytest.raises(VideoError, match="mute.mp4: the file has no sound track"):
        read_audio(tmp_path / "mute.mp4")
    with pytest.raises(VideoError, match="none.wav: no such audio or video file"):
        read_audio(tmp_path / "none.wav")
    (tmp_path / "junk.wav").write_bytes(b"not a sound" * 10)
    with pytest.raises(VideoError, match="junk.wav: cannot read the sound"):
        read_audio(tmp_path / "junk.wav")


# --------------------------------------------------------------------------------------
# Ingest keeps the sound
# --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """A 2 s astronaut video with a tone as its sound track, its alignment and points."""
    import cv2
    from skimage import data

    from tests.test_ingest import astronaut_matrices, textgrid

    d = tmp_path_factory.mktemp("audio")
    n = 50
    mats = astronaut_matrices(n)
    img = data.astronaut()
    frames = [cv2.warpAffine(img, m, (160, 160), borderMode=cv2.BORDER_REFLECT) for m in mats]
    rate = 24000
    t = np.arange(2 * rate) / rate
    tone = (0.3 * np.sin(2 * np.pi * 440 * t) * (t < 1.2)).astype(np.float32)
    write_mp4(d / "talk.mp4", frames, FPS, tone, rate, crf=12)
    write_mp4(d / "mute.mp4", frames, FPS, crf=12)
    textgrid(d / "talk.TextGrid", n / FPS)
    csv = named_csv(d / "talk.csv", moved_points(mats))
    return {"dir": d, "tone": tone, "rate": rate, "n": n, "csv": csv}


def _ingest(clip, db, video="talk.mp4", **kw):
    d = clip["dir"]
    return ingest(d / video, d / "talk.TextGrid", db, landmarks=clip["csv"], **kw)


def test_ingest_keeps_the_videos_sound_track(clip, tmp_path):
    s = _ingest(clip, tmp_path / "db.h5")
    assert s["audio_source"] == "video sound track" and s["audio_stored"]
    db = load_database(tmp_path / "db.h5")
    sound, rate = db.sequence_audio(0)
    assert rate == 48000 == s["audio_rate"] and len(sound) == clip["n"] / FPS * rate
    from scipy.signal import resample_poly

    want = resample_poly(clip["tone"], 2, 1)
    assert np.corrcoef(sound[1000:40000], want[1000:40000])[0, 1] > 0.99
    assert np.abs(sound[int(1.3 * rate):]).max() < 0.01  # the tone stops at 1.2 s
    assert db.provenance["sources"][0]["audio"]["rate"] == 48000


def test_ingest_takes_the_sound_from_an_audio_file(clip, tmp_path):
    from toolkit.speech.tts import write_wav

    wav = tmp_path / "speech.wav"
    write_wav(wav, clip["tone"], clip["rate"])
    s = _ingest(clip, tmp_path / "db.h5", video="mute.mp4", audio=wav)
    assert s["audio_source"]["name"] == "speech.wav" and s["audio_rate"] == clip["rate"]
    sound, rate = load_database(tmp_path / "db.h5").sequence_audio(0)
    np.testing.assert_allclose(sound, clip["tone"], atol=2 / 32767)


def test_ingest_without_sound_or_with_no_audio_stores_none(clip, tmp_path):
    s = _ingest(clip, tmp_path / "a.h5", video="mute.mp4")
    assert s["audio_source"] is None and load_database(tmp_path / "a.h5").audio is None
    s = _ingest(clip, tmp_path / "b.h5", keep_audio=False)
    assert s["audio_source"] == "video sound track" and not s["audio_stored"]
    assert load_database(tmp_path / "b.h5").audio is None


def test_ingest_needs_an_alignment_or_a_transcript(clip, tmp_path):
    with pytest.raises(IngestError, match="give its phone alignment .--alignment talk.TextGrid. "
                       "or what is said in it .--transcript talk.txt."):
        ingest(clip["dir"] / "talk.mp4", None, tmp_path / "db.h5")
    (tmp_path / "empty.txt").write_text("  \n")
    with pytest.raises(IngestError, match="empty.txt: the transcript is empty"):
        ingest(clip["dir"] / "talk.mp4", None, tmp_path / "db.h5",
               transcript=tmp_path / "empty.txt")
    with pytest.raises(IngestError, match="none.txt: no such transcript file"):
        ingest(clip["dir"] / "talk.mp4", None, tmp_path / "db.h5",
               transcript=tmp_path / "none.txt")
    assert not (tmp_path / "db.h5").exists()


def test_sound_of_another_length_is_refused_and_writes_nothing(clip, tmp_path):
    from toolkit.speech.tts import write_wav

    wav = tmp_path / "long.wav"
    write_wav(wav, np.zeros(3 * clip["rate"], np.float32), clip["rate"])
    _ingest(clip, tmp_path / "db.h5")
    before = hashlib.sha256((tmp_path / "db.h5").read_bytes()).hexdigest()
    (clip["dir"] / "talk2.mp4").write_bytes((clip["dir"] / "mute.mp4").read_bytes())
    with pytest.raises(IngestError, match="long.wav: the sound lasts 3.000 s but the video"):
        _ingest(clip, tmp_path / "db.h5", video="talk2.mp4", audio=wav, append=True)
    assert hashlib.sha256((tmp_path / "db.h5").read_bytes()).hexdigest() == before


def test_appending_resamples_to_the_databases_rate_and_keeps_silent_sequences(clip, tmp_path):
    from toolkit.speech.tts import write_wav

    d = clip["dir"]
    _ingest(clip, tmp_path / "db.h5", video="mute.mp4")  # no sound
    (d / "second.mp4").write_bytes((d / "talk.mp4").read_bytes())
    s = _ingest(clip, tmp_path / "db.h5", video="second.mp4", append=True)
    db = load_database(tmp_path / "db.h5")
    assert db.sequence_audio(0) is None and db.sequence_audio(1)[1] == 48000
    wav = tmp_path / "t.wav"
    write_wav(wav, clip["tone"], clip["rate"])
    (d / "third.mp4").write_bytes((d / "mute.mp4").read_bytes())
    s = _ingest(clip, tmp_path / "db.h5", video="third.mp4", audio=wav, append=True)
    assert any("resampled from 24000 Hz to the database's 48000 Hz" in w for w in s["warnings"])
    db = load_database(tmp_path / "db.h5")
    third, rate = db.sequence_audio(2)
    assert rate == 48000 and len(third) == 2 * 48000
    np.testing.assert_allclose(third[::2][100:-100], clip["tone"][100:-100], atol=0.01)
    assert db.audio_offsets.tolist() == [0, 0, 96000, 192000]


# --------------------------------------------------------------------------------------
# Animating recorded speech
# --------------------------------------------------------------------------------------
@pytest.mark.slow
def test_animate_with_recorded_speech_uses_its_alignment_and_sound(tmp_path, capsys):
    pytest.importorskip("pocketsphinx")
    pytest.importorskip("espeakng_loader")
    from toolkit.animate.pipeline import animate
    from toolkit.cli import main
    from toolkit.speaker import make_corpus
    from toolkit.speech.tts import synthesize, write_wav

    make_corpus(tmp_path / "small.h5", minutes=0.5, size=32, seed=0)
    text = "Bob bought a map and a mop."
    rec = synthesize(text, rate=120)  # the "recording": slower than the TTS voice
    write_wav(tmp_path / "rec.wav", rec.audio, rec.sample_rate)
    r = animate(text, tmp_path / "rec.mp4", db=tmp_path / "small.h5", features="pca",
                audio=tmp_path / "rec.wav", progress=False)
    assert r["speech"] == "rec.wav" and r["audio_duration"] == pytest.approx(rec.duration)
    assert r["frames"] == round(rec.duration * 25)
    got = read_mp4(tmp_path / "rec.mp4", with_frames=False)
    assert abs(len(got["audio"]) / got["sample_rate"] - rec.duration) < 0.03
    # the targets follow the recording: its bilabials fall where the recording has them
    truth = rec.alignment().sample(25, r["frames"])
    bil = [i for i, p in enumerate(truth) if p in ("B", "M", "P")]
    hit = np.mean([r["frame_phones"][i] in ("B", "M", "P") for i in bil])
    assert hit > 0.7
    tts = animate(text, tmp_path / "tts.mp4", db=tmp_path / "small.h5", features="pca",
                  progress=False)
    assert tts["speech"] == "tts" and tts["frames"] < r["frames"]
    assert main(["animate", "--text", text, "--audio", str(tmp_path / "rec.wav"), "--db",
                 str(tmp_path / "small.h5"), "--features", "pca", "--out",
                 str(tmp_path / "cli.mp4")]) == 0
    assert "aligned with rec.wav" in capsys.readouterr().out
    assert main(["animate", "--text", "Something else entirely, said by nobody here.",
                 "--audio", str(tmp_path / "rec.wav"), "--db", str(tmp_path / "small.h5"),
                 "--features", "pca", "--out", str(tmp_path / "bad.mp4")]) == 2
    assert "does not match the audio" in capsys.readouterr().err
    assert not (tmp_path / "bad.mp4").exists()
