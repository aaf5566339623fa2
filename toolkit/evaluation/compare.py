"""The comparison harness: every feature space x selector x held-out test sequence.

For each combination the test sequence is synthesised from its own phone alignment alone,
with its own frames excluded from the candidates and the features fitted without any test
sequence (:mod:`toolkit.evaluation.protocol`), then scored against the recording. Results
are summarised over the sequences every combination completed, with BCa bootstrap
confidence intervals and paired tests against the best combination
(:mod:`toolkit.evaluation.stats`), into one versioned results dictionary, which
:mod:`toolkit.evaluation.results` writes as ``results.json`` and ``results.csv``; the reports
are rendered from that file alone (:mod:`toolkit.report`).

The feature spaces and selectors are *variants* (:mod:`toolkit.evaluation.variants`): a
plugin name, a named ``[features.variants.NAME]`` / ``[selectors.variants.NAME]``, or the
points of a ``[sweep]``, which may also vary the cost setting; combinations are keyed by the
variants' names (``features/selector``, plus ``/costs`` where a sweep varies them). The same
plugin and parameters under two names are fitted and selected once.

The metrics are plugins (:mod:`toolkit.evaluation.metrics`): ``[metrics] names`` chooses
them, by default every installed metric whose needs the database meets. A combination that
fails (a plugin raises, memory runs out) is recorded with its error and the others go on;
so is a metric that fails on one sequence.
"""

from __future__ import annotations

import copy
import hashlib
import json
import time

import numpy as np

from toolkit.data.database import load_database
from toolkit.errors import ConfigError
from toolkit.evaluation.executor import make_executor
from toolkit.evaluation.figures import illustrations
from toolkit.evaluation.metrics import provided_inputs, select_metrics
from toolkit.evaluation.protocol import (
    database_files,
    light_database,
    open_database,
    score_path,
    select_one,
    speaker_names,
    split_sequences,
)
from toolkit.evaluation.results import (
    RESULTS_SCHEMA,
    RESULTS_VERSION,
    environment,
    metric_metadata,
    plugin_versions,
)
from toolkit.evaluation.stats import (
    attainable,
    blocked_bootstrap_ci,
    bootstrap_ci,
    min_signed_rank_p,
    pairwise_tests,
    sequences_needed,
    tests_against_best,
)
from toolkit.evaluation.variants import fit_spaces, illustrated, plan_comparison
from toolkit.registry import get_metric
from toolkit.selection.params import load_params


