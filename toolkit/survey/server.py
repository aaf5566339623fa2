"""Serving a survey to raters: a standard-library HTTP server over one survey folder.

Routes (anything else is 404):

==========================  ======  =====================================================
``/``                       GET     a front page: "open the link you were given"
``/s/TOKEN``                GET     the rater's page (:mod:`toolkit.survey.page`)
``/static/survey.js|css``   GET     its script and style sheet
``/clips/cNNN.mp4``         GET     a clip named in the manifest (byte ranges supported)
``/api/TOKEN/state``        GET     progress and the stimulus to show now
``/api/TOKEN/played``       POST    ``{"stimulus", "position"}``: a clip played to its end
``/api/TOKEN/answer``       POST    ``{"stimulus", "answers": {question: value}}``
==========================  ======  =====================================================

Only the clip files the manifest lists are served, each looked up by its exact name and
checked to resolve inside the survey folder, so no other file (the manifest, the answers,
anything outside) can be reached by any path. Requests that break a rule of the survey
(:class:`toolkit.survey.store.Rejected`: unknown token, a stimulus not in the rater's list,
a second answer, an answer out of range, an answer before the clips have played) get a 4xx
JSON error, are logged (tokens shortened) and write nothing. It binds to 127.0.0.1 unless
told otherwise.
"""

from __future__ import annotations

import json
import logging
import re
import sys
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from toolkit.errors import ToolkitError
from toolkit.files import write_text_atomic
from toolkit.survey.page import SCRIPT, STYLE, info_page, rater_page
from toolkit.survey.store import AnswerStore, Rejected

log = logging.getLogger("toolkit.survey.server")

_TOKEN = r"([A-Za-z0-9_-]{8,64})"
_ROUTES_GET = {"page": re.compile(rf"/s/{_TOKEN}"), "state": re.compile(rf"/api/{_TOKEN}/state"),
               "clip": re.compile(r"/clips/(c[0-9]{1,6}\.mp4)")}
_ROUTES_POST = {"played": re.compile(rf"/api/{_TOKEN}/played"),
                "answer": re.compile(rf"/api/{_TOKEN}/answer")}
_MAX_BODY = 16384
_CSP = ("default-src 'self'; script-src 'self'; style-src 'self'; media-src 'self'; "
        "img-src 'self' data:; frame-ancestors 'none'")
TITLES = {"turing": "Recording or computer-made?", "ab": "Which looks more natural?",
          "mos": "How natural is it?"}


def _redact(path: str) -> str:
    return re.sub(r"(/(?:s|api)/)([A-Za-z0-9_-]{4})[A-Za-z0-9_-]*", r"\1\2...", path)


class SurveyServer(ThreadingHTTPServer):
    """A survey folder served over HTTP (``serve_forever`` runs it).

    Parameters
    ----------
    folder : str or Path
        The survey folder (``survey.json``, ``clips/``; ``answers.sqlite`` is created).
    host : str
        Address to bind (default 127.0.0.1: this machine only).
    port : int
        Port (0: any free port; :attr:`url` says which).
    clock : callable
        Seconds since the epoch, for the store (tests pass a fake one).
    """

    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, folder, host: str = "127.0.0.1", port: int = 8000, clock=time.time):
        self.store = AnswerStore(folder, clock=clock)
        self.folder = Path(folder).resolve()
        m = self.store.manifest
        self.clip_files = {}
        for c in m["clips"].values():
            p = (self.folder / c["file"]).resolve()
            if not p.is_relative_to(self.folder) or not p.is_file():
                raise ToolkitError(f"{self.folder}: clip {c['file']!r} is missing or outside "
                                   "the survey folder; make the survey again")
            self.clip_files[p.name] = p
        instr = m.get("instructions", "")
        if not m.get("audio"):
            instr += " The clips have no sound."
        self.page = rater_page(TITLES.get(m["design"], "Survey"), instr)
        try:
            super().__init__((host, port), _Handler)
        except OSError as e:
            raise ToolkitError(f"cannot listen on {host}:{port} ({e.strerror}); choose another "
                               "--port or --host") from None

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        return f"http://{host}:{port}"

    def links(self) -> dict:
        """Rater id -> the address of its page."""
        return {r: f"{self.url}/s/{t}" for r, t in self.store.tokens().items()}

    def view(self, rater: str) -> dict:
        """What the page needs to show a rater's current stimulus."""
        m = self.store.manifest
        s = self.store.state(rater)
        out = {"design": m["design"], "audio": bool(m.get("audio")), "questions": m["questions"],
               **{k: s[k] for k in ("answered", "total", "done")}}
        if not s["done"]:
            st = m["stimuli"][s["stimulus"]]
            labels = ["A", "B"] if len(st["clips"]) == 2 else [""]
            out["stimulus"] = {
                "id": s["stimulus"], "played": s["played"],
                "clips": [{"url": f"/{m['clips'][c]['file']}", "label": lab,
                           "seconds": m["clips"][c]["seconds"]}
                          for c, lab in zip(st["clips"], labels)]}
        return out

    def handle_error(self, request, client_address):
        exc = sys.exc_info()[1]
        if isinstance(exc, (ConnectionError, TimeoutError)):
            return  # a browser dropping a media request it no longer needs
        log.exception("error while handling a request from %s", client_address[0])


