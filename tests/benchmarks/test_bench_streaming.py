"""Streaming selection and animation (issue 17): cost against offline Viterbi, time from text
to the first rendered frame, sustained speed.

The database is the built-in speaker at ``$TOOLKIT_BENCH_DB``, else
``/work/corpora/bi20k.h5`` or ``/tmp/bi20k.h5`` when present, else the built-in speaker
generated at 20000 frames (once, in ``~/.cache/toolkit/bench``), with PCA features (12
components plus the mouth geometry: the fit is quick; the streams do not depend on which
space). The process is pinned to one core (``sched_setaffinity``) with one BLAS and one
OpenCV thread, so espeak-ng's thread shares that core too.

* cost ratio: the phones of held-out recorded sequences laid end to end (60 s of speech,
  those sequences held out), streamed three phones at a time, for lags 5, 10 and 25 frames,
  with forced frames restricting the search (the default) or not: the streamed path's
  objective over offline Viterbi's, the frames forced, and the frames equal to offline's;
* first frame: a prepared :class:`~toolkit.animate.streaming.StreamingAnimator` (database,
  features, tables and espeak-ng's voice loaded: all text-independent) takes a one-sentence
  and a 60-second text: seconds from the text to the first rendered frame, against the
  offline pipeline's (speech of the whole text, lattice, Viterbi, the first frame rendered);
* sustained: the 60-second text streamed to the end, frames only and written live as a
  fragmented MP4: video seconds per second.

Nothing asserts a time; figures go to the printout and ``extra_info``. Run:
``pytest tests/benchmarks/test_bench_streaming.py --benchmarks -s``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pytest_benchmark")

SENTENCES = (
    "We are working on facial animation.",
    "The talking head speaks any sentence you type, with lips that close on every b, p and "
    "m, and open wide on the vowels.",
    "A stream shows the first frames while the rest of the text is still being spoken.",
    "Unit selection picks, for every video frame, a recorded mouth image of the same sound.",
    "Natural continuations of a recording cost nothing, so long runs of real video survive.",
    "How quickly does the first picture appear, and can the stream keep up with the voice?",
)
SHORT = SENTENCES[0]


def _long_text(seconds: float = 60.0) -> str:
    """The sentences, repeated until espeak-ng speaks them for at least ``seconds``."""
    from toolkit.animate.tts import synthesize

    for r in range(1, 20):
        text = " ".join(SENTENCES * r)
        if synthesize(text).duration >= seconds:
            return text
    return text


def _db_path():
    path = os.environ.get("TOOLKIT_BENCH_DB")
    for p in (path, "/work/corpora/bi20k.h5", "/tmp/bi20k.h5"):
        if p and Path(p).exists():
            return str(p)
    from toolkit.speaker import make_corpus

    p = Path.home() / ".cache" / "toolkit" / "bench" / "speaker20k.h5"
    if not p.exists():
        make_corpus(p, minutes=20000 / 25 / 60, fps=25.0, size=64, seed=0)
    return str(p)


@pytest.fixture(scope="module")
def one_core():
    import cv2
    from threadpoolctl import threadpool_limits

    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(before)})
    cv2.setNumThreads(1)
    with threadpool_limits(limits=1):
        yield min(before)
    os.sched_setaffinity(0, before)


@pytest.fixture(scope="module")
def db():
    from toolkit.data.database import load_database

    return load_database(_db_path())


@pytest.fixture(scope="module")
def held_out(db):
    """60 s of recorded sequences' phones (held out) and a space fitted without them."""
    from toolkit.features import fit_feature_space

    phones, durs, held = [], [], []
    o = 0
    while sum(durs) < 60.0:
        al = db.alignment(o)
        phones += list(al.phones)
        durs += list(al.ends - al.starts)
        held.append(o)
        o += 1
    space = fit_feature_space(db, "pca", {"n_components": 12}, exclude_os=held)
    return phones, np.array(durs), held, space.features


