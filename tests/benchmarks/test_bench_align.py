"""The forced aligner on speech with known phone boundaries: accuracy, speed, mismatch detection.

Run with ``pytest tests/benchmarks/test_bench_align.py --benchmarks -s``. The speech is the
toolkit's espeak-ng front end saying twelve sentences (ten Harvard sentences and two of the
project's own) at four speaking rates; espeak-ng's phone events are the true boundaries. The
error of a boundary is |aligned start - spoken start| over the phones (not pauses) that both
sequences share, matched in order (tests/test_align.py's ``boundary_errors``).

Mismatch detection: every sentence at 175 words per minute is aligned with transcripts that
do not match it (words dropped, added or swapped, another sentence, the sentence twice); the
benchmark reports how many of each kind are refused, and that none of the true transcripts is.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("pocketsphinx")
pytest.importorskip("espeakng_loader")

from tests.test_align import boundary_errors  # noqa: E402
from toolkit.speech.align import AlignError, align  # noqa: E402
from toolkit.speech.tts import synthesize  # noqa: E402

SENTENCES = (
    "The birch canoe slid on the smooth planks.", "Glue the sheet to the dark blue background.",
    "It's easy to tell the depth of a well.", "These days a chicken leg is a rare dish.",
    "Rice is often served in round bowls.", "The juice of lemons makes fine punch.",
    "The box was thrown beside the parked truck.", "The hogs were fed chopped corn and garbage.",
    "Four hours of steady work faced us.", "A large size in stockings is hard to sell.",
    "We are working on facial animation with recorded mouths.",
    "Please call Stella, and ask her to bring these things with her from the store.",
)
RATES = (120, 140, 175, 230)


def test_bench_boundary_error_and_speed(benchmark):
    errs, per_rate, seconds, audio = [], {}, 0.0, 0.0
    for rate in RATES:
        mine = []
        for text in SENTENCES:
            sp = synthesize(text, rate=rate)
            t = time.perf_counter()
            r = align(sp.audio, sp.sample_rate, text)
            seconds += time.perf_counter() - t
            audio += sp.duration
            mine.append(boundary_errors(sp.alignment(), r.phones))
        per_rate[rate] = float(np.median(np.concatenate(mine)))
        errs += mine
    e = np.concatenate(errs)
    sp = synthesize(SENTENCES[-1])
    benchmark.pedantic(align, args=(sp.audio, sp.sample_rate, SENTENCES[-1]), rounds=3,
                       iterations=1)
    out = {"phones": int(len(e)), "median_ms": 1000 * float(np.median(e)),
           "p90_ms": 1000 * float(np.percentile(e, 90)),
           "median_ms_by_rate": {str(k): 1000 * v for k, v in per_rate.items()},
           "audio_s": audio, "align_s": seconds, "realtime_factor": audio / seconds}
    benchmark.extra_info.update(out)
    print(f"\n{len(SENTENCES)} sentences x {len(RATES)} rates, {len(e)} phone boundaries: "
          f"median {out['median_ms']:.1f} ms, 90th percentile {out['p90_ms']:.1f} ms; by rate "
          + ", ".join(f"{k} wpm {1000 * v:.1f} ms" for k, v in per_rate.items())
          + f"; {audio:.0f} s of speech aligned in {seconds:.1f} s "
          f"({out['realtime_factor']:.1f}x real time)")
    assert out["median_ms"] < 30


def _variants(text, other):
    w = text.rstrip(".").split()
    return {"last 3 words dropped": " ".join(w[:-3]), "first 2 words dropped": " ".join(w[2:]),
            "1 word dropped": " ".join(w[:3] + w[4:]), "3 words added": text + " and many more",
            "1 word swapped": " ".join(w[:3] + ["elephant"] + w[4:]),
            "another sentence": other, "said twice in the text": text + " " + text}


def test_bench_mismatch_detection(benchmark):
    refused, total, false_alarms = {}, {}, 0

    def run():
        nonlocal false_alarms
        for i, text in enumerate(SENTENCES):
            sp = synthesize(text, rate=175)
            try:
                align(sp.audio, sp.sample_rate, text)
            except AlignError:
                false_alarms += 1
            for kind, v in _variants(text, SENTENCES[(i + 1) % len(SENTENCES)]).items():
                total[kind] = total.get(kind, 0) + 1
                try:
                    align(sp.audio, sp.sample_rate, v)
                except AlignError:
                    refused[kind] = refused.get(kind, 0) + 1

    benchmark.pedantic(run, rounds=1, iterations=1)
    rates = {k: refused.get(k, 0) / n for k, n in total.items()}
    benchmark.extra_info.update({"refused": rates, "false_alarms": false_alarms})
    print("\nrefused: " + ", ".join(f"{k} {refused.get(k, 0)}/{n}" for k, n in total.items())
          + f"; true transcripts refused: {false_alarms}/{len(SENTENCES)}")
    assert false_alarms == 0
    assert rates["another sentence"] >= 0.9 and rates["said twice in the text"] >= 0.9
