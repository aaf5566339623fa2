"""The comparison harness: every feature space x selector x held-out test sequence.

For each combination the test sequence is synthesised from its own phone alignment alone,
with its own frames excluded from the candidates and the features fitted without any test
sequence, then scored against the recording (:mod:`toolkit.evaluation.metrics`). Results are summarised
with bootstrap confidence intervals and paired tests (:mod:`toolkit.evaluation.stats`) into one
versioned results dictionary, written as ``results.json`` and ``results.csv``; the reports
are rendered from that file alone (:mod:`toolkit.report.compare`).

A combination that fails (a plugin raises, memory runs out) is recorded with its error and
the others go on.
"""

from __future__ import annotations

import base64
import dataclasses
import io
import json
import platform
import sys
import time
import traceback
from pathlib import Path

import numpy as np

from toolkit import __version__
from toolkit.data.phones import viseme_of
from toolkit.errors import ConfigError
from toolkit.evaluation.metrics import METRICS, sequence_metrics
from toolkit.evaluation.stats import bootstrap_ci, pairwise_tests
from toolkit.files import write_text_atomic

RESULTS_SCHEMA = "toolkit.results"
RESULTS_VERSION = 1


# --------------------------------------------------------------------------------------
# set-up
# --------------------------------------------------------------------------------------
def open_database(cfg: dict):
    """The database named in ``cfg['corpus']['db']``, or the cached built-in speaker."""
    from toolkit.data.database import load_database
    from toolkit.speaker.builtin import builtin_database

    c = cfg["corpus"]
    if c["db"]:
        return load_database(c["db"])
    return builtin_database(c["minutes"], c["fps"], c["size"], c["seed"])


def split_sequences(db, fraction: float = 0.1, seed: int = 0, names=()) -> list[int]:
    """Held-out test sequences (``os`` numbers): the named ones, else a seeded fraction."""
    if names:
        return sorted({db.sequence_id(n) for n in names})
    if not 0 < fraction < 1:
        raise ConfigError(f"split.test_fraction must be between 0 and 1, got {fraction}")
    n = db.n_sequences
    if n < 2:
        raise ConfigError(f"{db.path}: a split needs at least 2 sequences, the database has {n}")
    k = min(n - 1, max(1, int(round(fraction * n))))
    rng = np.random.default_rng(seed)
    return sorted(int(i) for i in rng.choice(n, size=k, replace=False))


def cost_params(cfg_costs: dict, overrides: dict | None = None):
    """CostParams from a config's ``[costs]`` table (``max_candidates = 0`` means no cap)."""
    from toolkit.selection.costs import CostParams

    d = dict(cfg_costs)
    if overrides:
        d.update(overrides)
    if d.get("max_candidates", None) in (0, None):
        d["max_candidates"] = None
    return CostParams.from_dict(d)


def light_database(db):
    """A copy of ``db`` without images and background, cheap to send to worker processes."""
    return dataclasses.replace(
        db, images=np.zeros((len(db), 1, 1, 3), np.uint8), background=None,
        background_mouth=None, articulation=None,
    )


