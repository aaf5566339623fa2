"""Streaming animation (issue 17): text in, video frames with their sound out as they are
ready, while espeak-ng is still speaking the rest.

    text -> espeak-ng phone events, incrementally     toolkit.speech.tts.synthesize_stream
         -> targets as phones arrive                   toolkit.selection.streaming
         -> frames decided by a streaming selector     viterbi_stream (exact or lag-forced)
         -> rendered into the background sequence     toolkit.animate.render
         -> (toolkit animate --stream) a fragmented MP4 written live   toolkit.video

:class:`StreamingAnimator` does the text-independent work once (database, feature space,
the streaming lattice's tables, the mouth mask); :meth:`StreamingAnimator.frames` then turns
one text (or phones with durations) into :class:`LiveFrame` objects. Frame ``k`` is the
frame the offline pipeline renders for the same selected sample (same background frame,
mask and colour matching), so where the stream was exact the images are the offline
animation's.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from toolkit.errors import ToolkitError


@dataclass
class LiveFrame:
    """One rendered frame of a stream.

    Attributes
    ----------
    k : int
        Frame number (shown at ``k / fps``).
    image : ndarray of shape (H, W, 3), uint8
    audio : ndarray of shape (n,), int16
        The speech samples of this frame's time, ``[k, k + 1) / fps`` (the last frame also
        carries any speech after it); empty without sound.
    index : int
        The selected database sample.
    label : str
        Target phone.
    reason : str
        ``converged``, ``end`` or ``lag`` (see :class:`toolkit.selection.DecidedFrame`).
    exact : bool
        Not forced by the lag.
    offline : bool
        Provably the offline Viterbi frame.
    seconds : float
        Wall-clock time from the start of the stream until this frame was rendered.
    """

    k: int
    image: np.ndarray
    audio: np.ndarray
    index: int
    label: str
    reason: str
    exact: bool
    offline: bool
    seconds: float


class StreamingAnimator:
    """Everything a stream needs that does not depend on the text, prepared once.

    Parameters
    ----------
    db : Database, str, Path or None
        None: the cached built-in speaker.
    features : str
        Feature-space plugin (the whole database, nothing held out, like ``animate``).
    selector : str
        A streaming selector plugin (default ``viterbi_stream``).
    lag : int or None
        Most frames a frame waits before it is forced (None: never; exact, but a frame may
        then wait for the end of a long sentence).
    params : CostParams, dict, str or Path, optional
    feature_params : dict, optional
    progress : bool, optional
        Progress bars of the feature fit.
    voice : str or None
        espeak-ng voice to load now (:meth:`warm_up`); None: load nothing yet.
    selector_params : dict, optional
        More keyword arguments of the selector (``viterbi_stream``: ``restrict``).
    """

    def __init__(self, db=None, *, features: str = "lle", selector: str = "viterbi_stream",
                 lag: int | None = 10, params=None, feature_params=None, progress=None,
                 voice: str | None = "en-us", selector_params: dict | None = None):
        from toolkit.animate.pipeline import _open_db
        from toolkit.animate.render import database_mask
        from toolkit.features import fit_feature_space
        from toolkit.registry import get_selector
        from toolkit.selection.params import load_params
        from toolkit.selection.streaming import StreamingDatabase

        self.params = load_params(params)
        self.selector_cls = get_selector(selector)
        if not callable(getattr(self.selector_cls, "advance", None)):
            raise ToolkitError(f"selector {selector!r} cannot stream; use a streaming selector "
                               "such as viterbi_stream")
        self.selector_name = selector
        self.selector_params = dict(selector_params or {})
        self.lag = lag
        self.features_name = features
        self.db = _open_db(db)
        self.space = fit_feature_space(self.db, features, feature_params, exclude_os=(),
                                       progress=progress)
        self.base = StreamingDatabase.from_database(self.db, self.space.features, self.params)
        self.mask = database_mask(self.db)
        self.fps = float(self.db.fps)
        self.voice = voice
        #: espeak-ng's sample rate, known after the first (warm-up) stream
        self.sample_rate = None
        if voice is not None:
            self.warm_up(voice)

    def warm_up(self, voice: str = "en-us") -> None:
        """Load espeak-ng and its voice, and run one tiny stream end to end, so that the
        first real text pays for none of it (all text-independent)."""
        for _ in self.frames("a", voice=voice):
            pass

    def _render(self, k: int, index: int) -> np.ndarray:
        from toolkit.animate.render import iter_frames

        return next(iter_frames(self.db, [index], start_frame=k, mask=self.mask))

    def frames(self, text: str | None = None, *, phones=None, durations=None,
               voice: str = "en-us", rate: int | None = None, keep_speech: bool = True):
        """Yield :class:`LiveFrame` objects for ``text`` (spoken by espeak-ng), or for
        ``phones`` with ``durations`` in seconds (no sound), as they are decided.

        After the generator is exhausted, :attr:`last` holds the stream's summary: the
        phones and durations used, the speech (``audio``, kept only with ``keep_speech``:
        without it, memory stays bounded however long the text), ``forced``, ``total``
        (the objective of the emitted path), ``first_frame_seconds``, ``seconds``.
        """
        from toolkit.selection.streaming import open_stream

        if (text is None) == (phones is None):
            raise ToolkitError("give either text or phones (with durations) to animate")
        t0 = time.perf_counter()
        src = f"tts: {text[:40]!r}" if text is not None else "<phones>"
        stream = open_stream(self.base, self.selector_name, lag=self.lag, source=src,
                             **self.selector_params)
        said_phones, said_durs, audio = [], [], []
        sr = None
        state = {"k": 0, "audio_at": 0, "first": None}
        buf = [np.zeros(0, np.int16)]  # speech not yet handed out with a frame

        def take_audio(k, last):
            if sr is None:
                return np.zeros(0, np.int16)
            a = buf[0]
            have = state["audio_at"]
            stop = len(a) + have if last else int(round((k + 1) * sr / self.fps))
            n = max(0, min(stop - have, len(a)))
            out, buf[0] = a[:n], a[n:]
            state["audio_at"] = have + n
            return out

        def emit(decided, last_chunk):
            for j, f in enumerate(decided):
                img = self._render(f.step, f.index)
                now = time.perf_counter() - t0
                if state["first"] is None:
                    state["first"] = now
                last = last_chunk and j == len(decided) - 1
                d = f.decision
                yield LiveFrame(k=f.step, image=img, audio=take_audio(f.step, last),
                                index=f.index, label=f.label, reason=d.reason, exact=d.exact,
                                offline=d.offline, seconds=now)

        if text is not None:
            from toolkit.animate.tts import synthesize_stream

            for chunk in synthesize_stream(text, voice=voice, rate=rate,
                                           inventory=self.db.inventory):
                sr = chunk.sample_rate
                if len(chunk.audio):
                    if keep_speech:
                        audio.append(chunk.audio)
                    buf[0] = np.concatenate([buf[0], chunk.audio])
                decided = []
                if chunk.phones:
                    said_phones += chunk.phones
                    said_durs += list(chunk.durations)
                    decided = stream.push(chunk.phones, chunk.durations)
                if chunk.final:
                    decided += stream.end()
                yield from emit(decided, chunk.final)
        else:
            phones = list(phones)
            durations = np.asarray(durations, dtype=float).reshape(-1)
            if len(phones) != len(durations):
                raise ToolkitError(f"{len(phones)} phones but {len(durations)} durations")
            for k, (p, d) in enumerate(zip(phones, durations)):
                said_phones.append(p)
                said_durs.append(float(d))
                yield from emit(stream.push([p], [d]), False)
            yield from emit(stream.end(), True)
        self.last = {
            "phones": said_phones, "durations": np.array(said_durs),
            "audio": np.concatenate(audio) if audio else None, "sample_rate": sr,
            "frames": stream.n_emitted, "forced": stream.forced, "total": stream.total,
            "first_frame_seconds": state["first"], "seconds": time.perf_counter() - t0,
            "lag": self.lag, "selector": self.selector_name,
        }
        if sr is not None:
            self.sample_rate = sr


def animate_stream(text: str, out, *, db=None, features: str = "lle",
                   selector: str = "viterbi_stream", lag: int | None = 10, params=None,
                   voice: str = "en-us", rate: int | None = None, feature_params=None,
                   progress=None, animator: StreamingAnimator | None = None,
                   on_frame=None, selector_params: dict | None = None) -> dict:
    """Speak ``text`` and write the talking head live as a fragmented MP4 (playable while
    it is written, see :class:`toolkit.video.FragmentedMP4Writer`).

    Parameters
    ----------
    text, out : what to say and the .mp4 to write.
    animator : StreamingAnimator, optional
        Reuse a prepared one (then ``db``, ``features``, ``selector``, ``lag``, ``params``
        are its own).
    on_frame : callable, optional
        Called with each :class:`LiveFrame` after it is written.

    Returns
    -------
    dict
        ``out``, ``frames``, ``fps``, ``duration``, ``video_codec``, ``forced``,
        ``exact_frames``, ``offline_frames``, ``indices``, ``reasons``, ``phones``,
        ``durations``, ``total``, ``first_frame_seconds`` (text to first rendered frame,
        excluding the preparation), ``prepare_seconds``, ``seconds`` (the stream) and
        ``realtime_factor`` (video seconds per second of streaming).
    """
    from toolkit.video import FragmentedMP4Writer

    t = time.perf_counter()
    anim = animator or StreamingAnimator(db, features=features, selector=selector, lag=lag,
                                         params=params, feature_params=feature_params,
                                         progress=progress, voice=voice,
                                         selector_params=selector_params)
    prepare = time.perf_counter() - t
    indices, reasons, exact, offline = [], [], 0, 0
    if anim.sample_rate is None:
        anim.warm_up(voice)  # espeak-ng's sample rate, before the first frame is written
    with FragmentedMP4Writer(out, anim.fps, anim.sample_rate) as w:
        for f in anim.frames(text, voice=voice, rate=rate, keep_speech=False):
            if len(f.audio):
                w.add_audio(f.audio)
            w.add_frame(f.image)
            indices.append(f.index)
            reasons.append(f.reason)
            exact += f.exact
            offline += f.offline
            if on_frame is not None:
                on_frame(f)
    info = w.info
    s = anim.last
    return {"out": str(out), "frames": info["frames"], "fps": anim.fps,
            "duration": info["duration"], "video_codec": info["video_codec"],
            "forced": s["forced"], "exact_frames": exact, "offline_frames": offline,
            "indices": indices, "reasons": reasons, "phones": s["phones"],
            "durations": s["durations"].tolist(), "total": s["total"], "lag": anim.lag,
            "selector": anim.selector_name, "features": anim.features_name,
            "first_frame_seconds": s["first_frame_seconds"], "prepare_seconds": prepare,
            "seconds": s["seconds"],
            "realtime_factor": info["duration"] / s["seconds"] if s["seconds"] else 0.0,
            "database": anim.db.path, "synthetic": anim.db.synthetic}
