"""Long recordings: the database is written block by block (DatabaseWriter), still
atomically; a killed ingest leaves the old database byte-identical, and the next write
removes the temporary file it left."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("av")

from tests.test_ingest import astro, file_hash  # noqa: E402,F401  (astro: the fixture)
from toolkit.data.database import (  # noqa: E402
    Database,
    DatabaseWriter,
    remove_stale_temporaries,
    stale_temporaries,
)
from toolkit.errors import DatabaseError  # noqa: E402
from toolkit.ingest.pipeline import ingest  # noqa: E402
from toolkit.ingest.pose import image_geometry, measure_mouths, skin_model  # noqa: E402
from toolkit.testing import random_database  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _hidden(folder):
    return sorted(p.name for p in Path(folder).iterdir() if p.name.startswith("."))


def _write_in_blocks(db, path, block=7):
    with DatabaseWriter(path, db.image_shape, landmarks=db.landmarks is not None,
                        articulation=0 if db.articulation is None else
                        db.articulation.shape[1]) as w:
        for s in range(0, len(db), block):
            e = s + block
            w.add_samples(db.images[s:e], db.os[s:e], db.fn[s:e], db.phone[s:e],
                          db.geometry[s:e],
                          landmarks=None if db.landmarks is None else db.landmarks[s:e],
                          articulation=None if db.articulation is None else
                          db.articulation[s:e])
        if db.background is not None:
            for s in range(0, len(db.background), 3):
                w.add_background(db.background[s:s + 3], db.background_mouth[s:s + 3])
        return w.finish(fps=db.fps, inventory=db.inventory, sequence_names=db.sequence_names,
                        sequence_texts=db.sequence_texts, provenance=db.provenance,
                        segments=db.segments, articulation_names=db.articulation_names)


def test_a_database_written_in_blocks_equals_the_one_saved_whole(small_corpus, tmp_path):
    db = small_corpus.take(np.arange(300))
    db.save(tmp_path / "whole.h5")
    _write_in_blocks(db, tmp_path / "blocks.h5")
    a, b = Database.load(tmp_path / "whole.h5"), Database.load(tmp_path / "blocks.h5")
    assert a.content_hash == b.content_hash == db.content_hash
    for k in ("images", "os", "fn", "phone", "geometry", "background", "background_mouth"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    assert b.provenance == a.provenance and b.sequence_names == a.sequence_names
    assert _hidden(tmp_path) == []


def test_the_content_hash_of_an_open_file_equals_that_of_the_arrays(small_corpus, tmp_path):
    small_corpus.save(tmp_path / "db.h5")
    with Database.opened(tmp_path / "db.h5") as lazy:
        assert not isinstance(lazy.images, np.ndarray)  # read only where sliced
        assert lazy.content_hash == small_corpus.content_hash
        np.testing.assert_array_equal(lazy.images[5:9], small_corpus.images[5:9])


def test_a_writer_left_by_an_error_removes_its_file_and_keeps_the_old(tmp_path):
    db = random_database(n_sequences=2, frames=10, size=16)
    path = tmp_path / "db.h5"
    db.save(path)
    before = file_hash(path)
    with pytest.raises(RuntimeError, match="boom"):
        with DatabaseWriter(path, db.image_shape) as w:
            w.add_samples(db.images, db.os, db.fn, db.phone, db.geometry)
            assert w.tmp.exists()
            raise RuntimeError("boom")
    assert file_hash(path) == before and _hidden(tmp_path) == []


@pytest.mark.parametrize("bad", ["shape", "fn", "missing_landmarks", "phone"])
def test_a_writer_refuses_bad_samples_and_writes_nothing(tmp_path, bad):
    db = random_database(n_sequences=2, frames=10, size=16)
    path = tmp_path / "db.h5"
    with pytest.raises(DatabaseError) as err:
        with DatabaseWriter(path, db.image_shape, landmarks=bad == "missing_landmarks") as w:
            if bad == "shape":
                w.add_samples(db.images[:, :8], db.os, db.fn, db.phone, db.geometry)
            elif bad == "missing_landmarks":
                w.add_samples(db.images, db.os, db.fn, db.phone, db.geometry)
            else:
                fn = db.fn[::-1] if bad == "fn" else db.fn
                phone = db.phone + (1000 if bad == "phone" else 0)
                w.add_samples(db.images, db.os, fn, phone, db.geometry)
                w.finish(fps=db.fps, inventory=db.inventory,
                         sequence_names=db.sequence_names, sequence_texts=db.sequence_texts)
    message = {"shape": "images must be uint8", "missing_landmarks": "needs landmarks",
               "fn": "fn is not increasing", "phone": "outside the phone inventory"}[bad]
    assert message in str(err.value) and str(path) in str(err.value)
    assert not path.exists() and _hidden(tmp_path) == []


def test_stale_temporary_files_of_dead_writers_are_removed_live_ones_kept(tmp_path):
    path = tmp_path / "db.h5"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    pid = int(dead.stdout)
    import toolkit.data.database as d

    host = d._host()
    stale = tmp_path / f".db.h5.{host}-{pid}.abc123_x.h5.tmp"
    live = tmp_path / f".db.h5.{host}-{os.getpid()}.zz9.h5.tmp"
    other_host = tmp_path / f".db.h5.elsewhere-{pid}.q1.h5.tmp"
    other_db = tmp_path / f".other.h5.{host}-{pid}.q2.h5.tmp"
    for p in (stale, live, other_host, other_db):
        p.write_bytes(b"partial")
    assert stale_temporaries(path) == [stale]
    random_database(n_sequences=1, frames=5, size=8).save(path)  # any write cleans up
    assert not stale.exists()
    assert live.exists() and other_host.exists() and other_db.exists()
    assert remove_stale_temporaries(path) == []


def test_skin_model_in_blocks_equals_the_whole_sequence():
    rng = np.random.default_rng(0)
    # 200 images of 64 x 64: 408800 band pixels, so every third one is used
    base = rng.integers(90, 200, size=(1, 64, 64, 3))
    images = np.clip(base + rng.normal(0, 12, size=(200, 64, 64, 3)), 0, 255).astype(np.uint8)
    images[:, 24:40, 14:50] = [150, 40, 50]  # a mouth-coloured region
    whole = skin_model([images], len(images))
    blocks = skin_model((images[s:s + 37] for s in range(0, 200, 37)), len(images))
    np.testing.assert_array_equal(whole[0], blocks[0])
    np.testing.assert_array_equal(whole[1], blocks[1])
    geom = np.concatenate([measure_mouths(images[s:s + 37], blocks) for s in range(0, 200, 37)])
    np.testing.assert_array_equal(geom, image_geometry(images))
    assert np.all(geom[:, 1] > 20)


def test_ingest_with_image_geometry_streams_the_same_values(astro, tmp_path):
    # no lip points: the geometry is measured from the crops written to the file
    from tests.test_ingest import named_csv

    csv = named_csv(tmp_path / "eyes.csv",
                    {k: v for k, v in astro["points"].items() if not k.startswith("mouth")})
    s = ingest(astro["video"], astro["alignment"], tmp_path / "db.h5", landmarks=csv)
    assert s["geometry_source"].startswith("image")
    db = Database.load(tmp_path / "db.h5")
    np.testing.assert_allclose(db.geometry, image_geometry(db.images), atol=1e-5)


_CHILD = """
import sys, time
from pathlib import Path
import toolkit.data.database as d
from toolkit.ingest.pipeline import ingest

