"""The reports' videos: a few test sequences, the recording and its syntheses side by side.

Rendered from the results file and the database alone (nothing is selected or scored here):
the results store every synthesis as ``[sequence, first frame, frames]`` runs, which
:func:`toolkit.evaluation.results.path_indices` turns back into sample indices, and
:func:`toolkit.animate.render.write_tiles` renders them onto the database's background face,
labelled, with the recording's sound where the database keeps it. The sequences shown are
spread over the ranking the results already hold (``[report] videos``: 3 = the best, the
median and the worst by ``[report] video_metric`` of the best combination). The files are
WebM (VP9 + Opus), written to ``videos/`` beside the report; the HTML page embeds them as
data URIs unless told not to.
"""

from __future__ import annotations

import base64
import html
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from toolkit.animate.render import Tile, sequence_audio, write_tiles
from toolkit.config import DEFAULTS
from toolkit.errors import ConfigError, ToolkitError
from toolkit.evaluation.results import path_indices, recorded_indices
from toolkit.report.page import fmt

SUFFIX = ".webm"
MIME = "video/webm"
FOLDER = "videos"


@dataclass
class Video:
    """One rendered video of the report (``file`` is relative to the report's folder)."""

    sequence: str
    rank: str
    value: float | None
    file: str
    path: Path
    bytes: int
    frames: int
    fps: float
    width: int
    height: int
    tiles: list
    audio: bool
    caption: str = ""


@dataclass
class Videos:
    """The videos of one report, and a sentence saying what they show or why there are none."""

    videos: list = field(default_factory=list)
    note: str = ""

    @property
    def bytes(self) -> int:
        return sum(v.bytes for v in self.videos)


def settings(res) -> dict:
    """The ``[report]`` settings of a results file (defaults for older files), checked."""
    s = {**DEFAULTS["report"], **((res.get("config") or {}).get("report") or {})}
    if not isinstance(s["videos"], int) or s["videos"] < 0:
        raise ConfigError(f"report.videos must be a whole number >= 0, got {s['videos']!r}")
    if not s["video_seconds"] > 0:
        raise ConfigError(f"report.video_seconds must be positive, got {s['video_seconds']!r}")
    if not isinstance(s["tile_size"], int) or not 32 <= s["tile_size"] <= 1024:
        raise ConfigError(f"report.tile_size must be a whole number of pixels in 32..1024, "
                          f"got {s['tile_size']!r}")
    return s


