"""Subjective tests: designs, clips, the answer store and server, the statistics, the report."""

from __future__ import annotations

import csv
import http.client
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections import Counter

import numpy as np
import pytest

from toolkit.cli import main
from toolkit.config import load_config
from toolkit.errors import ToolkitError
from toolkit.evaluation.compare import run_compare, selected_runs
from toolkit.evaluation.results import load_results, write_results
from toolkit.survey import (
    AnswerStore,
    Rejected,
    SurveyServer,
    analyse,
    bradley_terry,
    build_design,
    load_manifest,
    make_survey,
    render_clip,
    render_report,
    wilson_interval,
)
from toolkit.survey.clips import path_indices, recorded_indices, shuffled
from toolkit.survey.design import RECORDED
from toolkit.survey.store import CSV_COLUMNS, MIN_PLAY_FRACTION

QUIET = {"log": lambda *a: None}


# --- shared fixtures (the browser test uses them too) ---------------------------------------
@pytest.fixture(scope="session")
def compare_results(small_corpus_path, tmp_path_factory):
    """A compare run on the small corpus: pca with viterbi and greedy, 2 test sequences."""
    cfg = load_config(overrides={
        "corpus": {"db": str(small_corpus_path)}, "features": {"names": ["pca"]},
        "selectors": {"names": ["viterbi", "greedy"]},
        "metrics": {"bootstrap": 50, "scatter_samples": 200, "strip_frames": 4},
        "split": {"test_fraction": 0.15}})
    res = run_compare(cfg, jobs=1, **QUIET)
    out = tmp_path_factory.mktemp("compare")
    write_results(res, out)
    return out / "results.json"


def make_folder(tmp_path, results, db, design="turing", **kw):
    opts = dict(design=design, db=db, raters=2, sentences=2, seconds=1.0, checks=1, seed=0)
    opts.update(kw)
    folder = tmp_path / f"survey-{design}"
    make_survey(results, folder, **opts, **QUIET)
    return folder


class Clock:
    """A settable clock for the store's timing rules."""

    def __init__(self, t=1_000_000.0):
        self.t = t

    def __call__(self):
        return self.t


def answer_all(store, rater, clock, choose):
    """Answer a rater's whole list through the store, as a page would (plays, then answers)."""
    while True:
        s = store.state(rater)
        if s["done"]:
            return
        sid = s["stimulus"]
        clock.t += 10
        for pos in range(len(store.manifest["stimuli"][sid]["clips"])):
            store.record_play(rater, sid, pos)
        store.record_answer(rater, sid, choose(store.manifest["stimuli"][sid]))


# --- designs --------------------------------------------------------------------------------
@pytest.mark.parametrize("design", ["turing", "mos"])
def test_every_rater_sees_every_sentence_once_per_condition_in_its_own_seeded_order(design):
    sentences = [f"s{i}" for i in range(5)]
    conds = [RECORDED, "pca/viterbi", "lle/viterbi"]
    d = build_design(design, sentences, conds, raters=6, checks=2, seed=4)
    assert d == build_design(design, sentences, conds, raters=6, checks=2, seed=4)
    assert d["raters"] != build_design(design, sentences, conds, raters=6, checks=2,
                                       seed=5)["raters"]
    orders = set()
    for r, items in d["raters"].items():
        st = [d["stimuli"][t] for t in items]
        main_ = [s for s in st if s["check"] is None]
        assert Counter((s["sentence"], s["conditions"][0]) for s in main_) == \
            Counter((s, c) for s in sentences for c in conds)
        checks = [i for i, s in enumerate(st) if s["check"]]
        assert len(checks) == 2 and 0 not in checks and len(set(items)) == len(items)
        assert all(d["clips"][s["clips"][0]]["broken"] for s in st if s["check"])
        # the order avoids the same sentence twice in a row
        assert all(a["sentence"] != b["sentence"] for a, b in zip(main_, main_[1:]))
        orders.add(tuple((s["sentence"], s["conditions"][0]) for s in main_))
    assert len(orders) == 6  # every rater has an order of its own
    expected = {"turing": {"real": [0]}, "mos": {"natural": [1, 2]}}[design]
    assert all(s["expected"] == expected for s in d["stimuli"].values() if s["check"])
    # clip names say nothing about the condition: not in condition order
    ids = sorted(d["clips"])
    assert [d["clips"][c]["condition"] for c in ids] != sorted(
        d["clips"][c]["condition"] for c in ids)