def run_compare(cfg: dict, *, db=None, jobs: int | None = None, allow_own: bool = False,
                progress: bool | None = None, log=print, executor=None) -> dict:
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
    executor : toolkit.evaluation.executor.Executor, optional
        Where the selections run (default: :func:`~toolkit.evaluation.executor.make_executor`
        of ``[run]``: local joblib, a LocalCluster or a Dask scheduler).
    """
    if executor is None:
        with make_executor(cfg["run"], jobs, log=log) as ex:
            return run_compare(cfg, db=db, jobs=jobs, allow_own=allow_own, progress=progress,
                               log=log, executor=ex)
    t_start = time.perf_counter()
    plan = _plan(cfg)
    if db is None:
        db = open_database(cfg)
    job = _prepare(cfg, plan, db, log, progress, jobs=jobs, executor=executor)
    outputs = _select(executor, [job], allow_own, progress)[0]
    results = _finish(cfg, job, outputs, allow_own)
    results["wall_seconds"] = time.perf_counter() - t_start
    return results


def run_compare_speakers(cfg: dict, dbs=None, *, jobs: int | None = None,
                         allow_own: bool = False, progress: bool | None = None, log=print,
                         executor=None) -> tuple[dict, dict]:
    """Compare on several databases (speakers) in one run: per speaker and pooled.

    Each database keeps its own split and its own feature fits; the selections of all of
    them run in one parallel map. The pooled results hold every test sequence of every
    speaker (named ``speaker:sequence``, each with its ``speaker``), and their statistics
    take the speaker as a block: intervals resample within speakers, paired tests rank
    within speakers (:func:`summarise` with ``blocks``). A metric is pooled where every
    speaker has it.

    Parameters
    ----------
    cfg : dict
        A configuration; ``corpus.db`` lists the database files unless ``dbs`` is given.
    dbs : list of (name, Database), optional
        The speakers and their databases (default: the files of ``corpus.db``, named by
        :func:`~toolkit.evaluation.protocol.speaker_names`).

    Returns
    -------
    pooled : dict
        The results dictionary (kind ``compare``) over all speakers, with ``speakers``
        (name -> corpus, split, features, summary of that speaker alone).
    per_speaker : dict
        Name -> that speaker's own results, as :func:`run_compare` gives them.
    """
    if executor is None:
        with make_executor(cfg["run"], jobs, log=log) as ex:
            return run_compare_speakers(cfg, dbs, jobs=jobs, allow_own=allow_own,
                                        progress=progress, log=log, executor=ex)
    t_start = time.perf_counter()
    plan = _plan(cfg)
    if dbs is None:
        files = database_files(cfg)
        if not files:
            raise ConfigError("corpus.db names no database file; several speakers need "
                              "--db FILE once per speaker (or a list in corpus.db)")
        dbs = list(zip(speaker_names(files), (load_database(f) for f in files)))
    names = [n for n, _ in dbs]
    if len(set(names)) != len(names):
        raise ConfigError(f"speaker names must differ, got {names}")
    jobs_ = [_prepare(cfg, plan, db, log, progress, speaker=n, jobs=jobs, executor=executor)
             for n, db in dbs]
    outputs = _select(executor, jobs_, allow_own, progress)
    per_speaker = {}
    for (name, _), job, outs in zip(dbs, jobs_, outputs):
        t0 = time.perf_counter()
        per_speaker[name] = _finish(cfg, job, outs, allow_own)
        per_speaker[name]["speaker"] = name
        per_speaker[name]["wall_seconds"] = time.perf_counter() - t0
    pooled = pool_speakers(per_speaker, cfg)
    pooled["wall_seconds"] = time.perf_counter() - t_start
    return pooled, per_speaker


def pool_speakers(per_speaker: dict, cfg: dict) -> dict:
    """The pooled results of several speakers' results (see :func:`run_compare_speakers`)."""
    first = next(iter(per_speaker.values()))
    metric_sets = [set(r["metrics"]) for r in per_speaker.values()]
    metrics = {m: meta for m, meta in first["metrics"].items()
               if all(m in ms for ms in metric_sets)}
    combos: dict[str, dict] = {}
    blocks: dict[str, str] = {}
    for name, r in per_speaker.items():
        for key, c in r["combinations"].items():
            pc = combos.setdefault(key, {"features": c["features"], "selector": c["selector"],
                                         "status": "ok", "error": None, "sequences": {},
                                         "cost": None, "speakers": {}})
            for k in ("costs", "cost_params"):
                if k in c:
                    pc[k] = c[k]
            pc["speakers"][name] = c["status"]
            if c["status"] != "ok":
                pc["status"] = "failed"
                pc["error"] = pc["error"] or f"{name}: {c['error']}"
            for seq, m in c["sequences"].items():
                k = f"{name}:{seq}"
                pc["sequences"][k] = {**m, "speaker": name, "sequence": seq}
                blocks[k] = name
    for key, pc in combos.items():
        costs = [(r["combinations"][key]["cost"], len(r["split"]["test"]))
                 for r in per_speaker.values() if r["combinations"][key]["cost"]]
        if costs:  # weighted by each speaker's test sequences
            w = np.array([n for _, n in costs], float)
            pc["cost"] = {k: float(np.average([c[k] for c, _ in costs], weights=w))
                          for k in costs[0][0]}
    features = {}
    for f in first["features"]:
        infos = {n: r["features"][f] for n, r in per_speaker.items()}
        bad = [(n, i) for n, i in infos.items() if not i["ok"]]
        if bad:
            features[f] = {"ok": False, "error": "; ".join(f"{n}: {i['error']}" for n, i in bad)}
            continue
        i0 = next(iter(infos.values()))
        features[f] = {"ok": True, "params": i0["params"], "version": i0["version"],
                       "dim": i0["dim"],
                       "fit_seconds": float(sum(i["fit_seconds"] for i in infos.values())),
                       "cache_hit": all(i["cache_hit"] for i in infos.values()),
                       "wall_seconds": float(sum(i["wall_seconds"] for i in infos.values()))}
    corpora = {n: r["corpus"] for n, r in per_speaker.items()}
    fps = sorted({c["fps"] for c in corpora.values()})
    digest = hashlib.sha256(json.dumps([[n, c["content_hash"]] for n, c in corpora.items()])
                            .encode()).hexdigest()
    pooled = {
        "schema": RESULTS_SCHEMA,
        "schema_version": RESULTS_VERSION,
        "kind": "compare",
        "config": cfg,
        "cost_params": first["cost_params"],
        "allow_own": first["allow_own"],
        "environment": first["environment"],
        "plugins": first["plugins"],
        "corpus": {"path": ", ".join(str(c["path"]) for c in corpora.values()),
                   "content_hash": digest,
                   "samples": int(sum(c["samples"] for c in corpora.values())),
                   "sequences": int(sum(c["sequences"] for c in corpora.values())),
                   "fps": fps[0] if len(fps) == 1 else fps,
                   "synthetic": all(c["synthetic"] for c in corpora.values()),
                   "provenance": {n: c["provenance"] for n, c in corpora.items()}},
        "split": {"test": [f"{n}:{s}" for n, r in per_speaker.items()
                           for s in r["split"]["test"]],
                  "train_sequences": int(sum(r["split"]["train_sequences"]
                                             for r in per_speaker.values()))},
        "features": features,
        "combinations": combos,
        "metrics": metrics,
        "speakers": {n: {"corpus": r["corpus"], "split": r["split"], "features": r["features"],
                         "summary": r["summary"]} for n, r in per_speaker.items()},
        "block": "speaker",
    }
    for k in ("variants", "sweep"):
        if k in first:
            pooled[k] = first[k]
    pooled["summary"] = summarise(combos, metrics, cfg["metrics"]["bootstrap"],
                                  cfg["metrics"]["alpha"], cfg["run"]["seed"], blocks=blocks)
    # the figures' example sequence: the first speaker's
    pooled["illustrations"] = first.get("illustrations", {})
    return pooled