def spread(values: dict, n: int, direction: int) -> list:
    """``n`` of ``values`` (name -> number) spread evenly over their ranking, best first.

    Returns (rank label, name, value) triples: ``"best"``, ``"median"`` (for an even count,
    either middle one), ``"worst"`` or ``"rank k of N"``. Missing values (None, NaN) are not
    ranked.
    """
    ok = {k: float(v) for k, v in values.items() if v is not None and np.isfinite(v)}
    order = sorted(ok, key=lambda k: (-ok[k] if direction > 0 else ok[k], k))
    N = len(order)
    if not N or n <= 0:
        return []
    picks = sorted(set(np.linspace(0, N - 1, min(n, N)).round().astype(int).tolist()))
    out = []
    for p in picks:
        if p == 0:
            label = "best"
        elif p == N - 1:
            label = "worst"
        elif p in ((N - 1) // 2, N // 2):  # the median, or one of the two middle ones
            label = "median"
        else:
            label = f"rank {p + 1} of {N}"
        out.append((label, order[p], ok[order[p]]))
    return out


def results_database(res, db=None):
    """The database a results file was made from, if it is at hand: ``(db, None)`` or
    ``(None, why not)``.

    Parameters
    ----------
    res : dict
    db : Database, str or Path, optional
        The database to use (default: the one the results' config names; the built-in
        speaker only if it is cached, never generated here).
    """
    from toolkit.data.database import Database, load_database

    if res.get("speakers"):
        return None, ("several speakers were pooled: each speaker's report "
                      "(speakers/NAME/results.json beside this file) has its videos")
    if db is not None and not isinstance(db, Database):
        db = load_database(db)
    if db is None:
        c = dict((res.get("config") or {}).get("corpus") or {})
        if isinstance(c.get("db"), list):  # a list of one database
            c["db"] = c["db"][0] if len(c["db"]) == 1 else ""
        if c.get("db"):
            if not Path(c["db"]).is_file():
                return None, (f"the database {c['db']} is not there; pass it with --db to "
                              "render the videos")
            db = load_database(c["db"])
        else:
            from toolkit.speaker.builtin import builtin_path

            path = builtin_path(c.get("minutes", 10.0), c.get("fps", 25.0), c.get("size", 64),
                                c.get("seed", 0))
            if not path.is_file():
                return None, (f"the built-in speaker is not in the cache ({path}); pass the "
                              "database with --db to render the videos")
            db = load_database(path)
    want = (res.get("corpus") or {}).get("content_hash")
    if want and db.content_hash != want:
        return None, (f"{db.path or 'the database'} (content hash {db.content_hash[:12]}...) "
                      f"is not the database the results were made from ({want[:12]}...); "
                      "pass that one with --db to render the videos")
    return db, None


def _file_name(prefix: str, sequence: str) -> str:
    return f"{FOLDER}/{prefix}{re.sub(r'[^A-Za-z0-9._-]', '_', sequence)}{SUFFIX}"


def short_titles(titles) -> list[str]:
    """Tile titles without what all of them share, so the part that tells them apart fits
    above a tile: leading ``/`` segments common to all are dropped, and where the last
    segments are ``key=value`` lists with the same keys, only the values are kept
    (``lle/viterbi/alpha_c=0.1,continuation=free`` among others like it: ``0.1,free``).
    A single title, or titles that would become equal or empty, are kept whole."""
    titles = [str(t) for t in titles]
    if len(titles) < 2:
        return titles
    parts = [t.split("/") for t in titles]
    k = 0
    while all(len(p) > k + 1 for p in parts) and len({p[k] for p in parts}) == 1:
        k += 1
    parts = [p[k:] for p in parts]
    lasts = [p[-1].split(",") for p in parts]
    keys = [[kv.partition("=")[0] for kv in last] for last in lasts]
    if all("=" in kv for last in lasts for kv in last) and all(ks == keys[0] for ks in keys):
        parts = [p[:-1] + [",".join(kv.partition("=")[2] for kv in last)]
                 for p, last in zip(parts, lasts)]
    short = ["/".join(p) for p in parts]
    if len(set(short)) < len(short) or not all(short):
        return titles
    return short


def _render(db, out_dir, file, sequence, tiles, limit, cfg, titles=None):
    """Write one video of ``tiles`` (name -> indices) for ``sequence``, each tile titled
    ``titles[name]`` (default: :func:`short_titles` of the names); returns a Video."""
    o = db.sequence_id(sequence)
    n = min([limit] + [len(v) for v in tiles.values()])
    show = [Tile("recording", recorded_indices(db, o, n))]
    titles = titles or dict(zip(tiles, short_titles(tiles)))
    show += [Tile(titles[name], idx[:n]) for name, idx in tiles.items()]
    samples, rate = sequence_audio(db, o)
    path = Path(out_dir) / file
    path.parent.mkdir(parents=True, exist_ok=True)
    info = write_tiles(path, db, show, audio=samples, sample_rate=rate, size=cfg["tile_size"])
    return Video(sequence=sequence, rank="", value=None, file=file, path=path,
                 bytes=info["bytes"], frames=info["frames"], fps=info["fps"],
                 width=info["width"], height=info["height"],
                 tiles=["recording"] + [str(t) for t in tiles],
                 audio=samples is not None)


def _sentence(db, name) -> str:
    texts = db.sequence_texts
    o = db.sequence_id(name)
    return texts[o] if texts and o < len(texts) else ""


def _sound(videos) -> str:
    if all(v.audio for v in videos):
        return "with the recording's sound"
    if not any(v.audio for v in videos):
        return "silent (the database keeps no sound of its recordings)"
    return "with the recording's sound where the database keeps it"


def compare_videos(res, db, out_dir, *, log=None) -> Videos:
    """The compare report's videos: the recording and every combination, side by side."""
    cfg = settings(res)
    if cfg["videos"] == 0:
        return Videos(note="No videos ([report] videos = 0).")
    metric = cfg["video_metric"]
    meta = (res.get("metrics") or {}).get(metric)
    if meta is None:
        return Videos(note=f"No videos: the results have no metric {metric!r} to rank the "
                      "test sequences by ([report] video_metric).")
    if not meta["direction"]:
        return Videos(note=f"No videos: {metric!r} is informational and ranks nothing "
                      "([report] video_metric).")
    best = res["summary"]["best"].get(metric)
    if best is None:
        return Videos(note=f"No videos: no combination has a mean {metric!r}.")
    per = res["combinations"][best]["sequences"]
    picks = spread({s: m.get(metric) for s, m in per.items() if m.get("status", "ok") == "ok"},
                   cfg["videos"], meta["direction"])
    # a sweep's many combinations: the ones its illustrations show (the best few)
    shown = (res.get("illustrations") or {}).get("combinations")
    combos = [k for k, c in res["combinations"].items()
              if any("selected" in m for m in c["sequences"].values())
              and (shown is None or k in shown)]
    if not picks or not combos:
        return Videos(note="No videos: the results store no selected samples (results from an "
                      "older toolkit; rerun `toolkit compare`).")
    limit = max(1, int(round(cfg["video_seconds"] * db.fps)))
    out = Videos()
    short = short_titles(combos)
    for label, seq, value in picks:
        tiles = {}
        for k in combos:
            m = res["combinations"][k]["sequences"].get(seq) or {}
            if "selected" in m:
                tiles[k] = path_indices(db, m["selected"], f"results ({k}, {seq})")
        v = _render(db, out_dir, _file_name("", seq), seq, tiles, limit, cfg,
                    titles=dict(zip(combos, short)))
        v.rank, v.value = label, value
        text = _sentence(db, seq)
        v.caption = (f"Test sequence {seq}{f' ({text!r})' if text else ''}: the {label} by "
                     f"{meta['label']} of {best} ({fmt(value)}). {v.frames / v.fps:.1f} s at "
                     f"{v.fps:g} fps.")
        out.videos.append(v)
        if log:
            log(f"  video {v.file}: {v.frames} frames, {len(v.tiles)} tiles, "
                f"{v.bytes / 1e3:.0f} kB")
    n_test = len([s for s in per if per[s].get("status", "ok") == "ok"])
    out.note = (f"{len(out.videos)} of the {n_test} test sequences, spread over their ranking "
                f"by {meta['label']} ({metric}) of the best combination, {best}: "
                f"{', '.join(v.rank for v in out.videos)}. Each video shows the recording and "
                + ("every combination" if shown is None else
                   f"the {len(combos)} best of the {res['illustrations']['of']} combinations "
                   f"by {metric}")
                + " side by side on the database's background face, "
                f"{_sound(out.videos)}; under each tile, the phone and source "
                "sequence:frame of the sample it shows.")
    if short != [str(k) for k in combos]:
        out.note += (" The tiles after the recording are titled by what tells them apart: "
                     + "; ".join(f"{a} = {k}" for a, k in zip(short, combos)) + ".")
    return out


def train_videos(res, db, out_dir, *, log=None) -> Videos:
    """The train report's videos: the recording, trained and default parameters, side by side."""
    cfg = settings(res)
    if cfg["videos"] == 0:
        return Videos(note="No videos ([report] videos = 0).")
    per = res["test"]["per_sequence"]
    trained, default = per.get("trained") or {}, per.get("default") or {}
    if not trained or not all("selected" in m for m in list(trained.values())
                              + list(default.values())):
        return Videos(note="No videos: the results store no selected samples (results from an "
                      "older toolkit; rerun `toolkit train`).")
    lip = f"lip-sync error ({res['objective']})"
    picks = spread({s: m.get("lip") for s, m in trained.items()}, cfg["videos"], -1)
    limit = max(1, int(round(cfg["video_seconds"] * db.fps)))
    ratio = res["chosen"]["ratio"]
    d = res["default_params"]
    names = {"trained": f"trained (ratio {fmt(ratio)})",
             "default": f"default (ratio {fmt(d['alpha_c'] / d['alpha_t'])})"}
    out = Videos()
    for label, seq, value in picks:
        tiles = {names[k]: path_indices(db, per[k][seq]["selected"], f"results ({k}, {seq})")
                 for k in ("trained", "default")}
        v = _render(db, out_dir, _file_name("train-", seq), seq, tiles, limit, cfg)
        v.rank, v.value = label, value
        text = _sentence(db, seq)
        v.caption = (f"Test sequence {seq}{f' ({text!r})' if text else ''}: the {label} by "
                     f"{lip} with trained parameters ({fmt(value)}; default "
                     f"{fmt(default[seq].get('lip'))}). {v.frames / v.fps:.1f} s at "
                     f"{v.fps:g} fps.")
        out.videos.append(v)
        if log:
            log(f"  video {v.file}: {v.frames} frames, {v.bytes / 1e3:.0f} kB")
    out.note = (f"{len(out.videos)} of the {len(trained)} held-out test sequences, spread over "
                f"their ranking by {lip} with the trained parameters: "
                f"{', '.join(v.rank for v in out.videos)}. Each video shows the recording, "
                f"the trained and the default parameters side by side on the database's "
                f"background face, {_sound(out.videos)}; under each tile, the phone and "
                "source sequence:frame of the sample it shows.")
    return out


def size_text(vids: Videos, embed: bool) -> str:
    """What the videos add to the report, in words."""
    mb = vids.bytes / 1e6
    where = (f"embedded in this page as base64 ({4 * ((vids.bytes + 2) // 3) / 1e6:.2f} MB "
             "of the page)" if embed else f"beside this page in {FOLDER}/")
    return (f"The {len(vids.videos)} videos (WebM: VP9 + Opus) add {mb:.2f} MB, {where}.")


def render_or_note(make, res, db, out_dir, db_missing: str, log=None) -> Videos:
    """``make(res, db, out_dir)``'s videos, or a note saying why there are none.

    A report is never lost to its videos: a database that is not at hand, or one that does
    not hold the selected frames, gives a report without videos that says why.
    """
    if db is None:
        return Videos(note=f"No videos: {db_missing}.")
    try:
        return make(res, db, out_dir, log=log)
    except ToolkitError as e:
        return Videos(note=f"No videos: {e}")


def html_section(vids: Videos, embed: bool) -> list:
    """The HTML fragments of the videos section."""
    e = html.escape
    body = ["<h2>Videos</h2>", f'<p class="note">{e(vids.note)}</p>']
    if not vids.videos:
        return body
    body.append(f'<p class="note">{e(size_text(vids, embed))}</p>')
    for v in vids.videos:
        if embed:
            src = f"data:{MIME};base64," + base64.b64encode(v.path.read_bytes()).decode("ascii")
        else:
            src = e(v.file)
        body.append(f'<figure class="video"><video controls preload="auto" playsinline '
                    f'width="{v.width}" height="{v.height}" data-frames="{v.frames}" '
                    f'data-fps="{v.fps:g}" src="{src}"></video>'
                    f"<figcaption>{e(v.caption)}</figcaption></figure>")
    return body


def markdown_section(vids: Videos) -> list:
    """The Markdown lines of the videos section (links to the files in ``videos/``)."""
    md = ["## Videos", "", vids.note, ""]
    if vids.videos:
        md += [size_text(vids, embed=False), ""]
        for v in vids.videos:
            md += [f"- [{v.sequence} ({v.rank})]({v.file}): {v.caption}"]
        md.append("")
    return md


def videos_line(vids: Videos, embed: bool) -> str:
    """One line for the terminal: where the videos went, or why there are none."""
    if not vids.videos:
        return vids.note
    folder = vids.videos[0].path.parent
    how = "embedded in report.html" if embed else "linked from report.html"
    return (f"wrote {len(vids.videos)} videos to {folder} ({vids.bytes / 1e6:.2f} MB, {how}): "
            + ", ".join(f"{v.sequence} ({v.rank})" for v in vids.videos))
