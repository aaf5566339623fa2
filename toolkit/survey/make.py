"""Making a survey: a compare run's results and its database in, a survey folder out.

The folder holds ``survey.json`` (the manifest, schema ``toolkit.survey`` version 1: the
design, questions, sentences, conditions, clips, stimuli and every rater's ordered list) and
``clips/cNNN.mp4``; ``toolkit survey serve`` adds ``answers.sqlite``. The manifest is written
last and atomically, so a folder with a manifest is a complete survey, and a folder that
already has one is never written over (it may hold answers).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from toolkit import __version__
from toolkit.errors import ToolkitError
from toolkit.evaluation.protocol import open_database
from toolkit.evaluation.results import load_results
from toolkit.files import read_json_document, write_text_atomic
from toolkit.survey.clips import (
    path_indices,
    recorded_indices,
    recording_audio,
    render_clip,
    shuffled,
)
from toolkit.survey.design import DESIGNS, INSTRUCTIONS, RECORDED, build_design

MANIFEST_SCHEMA = "toolkit.survey"
MANIFEST_VERSION = 1
MANIFEST = "survey.json"


def load_manifest(folder) -> dict:
    """The manifest of a survey folder, with its schema checked."""
    path = Path(folder) / MANIFEST
    m = read_json_document(path, "survey manifest", MANIFEST_SCHEMA, MANIFEST_VERSION,
                           hint="make one with `toolkit survey make`")
    for key in ("design", "questions", "clips", "stimuli", "raters"):
        if key not in m:
            raise ToolkitError(f"{path}: the manifest has no {key!r}")
    return m


def make_survey(results_path, out, *, design: str = "turing", db=None, raters: int = 20,
                sentences: int | None = None, combinations=None, seconds: float = 3.0,
                checks: int = 2, seed: int = 0, log=print) -> dict:
    """Render the clips and write the manifest of a survey on a compare run.

    Parameters
    ----------
    results_path : str or Path
        A compare run's ``results.json``.
    out : str or Path
        The survey folder (must not hold a survey yet).
    design : {"turing", "ab", "mos"}
    db : Database, optional
        The database the comparison ran on (default: the one its config names, e.g. the
        cached built-in speaker). Its content hash must equal the results'.
    raters : int
        Rater lists to make.
    sentences : int, optional
        Use the first this many test sequences (default: all).
    combinations : list of str, optional
        ``features/selector`` keys (default: every combination that ran).
    seconds : float
        Longest clip, in seconds (clips start with the sentence).
    checks : int
        Attention checks per rater.
    seed : int
        Seed of the clip names, the orders and the broken clips.

    Returns
    -------
    dict
        The manifest (also written to ``out/survey.json``).
    """
    if design not in DESIGNS:
        raise ToolkitError(f"unknown survey design {design!r}; choose one of {', '.join(DESIGNS)}")
    if not seconds > 0:
        raise ToolkitError(f"--seconds must be positive, got {seconds}")
    results_path = Path(results_path)
    res = load_results(results_path)
    if res.get("kind") != "compare":
        raise ToolkitError(f"{results_path}: a survey is made from a `toolkit compare` run, "
                           f"this is a {res.get('kind')!r} results file")
    out = Path(out)
    if (out / MANIFEST).exists():
        raise ToolkitError(f"{out / MANIFEST} exists (the survey may hold answers); choose "
                           "another --out or remove that folder")

    # the combinations and sentences, all present with their selections
    ok = [k for k, c in res["combinations"].items() if c["status"] == "ok"]
    if combinations:
        for k in combinations:
            if k not in res["combinations"]:
                raise ToolkitError(f"{results_path}: no combination {k!r}; it has "
                                   f"{', '.join(res['combinations'])}")
            if k not in ok:
                raise ToolkitError(f"{results_path}: combination {k!r} failed "
                                   f"({res['combinations'][k]['error']}); leave it out")
        ok = list(combinations)
    if not ok:
        raise ToolkitError(f"{results_path}: no combination ran successfully")
    names = list(res["split"]["test"])
    if sentences is not None:
        if sentences < 1:
            raise ToolkitError(f"--sentences must be at least 1, got {sentences}")
        names = names[:sentences]
    for k in ok:
        for s in names:
            entry = res["combinations"][k]["sequences"].get(s, {})
            if entry.get("status") != "ok":
                raise ToolkitError(f"{results_path}: {k} has no synthesis of {s}; leave the "
                                   "combination out with --combinations")
            if "selected" not in entry:
                raise ToolkitError(f"{results_path}: no selected samples stored for {k} on {s} "
                                   "(results from an older toolkit); rerun `toolkit compare`")

    # the database, the very one the comparison ran on
    if db is None:
        db = open_database(res["config"])
    want = res["corpus"]["content_hash"]
    if db.content_hash != want:
        raise ToolkitError(
            f"{db.path or 'the database'} (content hash {db.content_hash[:12]}...) is not the "
            f"database {results_path} was made from (content hash {want[:12]}..., "
            f"{res['corpus']['path']}); pass that database with --db")

    # frames per sentence: the synthesis length (= the recording's), cut to `seconds`
    limit = max(1, int(round(seconds * db.fps)))
    paths, n_frames, audio = {}, {}, {}
    for s in names:
        o = db.sequence_id(s)
        lengths = []
        for k in ok:
            runs = res["combinations"][k]["sequences"][s]["selected"]
            paths[(s, k)] = path_indices(db, runs, f"{results_path} ({k}, {s})")
            lengths.append(len(paths[(s, k)]))
        n_frames[s] = min(limit, *lengths)
        paths[(s, RECORDED)] = recorded_indices(db, o, n_frames[s])
        audio[s] = recording_audio(db, o)
    has_audio = all(a[0] is not None for a in audio.values())

    conditions = [RECORDED] + ok
    d = build_design(design, names, conditions, raters=raters, checks=checks, seed=seed,
                     audio=has_audio,
                     clip_seconds={s: n_frames[s] / db.fps for s in names})

    clip_dir = out / "clips"
    clip_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    for k, (cid, c) in enumerate(sorted(d["clips"].items())):
        s = c["sentence"]
        idx = paths[(s, c["condition"])][: n_frames[s]]
        if c["broken"]:
            idx = shuffled(idx, seed=seed * 1000 + k)
        samples, rate = audio[s] if has_audio else (None, None)
        info = render_clip(db, idx, clip_dir / f"{cid}.mp4", audio=samples, sample_rate=rate)
        c["file"] = f"clips/{cid}.mp4"
        c["frames"] = int(info["frames"])
        c["seconds"] = float(info["duration"])
    log(f"rendered {len(d['clips'])} clips in {time.perf_counter() - t0:.1f} s")

    manifest = {
        "schema": MANIFEST_SCHEMA,
        "schema_version": MANIFEST_VERSION,
        "design": design,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "toolkit": __version__,
        "seed": seed,
        "source": {
            "results": str(results_path.resolve()),
            "corpus": {k: res["corpus"][k] for k in ("path", "content_hash", "synthetic", "fps")},
            "combinations": ok,
        },
        "fps": db.fps,
        "clip_seconds_max": float(seconds),
        "audio": has_audio,
        "instructions": INSTRUCTIONS[design],
        "sentences": [{"name": s, "text": db.sequence_texts[db.sequence_id(s)]
                       if db.sequence_texts else ""} for s in names],
        "conditions": conditions,
        **d,
    }
    write_text_atomic(out / MANIFEST, json.dumps(manifest, indent=1) + "\n")
    first = next(iter(d["raters"].values()))
    minutes = sum(d["clips"][c]["seconds"] for t in first for c in d["stimuli"][t]["clips"]) / 60
    log(f"wrote {out / MANIFEST}: {design}, {len(names)} sentences x {len(conditions)} "
        f"conditions, {raters} raters, {len(first)} stimuli each ({minutes:.1f} min of clips)")
    return manifest
