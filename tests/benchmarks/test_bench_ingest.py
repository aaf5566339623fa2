"""Speed of `toolkit ingest`: frames per second on a 10 s, 320x240, 25 fps face video.

Run with ``pytest tests/benchmarks/test_bench_ingest.py --benchmarks -s``. The video is the
astronaut photograph under a known slow head motion (as in tests/test_ingest.py), so the
numbers cover decoding twice (tracker) or once (landmarks), pose fitting, cutting the mouths,
the geometry and writing the database. A real-time ingest would be 25 frames/s.
"""

from __future__ import annotations

import numpy as np
import pytest

FPS = 25.0
N = 250
W, H = 320, 240


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    import cv2
    from skimage import data

    from toolkit.data.alignment import Alignment
    from toolkit.video import write_mp4

    d = tmp_path_factory.mktemp("bench_ingest")
    img = data.astronaut()
    t = np.arange(N) / FPS
    pts = {"left_eye": (203.0, 102.0), "right_eye": (245.6, 103.0), "nose": (223.0, 127.0)}
    frames, rows = [], ["frame," + ",".join(f"{k}_x,{k}_y" for k in pts)]
    for i, ti in enumerate(t):
        m = cv2.getRotationMatrix2D((224.0, 122.0), 5 * np.sin(2 * np.pi * ti / 3), 1.2)
        m[0, 2] += W / 2 - 224 + 8 * np.sin(2 * np.pi * ti / 2.3)
        m[1, 2] += H / 2 - 122
        frames.append(cv2.warpAffine(img, m, (W, H), borderMode=cv2.BORDER_REFLECT))
        vals = []
        for x, y in pts.values():
            p = m @ [x, y, 1.0]
            vals += [f"{p[0]:.3f}", f"{p[1]:.3f}"]
        rows.append(f"{i}," + ",".join(vals))
    write_mp4(d / "bench.mp4", frames, FPS, crf=12)
    (d / "bench.csv").write_text("\n".join(rows) + "\n")
    edges = np.linspace(0, N / FPS, 11)
    (d / "bench.TextGrid").write_text(
        Alignment(edges[:-1], edges[1:], ["SIL", "AA"] * 5).to_textgrid())
    return d


def _run(d, landmarks):
    from toolkit.ingest.pipeline import ingest

    out = d / "bench.h5"
    out.unlink(missing_ok=True)
    return ingest(d / "bench.mp4", d / "bench.TextGrid", out, landmarks=landmarks)


@pytest.mark.parametrize("source", ["points-csv", "detector"])
def test_bench_ingest(benchmark, video, source):
    landmarks = video / "bench.csv" if source == "points-csv" else None
    s = benchmark.pedantic(_run, args=(video, landmarks), rounds=2, iterations=1)
    assert s["samples"] == N
    print(f"\ningest ({source}): {N / benchmark.stats['mean']:.0f} frames/s "
          f"({benchmark.stats['mean']:.2f} s for {N} frames of {W}x{H})")