video, alignment, db, csv, ready = sys.argv[1:6]
n_old = d.Database.load(db).__len__()
real = d.DatabaseWriter.add_samples

def slow(self, *a, **k):
    real(self, *a, **k)
    if len(self) > n_old:  # the new recording's first block is in the temporary file
        Path(ready).write_text(str(self.tmp))
        time.sleep(120)

d.DatabaseWriter.add_samples = slow
ingest(video, alignment, db, landmarks=csv, append=True)
"""


def test_an_ingest_killed_halfway_leaves_the_old_database_and_the_next_run_cleans_up(
        astro, tmp_path):
    db_path = tmp_path / "speaker.h5"
    ingest(astro["video"], astro["alignment"], db_path, landmarks=astro["csv"])
    before = file_hash(db_path)
    video = tmp_path / "talk02.mp4"
    video.write_bytes(astro["video"].read_bytes())
    ready = tmp_path / "ready"
    env = dict(os.environ, TOOLKIT_PROGRESS="0", PYTHONPATH=str(ROOT))
    child = subprocess.Popen([sys.executable, "-c", _CHILD, str(video), str(astro["alignment"]),
                              str(db_path), str(astro["csv"]), str(ready)], env=env,
                             stderr=subprocess.PIPE)
    try:
        t0 = time.monotonic()
        while not ready.exists():
            assert child.poll() is None, child.stderr.read().decode()[-2000:]
            assert time.monotonic() - t0 < 120, "the child ingest never got to writing"
            time.sleep(0.1)
        tmp = Path(ready.read_text())
        assert tmp.exists() and tmp.parent == tmp_path and tmp.stat().st_size > 0
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
        child.stderr.close()
    assert child.returncode == -signal.SIGKILL
    assert file_hash(db_path) == before  # byte-identical
    assert tmp.exists()  # what a killed process leaves
    s = ingest(video, astro["alignment"], db_path, landmarks=astro["csv"], append=True)
    assert s["database_sequences"] == 2
    assert _hidden(tmp_path) == []  # the stale temporary file is gone
    db = Database.load(db_path)
    assert db.sequence_names == ["talk01", "talk02"] and len(db) == 2 * s["samples"]
    np.testing.assert_array_equal(db.images[:s["samples"]], db.images[s["samples"]:])


def test_a_landmark_csv_is_read_into_floats_with_its_errors_named(astro, tmp_path):
    from toolkit.ingest.landmark_files import read_landmarks
    from toolkit.ingest.points import IngestError

    lm = read_landmarks(astro["csv"])
    lines = astro["csv"].read_text().splitlines()
    header = lines[0].split(",")
    first = dict(zip(header, lines[1].split(",")))
    assert len(lm) == len(lines) - 1
    assert lm.points.shape == (len(lm), 68, 2)
    assert np.any(np.isclose(lm.points[0][:, 0], float(first["left_eye_x"])))

    def write(rows):
        p = tmp_path / "lm.csv"
        p.write_text("\n".join(rows) + "\n")
        return p

    j = header.index("left_eye_x")
    bad = lines[3].split(",")
    bad[j] = "oops"
    with pytest.raises(IngestError, match=r"lm.csv, line 4, column 'left_eye_x': expected a "
                                          r"number, got 'oops'"):
        read_landmarks(write(lines[:3] + [",".join(bad)] + lines[4:]))
    with pytest.raises(IngestError, match=r"lm.csv, line 3: \d+ values but the header has"):
        read_landmarks(write(lines[:2] + [lines[2] + ",1"] + lines[3:]))
    with pytest.raises(IngestError, match="lm.csv: the landmarks file is empty"):
        read_landmarks(write(["", " "]))