def _plan(cfg) -> dict:
    """The variants (plugins under their own names, sweeps), their combinations and cost
    settings, and the metrics: all checked before anything runs."""
    plan = plan_comparison(cfg)
    for n in cfg["metrics"]["names"]:
        get_metric(n)
    return {"plan": plan, "settings": plan.cost_params(cfg["costs"]),
            "params": load_params(cfg["costs"])}


def _prepare(cfg, plan, db, log, progress, speaker=None, jobs=None, executor=None) -> dict:
    """One database's split, metrics, feature spaces (fitted on its training sequences,
    once per plugin and parameters, in parallel over the variants) and selection tasks."""
    where = f"database {db.path or '(in memory)'}"
    metrics = select_metrics(cfg["metrics"]["names"], provided_inputs(db), where=where)
    test_os = split_sequences(db, cfg["split"]["test_fraction"], cfg["split"]["seed"],
                              cfg["split"]["test_sequences"])
    p = plan["plan"]
    who = f"speaker {speaker}, " if speaker else ""
    log(f"{who}{where}: {len(db)} samples, {db.n_sequences} sequences; "
        f"{len(test_os)} held out for testing; {len(p.combinations)} combinations")
    jobs = cfg["run"]["jobs"] if jobs is None else jobs
    spaces, feature_info = fit_spaces(db, p.features, test_os, jobs=jobs, progress=progress,
                                      log=log, executor=executor)
    # a combination of the same feature space, selector and cost setting as another (two
    # names for one variant) is selected once
    tasks, task_of = [], {}
    for key, c in p.combinations.items():
        f, s, cl = c["features"], c["selector"], c["costs"] or ""
        if f not in spaces:
            continue
        ident = (p.features[f].identity, p.selectors[s].identity, cl)
        for o in test_os:
            if (ident, o) not in task_of:
                task_of[(ident, o)] = len(tasks)
                tasks.append((f, s, cl, o))
            task_of[(key, o)] = task_of[(ident, o)]
    return {"db": db, "metrics": metrics, "test_os": test_os, "spaces": spaces,
            "feature_info": feature_info, "tasks": tasks, "task_of": task_of, "cfg": cfg,
            **plan}


def _select(executor, jobs: list, allow_own, progress) -> list:
    """The selections of every prepared database, in one parallel map.

    The light database and each feature matrix are shared with the workers once
    (:meth:`~toolkit.evaluation.executor.Executor.share`); returns per job the outputs of
    :func:`select_one` in the order of its tasks.
    """
    work, owner = [], []
    for j, job in enumerate(jobs):
        light = executor.share(light_database(job["db"]))
        feats = {f: executor.share(sp.features) for f, sp in job["spaces"].items()}
        sels = job["plan"].selectors
        for f, s, cl, o in job["tasks"]:
            work.append((light, feats[f], o, job["test_os"], sels[s].plugin,
                         dict(sels[s].params), job["settings"][cl], allow_own))
            owner.append(j)
    outs = executor.map(select_one, work, failed=lambda e: {"ok": False, "error": e},
                        desc="selecting", unit="seq", progress=progress)
    per = [[] for _ in jobs]
    for j, out in zip(owner, outs):
        per[j].append(out)
    return per


