"""The answers of a survey: one SQLite file in the survey folder, and the rules for writing it.

``answers.sqlite`` (WAL journal, ``synchronous=FULL``) has the tables

==========  ==========================================  =====================================
table       columns                                     one row per
==========  ==========================================  =====================================
meta        key, value                                  fact (the manifest's SHA-256)
sessions    rater, token, created                       rater: the secret of its link
served      rater, stimulus, served_at                  stimulus first shown to a rater
plays       rater, stimulus, position, played_at        clip of a stimulus played to its end
answers     rater, stimulus, question, value,           answered question
            served_at, played_at, answered_at
==========  ==========================================  =====================================

(times in seconds since the epoch). Every write is one ``BEGIN IMMEDIATE`` transaction that
first checks the request against what is stored, so a request that breaks a rule writes
nothing, an answer is acknowledged only after its commit, and a killed server or a closed
browser loses nothing acknowledged. All queries are parameterised.

The rules: a rater answers the stimuli of its own list, in order (a stimulus is shown only
when every earlier one is answered), once each; an answer counts only after the page has
reported every clip of the stimulus played to its end, and a play report counts only when
at least :data:`MIN_PLAY_FRACTION` of the clip's duration has passed since the stimulus was
shown, so a page (or a script) cannot answer before the clips could have been watched.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import secrets
import sqlite3
import time
from pathlib import Path

from toolkit.errors import ToolkitError
from toolkit.files import write_text_atomic
from toolkit.survey.make import MANIFEST, load_manifest

ANSWERS = "answers.sqlite"
#: Share of a clip's duration that must pass between showing a stimulus and a play report.
MIN_PLAY_FRACTION = 0.9

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS sessions (
    rater TEXT PRIMARY KEY, token TEXT NOT NULL UNIQUE, created REAL NOT NULL);
CREATE TABLE IF NOT EXISTS served (
    rater TEXT NOT NULL, stimulus TEXT NOT NULL, served_at REAL NOT NULL,
    PRIMARY KEY (rater, stimulus));
CREATE TABLE IF NOT EXISTS plays (
    rater TEXT NOT NULL, stimulus TEXT NOT NULL, position INTEGER NOT NULL,
    played_at REAL NOT NULL, PRIMARY KEY (rater, stimulus, position));
CREATE TABLE IF NOT EXISTS answers (
    rater TEXT NOT NULL, stimulus TEXT NOT NULL, question TEXT NOT NULL,
    value INTEGER NOT NULL, served_at REAL NOT NULL, played_at REAL NOT NULL,
    answered_at REAL NOT NULL, PRIMARY KEY (rater, stimulus, question));
"""

CSV_COLUMNS = ["rater", "position", "stimulus", "sentence", "condition_a", "condition_b",
               "clip_a", "clip_b", "check", "question", "value", "label", "expected_ok",
               "served_at", "answered_at", "seconds", "seconds_after_play"]


class Rejected(ToolkitError):
    """A request that breaks a rule of the survey; nothing was written.

    Attributes
    ----------
    status : int
        The HTTP status that says why (400 malformed, 403 not this rater's, 404 unknown,
        409 out of turn or a second answer, 422 a value out of range).
    """

    def __init__(self, status: int, reason: str):
        super().__init__(reason)
        self.status = status
        self.reason = reason


def _iso(t) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(t)) + f".{int(t * 1000) % 1000:03d}"