def test_ab_pairs_are_counterbalanced_over_raters_and_checks_have_known_answers():
    sentences = ["s0", "s1"]
    conds = [RECORDED, "a/x", "b/x"]
    d = build_design("ab", sentences, conds, raters=4, checks=2, seed=1)
    assert [q["key"] for q in d["questions"]] == ["natural"]  # no sound: no sync question
    shown = Counter()
    for items in d["raters"].values():
        st = [d["stimuli"][t] for t in items if not d["stimuli"][t]["check"]]
        # every unordered pair of conditions, per sentence, exactly once
        assert Counter((s["sentence"], frozenset(s["conditions"])) for s in st) == Counter(
            (s, frozenset(p)) for s in sentences
            for p in [(RECORDED, "a/x"), (RECORDED, "b/x"), ("a/x", "b/x")])
        shown.update((s["sentence"], tuple(s["conditions"])) for s in st)
    # over the raters each pair is shown A-B and B-A equally often
    for (s, (a, b)), n in shown.items():
        assert shown[(s, (b, a))] == n
    checks = [s for s in d["stimuli"].values() if s["check"]]
    assert {s["check"] for s in checks} == {"broken", "identical"}
    for s in checks:
        if s["check"] == "identical":
            assert s["clips"][0] == s["clips"][1] and s["expected"] == {"natural": [2]}
        else:
            rec = [i for i, c in enumerate(s["clips"]) if not d["clips"][c]["broken"]]
            assert s["expected"] == {"natural": rec}
    with_sound = build_design("ab", sentences, conds, raters=1, audio=True)
    assert [q["key"] for q in with_sound["questions"]] == ["natural", "sync"]


def test_design_rejects_bad_parameters():
    with pytest.raises(ToolkitError, match="unknown survey design 'abx'"):
        build_design("abx", ["s"], [RECORDED, "a/b"], raters=1)
    with pytest.raises(ToolkitError, match="at least one rater"):
        build_design("turing", ["s"], [RECORDED, "a/b"], raters=0)
    with pytest.raises(ToolkitError, match="two conditions"):
        build_design("ab", ["s"], [RECORDED], raters=1)


# --- clips ----------------------------------------------------------------------------------
def test_selected_runs_round_trip_to_the_same_samples(small_corpus):
    db = small_corpus
    rng = np.random.default_rng(0)
    a = db.sequence_indices(3)[5:17]
    idx = np.concatenate([a, a[:3], rng.integers(0, len(db), 6), db.sequence_indices(1)[:4]])
    runs = selected_runs(db, idx)
    assert runs[0] == [db.sequence_names[3], int(db.fn[a[0]]), 12]
    np.testing.assert_array_equal(path_indices(db, runs), idx)
    with pytest.raises(ToolkitError, match="selected frame .*:9999 is not in"):
        path_indices(db, [[db.sequence_names[0], 9999, 2]])
    with pytest.raises(ToolkitError, match="selected sequence 'nope'"):
        path_indices(db, [["nope", 0, 2]])


def test_broken_clip_moves_every_frame():
    idx = np.arange(100, 125)
    s = shuffled(idx, seed=3)
    assert sorted(s) == list(idx) and (s != idx).all()
    assert not np.array_equal(s, shuffled(idx, seed=4))


def test_make_renders_clips_that_show_the_selection(tmp_path, compare_results, small_corpus):
    from toolkit.animate.render import render_frames
    from toolkit.video import read_mp4

    db = small_corpus
    folder = make_folder(tmp_path, compare_results, db)
    m = load_manifest(folder)
    res = load_results(compare_results)
    assert m["design"] == "turing" and m["conditions"] == [RECORDED, "pca/viterbi", "pca/greedy"]
    assert m["source"]["corpus"]["content_hash"] == db.content_hash and m["audio"] is False
    assert [s["name"] for s in m["sentences"]] == res["split"]["test"][:2]
    for cid, c in m["clips"].items():
        assert c["file"] == f"clips/{cid}.mp4" and c["frames"] == 25 and c["seconds"] == 1.0
    s = m["sentences"][0]["name"]
    o = db.sequence_id(s)
    clip = {(c["condition"], c["broken"]): c for c in m["clips"].values() if c["sentence"] == s}
    rec = read_mp4(folder / clip[(RECORDED, False)]["file"])
    assert rec["audio"] is None and rec["n_frames"] == 25 and rec["fps"] == 25
    want_rec = render_frames(db, recorded_indices(db, o, 25)).astype(float)
    sel = path_indices(db, res["combinations"]["pca/viterbi"]["sequences"][s]["selected"])[:25]
    want_syn = render_frames(db, sel).astype(float)
    syn = read_mp4(folder / clip[("pca/viterbi", False)]["file"])["frames"].astype(float)
    h, w = want_rec.shape[1:3]
    broken = read_mp4(folder / clip[(RECORDED, True)]["file"])["frames"].astype(float)
    # where the recording and the synthesis differ, each clip shows its own frames
    differ = np.abs(want_rec - want_syn).max(axis=-1) > 30
    assert differ.sum() > 200

    def err(got, want, mask):
        return np.abs(got[:, :h, :w] - want).max(axis=-1)[mask].mean()

    assert err(rec["frames"], want_rec, differ) < 0.4 * err(rec["frames"], want_syn, differ)
    assert err(syn, want_syn, differ) < 0.4 * err(syn, want_rec, differ)
    # the broken clip shows the recorded frames out of order
    frozen = render_frames(db, np.repeat(recorded_indices(db, o, 1), 25)).astype(float)
    mouth = np.abs(want_rec - frozen).max(axis=-1) > 30  # where the mouth moves
    assert err(broken, want_rec, mouth) > 2.5 * err(rec["frames"], want_rec, mouth)