class _Handler(BaseHTTPRequestHandler):
    server: SurveyServer
    server_version = "toolkit-survey"
    sys_version = ""
    protocol_version = "HTTP/1.1"

    # --- plumbing -------------------------------------------------------------------------
    def log_message(self, format, *args):  # noqa: A002 - the base class's name
        log.debug("%s %s", self.client_address[0], _redact(format % args))

    def _send(self, status: int, body: bytes, ctype: str, extra=None):
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")
        for k, v in (extra or {}).items():
            self.send_header(k, v)
        self.end_headers()
        self.wfile.write(body)

    def _json(self, status: int, obj):
        self._send(status, json.dumps(obj).encode(), "application/json",
                   {"Cache-Control": "no-store"})

    def _html(self, status: int, text: str):
        self._send(status, text.encode(), "text/html; charset=utf-8",
                   {"Content-Security-Policy": _CSP, "Cache-Control": "no-store"})

    def _reject(self, status: int, reason: str, page: bool = False):
        log.warning("rejected %s %s from %s: %d %s", self.command, _redact(self.path),
                    self.client_address[0], status, reason)
        if page:
            self._html(status, info_page("This link is not valid. Ask for your link again."))
        else:
            self._json(status, {"error": reason})

    def _route(self, routes):
        path = self.path.split("?", 1)[0]
        for name, rx in routes.items():
            m = rx.fullmatch(path)
            if m:
                return name, m.group(1)
        return None, None

    # --- GET ------------------------------------------------------------------------------
    def do_GET(self):  # noqa: N802 - the base class's name
        path = self.path.split("?", 1)[0]
        if path == "/":
            return self._html(200, info_page("Open the link you were given to take part."))
        if path == "/static/survey.js":
            return self._send(200, SCRIPT.encode(), "text/javascript; charset=utf-8")
        if path == "/static/survey.css":
            return self._send(200, STYLE.encode(), "text/css; charset=utf-8")
        name, arg = self._route(_ROUTES_GET)
        try:
            if name == "page":
                self.server.store.rater(arg)
                return self._html(200, self.server.page)
            if name == "state":
                return self._json(200, self.server.view(self.server.store.rater(arg)))
            if name == "clip" and arg in self.server.clip_files:
                return self._clip(self.server.clip_files[arg])
        except Rejected as e:
            return self._reject(e.status, e.reason, page=name == "page")
        return self._reject(404, "not found")

    def _clip(self, path: Path):
        data = path.read_bytes()
        size, start, end, status = len(data), 0, len(data) - 1, 200
        extra = {"Accept-Ranges": "bytes", "Cache-Control": "private, max-age=3600"}
        rng = self.headers.get("Range")
        if rng:
            m = re.fullmatch(r"bytes=(\d*)-(\d*)", rng.strip())
            if m and (m[1] or m[2]):
                if m[1]:
                    start, end = int(m[1]), min(int(m[2]) if m[2] else size - 1, size - 1)
                else:
                    start = max(0, size - int(m[2]))
            if not m or not (m[1] or m[2]) or start > end or start >= size:
                return self._send(416, b"", "video/mp4", {"Content-Range": f"bytes */{size}"})
            status = 206
            extra["Content-Range"] = f"bytes {start}-{end}/{size}"
        self._send(status, data[start:end + 1], "video/mp4", extra)

    # --- POST -----------------------------------------------------------------------------
    def do_POST(self):  # noqa: N802 - the base class's name
        name, arg = self._route(_ROUTES_POST)
        try:
            length = int(self.headers.get("Content-Length", ""))
        except ValueError:
            self.close_connection = True
            return self._reject(411, "a request body needs its Content-Length")
        if not 0 <= length <= _MAX_BODY:
            self.close_connection = True
            return self._reject(413, f"request body over {_MAX_BODY} bytes")
        raw = self.rfile.read(length)
        if name is None:
            return self._reject(404, "not found")
        try:
            rater = self.server.store.rater(arg)
            try:
                body = json.loads(raw.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError):
                raise Rejected(400, "the request body is not JSON") from None
            if not isinstance(body, dict):
                raise Rejected(400, "the request body must be a JSON object")
            store = self.server.store
            if name == "played":
                store.record_play(rater, body.get("stimulus"), body.get("position"))
                st = store.state(rater)
                return self._json(200, {"ok": True, "played": st.get("played", [])})
            store.record_answer(rater, body.get("stimulus"), body.get("answers"))
            view = self.server.view(rater)
            log.info("rater %s answered %s (%d of %d)", rater, body.get("stimulus"),
                     view["answered"], view["total"])
            return self._json(200, view)
        except Rejected as e:
            return self._reject(e.status, e.reason)
        except Exception:  # noqa: BLE001 - e.g. the answers file locked for too long
            log.exception("answer not recorded (%s %s)", self.command, _redact(self.path))
            return self._json(503, {"error": "the answer was not recorded; try again"})


def serve(folder, host: str = "127.0.0.1", port: int = 8000, print_=print) -> None:
    """Serve a survey until interrupted, logging to ``folder/server.log`` and the console."""
    server = SurveyServer(folder, host, port)
    handler = logging.FileHandler(Path(folder) / "server.log", encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    console = logging.StreamHandler()
    console.setFormatter(logging.Formatter("%(levelname)s %(message)s"))
    log.addHandler(handler)
    log.addHandler(console)
    log.setLevel(logging.INFO)
    links = server.links()
    lines = [f"{r}  {u}" for r, u in links.items()]
    write_text_atomic(Path(folder) / "links.txt", "\n".join(lines) + "\n")
    m = server.store.manifest
    print_(f"serving {m['design']} survey {folder} ({len(links)} raters) on {server.url}/ "
           f"(Ctrl-C stops; answers are kept in {server.store.path})")
    if server.server_address[0] in ("0.0.0.0", "::"):
        print_("  (the links say 0.0.0.0: raters use this machine's address instead)")
    print_("one link per rater (also in links.txt):")
    for line in lines:
        print_("  " + line)
    sys.stdout.flush()
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
        log.removeHandler(handler)
        log.removeHandler(console)
        handler.close()