class AnswerStore:
    """The answers file of one survey folder.

    Parameters
    ----------
    folder : str or Path
        The survey folder (with ``survey.json``).
    clock : callable
        Seconds since the epoch (``time.time``; tests pass a fake one).
    """

    def __init__(self, folder, clock=time.time):
        self.folder = Path(folder)
        self.manifest = load_manifest(self.folder)
        self.path = self.folder / ANSWERS
        self.clock = clock
        m = self.manifest
        self.lists = {r: list(items) for r, items in m["raters"].items()}
        self.questions = {q["key"]: q for q in m["questions"]}
        self.choices = {q["key"]: {int(v): lab for v, lab in q["choices"]} for q in m["questions"]}
        self.durations = {sid: [float(m["clips"][c]["seconds"]) for c in st["clips"]]
                          for sid, st in m["stimuli"].items()}
        digest = hashlib.sha256((self.folder / MANIFEST).read_bytes()).hexdigest()
        with self._connect() as con:
            con.execute("PRAGMA journal_mode=WAL")
            con.executescript(_SCHEMA)
            with self._tx(con):
                row = con.execute("SELECT value FROM meta WHERE key = 'manifest_sha256'").fetchone()
                if row is None:
                    con.execute("INSERT INTO meta (key, value) VALUES ('manifest_sha256', ?)",
                                (digest,))
                elif row[0] != digest:
                    raise ToolkitError(
                        f"{self.folder / MANIFEST} changed after answers were collected in "
                        f"{self.path}; restore the manifest or make a new survey")
                have = {r for (r,) in con.execute("SELECT rater FROM sessions")}
                now = self.clock()
                for r in self.lists:
                    if r not in have:
                        con.execute("INSERT INTO sessions (rater, token, created) VALUES (?, ?, ?)",
                                    (r, secrets.token_urlsafe(16), now))

    # --- connections ----------------------------------------------------------------------
    @contextlib.contextmanager
    def _connect(self):
        con = sqlite3.connect(str(self.path), timeout=30, isolation_level=None)
        try:
            con.execute("PRAGMA synchronous=FULL")
            yield con
        finally:
            con.close()

    @staticmethod
    @contextlib.contextmanager
    def _tx(con):
        con.execute("BEGIN IMMEDIATE")
        try:
            yield
        except BaseException:
            con.execute("ROLLBACK")
            raise
        con.execute("COMMIT")

    # --- sessions -------------------------------------------------------------------------
    def tokens(self) -> dict:
        """Rater id -> the token of its link, in the manifest's order."""
        with self._connect() as con:
            got = dict(con.execute("SELECT rater, token FROM sessions").fetchall())
        return {r: got[r] for r in self.lists}

    def rater(self, token) -> str:
        """The rater a token belongs to; :class:`Rejected` (404) for an unknown one."""
        if not isinstance(token, str) or not 8 <= len(token) <= 64:
            raise Rejected(404, "unknown token")
        with self._connect() as con:
            row = con.execute("SELECT rater FROM sessions WHERE token = ?", (token,)).fetchone()
        if row is None:
            raise Rejected(404, "unknown token")
        return row[0]

    # --- the survey's course --------------------------------------------------------------
    def state(self, rater: str) -> dict:
        """Progress and the stimulus to show now (recorded as served on first showing).

        Returns
        -------
        dict
            ``answered``, ``total``, ``done``, and while not done ``stimulus`` (its id),
            ``played`` (positions of its clips reported played).
        """
        items = self.lists[rater]
        with self._connect() as con, self._tx(con):
            answered = {s for (s,) in con.execute(
                "SELECT DISTINCT stimulus FROM answers WHERE rater = ?", (rater,))}
            nxt = next((s for s in items if s not in answered), None)
            out = {"answered": len(answered), "total": len(items), "done": nxt is None}
            if nxt is not None:
                con.execute("INSERT OR IGNORE INTO served (rater, stimulus, served_at) "
                            "VALUES (?, ?, ?)", (rater, nxt, self.clock()))
                out["stimulus"] = nxt
                out["played"] = sorted(p for (p,) in con.execute(
                    "SELECT position FROM plays WHERE rater = ? AND stimulus = ?", (rater, nxt)))
        return out

    def _check_turn(self, con, rater, stimulus) -> float:
        """The stimulus is this rater's, shown, and not answered yet; returns when it was shown."""
        if not isinstance(stimulus, str) or stimulus not in self.lists[rater]:
            raise Rejected(403, f"stimulus {stimulus!r} is not in rater {rater}'s list")
        if con.execute("SELECT 1 FROM answers WHERE rater = ? AND stimulus = ?",
                       (rater, stimulus)).fetchone():
            raise Rejected(409, f"stimulus {stimulus} is already answered by rater {rater}")
        row = con.execute("SELECT served_at FROM served WHERE rater = ? AND stimulus = ?",
                          (rater, stimulus)).fetchone()
        if row is None:
            raise Rejected(409, f"stimulus {stimulus} has not been shown to rater {rater} yet")
        return float(row[0])

    def record_play(self, rater: str, stimulus, position) -> None:
        """Record that clip ``position`` of ``stimulus`` played to its end."""
        if isinstance(position, bool) or not isinstance(position, int):
            raise Rejected(400, f"position must be an integer, got {position!r}")
        with self._connect() as con, self._tx(con):
            served_at = self._check_turn(con, rater, stimulus)
            durations = self.durations[stimulus]
            if not 0 <= position < len(durations):
                raise Rejected(422, f"stimulus {stimulus} has clips 0..{len(durations) - 1}, "
                               f"not {position}")
            now = self.clock()
            if now - served_at < MIN_PLAY_FRACTION * durations[position]:
                raise Rejected(409, f"clip {position} of {stimulus} reported played "
                               f"{now - served_at:.2f} s after it was shown; it lasts "
                               f"{durations[position]:.2f} s")
            con.execute("INSERT OR IGNORE INTO plays (rater, stimulus, position, played_at) "
                        "VALUES (?, ?, ?, ?)", (rater, stimulus, position, now))

    def record_answer(self, rater: str, stimulus, answers) -> None:
        """Record the answers to every question of ``stimulus``, in one transaction."""
        if not isinstance(answers, dict) or set(answers) != set(self.questions):
            raise Rejected(400, f"answers must give exactly the questions "
                           f"{sorted(self.questions)}, got {answers!r}")
        for key, value in answers.items():
            if isinstance(value, bool) or not isinstance(value, int) \
                    or value not in self.choices[key]:
                raise Rejected(422, f"answer {value!r} to {key!r} is not one of "
                               f"{sorted(self.choices[key])}")
        with self._connect() as con, self._tx(con):
            served_at = self._check_turn(con, rater, stimulus)
            plays = dict(con.execute("SELECT position, played_at FROM plays WHERE rater = ? "
                                     "AND stimulus = ?", (rater, stimulus)).fetchall())
            n = len(self.durations[stimulus])
            missing = [p for p in range(n) if p not in plays]
            if missing:
                raise Rejected(409, f"clip {missing[0]} of {stimulus} has not been played to "
                               "its end")
            now = self.clock()
            played_at = max(plays.values())
            con.executemany(
                "INSERT INTO answers (rater, stimulus, question, value, served_at, played_at, "
                "answered_at) VALUES (?, ?, ?, ?, ?, ?, ?)",
                [(rater, stimulus, k, int(v), served_at, played_at, now)
                 for k, v in sorted(answers.items())])

    # --- reading back ---------------------------------------------------------------------
    def answers(self) -> list[dict]:
        """Every answer, joined with what the manifest says about its stimulus (CSV_COLUMNS)."""
        with self._connect() as con:
            rows = con.execute("SELECT rater, stimulus, question, value, served_at, played_at, "
                               "answered_at FROM answers ORDER BY rater, answered_at, "
                               "question").fetchall()
        st, out = self.manifest["stimuli"], []
        for rater, sid, q, value, served, played, answered in rows:
            s = st[sid]
            conds, clips = s["conditions"] + [""], s["clips"] + [""]
            exp = (s.get("expected") or {}).get(q)
            out.append({
                "rater": rater, "position": self.lists[rater].index(sid) + 1, "stimulus": sid,
                "sentence": s["sentence"], "condition_a": conds[0], "condition_b": conds[1],
                "clip_a": clips[0], "clip_b": clips[1], "check": s["check"] or "",
                "question": q, "value": int(value),
                "label": self.choices.get(q, {}).get(int(value), ""),
                "expected_ok": "" if exp is None else int(int(value) in exp),
                "served_at": _iso(served), "answered_at": _iso(answered),
                "seconds": round(answered - served, 3),
                "seconds_after_play": round(answered - played, 3)})
        return out

    def counts(self) -> dict:
        """Rows per table (what the tests compare before and after a bad request)."""
        with self._connect() as con:
            return {t: con.execute(f"SELECT COUNT(*) FROM {t}").fetchone()[0]  # noqa: S608
                    for t in ("sessions", "served", "plays", "answers")}

    def export_csv(self, path=None) -> str:
        """The answers as CSV text (one row per rater, stimulus and question); written to
        ``path`` atomically when given."""
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, lineterminator="\n")
        w.writeheader()
        w.writerows(self.answers())
        text = buf.getvalue()
        if path is not None:
            write_text_atomic(path, text)
        return text

