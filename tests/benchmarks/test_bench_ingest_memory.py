"""Peak memory of `toolkit ingest` on long recordings: 10 and 40 minutes of 640x480 video.

Run with ``pytest tests/benchmarks/test_bench_ingest_memory.py --benchmarks -s``. The videos
are the built-in speaker (``$TOOLKIT_BENCH_DB``, default ``/work/corpora/bi20k.h5``, else a
fresh 2-minute corpus) rendered onto its own background: its mouth samples in turn, pasted
with the stored poses (:func:`toolkit.animate.render.iter_frames`), the 256x256 frame
scaled to 480x480 and centred on a 640x480 canvas, with an OpenFace-style landmark CSV at
the same poses and the TextGrid of the samples' phones. Ingest runs in a child process
(``python -m toolkit ingest --landmarks CSV``: one decode, pose, mouth crops, geometry from
the lip points, background frames downscaled to 256 pixels) and its peak resident memory
(``ru_maxrss``) is the figure; the goal is under 1.5 GB for both lengths.

Rendering and H.264 at 640x480 are slow (about 0.2 s a frame on a loaded machine), so the
video is a 30-second loop (750 frames: the speaker's first 750 samples in turn, on its
background's first frames) rendered and encoded once, its packets copied over and over to
the length wanted; the landmark CSV and the TextGrid follow the loop. Ingest still decodes
and processes every frame. The videos are made once in
``$TOOLKIT_BENCH_VIDEOS`` (default ``/tmp/toolkit-bench-videos``) and reused, and
``python tests/benchmarks/test_bench_ingest_memory.py MINUTES`` makes one ahead of time.
The minutes measured are ``$TOOLKIT_BENCH_INGEST_MINUTES`` (default ``10,40``).
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

W, H = 640, 480
GOAL_MB = 1500.0
#: Frames rendered and encoded once; the video is this loop over and over (its H.264
#: packets copied), so that making 40 minutes does not take hours.
LOOP = 750


def _folder() -> Path:
    d = Path(os.environ.get("TOOLKIT_BENCH_VIDEOS", "/tmp/toolkit-bench-videos"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def _speaker():
    from toolkit.data.database import load_database

    path = Path(os.environ.get("TOOLKIT_BENCH_DB", "/work/corpora/bi20k.h5"))
    if path.exists():
        return load_database(path)
    from toolkit.speaker import make_corpus

    return make_corpus(_folder() / "speaker-2min.h5", minutes=2.0, fps=25.0, size=64, seed=0)


def _face68():
    # the same face shape as tests/test_ingest.py's OpenFace CSVs
    from tests.test_ingest import FACE68

    return FACE68


def make_video(minutes: float) -> dict:
    """The video, TextGrid and landmark CSV of ``minutes`` of the built-in speaker (made
    once, then reused): paths ``video``, ``alignment``, ``landmarks``."""
    from toolkit.animate.render import background_index, iter_frames
    from toolkit.data.alignment import Alignment
    from toolkit.data.pose import to_image
    from toolkit.files import atomic_path
    from toolkit.ingest.pose import IOD_FRACTION
    from toolkit.video import write_mp4

    d = _folder()
    stem = f"speaker-{minutes:g}min-{W}x{H}"
    out = {"video": d / f"{stem}.mp4", "alignment": d / f"{stem}.TextGrid",
           "landmarks": d / f"{stem}.csv"}
    if all(p.exists() for p in out.values()):
        return out
    import cv2

    db = _speaker()
    fps = db.fps
    n = int(round(minutes * 60 * fps))
    period = LOOP if n % LOOP == 0 else n
    idx = np.arange(n) % period % len(db)
    size = db.image_shape[0]
    bh, bw = db.background.shape[1:3]
    f = H / bh
    pad = (W - round(bw * f)) // 2
    bidx = background_index(np.arange(n) % period, len(db.background))

    def frames():
        for img in iter_frames(db, idx[:period]):
            big = cv2.resize(img, (round(bw * f), H), interpolation=cv2.INTER_LINEAR)
            canvas = np.empty((H, W, 3), np.uint8)
            canvas[:] = big[:, :1].mean(axis=0).astype(np.uint8)  # the backdrop colour
            canvas[:, pad:pad + big.shape[1]] = big
            yield canvas

    loop = d / f"{stem}.loop.mp4"
    write_mp4(loop, frames(), fps, crf=23)
    _repeat(loop, out["video"], n // period, fps)
    loop.unlink()
    labels = [db.inventory[p] for p in db.phone[idx]]
    with atomic_path(out["alignment"]) as tmp:
        tmp.write_text(Alignment.from_frames(labels, fps).to_textgrid(), encoding="utf-8")
    face = _face68()
    c0 = (size - 1) / 2
    head = ["frame", "face_id", "timestamp", "confidence", "success"] + \
        [f"x_{i}" for i in range(68)] + [f"y_{i}" for i in range(68)]
    with atomic_path(out["landmarks"]) as tmp, open(tmp, "w", encoding="ascii") as fh:
        fh.write(",".join(head) + "\n")
        for i in range(n):
            pose = db.background_mouth[bidx[i]].astype(float).copy()  # as rendered
            pose[:2] = (pose[:2] + 0.5) * f - 0.5
            pose[0] += pad
            pose[2] *= f
            c = pose[2] * IOD_FRACTION * size * np.exp(-1j * pose[3])
            t = pose[0] + 1j * pose[1] - c * 0.95j
            z = c * face + t
            hgt, wid = db.geometry[idx[i]]
            lips = to_image(complex(c0, c0) + np.array([-wid / 2, wid / 2, -1j * hgt / 2,
                                                         1j * hgt / 2]), pose, size)
            le, r, top, bot = lips
            mid, ax, ay = (le + r) / 2, (r - le) / 2, (bot - top) / 2
            ang = np.linspace(np.pi, -np.pi, 13)[:12]
            z[48:60] = mid + ax * np.cos(ang) - ay * np.sin(ang)
            z[48], z[54], z[51], z[57] = le, r, top, bot
            ang = np.linspace(np.pi, -np.pi, 9)[:8]
            z[60:68] = mid + 0.7 * ax * np.cos(ang) - 0.4 * ay * np.sin(ang)
            vals = [str(i + 1), "0", f"{i / fps:.3f}", "0.97", "1"]
            fh.write(",".join(vals + [f"{v:.3f}" for v in z.real]
                              + [f"{v:.3f}" for v in z.imag]) + "\n")
    return out


def _repeat(loop, path, times: int, fps: float) -> None:
    """``path``: the H.264 packets of ``loop`` ``times`` over, time stamps shifted (no
    re-encoding: each copy starts with a key frame and needs no frame of another)."""
    import av

    from toolkit.files import atomic_path

    with atomic_path(path, suffix=".mp4.tmp") as tmp:
        with av.open(str(loop)) as src0, av.open(str(tmp), "w", format="mp4") as dst:
            ins = src0.streams.video[0]
            out = dst.add_stream_from_template(ins)
            tick = round(1 / (fps * float(ins.time_base)))
            span = sum(1 for p in src0.demux(ins) if p.size) * tick
            for k in range(times):
                with av.open(str(loop)) as src:
                    for p in src.demux(src.streams.video[0]):
                        if not p.size:
                            continue
                        p.pts += k * span
                        p.dts += k * span
                        p.stream = out
                        dst.mux(p)


def ingest_peak_mb(paths: dict, db_path: Path) -> tuple[float, dict]:
    """Peak resident memory (MB) of ``toolkit ingest`` in a child process, and its summary."""
    db_path.unlink(missing_ok=True)
    code = ("import json, resource, sys; from toolkit.ingest.pipeline import ingest; "
            "s = ingest(sys.argv[1], sys.argv[2], sys.argv[3], landmarks=sys.argv[4], "
            "smooth=0); "
            "print(json.dumps({'samples': s['samples'], 'background_frames': "
            "s['background_frames'], 'peak_kb': "
            "resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))")
    env = dict(os.environ, TOOLKIT_PROGRESS="0")
    run = subprocess.run([sys.executable, "-c", code, str(paths["video"]),
                          str(paths["alignment"]), str(db_path), str(paths["landmarks"])],
                         capture_output=True, text=True, env=env, check=False)
    if run.returncode:
        raise AssertionError(f"ingest failed:\n{run.stderr[-3000:]}")
    summary = json.loads(run.stdout.strip().splitlines()[-1])
    return summary["peak_kb"] / 1024.0, summary


def _minutes():
    text = os.environ.get("TOOLKIT_BENCH_INGEST_MINUTES", "10,40")
    return [float(m) for m in text.split(",") if m.strip()]


@pytest.mark.parametrize("minutes", _minutes())
def test_bench_ingest_peak_memory(benchmark, minutes, tmp_path):
    paths = make_video(minutes)
    out = {}

    def run():
        out["mb"], out["summary"] = ingest_peak_mb(paths, tmp_path / "long.h5")

    benchmark.pedantic(run, rounds=1, iterations=1)
    mb, s = out["mb"], out["summary"]
    n = int(round(minutes * 60 * 25))
    print(f"\ningest of {minutes:g} min of {W}x{H} video ({s['samples']} samples, "
          f"{s['background_frames']} background frames): peak RSS {mb:.0f} MB "
          f"(goal < {GOAL_MB:.0f} MB), {benchmark.stats['mean']:.0f} s, "
          f"{(tmp_path / 'long.h5').stat().st_size / 1e6:.0f} MB file")
    assert s["samples"] == n
    assert mb < GOAL_MB, f"peak memory {mb:.0f} MB over the goal of {GOAL_MB:.0f} MB"


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    for m in sys.argv[1:] or ["10"]:
        print(make_video(float(m)), flush=True)
    print("peak MB of this process", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