@pytest.mark.parametrize("restrict", [True, False], ids=["restricted", "unrestricted"])
@pytest.mark.parametrize("lag", [5, 10, 25])
def test_bench_stream_cost_ratio(benchmark, one_core, db, held_out, lag, restrict):
    from toolkit.registry import get_selector
    from toolkit.selection import lattice_from_database, run_selector, targets_from_phones
    from toolkit.selection.streaming import StreamingDatabase, open_stream

    phones, durs, held, X = held_out
    tg = targets_from_phones(phones, durs, db.fps, db.inventory)
    lat = lattice_from_database(db, X, tg, None, exclude_os=held)
    off = run_selector(get_selector("viterbi")(), lat)
    base = StreamingDatabase.from_database(db, X, exclude_os=held)

    def stream():
        st = open_stream(base, lag=lag, restrict=restrict)
        out = []
        for k in range(0, len(phones), 3):
            out += st.push(phones[k:k + 3], durs[k:k + 3])
        out += st.end()
        return st, out

    st, frames = benchmark.pedantic(stream, rounds=1, iterations=1)
    idx = np.array([f.index for f in frames])
    ratio = st.total / off.total
    same = float(np.mean(idx == off.indices))
    exact = [f for f in frames if f.exact]
    same_exact = float(np.mean([f.index == off.indices[f.step] for f in exact])) if exact \
        else float("nan")
    secs = benchmark.stats.stats.mean
    benchmark.extra_info.update({"lag": lag, "restrict": restrict, "cost_ratio": ratio,
                                 "frames": len(frames),
                                 "forced": st.forced, "equal_offline": same,
                                 "exact_equal_offline": same_exact,
                                 "offline_flagged": sum(f.decision.offline for f in frames),
                                 "speech_s": tg.duration, "stream_s": secs})
    kind = "restricted" if restrict else "unrestricted"
    print(f"\n{kind} lag {lag:2d}: cost ratio {ratio:.4f} (stream {st.total:.1f} / offline "
          f"{off.total:.1f}), {st.forced} of {len(frames)} frames forced, "
          f"{100 * same:.1f}% equal offline ({100 * same_exact:.1f}% of the exact ones), "
          f"{sum(f.decision.offline for f in frames)} provably offline; "
          f"{tg.duration:.0f} s of speech streamed in {secs:.2f} s on one core "
          f"({tg.duration / secs:.1f}x real time)")


@pytest.fixture(scope="module")
def animator(one_core, db):
    from toolkit.animate.streaming import StreamingAnimator

    t = time.perf_counter()
    anim = StreamingAnimator(db, features="pca", feature_params={"n_components": 12},
                             lag=10)
    return anim, time.perf_counter() - t


@pytest.fixture(scope="module")
def long_text():
    return _long_text()


def _offline_first_frame(anim, text):
    from toolkit.animate.render import iter_frames
    from toolkit.animate.tts import synthesize
    from toolkit.selection import synthesise, targets_from_phones

    t0 = time.perf_counter()
    speech = synthesize(text)
    tg = targets_from_phones(speech.phones, speech.durations, anim.db.fps, anim.db.inventory)
    path = synthesise(anim.db, anim.space.features, targets=tg, selector="viterbi",
                      params=anim.params, exclude_os=())
    next(iter_frames(anim.db, path.indices[:1], mask=anim.mask))
    return time.perf_counter() - t0, speech.duration


@pytest.mark.parametrize("which", ["sentence", "60s"])
def test_bench_time_to_first_frame(benchmark, animator, long_text, which):
    anim, prep = animator
    text = SHORT if which == "sentence" else long_text

    def first():
        t0 = time.perf_counter()
        gen = anim.frames(text)
        next(gen)
        dt = time.perf_counter() - t0
        gen.close()
        return dt

    first()  # warm
    runs = [first() for _ in range(3)]
    benchmark.pedantic(first, rounds=1, iterations=1)
    offline, speech_s = _offline_first_frame(anim, text)
    best = min(runs)
    benchmark.extra_info.update({"text": which, "first_frame_s": best, "runs": runs,
                                 "offline_first_frame_s": offline, "speech_s": speech_s,
                                 "prepare_s": prep})
    print(f"\n{which} ({speech_s:.1f} s of speech, {len(anim.db)} samples): text to first "
          f"rendered frame {best:.3f} s streaming (runs {', '.join(f'{r:.3f}' for r in runs)})"
          f" vs {offline:.3f} s offline (whole TTS, lattice, Viterbi, first frame); "
          f"preparation once {prep:.1f} s")


@pytest.mark.parametrize("output", ["frames", "live_mp4"])
def test_bench_sustained_speed(benchmark, animator, long_text, output, tmp_path):
    from toolkit.animate.streaming import animate_stream

    anim, _ = animator

    def frames_only():
        n = 0
        for _ in anim.frames(long_text):
            n += 1
        return n / anim.fps

    def live():
        return animate_stream(long_text, tmp_path / "live.mp4", animator=anim)["duration"]

    t0, c0 = time.perf_counter(), time.process_time()
    video_s = benchmark.pedantic(frames_only if output == "frames" else live, rounds=1,
                                 iterations=1)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    s = anim.last
    benchmark.extra_info.update({"output": output, "video_s": video_s, "wall_s": wall,
                                 "cpu_s": cpu, "realtime_factor": video_s / wall,
                                 "cpu_realtime_factor": video_s / cpu, "forced": s["forced"],
                                 "frames": s["frames"],
                                 "first_frame_s": s["first_frame_seconds"]})
    # CPU time (all threads of the process) is what an idle core would take, about
    print(f"\n60-s text, {output}: {video_s:.1f} s of video in {wall:.2f} s on one core = "
          f"{video_s / wall:.1f}x real time ({cpu:.2f} s of CPU: {video_s / cpu:.1f}x); "
          f"first frame after {s['first_frame_seconds']:.3f} s; {s['forced']} of "
          f"{s['frames']} frames forced (lag {anim.lag})")