def test_make_refuses_another_database_old_results_and_an_existing_survey(
        tmp_path, compare_results, small_corpus, random_db):
    with pytest.raises(ToolkitError, match="is not the database .* pass that database with --db"):
        make_survey(compare_results, tmp_path / "a", db=random_db, **QUIET)
    res = json.loads(compare_results.read_text())
    for c in res["combinations"].values():
        for e in c["sequences"].values():
            e.pop("selected")
    old = tmp_path / "old" / "results.json"
    old.parent.mkdir()
    old.write_text(json.dumps(res))
    with pytest.raises(ToolkitError, match="no selected samples stored .* rerun `toolkit compare`"):
        make_survey(old, tmp_path / "b", db=small_corpus, **QUIET)
    with pytest.raises(ToolkitError, match="no combination 'lle/viterbi'"):
        make_survey(compare_results, tmp_path / "c", db=small_corpus,
                    combinations=["lle/viterbi"], **QUIET)
    folder = make_folder(tmp_path, compare_results, small_corpus)
    before = (folder / "survey.json").read_bytes()
    with pytest.raises(ToolkitError, match="exists .* may hold answers"):
        make_survey(compare_results, folder, db=small_corpus, **QUIET)
    assert (folder / "survey.json").read_bytes() == before


def test_render_clip_adds_the_recordings_sound_when_there_is_one(tmp_path, small_corpus):
    from toolkit.video import read_mp4

    db = small_corpus
    idx = db.sequence_indices(0)[:20]
    rate = 16000
    t = np.arange(int(2.0 * rate)) / rate  # 2 s of sound for a 0.8 s clip: cut to the clip
    info = render_clip(db, idx, tmp_path / "a.mp4", audio=0.3 * np.sin(2 * np.pi * 440 * t),
                       sample_rate=rate)
    assert info["audio_codec"] == "aac" and info["frames"] == 20
    assert info["audio_duration"] == pytest.approx(0.8, abs=1e-3)
    back = read_mp4(tmp_path / "a.mp4")
    assert back["audio"] is not None and back["n_frames"] == 20
    assert render_clip(db, idx, tmp_path / "b.mp4")["audio_codec"] is None
    assert read_mp4(tmp_path / "b.mp4")["audio"] is None


# --- the answer store's rules ---------------------------------------------------------------
@pytest.fixture
def turing_folder(tmp_path, compare_results, small_corpus):
    return make_folder(tmp_path, compare_results, small_corpus)