def _finish(cfg, job, outputs, allow_own) -> dict:
    """Scores against the recordings, and the results dictionary of one database."""
    db, spaces, test_os = job["db"], job["spaces"], job["test_os"]
    feature_info, metrics = job["feature_info"], job["metrics"]
    plan, settings, params, task_of = job["plan"], job["settings"], job["params"], job["task_of"]
    combos: dict[str, dict] = {}
    for key, pc in plan.combinations.items():
        f = pc["features"]
        combos[key] = {"features": f, "selector": pc["selector"], "status": "ok", "error": None,
                       "sequences": {}, "cost": None}
        if pc["costs"]:
            combos[key]["costs"] = pc["costs"]
            combos[key]["cost_params"] = settings[pc["costs"]].to_dict()
        if not feature_info[f]["ok"]:
            combos[key].update(status="failed", error=feature_info[f]["error"])
    paths = {}
    scored: dict[int, dict] = {}
    for key, pc in plan.combinations.items():
        f = pc["features"]
        if f not in spaces:
            continue
        for o in test_os:
            t = task_of[(key, o)]
            out = outputs[t]
            name = db.sequence_names[o]
            if not out["ok"]:
                combos[key]["status"] = "failed"
                combos[key]["error"] = out["error"]
                combos[key]["sequences"][name] = {"status": "failed", "error": out["error"]}
                continue
            if t not in scored:
                m = score_path(db, spaces[f].features, o, out["indices"], out["seconds"],
                               metrics)
                m["selected"] = selected_runs(db, out["indices"])
                scored[t] = m
            m = copy.deepcopy(scored[t])
            combos[key]["sequences"][name] = m
            if m["status"] != "ok":
                combos[key]["status"] = "failed"
                combos[key]["error"] = combos[key]["error"] or f"{name}: {m['error']}"
                continue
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
        "plugins": plugin_versions(sorted({v.plugin for v in plan.features.values()}),
                                   sorted({v.plugin for v in plan.selectors.values()})),
        "variants": plan.record(),
        "corpus": {"path": db.path, "content_hash": db.content_hash, "samples": len(db),
                   "sequences": db.n_sequences, "fps": db.fps, "synthetic": db.synthetic,
                   "provenance": db.provenance},
        "split": {"test": [db.sequence_names[o] for o in test_os],
                  "train_sequences": db.n_sequences - len(test_os)},
        "features": feature_info,
        "combinations": combos,
        "metrics": metric_metadata(metrics),
    }
    if plan.sweep:
        results["sweep"] = plan.sweep_record()
    results["summary"] = summarise(combos, results["metrics"], cfg["metrics"]["bootstrap"],
                                   cfg["metrics"]["alpha"], cfg["run"]["seed"])
    shown = illustrated(results, cfg["report"]["video_metric"])
    if shown is None:
        results["illustrations"] = illustrations(db, spaces, paths, test_os, cfg)
    else:
        keep = {results["combinations"][k]["features"] for k in shown}
        results["illustrations"] = illustrations(
            db, {n: sp for n, sp in spaces.items() if n in keep},
            {ko: p for ko, p in paths.items() if ko[0] in shown}, test_os, cfg)
        results["illustrations"]["combinations"] = shown
        results["illustrations"]["of"] = len(results["combinations"])
    return results


def selected_runs(db, indices) -> list:
    """The selected samples as runs ``[sequence name, first frame, frames]``.

    A run is a stretch of consecutive recorded frames (same sequence, ``fn`` rising by one),
    so the path is stored compactly and by name, and can be rebuilt from the database alone.
    """
    idx = np.asarray(indices, int)
    if not idx.size:
        return []
    os_, fn = db.os[idx], db.fn[idx]
    starts = np.flatnonzero(np.r_[True, (os_[1:] != os_[:-1]) | (fn[1:] - fn[:-1] != 1)])
    ends = np.r_[starts[1:], len(idx)]
    return [[db.sequence_names[os_[a]], int(fn[a]), int(b - a)] for a, b in zip(starts, ends)]


def common_sequences(combos: dict) -> tuple[list, list]:
    """The combinations that completed any sequence, and the sequences all of them completed.

    Returns
    -------
    keys : list of str
        Combinations with at least one sequence of status "ok" (those that take part).
    common : list of str
        Sequence names every one of them completed, in the order of the first.
    """
    done = {k: [s for s, m in c["sequences"].items() if m.get("status") == "ok"]
            for k, c in combos.items()}
    keys = [k for k, seqs in done.items() if seqs]
    if not keys:
        return [], []
    shared = set.intersection(*(set(done[k]) for k in keys))
    return keys, [s for s in done[keys[0]] if s in shared]