def environment() -> dict:
    """Versions of Python, the platform and the packages the results depend on."""
    from importlib import metadata

    pk = {}
    for name in ("numpy", "scipy", "scikit-learn", "h5py", "opencv-python-headless", "pymetis",
                 "umap-learn", "torch", "joblib"):
        try:
            pk[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pk[name] = None
    return {"toolkit": __version__, "python": sys.version.split()[0],
            "platform": platform.platform(), "packages": pk}


# --------------------------------------------------------------------------------------
# one unit of work (runs in a worker)
# --------------------------------------------------------------------------------------
def _select_one(light_db, features, os_, test_os, selector_name, selector_params, params,
                allow_own):
    """Synthesise one test sequence; returns a plain dict (or the error)."""
    from toolkit.registry import get_selector
    from toolkit.selection import synthesise

    try:
        selector = get_selector(selector_name)(**selector_params)
        exclude = [o for o in test_os if o != os_]  # the target itself is excluded by synthesise
        t0 = time.perf_counter()
        path = synthesise(light_db, features, os_, selector=selector, params=params,
                          exclude_os=exclude, allow_own=allow_own)
        seconds = time.perf_counter() - t0
        return {"ok": True, "indices": np.asarray(path.indices, int), "tc": np.asarray(path.tc),
                "g": np.asarray(path.g), "f": np.asarray(path.f), "cc": np.asarray(path.cc),
                "total": float(path.total), "seconds": seconds}
    except Exception as e:  # noqa: BLE001 - one failed combination must not stop the others
        return {"ok": False, "error": f"{type(e).__name__}: {e}",
                "traceback": traceback.format_exc(limit=6)}


# --------------------------------------------------------------------------------------
# the run
# --------------------------------------------------------------------------------------
def run_compare(cfg: dict, *, db=None, jobs: int | None = None, allow_own: bool = False,
                progress: bool | None = None, log=print) -> dict:
    """Run a comparison and return the results dictionary (nothing is written here).

    Parameters
    ----------
    cfg : dict
        A configuration from :func:`toolkit.config.load_config`.
    db : Database, optional
        Use this database instead of the one the config names.
    jobs : int, optional
        Parallel workers for the selections (default: ``cfg['run']['jobs']``).
    allow_own : bool
        Let a test sequence's own frames be candidates (a sanity check of the scoring:
        with ``alpha_c = 0`` the recording is reproduced almost exactly).
    """
    from joblib import Parallel, delayed

    from toolkit.features import fit_feature_space
    from toolkit.progress import progress as bar
    from toolkit.registry import get_feature_extractor, get_selector

    t_start = time.perf_counter()
    feature_names = list(cfg["features"]["names"])
    selector_names = list(cfg["selectors"]["names"])
    for n in feature_names:
        get_feature_extractor(n)
    for n in selector_names:
        get_selector(n)
    params = cost_params(cfg["costs"])
    if db is None:
        db = open_database(cfg)
    test_os = split_sequences(db, cfg["split"]["test_fraction"], cfg["split"]["seed"],
                              cfg["split"]["test_sequences"])
    jobs = cfg["run"]["jobs"] if jobs is None else jobs
    log(f"database {db.path or '(in memory)'}: {len(db)} samples, {db.n_sequences} sequences; "
        f"{len(test_os)} held out for testing")

    # 1. feature spaces, fitted on the training sequences only (cached on disk)
    spaces, feature_info = {}, {}
    for name in feature_names:
        fparams = cfg["features"]["params"].get(name, {})
        t0 = time.perf_counter()
        try:
            space = fit_feature_space(db, name, fparams, exclude_os=tuple(test_os),
                                      progress=progress)
        except Exception as e:  # noqa: BLE001
            feature_info[name] = {"ok": False, "error": f"{type(e).__name__}: {e}"}
            log(f"  feature space {name}: FAILED ({type(e).__name__}: {e})")
            continue
        spaces[name] = space
        feature_info[name] = {
            "ok": True, "params": space.params, "version": space.plugin_version,
            "dim": int(space.features.shape[1]), "fit_seconds": float(space.fit_seconds),
            "cache_hit": bool(space.cache_hit), "wall_seconds": time.perf_counter() - t0,
        }
        log(f"  feature space {name}: d={space.features.shape[1]}, "
            f"{'cached' if space.cache_hit else f'fitted in {space.fit_seconds:.1f} s'}")

    # 2. selections, in parallel
    light = light_database(db)
    tasks = [(f, s, o) for f in spaces for s in selector_names for o in test_os]
    sel_params = {s: dict(cfg["selectors"]["params"].get(s, {})) for s in selector_names}
    work = (delayed(_select_one)(light, spaces[f].features, o, test_os, s, sel_params[s], params,
                                 allow_own) for f, s, o in tasks)
    it = Parallel(n_jobs=jobs, return_as="generator")(work)
    outputs = list(bar(it, total=len(tasks), desc="selecting", unit="seq", show=progress))

    # 3. scoring against the recordings
    combos: dict[str, dict] = {}
    for f in feature_names:
        for s in selector_names:
            key = f"{f}/{s}"
            combos[key] = {"features": f, "selector": s, "status": "ok", "error": None,
                           "sequences": {}, "cost": None}
            if not feature_info[f]["ok"]:
                combos[key].update(status="failed", error=feature_info[f]["error"])
    paths = {}
    for (f, s, o), out in zip(tasks, outputs):
        key = f"{f}/{s}"
        name = db.sequence_names[o]
        if not out["ok"]:
            combos[key]["status"] = "failed"
            combos[key]["error"] = out["error"]
            combos[key]["sequences"][name] = {"status": "failed", "error": out["error"]}
            continue
        m = score_path(db, spaces[f].features, o, out["indices"], out["seconds"])
        combos[key]["sequences"][name] = m
        paths[(key, o)] = out
    for key, c in combos.items():
        got = [paths[(key, o)] for o in test_os if (key, o) in paths]
        if got:
            c["cost"] = {k: float(np.mean(np.concatenate([p[k] for p in got])))
                         for k in ("tc", "g", "f", "cc")}
            c["cost"]["total_per_frame"] = float(np.mean([p["total"] / len(p["indices"])
                                                          for p in got]))

    results = {
        "schema": RESULTS_SCHEMA,
        "schema_version": RESULTS_VERSION,
        "kind": "compare",
        "config": cfg,
        "cost_params": params.to_dict(),
        "allow_own": allow_own,
        "environment": environment(),
        "plugins": plugin_versions(feature_names, selector_names),
        "corpus": {"path": db.path, "content_hash": db.content_hash, "samples": len(db),
                   "sequences": db.n_sequences, "fps": db.fps, "synthetic": db.synthetic,
                   "provenance": db.provenance},
        "split": {"test": [db.sequence_names[o] for o in test_os],
                  "train_sequences": db.n_sequences - len(test_os)},
        "features": feature_info,
        "combinations": combos,
        "metrics": {k: {"direction": d, "label": lab} for k, (d, lab) in METRICS.items()},
    }
    results["summary"] = summarise(combos, cfg["metrics"]["bootstrap"], cfg["metrics"]["alpha"],
                                   cfg["run"]["seed"])
    results["illustrations"] = illustrations(db, spaces, paths, test_os, cfg)
    results["wall_seconds"] = time.perf_counter() - t_start
    return results


def plugin_versions(feature_names, selector_names) -> dict:
    from toolkit import FEATURES_GROUP, SELECTORS_GROUP
    from toolkit.registry import discover

    out = {}
    for group, names in ((FEATURES_GROUP, feature_names), (SELECTORS_GROUP, selector_names)):
        plugins = discover(group)
        for n in names:
            info = plugins.get(n)
            out[n] = {"group": group, "value": info.value if info else None,
                      "package": info.package if info else None,
                      "version": str(getattr(info.cls, "version", None) or info.version)
                      if info else None}
    return out


def score_path(db, features, os_, indices, seconds) -> dict:
    """Metrics of one selected path against the recording of sequence ``os_``.

    The path has one sample per target frame ``i`` (frame-centre sampling of the
    alignment); it is compared with the recorded sample whose ``fn`` is ``i``. Frames the
    recording lacks (left out at ingest) are skipped.
    """
    rec_idx = db.sequence_indices(os_)
    rec_fn = db.fn[rec_idx]
    indices = np.asarray(indices, int)
    frames = np.arange(len(indices))
    pos = np.searchsorted(rec_fn, frames)
    ok = (pos < len(rec_fn)) & (rec_fn[np.minimum(pos, len(rec_fn) - 1)] == frames)
    rec = rec_idx[pos[ok]]
    syn = indices[ok]
    art = db.articulation is not None
    m = sequence_metrics(
        rec_images=db.images[rec], syn_images=db.images[syn],
        rec_geometry=db.geometry[rec], syn_geometry=db.geometry[syn],
        syn_os=db.os[syn], syn_fn=db.fn[syn], fps=db.fps,
        rec_features=features[rec], syn_features=features[syn],
        rec_articulation=db.articulation[rec] if art else None,
        syn_articulation=db.articulation[syn] if art else None,
        select_seconds=seconds,
    )
    m["status"] = "ok"
    return m


def summarise(combos: dict, n_boot: int, alpha: float, seed: int) -> dict:
    """Means with bootstrap CIs per combination and metric, and paired tests per metric."""
    per_metric: dict[str, dict] = {}
    means: dict[str, dict] = {}
    for key, c in combos.items():
        seqs = {s: m for s, m in c["sequences"].items() if m.get("status") == "ok"}
        means[key] = {}
        for metric in METRICS:
            vals = {s: m[metric] for s, m in seqs.items() if metric in m}
            if not vals:
                continue
            mean, lo, hi, n = bootstrap_ci(list(vals.values()), n_boot, seed=seed)
            means[key][metric] = {"mean": mean, "ci_low": lo, "ci_high": hi, "n": n}
            per_metric.setdefault(metric, {})[key] = vals
    tests = {metric: pairwise_tests(v, alpha) for metric, v in per_metric.items()
             if len(v) > 1 and metric not in ("select_seconds", "rtf")}
    best = {}
    for metric, (direction, _) in METRICS.items():
        cand = {k: v[metric]["mean"] for k, v in means.items()
                if metric in v and np.isfinite(v[metric]["mean"])}
        if direction and cand:
            best[metric] = (max if direction > 0 else min)(cand, key=cand.get)
    return {"means": means, "tests": tests, "best": best, "alpha": alpha}


# --------------------------------------------------------------------------------------
# data for the report's figures (the renderer computes nothing)
# --------------------------------------------------------------------------------------
def _png_b64(img: np.ndarray) -> str:
    import cv2

    ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return base64.b64encode(buf.tobytes()).decode("ascii")


def illustrations(db, spaces, paths, test_os, cfg) -> dict:
    """Trajectories, frame strips and embedding scatters of the results, as plain data."""
    if not test_os:
        return {}
    os_ = test_os[0]
    rec_idx = db.sequence_indices(os_)
    name = db.sequence_names[os_]
    n_strip = int(cfg["metrics"]["strip_frames"])
    start = max(0, len(rec_idx) // 2 - n_strip // 2)
    sl = slice(start, start + n_strip)
    out = {
        "sequence": name,
        "text": db.sequence_texts[os_],
        "fps": db.fps,
        "recorded_height": np.round(db.geometry[rec_idx, 0], 3).tolist(),
        "phones": [db.inventory[p] for p in db.phone[rec_idx]],
        "synthesised_height": {},
        "strip": {"first_frame": start, "phones": [db.inventory[p] for p in db.phone[rec_idx[sl]]],
                  "recorded": _png_b64(np.concatenate(list(db.images[rec_idx[sl]]), axis=1)),
                  "synthesised": {}},
        "scatter": {},
    }
    for (key, o), p in paths.items():
        if o != os_:
            continue
        idx = p["indices"]
        out["synthesised_height"][key] = np.round(db.geometry[idx, 0], 3).tolist()
        labels = [f"{db.sequence_names[db.os[i]]}:{db.fn[i]}" for i in idx[sl]]
        out["strip"]["synthesised"][key] = {
            "png": _png_b64(np.concatenate(list(db.images[idx[sl]]), axis=1)),
            "sources": labels}
    rng = np.random.default_rng(cfg["run"]["seed"])
    k = min(len(db), int(cfg["metrics"]["scatter_samples"]))
    pick = np.sort(rng.choice(len(db), size=k, replace=False))
    visemes = [viseme_of(db.inventory[p]) for p in db.phone[pick]]
    for fname, space in spaces.items():
        xy = space.features[pick, :2]
        out["scatter"][fname] = {"x": np.round(xy[:, 0], 4).tolist(),
                                 "y": np.round(xy[:, 1], 4).tolist(), "viseme": visemes,
                                 "columns": list(space.column_names[:2])}
    return out


# --------------------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------------------
def _clean(x, digits: int = 6):
    """Round floats to ``digits`` significant digits and make NaN ``NaN`` (asv's style)."""
    if isinstance(x, dict):
        return {str(k): _clean(v, digits) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v, digits) for v in x]
    if isinstance(x, (np.floating, float)):
        x = float(x)
        if not np.isfinite(x):
            return None if np.isnan(x) else x
        return float(f"{x:.{digits}g}")
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.ndarray):
        return _clean(x.tolist(), digits)
    return x