def test_store_accepts_an_answer_only_in_turn_after_the_clips_played(turing_folder):
    clock = Clock()
    store = AnswerStore(turing_folder, clock=clock)
    tokens = store.tokens()
    assert len(set(tokens.values())) == 2 and all(len(t) >= 20 for t in tokens.values())
    assert store.rater(tokens["r1"]) == "r1"
    with pytest.raises(Rejected) as e:
        store.rater("A" * 22)
    assert e.value.status == 404
    s = store.state("r1")
    sid, nxt = s["stimulus"], store.lists["r1"][1]
    assert s == {"answered": 0, "total": len(store.lists["r1"]), "done": False,
                 "stimulus": store.lists["r1"][0], "played": []}
    other = next(t for t in store.manifest["stimuli"] if t not in store.lists["r1"]) \
        if len(store.manifest["stimuli"]) > len(store.lists["r1"]) else "t999"
    dur = store.durations[sid][0]

    def rejected(status, fn, *args):
        before = store.counts()
        with pytest.raises(Rejected) as e:
            fn(*args)
        assert e.value.status == status, e.value.reason
        assert store.counts() == before  # nothing written

    ok = {"real": 1}
    rejected(409, store.record_answer, "r1", sid, ok)  # not played
    clock.t += 0.5 * dur
    rejected(409, store.record_play, "r1", sid, 0)  # reported sooner than the clip lasts
    clock.t += MIN_PLAY_FRACTION * dur
    rejected(422, store.record_play, "r1", sid, 1)  # no such clip
    rejected(400, store.record_play, "r1", sid, "0")
    rejected(403, store.record_play, "r1", other, 0)
    rejected(409, store.record_play, "r1", nxt, 0)  # not shown yet
    store.record_play("r1", sid, 0)
    store.record_play("r1", sid, 0)  # reporting a replay again is harmless
    rejected(422, store.record_answer, "r1", sid, {"real": 2})
    rejected(422, store.record_answer, "r1", sid, {"real": True})
    rejected(400, store.record_answer, "r1", sid, {"real": 1, "extra": 0})
    rejected(400, store.record_answer, "r1", sid, [1])
    rejected(403, store.record_answer, "r1", "t' OR 1=1 --", ok)
    store.record_answer("r1", sid, ok)
    assert store.counts()["answers"] == 1
    rejected(409, store.record_answer, "r1", sid, ok)  # a second answer
    rejected(409, store.record_play, "r1", sid, 0)
    assert store.state("r1")["stimulus"] == nxt and store.state("r1")["answered"] == 1
    # a second store on the same folder (a restarted server) keeps tokens and answers
    again = AnswerStore(turing_folder, clock=clock)
    assert again.tokens() == tokens and again.state("r1")["answered"] == 1


def test_store_refuses_a_manifest_changed_after_answers(turing_folder):
    AnswerStore(turing_folder)
    p = turing_folder / "survey.json"
    p.write_text(p.read_text().replace('"seed": 0', '"seed": 1'))
    with pytest.raises(ToolkitError, match="changed after answers were collected"):
        AnswerStore(turing_folder)


# --- the server -----------------------------------------------------------------------------
@pytest.fixture
def running(turing_folder):
    clock = Clock()
    server = SurveyServer(turing_folder, port=0, clock=clock)
    t = threading.Thread(target=server.serve_forever, daemon=True)
    t.start()
    yield server, clock
    server.shutdown()
    server.server_close()


def request(server, method, path, body=None, headers=None):
    host, port = server.server_address[:2]
    con = http.client.HTTPConnection(host, port, timeout=10)
    data = json.dumps(body).encode() if body is not None and not isinstance(body, bytes) \
        else body
    con.request(method, path, body=data, headers={"Content-Type": "application/json",
                                                  **(headers or {})})
    r = con.getresponse()
    out = r.status, r.read(), dict(r.getheaders())
    con.close()
    return out


