"""Recordings that lack frames (ingest leaves out frames without a face): context by frame
number, synthesis over the whole frame range, scoring on the frames the recording has, and
changes counted only between frames that are consecutive in the recording."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from toolkit import registry
from toolkit.config import load_config
from toolkit.evaluation import metrics
from toolkit.evaluation.compare import run_compare
from toolkit.evaluation.protocol import score_path, select_one
from toolkit.selection import costs
from toolkit.selection.targets import sequence_targets, targets_from_alignment
from toolkit.testing import random_database


def drop_frames(db, os_, frames):
    """``db`` without the samples of sequence ``os_`` whose frame numbers are in ``frames``."""
    return db.take(~((db.os == os_) & np.isin(db.fn, list(frames))))


def test_context_of_a_sample_is_taken_by_frame_number_with_silence_at_missing_frames():
    os_ = np.array([0, 0, 0, 0, 1, 1])
    fn = np.array([0, 1, 3, 4, 0, 1])  # frame 2 of sequence 0 is missing
    ph = np.array([1, 2, 4, 5, 7, 8])
    ctx = costs.sample_context(os_, fn, ph, 2, silence=9)
    # frame 1: frames -1 (none), 0, 1, 2 (missing), 3
    assert ctx[1].tolist() == [9, 1, 2, 9, 4]
    # frame 3: frames 1, 2 (missing), 3, 4, 5 (none)
    assert ctx[2].tolist() == [2, 9, 4, 5, 9]
    assert ctx[4].tolist() == [9, 9, 7, 8, 9]


def test_context_by_frame_number_equals_the_sorted_order_without_gaps(random_db):
    db = random_db
    ctx = costs.sample_context(db.os, db.fn, db.phone, 4, silence=0)
    for s in (0, 3, 37):
        idx = db.sequence_indices(db.os[s])
        pos = int(np.flatnonzero(idx == s)[0])
        want = [db.phone[idx[pos + t]] if 0 <= pos + t < len(idx) else 0 for t in range(-4, 5)]
        assert ctx[s].tolist() == want


def test_targets_cover_the_whole_frame_range_of_a_recording_with_gaps(small_corpus):
    os_ = 2
    full = small_corpus
    gapped = drop_frames(full, os_, range(10, 16))
    n_full = len(full.sequence_indices(os_))
    t = sequence_targets(gapped, os_)
    assert len(gapped.sequence_indices(os_)) == n_full - 6
    assert len(t) == n_full  # fn 0 .. max, the missing frames included
    want = targets_from_alignment(full.alignment(os_), full.fps, full.inventory, n_frames=n_full)
    np.testing.assert_array_equal(t.phone, want.phone)
    # without stored alignments: each frame's own label, a missing one its predecessor's
    rnd = drop_frames(random_database(), 1, [5, 6, 7])
    t = sequence_targets(rnd, 1)
    labels = dict(zip(rnd.fn[rnd.os == 1].tolist(), rnd.phone[rnd.os == 1].tolist()))
    assert len(t) == 40 and t.phone[5] == t.phone[6] == t.phone[7] == labels[4]
    assert all(t.phone[f] == p for f, p in labels.items())


def test_jumps_and_frame_changes_count_only_frames_consecutive_in_the_recording():
    rng = np.random.default_rng(0)
    rec_fn = np.array([0, 1, 2, 5, 6])  # frames 3 and 4 are missing
    syn_fn = np.array([10, 11, 12, 15, 16])  # another recording, played straight through
    imgs = rng.integers(0, 256, (5, 12, 12, 3), dtype=np.uint8)
    syn = imgs.copy()
    syn[3:] = 255 - syn[3:]  # a big change across the gap only
    pair = metrics.SequencePair(fps=25.0, rec_os=np.zeros(5, int), rec_fn=rec_fn,
                                syn_os=np.ones(5, int), syn_fn=syn_fn, rec_images=imgs,
                                syn_images=syn)
    steps = pair.recorded_steps()
    assert steps.tolist() == [True, True, False, True]
    assert metrics.jumps(pair.syn_os, pair.syn_fn) == 1  # 12 -> 15, unaware of the gap
    assert metrics.jumps(pair.syn_os, pair.syn_fn, steps) == 0
    assert metrics.run_lengths(pair.syn_os, pair.syn_fn, steps).tolist() == [3, 2]
    score = {n: registry.make_metric(n).score(pair)
             for n in ("jumps_per_s", "mean_run", "change_mean_ratio", "change_p95_ratio")}
    assert score["jumps_per_s"] == 0 and score["mean_run"] == 2.5
    assert score["change_mean_ratio"] == pytest.approx(1.0)
    assert score["change_p95_ratio"] == pytest.approx(1.0)
    # a real jump inside a consecutive stretch is counted, per counted transition
    jumpy = dataclasses.replace(pair, syn_fn=np.array([10, 11, 30, 15, 16]))
    assert registry.make_metric("jumps_per_s").score(jumpy) == pytest.approx(25.0 / 3)


def test_a_gapped_sequence_is_synthesised_over_its_range_and_scored_on_its_frames():
    db = drop_frames(random_database(n_sequences=5, frames=40, seed=2), 1, range(12, 18))
    feats = np.random.default_rng(0).normal(size=(len(db), 4))
    out = select_one(db, feats, 1, [1], "viterbi", {}, {}, False)
    assert out["ok"], out.get("error")
    assert len(out["indices"]) == 40
    m = score_path(db, feats, 1, out["indices"], out["seconds"])
    assert m["status"] == "ok" and m["frames"] == 34
    rec = db.sequence_indices(1)
    syn = out["indices"][db.fn[rec]]
    pair = metrics.SequencePair.from_database(db, rec, syn)
    assert m["jumps"] == metrics.jumps(pair.syn_os, pair.syn_fn, pair.recorded_steps())
    assert m["pixel_rmse"] == pytest.approx(metrics.pixel_rmse(db.images[rec], db.images[syn]))


def test_a_path_sharing_no_frame_with_the_recording_is_a_failed_sequence():
    db = drop_frames(random_database(), 2, range(0, 20))  # sequence 2 starts at frame 20
    feats = np.zeros((len(db), 3))
    short = np.flatnonzero(db.os == 0)[:10]  # ten frames: 0 .. 9
    m = score_path(db, feats, 2, short, 0.01)
    assert m["status"] == "failed"
    assert "shares no frame with the recording of seq002 (frames 20..39)" in m["error"]


def test_compare_on_a_corpus_with_dropped_frames(small_corpus, tmp_path):
    db = small_corpus
    test = [2, 5]
    for o in test:
        n = len(db.sequence_indices(o))
        db = drop_frames(db, o, range(n // 3, n // 3 + 4))
    cfg = load_config(overrides={
        "features": {"names": ["pca"]}, "selectors": {"names": ["viterbi", "greedy"]},
        "metrics": {"bootstrap": 100, "scatter_samples": 100, "strip_frames": 8},
        "split": {"test_sequences": [db.sequence_names[o] for o in test]}})
    res = run_compare(cfg, db=db, log=lambda *a: None)
    for c in res["combinations"].values():
        assert c["status"] == "ok"
        for name, m in c["sequences"].items():
            o = db.sequence_names.index(name)
            fn = db.fn[db.os == o]
            assert m["frames"] == len(fn)
            assert sum(r[2] for r in m["selected"]) == fn.max() + 1  # the whole range
    assert res["summary"]["common"]["n"] == 2
    ill = res["illustrations"]
    assert len(ill["recorded_fn"]) == len(ill["recorded_height"])
    assert all(len(h) == max(ill["recorded_fn"]) + 1 for h in ill["synthesised_height"].values())
