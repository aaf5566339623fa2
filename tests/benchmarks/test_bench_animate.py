"""Selection plus rendering must run faster than real time: 64x64 mouths, 25 fps, one core.

Run with ``pytest tests/benchmarks/test_bench_animate.py --benchmarks -s``. The database is
``$TOOLKIT_BENCH_DB``, else ``/tmp/bi.h5`` when present, else a freshly generated 10-minute
built-in speaker (64x64); ``$TOOLKIT_BENCH_FEATURES_CACHE`` may name a folder of fitted
feature spaces to reuse. TTS and the feature fit happen once, outside the timing; what is
timed is what `toolkit animate` repeats per utterance once the feature space is cached: the
lattice, the Viterbi search and the rendering of every frame into the background.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

TEXT = ("We are working on facial animation. The talking head speaks any sentence you "
        "type, with lips that close on every b, p and m, and open wide on the vowels.")


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from toolkit.animate.tts import synthesize
    from toolkit.data.database import load_database
    from toolkit.features import fit_feature_space
    from toolkit.selection.targets import targets_from_phones

    path = os.environ.get("TOOLKIT_BENCH_DB") or ("/tmp/bi.h5" if Path("/tmp/bi.h5").exists()
                                                  else None)
    if path is None:
        from toolkit.speaker import make_corpus

        path = tmp_path_factory.mktemp("bench") / "builtin-10min.h5"
        make_corpus(path, minutes=10.0, fps=25.0, size=64, seed=0)
    db = load_database(path)
    speech = synthesize(TEXT)
    targets = targets_from_phones(speech.phones, speech.durations, db.fps, db.inventory)
    # a fitted LLE space can be reused from an earlier run's cache (the fit is not timed)
    space = fit_feature_space(db, "lle", exclude_os=(),
                              cache_dir=os.environ.get("TOOLKIT_BENCH_FEATURES_CACHE"))
    return db, space.features, targets, speech.duration


def test_bench_selection_and_rendering_single_core(benchmark, setup):
    import cv2
    from threadpoolctl import threadpool_limits

    from toolkit.animate.render import iter_frames
    from toolkit.selection import synthesise

    db, features, targets, seconds = setup

    def work():
        path = synthesise(db, features, targets=targets, selector="viterbi", exclude_os=())
        n = 0
        for _ in iter_frames(db, np.asarray(path.indices)):
            n += 1
        return n

    cv2.setNumThreads(1)
    with threadpool_limits(limits=1):
        n = benchmark.pedantic(work, rounds=3, iterations=1, warmup_rounds=1)
    assert n == len(targets)
    mean = benchmark.stats.stats.mean
    factor = seconds / mean
    benchmark.extra_info.update({"samples": len(db), "frames": n, "utterance_s": seconds,
                                 "realtime_factor": factor})
    print(f"\n{len(db)} samples {db.image_shape[0]}x{db.image_shape[1]}, {n} frames "
          f"({seconds:.2f} s of speech): selection + rendering {mean:.3f} s on one core, "
          f"{factor:.1f}x faster than real time")