def test_server_rejects_bad_requests_logs_them_and_writes_nothing(running, caplog):
    server, clock = running
    store = server.store
    tok = store.tokens()["r1"]
    status, body, headers = request(server, "GET", f"/s/{tok}")
    assert status == 200 and b"/static/survey.js" in body
    assert "script-src 'self'" in headers["Content-Security-Policy"]
    status, body, _ = request(server, "GET", f"/api/{tok}/state")
    view = json.loads(body)
    sid = view["stimulus"]["id"]
    assert view["total"] == len(store.lists["r1"]) and view["questions"][0]["key"] == "real"
    assert view["stimulus"]["clips"][0]["url"].startswith("/clips/c")
    forged = "x" + tok[1:] if tok[0] != "x" else "y" + tok[1:]
    bad = [
        ("GET", f"/s/{forged}", None, 404),
        ("GET", f"/api/{forged}/state", None, 404),
        ("POST", f"/api/{forged}/answer", {"stimulus": sid, "answers": {"real": 1}}, 404),
        ("POST", f"/api/{forged}/played", {"stimulus": sid, "position": 0}, 404),
        ("POST", f"/api/{tok}/answer", {"stimulus": sid, "answers": {"real": 1}}, 409),
        ("POST", f"/api/{tok}/played", {"stimulus": sid, "position": 0}, 409),  # too soon
        ("POST", f"/api/{tok}/played", {"stimulus": store.lists["r2"][0], "position": 0},
         403 if store.lists["r2"][0] not in store.lists["r1"] else 409),
        ("POST", f"/api/{tok}/answer", b"{not json", 400),
        ("POST", f"/api/{tok}/answer", [1, 2], 400),
        ("POST", f"/api/{tok}/nope", {}, 404),
        ("POST", f"/api/{tok}/answer", b"x" * 20000, 413),
    ]
    before = store.counts()
    for method, path, body, want in bad:
        status, got, _ = request(server, method, path, body)
        assert status == want, (path, body, got)
        assert store.counts() == before, path
    assert sum("rejected" in r.message for r in caplog.records) == len(bad)
    assert tok not in caplog.text  # tokens are shortened in the log
    clock.t += 5
    status, body, _ = request(server, "POST", f"/api/{tok}/played",
                              {"stimulus": sid, "position": 0})
    assert status == 200 and json.loads(body) == {"ok": True, "played": [0]}
    before = store.counts()
    for answers, want in (({"real": 3}, 422), ({"real": "1"}, 422), ({}, 400)):
        status, _, _ = request(server, "POST", f"/api/{tok}/answer",
                               {"stimulus": sid, "answers": answers})
        assert status == want
    assert store.counts() == before
    status, body, _ = request(server, "POST", f"/api/{tok}/answer",
                              {"stimulus": sid, "answers": {"real": 0}})
    assert status == 200 and json.loads(body)["answered"] == 1
    status, _, _ = request(server, "POST", f"/api/{tok}/answer",
                           {"stimulus": sid, "answers": {"real": 1}})  # a replay
    assert status == 409
    assert [a["value"] for a in store.answers()] == [0]


def test_no_file_but_the_listed_clips_can_be_served(running):
    server, _ = running
    folder = server.folder
    clip = next(iter(server.store.manifest["clips"].values()))["file"]
    data = (folder / clip).read_bytes()
    status, body, headers = request(server, "GET", f"/{clip}")
    assert status == 200 and body == data and headers["Content-Type"] == "video/mp4"
    status, body, headers = request(server, "GET", f"/{clip}", headers={"Range": "bytes=10-99"})
    assert status == 206 and body == data[10:100]
    assert headers["Content-Range"] == f"bytes 10-99/{len(data)}"
    status, body, _ = request(server, "GET", f"/{clip}", headers={"Range": "bytes=-16"})
    assert status == 206 and body == data[-16:]
    assert request(server, "GET", f"/{clip}", headers={"Range": "bytes=99999999-"})[0] == 416
    secret = (folder.parent / "secret.txt")
    secret.write_text("outside the survey folder")
    (folder / "clips" / "c999.mp4").write_bytes(b"not listed in the manifest")
    name = clip.split("/")[1]
    for path in ["/clips/../survey.json", "/clips/%2e%2e/survey.json", "/clips/..%2fsurvey.json",
                 "/survey.json", "/answers.sqlite", "/clips/../answers.sqlite",
                 "/clips/../../secret.txt", "/../secret.txt", "/clips/%2e%2e%2f%2e%2e%2fsecret.txt",
                 f"/clips/{name}/../../survey.json", "//etc/passwd", "/clips//etc/passwd",
                 "/clips/c999.mp4", "/static/../survey.json", f"/clips/{name}%00.txt",
                 "/clips/C000.MP4", "/s/../survey.json", "/clips/..\\survey.json"]:
        status, body, _ = request(server, "GET", path)
        assert status == 404, path
        assert b"outside the survey" not in body and b"toolkit.survey" not in body
        assert b"SQLite" not in body and b"not listed" not in body


