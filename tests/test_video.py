"""Video files: what is written decodes with every frame, the speech lasts as long as the
video, and reading reports size, rate and damage the same way for every caller."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.errors import ToolkitError
from toolkit.video import (
    VideoError,
    iter_frames,
    read_mp4,
    read_video_info,
    video_codec,
    write_mp4,
)


def _ramp(T, h=48, w=64):
    frames = np.zeros((T, h, w, 3), np.uint8)
    frames[..., 0] = np.linspace(0, 250, T).astype(np.uint8)[:, None, None]
    frames[:, :, : w // 2, 1] = 200  # a left/right pattern to check orientation
    return frames


def _tone(seconds, sr):
    t = np.arange(int(round(seconds * sr))) / sr
    return (0.3 * np.sin(2 * np.pi * 440 * t) * 32767).astype(np.int16)


@pytest.mark.parametrize("fps", [25.0, 30.0])
def test_video_decodes_with_every_frame_and_its_content(tmp_path, fps):
    T = 37
    frames = _ramp(T)
    info = write_mp4(tmp_path / "v.mp4", frames, fps)
    back = read_mp4(tmp_path / "v.mp4")
    assert info["frames"] == back["n_frames"] == T
    assert back["fps"] == pytest.approx(fps)
    assert back["duration"] == pytest.approx(T / fps)
    assert back["frames"].shape == frames.shape
    # H.264 at crf 18 is close to lossless on flat areas
    err = np.abs(back["frames"].astype(int) - frames.astype(int))
    assert np.median(err) <= 2 and err.mean() < 3
    assert back["audio"] is None


def test_h264_is_used_when_pyav_has_it(tmp_path):
    write_mp4(tmp_path / "v.mp4", _ramp(5), 25)
    codec = read_mp4(tmp_path / "v.mp4", with_frames=False)["video_codec"]
    assert (codec == "h264") == (video_codec() in ("libx264", "h264", "libopenh264"))


def test_audio_length_matches_video_length_within_one_frame(tmp_path):
    fps, sr = 25.0, 22050
    T = 50
    audio = _tone(T / fps, sr)
    write_mp4(tmp_path / "a.mp4", _ramp(T), fps, audio=audio, sample_rate=sr)
    back = read_mp4(tmp_path / "a.mp4", with_frames=False)
    assert back["n_frames"] == T
    assert back["audio_start"] == pytest.approx(0.0, abs=1e-3)
    audio_s = len(back["audio"]) / back["sample_rate"]
    assert abs(audio_s - T / fps) < 1.0 / fps
    # it is the same sound: the 440 Hz tone dominates the spectrum
    spec = np.abs(np.fft.rfft(back["audio"]))
    freq = np.fft.rfftfreq(len(back["audio"]), 1.0 / back["sample_rate"])
    assert abs(freq[np.argmax(spec)] - 440) < 5


def test_odd_frame_sizes_are_padded_to_even(tmp_path):
    info = write_mp4(tmp_path / "o.mp4", _ramp(4, h=33, w=45), 25)
    assert (info["height"], info["width"]) == (34, 46)
    assert read_mp4(tmp_path / "o.mp4")["frames"].shape == (4, 34, 46, 3)


def test_frames_may_come_from_a_generator(tmp_path):
    frames = _ramp(9)
    seen = []
    write_mp4(tmp_path / "g.mp4", (f for f in frames), 25, progress=seen.append)
    assert seen == list(range(1, 10))
    assert read_mp4(tmp_path / "g.mp4", with_frames=False)["n_frames"] == 9


def test_bad_input_is_an_error_and_leaves_no_file(tmp_path):
    out = tmp_path / "bad.mp4"
    with pytest.raises(ToolkitError, match="no video frames"):
        write_mp4(out, np.zeros((0, 8, 8, 3), np.uint8), 25)
    with pytest.raises(ToolkitError, match=r"uint8 \(H, W, 3\)"):
        write_mp4(out, np.zeros((2, 8, 8), np.uint8), 25)
    with pytest.raises(ToolkitError, match="positive"):
        write_mp4(out, _ramp(2), 0)
    with pytest.raises(ToolkitError, match="sample_rate"):
        write_mp4(out, _ramp(2), 25, audio=np.zeros(100, np.int16))
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_an_existing_file_survives_a_failed_write(tmp_path):
    out = tmp_path / "keep.mp4"
    write_mp4(out, _ramp(3), 25)
    before = out.read_bytes()

    def broken():
        yield _ramp(1)[0]
        raise RuntimeError("renderer failed")

    with pytest.raises(RuntimeError, match="renderer failed"):
        write_mp4(out, broken(), 25)
    assert out.read_bytes() == before


def test_video_info_and_frames_read_back_what_was_written(tmp_path):
    frames = _ramp(11, h=33, w=40)
    write_mp4(tmp_path / "r.mp4", frames, 30.0, crf=0)
    info = read_video_info(tmp_path / "r.mp4")
    assert (info["fps"], info["frames"], info["width"], info["height"]) == (30.0, 11, 40, 34)
    back = list(iter_frames(tmp_path / "r.mp4"))
    assert len(back) == 11 and back[0].shape == (34, 40, 3) and back[0].dtype == np.uint8
    got = np.stack(back)[:, :33, :, 0].astype(float).mean(axis=(1, 2))
    np.testing.assert_allclose(got, frames[..., 0].mean(axis=(1, 2)), atol=3)


def test_unreadable_videos_are_one_line_errors_naming_the_file(tmp_path):
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video at all" * 40)
    for read in (read_video_info, lambda p: next(iter_frames(p)), read_mp4):
        with pytest.raises(VideoError, match=r"junk\.mp4: cannot read the video") as e:
            read(junk)
        assert "\n" not in str(e.value)
        with pytest.raises(VideoError, match=r"none\.mp4: no such video file"):
            read(tmp_path / "none.mp4")
    wav = tmp_path / "speech.wav"
    from toolkit.animate.tts import write_wav

    write_wav(wav, np.zeros(2205, np.int16), 22050)
    with pytest.raises(VideoError, match=r"speech\.wav: the file has no video stream"):
        read_video_info(wav)


def test_a_cut_short_video_stops_at_its_last_whole_frame_or_says_it_is_damaged(tmp_path):
    write_mp4(tmp_path / "full.mp4", _ramp(30), 25)
    data = (tmp_path / "full.mp4").read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: len(data) // 2])
    try:
        n = sum(1 for _ in iter_frames(cut))
    except VideoError as e:
        assert "cut.mp4" in str(e) and "\n" not in str(e)
    else:
        assert n < 30


def test_webm_decodes_with_every_frame_its_content_and_its_sound(tmp_path):
    from toolkit.video import write_webm

    fps, sr, T = 25.0, 22050, 40
    frames = _ramp(T)
    info = write_webm(tmp_path / "v.webm", frames, fps, audio=_tone(T / fps, sr), sample_rate=sr)
    assert (info["video_codec"], info["audio_codec"], info["format"]) == \
        ("libvpx-vp9", "libopus", "webm")
    back = read_mp4(tmp_path / "v.webm")
    assert back["video_codec"] == "vp9" and back["n_frames"] == info["frames"] == T
    assert back["fps"] == pytest.approx(fps) and back["frames"].shape == frames.shape
    err = np.abs(back["frames"].astype(int) - frames.astype(int))
    assert np.median(err) <= 2 and err.mean() < 4
    assert back["sample_rate"] == 48000
    assert abs(len(back["audio"]) / back["sample_rate"] - T / fps) < 1.0 / fps
    spec = np.abs(np.fft.rfft(back["audio"]))
    freq = np.fft.rfftfreq(len(back["audio"]), 1.0 / back["sample_rate"])
    assert abs(freq[np.argmax(spec)] - 440) < 5


def test_write_video_follows_the_suffix_and_refuses_others(tmp_path):
    from toolkit.video import write_video

    assert write_video(tmp_path / "a.webm", _ramp(3), 25)["video_codec"] == "libvpx-vp9"
    assert write_video(tmp_path / "a.MP4", _ramp(3), 25)["format"] == "mp4"
    with pytest.raises(VideoError, match=r"a\.avi: write a video as \.mp4 .* or \.webm"):
        write_video(tmp_path / "a.avi", _ramp(3), 25)
    assert not (tmp_path / "a.avi").exists()