def write_results(results: dict, out_dir) -> Path:
    """Write ``results.json`` and ``results.csv`` into ``out_dir`` (atomically)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "results.json", json.dumps(_clean(results), indent=1) + "\n")
    write_text_atomic(out / "results.csv", results_csv(results))
    return out / "results.json"


def results_csv(results: dict) -> str:
    """One row per combination and test sequence, every metric a column.

    For a training run: one row per test sequence and parameter set (trained, default).
    """
    import csv

    cols = ["features", "selector", "sequence", "status"] + list(METRICS) + ["jumps", "frames", "error"]
    buf = io.StringIO()
    w = csv.writer(buf)
    if results.get("kind") == "train":
        cols = ["features", "selector", "params", "sequence", "lip", "smooth"] + list(METRICS)
        w.writerow(cols)
        for label, per in results["test"]["per_sequence"].items():
            for seq, m in per.items():
                row = [results["features_name"], results["selector"], label, seq]
                for k in cols[4:]:
                    v = m.get(k, "")
                    row.append(f"{v:.6g}" if isinstance(v, float) else v)
                w.writerow(row)
        return buf.getvalue()
    w.writerow(cols)
    for c in results["combinations"].values():
        for seq, m in c["sequences"].items():
            row = [c["features"], c["selector"], seq, m.get("status", "ok")]
            for k in cols[4:]:
                v = m.get(k, "")
                row.append(f"{v:.6g}" if isinstance(v, float) else v)
            w.writerow(row)
        if not c["sequences"]:
            w.writerow([c["features"], c["selector"], "", c["status"]] + [""] * (len(cols) - 5)
                       + [c["error"] or ""])
    return buf.getvalue()


def load_results(path) -> dict:
    from toolkit.errors import ToolkitError

    path = Path(path)
    try:
        res = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ToolkitError(f"{path}: no such results file") from None
    except json.JSONDecodeError as e:
        raise ToolkitError(f"{path}: not a JSON results file ({e})") from None
    if res.get("schema") != RESULTS_SCHEMA:
        raise ToolkitError(f"{path}: not a toolkit results file (schema {res.get('schema')!r})")
    if res.get("schema_version") != RESULTS_VERSION:
        raise ToolkitError(f"{path}: results schema version {res.get('schema_version')}, this "
                           f"toolkit reads {RESULTS_VERSION}")
    return res