def test_a_killed_server_loses_no_acknowledged_answer(turing_folder):
    proc = subprocess.Popen(
        [sys.executable, "-m", "toolkit", "survey", "serve", str(turing_folder), "--port", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        seen = []
        for _ in range(20):  # the first line that names the address
            seen.append(proc.stdout.readline())
            url = re.search(r"on (http://127\.0\.0\.1:\d+)/", seen[-1])
            if url:
                break
        assert url, seen
        links = dict(x.split() for x in (turing_folder / "links.txt").read_text().splitlines())
        tok = links["r1"].rsplit("/", 1)[1]
        host, port = url.group(1).rsplit(":", 1)
        con = http.client.HTTPConnection("127.0.0.1", int(port), timeout=10)

        def call(method, path, body=None):
            con.request(method, path, body=json.dumps(body) if body is not None else None,
                        headers={"Content-Type": "application/json"})
            r = con.getresponse()
            return r.status, json.loads(r.read())

        acked = []
        for _ in range(2):
            _, view = call("GET", f"/api/{tok}/state")
            st = view["stimulus"]
            time.sleep(st["clips"][0]["seconds"] * MIN_PLAY_FRACTION + 0.05)
            assert call("POST", f"/api/{tok}/played", {"stimulus": st["id"], "position": 0})[0] \
                == 200
            status, after = call("POST", f"/api/{tok}/answer",
                                 {"stimulus": st["id"], "answers": {"real": 1}})
            assert status == 200
            acked.append(st["id"])
        assert after["answered"] == 2
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
    store = AnswerStore(turing_folder)
    assert [a["stimulus"] for a in store.answers() if a["rater"] == "r1"] == acked
    assert store.state("r1")["answered"] == 2  # the rater resumes at the third


# --- export and the command line ------------------------------------------------------------
def test_cli_makes_exports_and_analyses_a_survey(tmp_path, compare_results, small_corpus_path,
                                                  capsys):
    folder = tmp_path / "sv"
    assert main(["survey", "make", "--results", str(compare_results), "--out", str(folder),
                 "--db", str(small_corpus_path), "--design", "mos", "--raters", "3",
                 "--sentences", "2", "--seconds", "1", "--checks", "1"]) == 0
    clock = Clock()
    store = AnswerStore(folder, clock=clock)
    scores = {RECORDED: 5, "pca/viterbi": 4, "pca/greedy": 3}
    for r in store.lists:
        answer_all(store, r, clock, lambda st: {"natural": 1 if st["check"] else
                                                scores[st["conditions"][0]]})
    assert main(["survey", "export", str(folder)]) == 0
    with open(folder / "answers.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == CSV_COLUMNS
    assert len(rows) == sum(len(v) for v in store.lists.values())
    assert {(r["condition_a"], r["value"]) for r in rows if not r["check"]} == \
        {(k, str(v)) for k, v in scores.items()}
    assert all(r["expected_ok"] == "1" for r in rows if r["check"])
    assert all(float(r["seconds"]) >= 10 for r in rows)
    capsys.readouterr()
    assert main(["survey", "export", str(folder), "--out", "-"]) == 0
    assert capsys.readouterr().out == (folder / "answers.csv").read_text()
    out = tmp_path / "rep"
    assert main(["survey", "analyse", str(folder), "--out", str(out), "--bootstrap", "200"]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["raters"]["kept"] == 3
    for c, v in scores.items():
        e = res["mos"]["natural"][c]
        assert e["mean"] == v and e["ci_low"] == v == e["ci_high"] and e["n"] == 6
    md = (out / "report.md").read_text()
    assert "| pca/greedy | 6 | 3 |" in md and "SYNTHETIC corpus" in md
    assert main(["survey", "serve", str(tmp_path / "none")]) == 2


# --- statistics -----------------------------------------------------------------------------
def test_wilson_interval_equals_scipys_and_is_empty_without_data():
    from scipy.stats import binomtest

    for k, n in [(0, 10), (7, 10), (10, 10), (33, 120), (1, 1)]:
        ref = binomtest(k, n).proportion_ci(0.95, method="wilson")
        assert wilson_interval(k, n) == pytest.approx((ref.low, ref.high), abs=1e-12)
    assert all(np.isnan(wilson_interval(0, 0)))


def simulate(design, rates, *, raters=30, sentences=5, seed=0, careless=0, rater_sd=0.0):
    """A manifest and simulated answers: ``rates`` per condition (turing: P(judged real);
    mos: mean score; ab: true log-strength). The last ``careless`` raters answer at random."""
    conds = list(rates)
    names = [f"s{i}" for i in range(sentences)]
    d = build_design(design, names, conds, raters=raters, checks=2, seed=seed)
    manifest = {"design": design, "conditions": conds, "sentences": [{"name": s} for s in names],
                **d}
    rng = np.random.default_rng(seed + 100)
    answers = []
    for k, (r, items) in enumerate(d["raters"].items()):
        careless_r = k >= raters - careless
        offset = rng.normal(0, rater_sd)
        for sid in items:
            st = d["stimuli"][sid]
            for q in d["questions"]:
                choices = [v for v, _ in q["choices"]]
                if careless_r:
                    v = int(rng.choice(choices))
                elif st["check"]:
                    v = st["expected"][q["key"]][0]
                elif design == "turing":
                    v = int(rng.random() < rates[st["conditions"][0]])
                elif design == "mos":
                    v = int(np.clip(np.rint(rates[st["conditions"][0]] + offset
                                            + rng.normal(0, 0.8)), 1, 5))
                else:
                    a, b = (rates[c] for c in st["conditions"])
                    v = 0 if rng.random() < 1 / (1 + np.exp(b - a)) else 1
                answers.append({"rater": r, "stimulus": sid, "question": q["key"],
                                "value": v, "seconds": 3.0})
    return manifest, answers


def test_turing_recovers_a_known_rate_from_simulated_raters():
    manifest, answers = simulate("turing", {RECORDED: 0.8, "a/v": 0.7, "b/v": 0.3},
                                 raters=40, careless=4)
    res = analyse(manifest, answers)
    t = res["turing"]["conditions"]
    assert res["raters"]["kept"] == 36 and res["raters"]["failed_attention"] >= 3
    assert t["a/v"]["n"] == 36 * 5
    assert t["a/v"]["ci_low"] < 0.7 < t["a/v"]["ci_high"]
    assert t["a/v"]["proportion"] == pytest.approx(0.7, abs=0.07)
    assert t[RECORDED]["ci_low"] < 0.8 < t[RECORDED]["ci_high"]
    assert t["b/v"]["p_value_vs_recorded"] < 1e-6  # far below the recordings' rate
    assert res["turing"]["reference_rate"] == t[RECORDED]["proportion"]
    assert t["b/v"]["indistinguishable"]["share"] < t["a/v"]["indistinguishable"]["share"]
    # the intervals cover the truth about as often as they say
    cover = 0
    for seed in range(200):
        m, a = simulate("turing", {RECORDED: 0.8, "a/v": 0.7}, raters=10, sentences=3,
                        seed=seed)
        e = analyse(m, a)["turing"]["conditions"]["a/v"]
        cover += e["ci_low"] <= 0.7 <= e["ci_high"]
    assert 0.90 <= cover / 200 <= 0.99


def test_indistinguishable_share_follows_its_definition():
    manifest, _ = simulate("turing", {RECORDED: 0.5, "a/v": 0.5}, raters=2, sentences=3)
    st = manifest["stimuli"]
    # sentence s0: synthetic judged real by both raters, recording by one -> indistinguishable
    # s1: synthetic 0 of 2, recording 1 of 2 -> not; s2: both 1 of 2 -> indistinguishable
    real = {("s0", "a/v"): 2, ("s0", RECORDED): 1, ("s1", "a/v"): 0, ("s1", RECORDED): 1,
            ("s2", "a/v"): 1, ("s2", RECORDED): 1}
    answers = []
    for k, (r, items) in enumerate(manifest["raters"].items()):
        for sid in items:
            s = st[sid]
            v = 0 if s["check"] else int(k < real[(s["sentence"], s["conditions"][0])])
            answers.append({"rater": r, "stimulus": sid, "question": "real", "value": v})
    e = analyse(manifest, answers)["turing"]["conditions"]["a/v"]["indistinguishable"]
    assert e == {"sentences": 2, "of": 3, "share": pytest.approx(2 / 3)}


def test_attention_checks_exclude_and_count_raters():
    manifest, answers = simulate("mos", {RECORDED: 4.5, "a/v": 3.0}, raters=6)
    broken = [s for s, st in manifest["stimuli"].items() if st["check"]]
    answers = [dict(a, value=5) if a["rater"] == "r1" and a["stimulus"] in broken[:1] else a
               for a in answers]
    # r2 stops before any check; r3 has not started
    first_check = {r: next(i for i, s in enumerate(items) if s in broken)
                   for r, items in manifest["raters"].items()}
    keep_r2 = set(manifest["raters"]["r2"][:first_check["r2"]])
    answers = [a for a in answers if a["rater"] != "r3" and
               (a["rater"] != "r2" or a["stimulus"] in keep_r2)]
    res = analyse(manifest, answers)
    r = res["raters"]
    assert (r["total"], r["started"], r["finished"]) == (6, 5, 4)
    assert (r["failed_attention"], r["no_check_answered"], r["kept"]) == (1, 1, 3)
    assert r["per_rater"]["r1"]["status"] == "failed attention checks"
    assert res["mos"]["natural"]["a/v"]["n"] == 3 * 5
    relaxed = analyse(manifest, answers, min_check_pass=0.5)["raters"]
    assert relaxed["kept"] == 4 and relaxed["failed_attention"] == 0


def test_bradley_terry_equals_a_direct_maximisation():
    from scipy.optimize import minimize

    rng = np.random.default_rng(2)
    for C in (2, 3, 5):
        W = rng.integers(0, 12, (C, C)).astype(float)
        np.fill_diagonal(W, 0)
        W[0, :] = 0  # condition 0 never wins: the prior keeps it finite

        def nll(t):
            d = t[:, None] - t[None, :]
            return (W * np.logaddexp(0, -d)).sum() + 0.05 * t @ t

        ref = minimize(nll, np.zeros(C), method="BFGS", options={"gtol": 1e-10}).x
        got = bradley_terry(W)
        np.testing.assert_allclose(got, ref - ref.mean(), atol=1e-5)
        assert abs(got.sum()) < 1e-9 and got[0] == got.min() and np.isfinite(got).all()


def test_ab_finds_a_planted_preference():
    truth = {RECORDED: 1.0, "a/v": 0.0, "b/v": -1.0}
    manifest, answers = simulate("ab", truth, raters=24, sentences=4)
    res = analyse(manifest, answers, n_boot=300)
    e = res["ab"]["natural"]
    s = e["strengths"]
    assert s[RECORDED]["log_strength"] > s["a/v"]["log_strength"] > s["b/v"]["log_strength"]
    for c, t in truth.items():
        assert s[c]["ci_low"] < t < s[c]["ci_high"], c
    p = e["pairs"]["a/v vs b/v"]
    assert p["significant"] and p["ci_low"] > 0 and p["n"] == 24 * 4
    assert p["a_preferred"] + p["b_preferred"] == p["n"]
    assert p["p_a_preferred"] == pytest.approx(1 / (1 + np.exp(-1)), abs=0.12)
    # no preference planted: the interval of the difference straddles 0
    null_m, null_a = simulate("ab", {RECORDED: 0.0, "a/v": 0.0}, raters=24, sentences=4, seed=3)
    q = analyse(null_m, null_a, n_boot=300)["ab"]["natural"]["pairs"][f"{RECORDED} vs a/v"]
    assert q["ci_low"] < 0 < q["ci_high"] and not q["significant"]


def test_mos_intervals_contain_the_truth_and_widen_with_rater_effects():
    truth = {RECORDED: 4.0, "a/v": 2.5}
    m, a = simulate("mos", truth, raters=30, rater_sd=0.0, seed=5)
    calm = analyse(m, a, n_boot=500)["mos"]["natural"]
    m, a = simulate("mos", truth, raters=30, rater_sd=0.8, seed=5)
    spread = analyse(m, a, n_boot=500)["mos"]["natural"]
    for c, t in truth.items():
        assert calm[c]["ci_low"] < t < calm[c]["ci_high"]
        assert spread[c]["ci_low"] < t + 0.05 and t - 0.05 < spread[c]["ci_high"]
        width = {k: v[c]["ci_high"] - v[c]["ci_low"] for k, v in (("calm", calm),
                                                                    ("spread", spread))}
        assert width["spread"] > 1.25 * width["calm"]


def test_report_is_rendered_from_the_results_alone(tmp_path):
    manifest, answers = simulate("turing", {RECORDED: 0.8, "a/v": 0.6}, raters=8)
    res = analyse(manifest, answers)
    paths = render_report(res, tmp_path / "r")
    md = paths["md"].read_text()
    html = paths["html"].read_text()
    assert "Wilson interval" in md and "indistinguishable" in md
    assert "| a/v | 40 |" in md and "data:image/png;base64," in html
    again = json.loads(paths["json"].read_text())
    render_report(again, tmp_path / "r2")
    assert (tmp_path / "r2" / "report.md").read_text() == md
    for design, rates in (("ab", {RECORDED: 0.5, "a/v": 0.0}), ("mos", {RECORDED: 4, "a/v": 3})):
        m, a = simulate(design, rates, raters=4)
        p = render_report(analyse(m, a, n_boot=50), tmp_path / design)
        text = p["md"].read_text()
        assert ("Bradley-Terry" in text) if design == "ab" else ("Mean opinion score" in text)
        assert "a/v" in text


def test_analysis_rejects_answers_from_another_survey():
    manifest, answers = simulate("turing", {RECORDED: 0.8, "a/v": 0.6}, raters=2)
    with pytest.raises(ToolkitError, match="not in this survey's manifest"):
        analyse(manifest, answers + [{"rater": "r9", "stimulus": "t000", "question": "real",
                                      "value": 1}])
    with pytest.raises(ToolkitError, match="min-check-pass"):
        analyse(manifest, answers, min_check_pass=2)

