"""Video files: every read and write of video in the toolkit goes through this module.

Reading (:func:`read_video_info`, :func:`iter_frames`, :func:`read_mp4`) takes any container
and codec FFmpeg knows; an unreadable file is a one-line :class:`VideoError` naming it.
Writing makes a video of rendered frames with their speech, in sync, atomically:
:func:`write_mp4` (H.264 + AAC, what players and editors expect) and :func:`write_webm`
(VP9 + Opus, what every browser plays; the reports embed it), through one encoding loop.
:func:`read_audio` reads the sound of a video (time 0 is its first frame) or of an audio file
(WAV, FLAC, MP3, ...) as float mono samples at the file's own rate.

PyAV ships FFmpeg's libraries, so no system FFmpeg is needed. The MP4 video is H.264 (the
``libx264`` encoder when PyAV's FFmpeg has it, else FFmpeg's other H.264 encoders, else
MPEG-4 part 2; :func:`video_codec` says which); the WebM video is VP9 (libvpx). Both are
``yuv420p`` so that every player shows them, with frame ``i`` at time ``i / fps``. Frames
with an odd width or height are padded by one replicated row or column, which 4:2:0 chroma
needs.

The audio is resampled to 48 kHz and starts at time 0 with the first video frame: AAC
(encoder delay 1024 samples, 21 ms at 48 kHz, less than a video frame; at espeak-ng's
22.05 kHz it would be 46 ms) or Opus (which runs at 48 kHz; its pre-skip is in the file).
The file is written to a temporary file and renamed into place.
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np

from toolkit.errors import ToolkitError
from toolkit.files import atomic_path

#: Sample rate of the AAC track.
AUDIO_RATE = 48000
_H264 = ("libx264", "h264", "libopenh264")


class VideoError(ToolkitError):
    """A video file cannot be read (missing, not a video, damaged) or frames cannot be written."""


# ------------------------------------------------------------------------------------------
# Reading
# ------------------------------------------------------------------------------------------
def _open(path, sound: bool = False):
    """An open PyAV container with a video stream (with ``sound``: any container), or a
    :class:`VideoError`."""
    import av

    what = "audio or video" if sound else "video"
    if not Path(path).is_file():
        raise VideoError(f"{path}: no such {what} file")
    try:
        container = av.open(str(path))
    except (av.error.FFmpegError, OSError, ValueError) as e:
        raise VideoError(f"{path}: cannot read the {'sound' if sound else 'video'} (not "
                         f"{'an' if sound else 'a'} {what} file, or a format or codec FFmpeg "
                         f"does not know): {e}") from None
    if not sound and not container.streams.video:
        container.close()
        raise VideoError(f"{path}: the file has no video stream")
    return container


def read_video_info(path) -> dict:
    """Frame rate, frame count and frame size of a video file.

    Returns
    -------
    dict
        ``fps`` (float), ``frames`` (int; counted from the packets when the container does
        not say), ``width``, ``height``, ``codec``.
    """
    import av

    container = _open(path)
    try:
        stream = container.streams.video[0]
        rate = stream.average_rate or stream.guessed_rate or stream.base_rate
        if not rate or float(rate) <= 0:
            raise VideoError(f"{path}: the video stream does not state a frame rate")
        frames = int(stream.frames or 0)
        if frames <= 0:
            try:
                frames = sum(1 for p in container.demux(stream) if p.size)
            except av.error.FFmpegError as e:
                raise VideoError(f"{path}: cannot read the video: {e}") from None
        return {"fps": float(rate), "frames": frames, "width": stream.codec_context.width,
                "height": stream.codec_context.height, "codec": stream.codec_context.name}
    finally:
        container.close()


def _decoded(path):
    """Yield the PyAV frames of the video stream; a decoding error is a :class:`VideoError`."""
    import av

    container = _open(path)
    try:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        try:
            yield from container.decode(stream)
        except av.error.FFmpegError as e:
            raise VideoError(f"{path}: the video is damaged, decoding stopped: {e}") from None
    finally:
        container.close()


def iter_frames(path):
    """Yield every frame of a video as an RGB uint8 array of shape (H, W, 3)."""
    for frame in _decoded(path):
        yield frame.to_ndarray(format="rgb24")


def read_mp4(path, with_frames: bool = True) -> dict:
    """Decode a video file, with its audio, back into arrays (for tests and for looking at
    results).

    Returns
    -------
    dict
        ``frames`` ndarray (T, H, W, 3) uint8 (None if ``with_frames`` is False), ``n_frames``,
        ``fps``, ``video_codec``, ``audio`` ndarray (n_samples,) float32 or None,
        ``sample_rate``, ``audio_start`` (seconds), ``duration`` (seconds of video).
    """
    out = {"frames": None, "audio": None, "sample_rate": None, "audio_start": None}
    with _open(path) as container:
        vs = container.streams.video[0]
        out["fps"] = float(vs.average_rate or vs.guessed_rate)
        out["video_codec"] = vs.codec_context.name
    if with_frames:
        frames = list(iter_frames(path))
        out["n_frames"] = len(frames)
        out["frames"] = np.stack(frames) if frames else None
    else:
        out["n_frames"] = sum(1 for _ in _decoded(path))
    with _open(path) as container:
        if container.streams.audio:
            a_s = container.streams.audio[0]
            chunks, first = [], None
            for f in container.decode(a_s):
                if first is None and f.pts is not None:
                    first = float(f.pts * f.time_base)
                # FFmpeg's AAC decoder gives planar float: one row per channel
                chunks.append(f.to_ndarray().reshape(-1, f.samples).mean(axis=0))
            out["audio"] = np.concatenate(chunks).astype(np.float32) if chunks else None
            out["sample_rate"] = a_s.codec_context.sample_rate
            out["audio_start"] = first
    out["duration"] = out["n_frames"] / out["fps"]
    return out


def read_audio(path) -> tuple:
    """The sound of an audio or video file: float32 mono samples and their rate.

    Channels are averaged. In a file with a video stream, sample 0 is at the time of the
    first video frame: sound that starts later is preceded by silence, sound before it is
    cut (FFmpeg's decoders already drop an encoder's priming samples).

    Returns
    -------
    samples : ndarray of shape (n_samples,), float32 in [-1, 1]
    sample_rate : int

    Raises
    ------
    VideoError
        The file is missing, unreadable, or has no audio stream.
    """
    import av

    container = _open(path, sound=True)
    try:
        if not container.streams.audio:
            raise VideoError(f"{path}: the file has no sound track (no audio stream)")
        stream = container.streams.audio[0]
        rate = int(stream.codec_context.sample_rate or stream.rate or 0)
        if rate <= 0:
            raise VideoError(f"{path}: the audio stream does not state its sample rate")
        video_start = None
        if container.streams.video:
            vs = container.streams.video[0]
            if vs.start_time is not None:
                video_start = float(vs.start_time * vs.time_base)
        # planar float keeps every channel (one row each); FFmpeg's own downmix to mono
        # would scale stereo by 1/sqrt(2) instead of averaging
        planar = av.AudioResampler(format="fltp", rate=rate)
        chunks, first = [], None
        try:
            for frame in container.decode(stream):
                if first is None and frame.pts is not None:
                    first = float(frame.pts * frame.time_base)
                for out in planar.resample(frame):
                    chunks.append(out.to_ndarray().reshape(-1, out.samples).mean(axis=0))
            for out in planar.resample(None):
                chunks.append(out.to_ndarray().reshape(-1, out.samples).mean(axis=0))
        except av.error.FFmpegError as e:
            raise VideoError(f"{path}: the sound is damaged, decoding stopped: {e}") from None
    finally:
        container.close()
    samples = np.concatenate(chunks).astype(np.float32) if chunks else np.zeros(0, np.float32)
    if video_start is not None and first is not None:
        shift = int(round((first - video_start) * rate))
        samples = (np.concatenate([np.zeros(shift, np.float32), samples]) if shift > 0
                   else samples[-shift:])
    return samples, rate


# ------------------------------------------------------------------------------------------
# Writing
# ------------------------------------------------------------------------------------------


def video_codec() -> str:
    """Name of the video encoder :func:`write_mp4` uses with this PyAV build."""
    import av

    for name in _H264:
        try:
            av.codec.Codec(name, "w")
            return name
        except Exception:  # noqa: BLE001 - PyAV raises different types per version
            continue
    return "mpeg4"


def _fps_fraction(fps) -> Fraction:
    f = float(fps)
    if not (f > 0 and np.isfinite(f)):
        raise VideoError(f"frame rate must be a positive number, got {fps}")
    return Fraction(f).limit_denominator(1001)


def _even(frame: np.ndarray) -> np.ndarray:
    h, w = frame.shape[:2]
    if h % 2 or w % 2:
        frame = np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
    return np.ascontiguousarray(frame)


def _audio_frames(audio, sample_rate, fmt: str = "fltp", frame_size: int = 1024):
    """Speech as float mono, resampled to :data:`AUDIO_RATE`, as PyAV audio frames of
    ``frame_size`` samples in sample format ``fmt`` (what the audio encoder takes)."""
    import av

    a = np.asarray(audio)
    if a.ndim != 1:
        raise VideoError(f"audio must be mono, shape (n_samples,), got {a.shape}")
    if a.dtype.kind in "iu":
        a = a.astype(np.float32) / 32768.0
    a = np.ascontiguousarray(a.astype(np.float32)[None, :])
    frame = av.AudioFrame.from_ndarray(a, format="flt", layout="mono")
    frame.sample_rate = int(sample_rate)
    frame.pts = 0
    frame.time_base = Fraction(1, int(sample_rate))
    resampler = av.AudioResampler(format=fmt, layout="mono", rate=AUDIO_RATE,
                                  frame_size=frame_size)
    out = list(resampler.resample(frame)) + list(resampler.resample(None))
    return out


def _write(path, frames, fps, audio, sample_rate, *, fmt: str, crf: int, progress) -> dict:
    """Encode ``frames`` (and mono speech) into a ``fmt`` container, atomically.

    The one encoding loop of both writers: frames are checked, padded to even sizes and
    time-stamped ``i / fps``; the speech starts at time 0 with the first frame.
    """
    import av

    spec = FORMATS[fmt]
    rate = _fps_fraction(fps)
    if audio is not None and not sample_rate:
        raise VideoError("audio given without its sample_rate")
    codec = spec["video"]()
    n = 0
    info = {"fps": float(fps), "video_codec": codec, "audio_codec": None,
            "audio_duration": None, "format": fmt}
    with atomic_path(path, suffix=f".{fmt}.tmp") as tmp:
        with av.open(str(tmp), mode="w", format=spec["container"]) as container:
            vs = container.add_stream(codec, rate=rate)
            vs.pix_fmt = "yuv420p"
            vs.options = spec["options"](codec, crf)
            vs.codec_context.time_base = 1 / rate
            astream = None
            if audio is not None:
                astream = container.add_stream(spec["audio"], rate=AUDIO_RATE)
                astream.layout = "mono"
                info["audio_codec"] = spec["audio"]
                info["audio_duration"] = len(audio) / float(sample_rate)
            for frame in frames:
                frame = np.asarray(frame)
                if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
                    raise VideoError(f"video frames must be uint8 (H, W, 3), got "
                                     f"{frame.dtype} {frame.shape}")
                frame = _even(frame)
                if n == 0:
                    vs.height, vs.width = frame.shape[:2]
                    info["height"], info["width"] = frame.shape[:2]
                vf = av.VideoFrame.from_ndarray(frame, format="rgb24")
                vf.pts = n
                vf.time_base = 1 / rate
                for packet in vs.encode(vf):
                    container.mux(packet)
                n += 1
                if progress is not None:
                    progress(n)
            if n == 0:
                raise VideoError(f"no video frames to write to {path}")
            for packet in vs.encode(None):
                container.mux(packet)
            if astream is not None:
                pts = 0
                for af in _audio_frames(audio, sample_rate, spec["audio_format"],
                                        spec["audio_frame"]):
                    af.pts = pts
                    af.time_base = Fraction(1, AUDIO_RATE)
                    pts += af.samples
                    for packet in astream.encode(af):
                        container.mux(packet)
                for packet in astream.encode(None):
                    container.mux(packet)
    info["frames"] = n
    info["duration"] = n / float(rate)
    return info


def write_mp4(path, frames, fps, audio=None, sample_rate=None, *, crf: int = 18,
              progress=None) -> dict:
    """Write ``frames`` (and optionally mono speech) as an MP4 file (H.264 + AAC), atomically.

    Parameters
    ----------
    path : str or Path
    frames : ndarray of shape (T, H, W, 3) uint8, or an iterable of (H, W, 3) uint8 frames
        RGB video frames; an iterable is encoded as it is produced.
    fps : float
    audio : ndarray of shape (n_samples,), int16 or float in [-1, 1], optional
    sample_rate : int
        Needed with ``audio``.
    crf : int
        x264 constant rate factor (lower is better; 18 is visually lossless).
    progress : callable, optional
        Called with the number of frames written so far.

    Returns
    -------
    dict
        ``frames``, ``fps``, ``width``, ``height``, ``video_codec``, ``audio_codec``,
        ``duration`` (seconds of video), ``audio_duration`` (seconds of input speech),
        ``format`` (``"mp4"``).
    """
    return _write(path, frames, fps, audio, sample_rate, fmt="mp4", crf=crf, progress=progress)


def write_webm(path, frames, fps, audio=None, sample_rate=None, *, crf: int = 34,
               progress=None) -> dict:
    """Write ``frames`` (and optionally mono speech) as a WebM file (VP9 + Opus), atomically.

    VP9 in WebM is an open format that every current browser plays (Chromium, Firefox,
    Safari), so the reports embed WebM. Parameters and return value as :func:`write_mp4`
    (``format`` is ``"webm"``); ``crf`` is libvpx-vp9's constant quality (0-63, lower is
    better), encoded with ``deadline=realtime`` for speed.
    """
    return _write(path, frames, fps, audio, sample_rate, fmt="webm", crf=crf,
                  progress=progress)


def write_video(path, frames, fps, audio=None, sample_rate=None, *, progress=None) -> dict:
    """Write a video in the format its suffix names: ``.mp4`` or ``.webm``."""
    suffix = Path(path).suffix.lower()
    if suffix == ".mp4":
        return write_mp4(path, frames, fps, audio, sample_rate, progress=progress)
    if suffix == ".webm":
        return write_webm(path, frames, fps, audio, sample_rate, progress=progress)
    raise VideoError(f"{path}: write a video as .mp4 (H.264 + AAC) or .webm (VP9 + Opus), "
                     f"not {suffix or 'a file without a suffix'}")


def _h264_options(codec, crf):
    if codec == "libx264":
        return {"crf": str(crf), "preset": "veryfast"}
    return {}


def _vp9_options(codec, crf):
    # constant quality (b=0 with a crf), the fastest realtime preset, row threading
    return {"crf": str(crf), "b": "0", "deadline": "realtime", "cpu-used": "8", "row-mt": "1"}


#: What each container is written with: encoder chooser, options, audio encoder, the audio
#: sample format it takes and its frame size in samples.
FORMATS = {
    "mp4": {"container": "mp4", "video": video_codec, "options": _h264_options, "audio": "aac",
            "audio_format": "fltp", "audio_frame": 1024},
    "webm": {"container": "webm", "video": lambda: "libvpx-vp9", "options": _vp9_options,
             "audio": "libopus", "audio_format": "flt", "audio_frame": 960},
}


# ------------------------------------------------------------------------------------------
# Live writing: a fragmented MP4 a player can show while it is being written
# ------------------------------------------------------------------------------------------
#: MP4 muxer flags of a live file: an empty ``moov`` first, then self-contained fragments
#: (``moof`` + ``mdat``), each starting at a keyframe.
FRAGMENT_FLAGS = "frag_keyframe+empty_moov+default_base_moof"


class FragmentedMP4Writer:
    """Write video frames and their speech as a fragmented MP4, as they are produced.

    The file (H.264 + AAC like :func:`write_mp4`) starts with an empty ``moov`` and then one
    fragment per keyframe interval (``movflags`` :data:`FRAGMENT_FLAGS`), flushed to disk as
    it is complete, so a player (or :func:`read_mp4` on a copy) can show everything written
    so far while the rest is still coming. The encoder runs without lookahead
    (``tune=zerolatency``, preset ``ultrafast``; AAC with the fast coder): a frame is in the
    file one keyframe interval after it is given.

    Unlike every other writer this one is *not* atomic: a live file must be visible while
    it grows. It is written in place; if writing fails the partial file is removed.

    Parameters
    ----------
    path : str or Path
    fps : float
    sample_rate : int, optional
        Rate of the speech given to :meth:`add_audio` (None: no sound track).
    keyframe_seconds : float
        Keyframe (and fragment) interval.
    crf : int
        x264 constant rate factor.

    Use as a context manager, or call :meth:`close`; ``info`` is :func:`write_mp4`'s dict.
    """

    def __init__(self, path, fps, sample_rate=None, *, keyframe_seconds: float = 0.2,
                 crf: int = 18):
        import av

        self.path = Path(path)
        self.rate = _fps_fraction(fps)
        self.sample_rate = int(sample_rate) if sample_rate else None
        self.codec = video_codec()
        self.n = 0
        self._gop = max(1, int(round(float(fps) * keyframe_seconds)))
        self._crf = crf
        self._audio_pts = 0
        self._audio_in = 0
        self._pending_audio = []
        self._closed = False
        if self.path.parent and not self.path.parent.is_dir():
            raise VideoError(f"{path}: the folder {self.path.parent} does not exist")
        try:
            self._container = av.open(str(self.path), mode="w", format="mp4",
                                      options={"movflags": FRAGMENT_FLAGS,
                                               "flush_packets": "1"})
        except (av.error.FFmpegError, OSError) as e:
            raise VideoError(f"{path}: cannot write a video there: {e}") from None
        self._vs = None
        self._as = None
        self._resampler = None

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False

    def _open_streams(self, h, w):
        import av

        vs = self._container.add_stream(self.codec, rate=self.rate)
        vs.pix_fmt = "yuv420p"
        vs.height, vs.width = h, w
        opts = _h264_options(self.codec, self._crf)
        if self.codec == "libx264":
            # live: the fastest preset (half veryfast's time per frame, a larger file)
            opts.update({"preset": "ultrafast", "tune": "zerolatency", "g": str(self._gop),
                         "keyint_min": str(self._gop), "sc_threshold": "0"})
        else:
            vs.codec_context.gop_size = self._gop
        vs.options = opts
        vs.codec_context.time_base = 1 / self.rate
        self._vs = vs
        if self.sample_rate:
            a = self._container.add_stream("aac", rate=AUDIO_RATE)
            a.layout = "mono"
            # the fast coder: FFmpeg's default (two-loop search) took 2 ms per 1024 samples,
            # as long as the video of the same time
            a.options = {"aac_coder": "fast"}
            self._as = a
            self._resampler = av.AudioResampler(format="fltp", layout="mono",
                                                rate=AUDIO_RATE, frame_size=1024)
        self.info = {"fps": float(self.rate), "video_codec": self.codec,
                     "audio_codec": "aac" if self.sample_rate else None,
                     "height": h, "width": w, "format": "mp4"}

    def add_frame(self, frame) -> None:
        """Encode one RGB frame (uint8, (H, W, 3)); it is shown at ``n / fps``."""
        import av

        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise VideoError(f"video frames must be uint8 (H, W, 3), got {frame.dtype} "
                             f"{frame.shape}")
        frame = _even(frame)
        if self._vs is None:
            self._open_streams(*frame.shape[:2])
            for a in self._pending_audio:
                self._encode_audio(a)
            self._pending_audio = []
        vf = av.VideoFrame.from_ndarray(frame, format="rgb24")
        vf.pts = self.n
        vf.time_base = 1 / self.rate
        for packet in self._vs.encode(vf):
            self._container.mux(packet)
        self.n += 1

    def add_audio(self, samples) -> None:
        """Append mono speech samples (int16, or float in [-1, 1]) at ``sample_rate``."""
        if not self.sample_rate:
            raise VideoError("this writer was opened without a sample_rate: it has no sound")
        a = np.asarray(samples)
        if a.ndim != 1:
            raise VideoError(f"audio must be mono, shape (n_samples,), got {a.shape}")
        if not len(a):
            return
        if self._vs is None:  # the streams are made with the first frame
            self._pending_audio.append(a)
            return
        self._encode_audio(a)

    def _encode_audio(self, a):
        import av

        if a.dtype.kind in "iu":
            a = a.astype(np.float32) / 32768.0
        a = np.ascontiguousarray(a.astype(np.float32)[None, :])
        f = av.AudioFrame.from_ndarray(a, format="flt", layout="mono")
        f.sample_rate = self.sample_rate
        f.pts = self._audio_in
        f.time_base = Fraction(1, self.sample_rate)
        self._audio_in += a.shape[1]
        for af in self._resampler.resample(f):
            self._mux_audio(af)

    def _mux_audio(self, af):
        af.pts = self._audio_pts
        af.time_base = Fraction(1, AUDIO_RATE)
        self._audio_pts += af.samples
        for packet in self._as.encode(af):
            self._container.mux(packet)

    def close(self) -> dict:
        """Flush the encoders and finish the file; returns the summary dict."""
        if self._closed:
            return self.info
        self._closed = True
        try:
            if self.n == 0:
                raise VideoError(f"no video frames to write to {self.path}")
            for packet in self._vs.encode(None):
                self._container.mux(packet)
            if self._as is not None:
                for af in self._resampler.resample(None):
                    self._mux_audio(af)
                for packet in self._as.encode(None):
                    self._container.mux(packet)
            self._container.close()
        except BaseException:
            self.abort()
            raise
        self.info.update(frames=self.n, duration=self.n / float(self.rate),
                         audio_duration=(self._audio_in / self.sample_rate
                                         if self.sample_rate else None))
        return self.info

    def abort(self) -> None:
        """Stop and remove the partial file."""
        self._closed = True
        try:
            self._container.close()
        except Exception:  # noqa: BLE001 - the file is removed anyway
            pass
        self.path.unlink(missing_ok=True)