def summarise(combos: dict, metrics: dict, n_boot: int, alpha: float, seed: int, *,
              blocks: dict | None = None) -> dict:
    """Means with BCa bootstrap CIs, the best combination and paired tests, per metric.

    Every statistic of a metric is taken over the same sequences for all combinations: the
    sequences every combination that took part completed (:func:`common_sequences`) and on
    which the metric has a finite value for all of them. "Not significantly different from
    the best" is a paired Wilcoxon test of each combination against the best one, Holm over
    those ``k - 1`` tests; when that many sequences cannot give significance at ``alpha``
    at all (:func:`toolkit.evaluation.stats.attainable`) the entry says so. An all-pairs
    table is kept as supplementary information.

    Parameters
    ----------
    combos : dict
        The results' combinations (per-sequence scores).
    metrics : dict
        The results' metric metadata (:func:`toolkit.evaluation.results.metric_metadata`):
        their order, ``direction`` (which is best; 0: none) and ``needs`` (timings are
        not tested: they measure the machine, not the synthesis; a metric that needs the
        feature coordinates is in each feature space's own units, so it is neither ranked
        nor tested across feature spaces).
    blocks : dict, optional
        Sequence -> block (the speaker, when several databases are pooled): the intervals
        resample within blocks (:func:`~toolkit.evaluation.stats.blocked_bootstrap_ci`) and
        the paired tests rank within blocks
        (:func:`~toolkit.evaluation.stats.blocked_signed_rank`).

    Returns
    -------
    dict
        ``common`` (the sequences used and how many per metric), ``means``
        (combination -> metric -> mean, ci_low, ci_high, n), ``best`` (metric ->
        combination), ``vs_best`` (metric -> the tests against the best and whether
        significance is attainable), ``tests`` (metric -> all-pairs rows, supplementary)
        and ``alpha``.
    """
    keys, common = common_sequences(combos)
    space = {k: combos[k]["features"] for k in keys}
    one_space = len(set(space.values())) <= 1
    means: dict[str, dict] = {k: {} for k in combos}
    per_metric: dict[str, dict] = {}
    used: dict[str, int] = {}
    for metric in metrics:
        have = [k for k in keys if any(metric in combos[k]["sequences"][s] for s in common)]
        seqs = [s for s in common
                if all(np.isfinite(_value(combos[k]["sequences"][s], metric)) for k in have)]
        if not have:
            continue
        used[metric] = len(seqs)
        per_metric[metric] = {k: {s: combos[k]["sequences"][s][metric] for s in seqs}
                              for k in have}
        for k in have:
            vals = list(per_metric[metric][k].values())
            if blocks is None:
                mean, lo, hi, n = bootstrap_ci(vals, n_boot, seed=seed)
            else:
                mean, lo, hi, n = blocked_bootstrap_ci(
                    vals, [blocks[s] for s in per_metric[metric][k]], n_boot, seed=seed)
            means[k][metric] = {"mean": mean, "ci_low": lo, "ci_high": hi, "n": n}
    best, vs_best, tests = {}, {}, {}
    for metric, per in per_metric.items():
        meta = metrics[metric]
        timing = "timing" in meta["needs"]
        own_units = "features" in meta["needs"]
        if not timing and len(per) > 1:
            rows = pairwise_tests(per, alpha, groups=space if own_units else None,
                                  blocks=blocks)
            if rows:
                tests[metric] = rows
        cand = {k: means[k][metric]["mean"] for k in per
                if np.isfinite(means[k][metric]["mean"])}
        if not meta["direction"] or not cand or (own_units and not one_space):
            continue
        best[metric] = (max if meta["direction"] > 0 else min)(cand, key=cand.get)
        if timing or len(per) < 2:
            continue
        m = len(per) - 1
        n = used[metric]
        vs_best[metric] = {
            "best": best[metric], "n_tests": m, "n_sequences": n,
            "min_p_holm": min(1.0, m * min_signed_rank_p(n)),
            "attainable": attainable(n, m, alpha), "sequences_needed": sequences_needed(m, alpha),
            "tests": tests_against_best(per, best[metric], alpha, blocks=blocks),
        }
    return {"common": {"sequences": common, "n": len(common),
                       "of": len({s for c in combos.values() for s in c["sequences"]}),
                       "combinations": keys, "per_metric": used},
            "means": means, "best": best, "vs_best": vs_best, "tests": tests, "alpha": alpha}


def _value(m: dict, metric: str) -> float:
    v = m.get(metric)
    return float("nan") if v is None else float(v)
