"""Speed of the built-in speaker: `make_corpus` on one minute, scaled to the default ten.

Issue 2 asks for the default corpus (10 minutes, 25 fps, 64x64) in at most 2 minutes. The
background sequence (10 s of full-face frames) costs the same for any corpus length, so the
linear scaling of a one-minute run over-estimates the ten-minute time: a safe bound.
"""

from __future__ import annotations

from toolkit.speaker import make_corpus


def test_bench_make_corpus_one_minute(benchmark):
    db = benchmark.pedantic(make_corpus, args=(None,),
                            kwargs=dict(minutes=1.0, fps=25.0, size=64, seed=0),
                            rounds=3, iterations=1)
    assert len(db) == 1500
    mean = benchmark.stats.stats.mean
    print(f"\nmake_corpus: {mean:.2f} s per minute of speech at 64x64; "
          f"scaled estimate for the default 10 minutes: {10 * mean:.1f} s (target <= 120 s)")
