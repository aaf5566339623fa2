"""Training the unit selection (SYSTEM.md section 4): choose the cost parameters that make
re-synthesised recorded sequences closest to their recordings.

Protocol
--------
* The test sequences of the configured split (the same as ``toolkit compare``'s) take no
  part in training: they are excluded from the candidates and from the feature fit, and
  are used only for the final held-out comparison of trained and default parameters.
  ``trained.toml`` records them, with the split's seed and fraction, the database's content
  hash, the feature space and the selector, so ``compare --params`` can refuse a comparison
  on sequences the training saw (:func:`toolkit.selection.params.check_training`).
* Training targets are (up to ``train.max_targets``) training sequences; each is
  re-synthesised from its own alignment with its own frames excluded.
* The choice rule (:func:`choose_params`). The best path depends only on
  ``r = alpha_c / alpha_t`` (``alpha_t`` is fixed to 1): ``r`` is searched on a log grid,
  then refined with a bounded derivative-free scalar search (scipy's ``minimize_scalar``,
  method ``bounded``, in log r) around the best grid point: the objective is piecewise
  constant, so gradients are useless. Optionally ``train.search`` (beta1, beta2, p, n,
  w_form) is then searched by a seeded random search of ``train.budget`` evaluations at the
  chosen ratio. Last, the operating point is chosen among everything evaluated.
* Objectives: the lip-sync error (``train.objective``: ``geometry`` = mean of the mouth
  height and width RMSE in pixels, or ``pixel`` = pixel RMSE) and the smoothness
  ``|log(p95 change ratio)|`` (:func:`smoothness`): how far the 95th percentile of the
  frame-to-frame pixel change is from the recording's, in either direction. Its optimum is
  where the recording is (0), so a frozen mouth (ratio near 0) scores as badly as a jumpy
  one and the Pareto front cannot be won by freezing.
* Operating point: by default (``pareto = false``) the evaluated point with the lowest
  lip-sync error (ties broken by smoothness). With ``pareto = true`` (documented rule): each
  objective is normalised to 0..1 over the Pareto front, and the front point nearest the
  utopia point (0, 0) is chosen. The front is computed and reported either way.
* Cross-validation: the training targets are split into ``train.folds`` sequence folds; for
  each fold the whole choice rule (grid, refinement, further search, operating point) runs
  on the other folds, and its choice is scored on this fold, next to the default
  parameters. The folds estimate the error of the training *procedure* on sequences that
  took no part in choosing (trained on four fifths of the targets), not the error of the
  one ratio finally chosen on all of them.
* Held-out comparison of trained and default parameters on the test sequences: one primary
  endpoint, the lip-sync error, tested at ``metrics.alpha`` (paired Wilcoxon); the other
  metrics are secondary and Holm-adjusted together.
* The envelope rule (exact selectors only): with every other parameter fixed, the best
  path's objective ``T_p + r C_p`` is a minimum of lines in ``r``, so a path that is the
  best at two ratios is the best at every ratio between them. A sequence whose selected
  paths at the nearest evaluated ratios below and above ``r`` are the same path is given
  that path's scores at ``r`` without a selection (:meth:`Evaluator.envelope`); the grid is
  evaluated by bisection (its ends, then the middles) so that the rule finds such pairs.
  Only an exact tie between two paths (equal target and concatenation costs) could make a
  selection at ``r`` return another path of the same cost.
* Every evaluation (a parameter set on some sequences) is appended to ``evaluations.jsonl``
  in the output folder as soon as it is done, per sequence; an interrupted training run
  resumes from it, and the folds reuse whatever the full rule already evaluated.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np

from toolkit import __version__
from toolkit.config import dumps
from toolkit.errors import ConfigError
from toolkit.evaluation.compare import selected_runs
from toolkit.evaluation.metrics import provided_inputs, select_metrics
from toolkit.evaluation.protocol import (
    code_fingerprint,
    features_digest,
    light_database,
    open_database,
    score_path,
    select_one,
    split_sequences,
)
from toolkit.evaluation.results import (
    RESULTS_SCHEMA,
    RESULTS_VERSION,
    environment,
    metric_metadata,
    plugin_versions,
    read_evaluations,
)
from toolkit.selection.params import Training, costs_table, load_params

#: Ranges of the optional further search (sampled uniformly; log-uniform for the betas).
SEARCH_SPACE = {
    "beta1": ("log", 0.1, 3.0),
    "beta2": ("log", 0.1, 3.0),
    "p": ("int", 2, 10),
    "n": ("int", 0, 15),
    "w_form": ("choice", ("bounded", "exponential")),
}

#: The primary endpoint of the trained-vs-default comparison, and the secondary metrics
#: (Holm-adjusted together), in report order.
PRIMARY = "lip"
SECONDARY = ("smooth", "pixel_rmse", "ssim", "height_rmse", "width_rmse", "height_corr",
             "articulation_rmse", "jumps_per_s", "mean_run")

#: The metrics an evaluation of the training needs, per ``train.objective``: its lip-sync
#: error, the smoothness and the run statistics (the held-out comparison scores them all).
EVALUATION_METRICS = {
    "geometry": ("height_rmse", "width_rmse", "change_p95_ratio", "jumps_per_s", "mean_run"),
    "pixel": ("pixel_rmse", "change_p95_ratio", "jumps_per_s", "mean_run"),
}

#: Change ratios below this count as this (a frozen synthesis has ratio 0: |log| stays finite).
RATIO_FLOOR = 1e-3


def lip_sync_error(m: dict, objective: str) -> float:
    """The lip-sync objective of one sequence's scores (``train.objective``)."""
    if objective == "geometry":
        return 0.5 * (m["height_rmse"] + m["width_rmse"])
    if objective == "pixel":
        return m["pixel_rmse"]
    raise ConfigError(f"train.objective must be 'geometry' or 'pixel', got {objective!r}")


def smoothness(m: dict) -> float:
    """``|log(change_p95_ratio)|``: 0 where the synthesis's 95th percentile frame-to-frame
    change equals the recording's; larger both for jumps (ratio above 1) and for a frozen
    mouth (ratio below 1, floored at :data:`RATIO_FLOOR`). NaN when it cannot be measured."""
    r = m.get("change_p95_ratio")
    if r is None or not np.isfinite(r):
        return float("nan")
    return float(abs(np.log(max(float(r), RATIO_FLOOR))))


def pareto_front(points: np.ndarray) -> np.ndarray:
    """Indices of the non-dominated rows of ``points`` (n, 2), both objectives minimised."""
    pts = np.asarray(points, float)
    keep = []
    for i, p in enumerate(pts):
        dominated = np.any(np.all(pts <= p, axis=1) & np.any(pts < p, axis=1))
        if not dominated:
            keep.append(i)
    keep = np.array(keep, int)
    return keep[np.argsort(pts[keep, 0], kind="stable")]


def operating_point(points: np.ndarray, front: np.ndarray) -> int:
    """The front point nearest the utopia point after normalising each objective to 0..1."""
    f = np.asarray(points, float)[front]
    lo, hi = f.min(axis=0), f.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    d = np.linalg.norm((f - lo) / span, axis=1)
    return int(front[int(np.argmin(d))])


class Evaluator:
    """Re-synthesises training sequences for given cost parameters and scores them.

    Scores are kept per parameter set and sequence, in memory and appended to ``store``
    (JSON lines), so no sequence is synthesised twice with the same parameters, across the
    folds and across interrupted runs.
    """

    def __init__(self, db, space, targets_os, exclude_os, selector_name, selector_params,
                 objective, jobs=1, store=None, executor=None):
        from toolkit.evaluation.executor import Executor

        self.db = db
        #: where the selections run (:mod:`toolkit.evaluation.executor`)
        self.executor = executor if executor is not None else Executor(jobs)
        self.space = space
        self.targets_os = list(targets_os)
        self.exclude_os = list(exclude_os)
        self.selector_name = selector_name
        self.selector_params = dict(selector_params)
        self.objective = objective
        self.jobs = jobs
        self.store = Path(store) if store else None
        self.names = {o: db.sequence_names[o] for o in self.targets_os}
        from toolkit.registry import get_selector

        #: the envelope rule holds for selectors that find the minimum (``exact``)
        self.exact = bool(getattr(get_selector(selector_name), "exact", False))
        #: sequence evaluations given by the envelope rule, and those selected
        self.inferred = 0
        self.selected = 0
        self._family: dict[str, tuple[str, float]] = {}
        #: parameter key -> sequence name -> scores
        self.done: dict[str, dict[str, dict]] = {}
        self.tags: dict[str, str] = {}
        self._light = None
        # only what the objectives read: scoring every metric cost as much as the selection
        try:
            self._metrics = select_metrics(EVALUATION_METRICS.get(objective, ()),
                                           provided_inputs(db))
        except ConfigError as e:
            raise ConfigError(f"train.objective = {objective!r}: {e}; or train with "
                              "train.objective = \"pixel\"") from None
        # the code and the feature values too: an edited plugin or toolkit, or a refitted
        # space, never serves the old evaluations (the metrics: those it scores with)
        code = code_fingerprint(selector_name, self._metrics)
        versions = plugin_versions([space.name], [selector_name])
        ident = json.dumps([__version__, versions, db.content_hash, space.name, space.params,
                            self.exclude_os, selector_name, self.selector_params, objective,
                            code, features_digest(space.features)],
                           sort_keys=True, default=str)
        self.ident = hashlib.sha256(ident.encode()).hexdigest()[:16]
        if self.store:
            # parsed and checked line by line (results.read_evaluations): nothing is run
            self.done, self.tags = read_evaluations(self.store, self.ident)

    @staticmethod
    def key(params) -> str:
        return json.dumps(params.to_dict(), sort_keys=True)

    def __len__(self) -> int:
        """Sequences synthesised so far (over all parameter sets)."""
        return sum(len(v) for v in self.done.values())

    def __call__(self, params, tag: str = "", sequences=None) -> dict:
        """Scores of ``params`` on ``sequences`` (os numbers; default all targets): per
        sequence and their means (``lip``, ``smooth``, ``jumps_per_s``, ``mean_run``)."""
        seqs = self.targets_os if sequences is None else [int(o) for o in sequences]
        k = self.key(params)
        self._fill([params], tag, seqs)
        have = self.done[k]
        per = {self.names[o]: have[self.names[o]] for o in seqs}
        rec = {"key": k, "tag": self.tags[k], "params": params.to_dict(), "per_sequence": per}
        for name in ("lip", "smooth", "jumps_per_s", "mean_run"):
            vals = np.array([v[name] for v in per.values()], float)
            rec[name] = float(np.nanmean(vals)) if np.isfinite(vals).any() else float("nan")
        return rec


    def many(self, params_list, tag: str = "", sequences=None, progress=None,
             desc: str | None = None) -> list[dict]:
        """``[self(p, tag, sequences) for p in params_list]``, with the selections they need
        run in parallel maps: one, or, for an exact selector and parameter sets that differ
        only in ``alpha_c``, one per level of a bisection over ``alpha_c`` (the ends, then
        the middles, ...), so that :meth:`envelope` can fill in what lies between two
        evaluations of the same path."""
        params_list = list(params_list)
        seqs = self.targets_os if sequences is None else [int(o) for o in sequences]
        fams = {self.family(p)[0] for p in params_list}
        if self.exact and len(fams) == 1 and len(params_list) > 2:
            order = sorted(range(len(params_list)), key=lambda i: params_list[i].alpha_c)
            for level in bisection_levels(len(order)):
                self._fill([params_list[order[i]] for i in level], tag, seqs, progress, desc)
        else:
            self._fill(params_list, tag, seqs, progress, desc)
        return [self(p, tag, seqs) for p in params_list]

    def family(self, params) -> tuple[str, float]:
        """``(everything but alpha_c, alpha_c)`` of a parameter set (or its key)."""
        k = params if isinstance(params, str) else self.key(params)
        got = self._family.get(k)
        if got is None:
            d = json.loads(k)
            r = float(d.pop("alpha_c"))
            got = self._family[k] = (json.dumps(d, sort_keys=True), r)
        return got

    def envelope(self, params, name: str) -> dict | None:
        """Scores of sequence ``name`` under ``params`` by the envelope rule, or None.

        The nearest evaluated ``alpha_c`` below and above (every other parameter equal)
        selected the same path (their ``path`` digests agree): ``T_p + alpha_c C_p`` is
        linear in ``alpha_c`` for every path ``p``, and a line that is lowest at both ends
        of an interval is lowest on all of it, so that path is the best here too, with the
        same scores. Only for exact selectors.
        """
        if not self.exact:
            return None
        fam, r = self.family(params)
        lo = hi = None
        for k, per in self.done.items():
            rec = per.get(name)
            if rec is None or "path" not in rec:
                continue
            f2, r2 = self.family(k)
            if f2 != fam:
                continue
            if r2 < r and (lo is None or r2 > lo[0]):
                lo = (r2, rec)
            elif r2 > r and (hi is None or r2 < hi[0]):
                hi = (r2, rec)
        if lo is None or hi is None or lo[1]["path"] != hi[1]["path"]:
            return None
        return dict(lo[1])

    def _fill(self, params_list, tag, seqs, progress=None, desc=None) -> None:
        """Synthesise and score what ``done`` lacks of ``params_list`` x ``seqs``."""
        work, seen = [], set()
        fresh: dict[str, dict] = {}
        for params in params_list:
            k = self.key(params)
            have = self.done.setdefault(k, {})
            self.tags.setdefault(k, tag)
            for o in seqs:
                name = self.names[o]
                if name in have or (k, o) in seen:
                    continue
                got = self.envelope(params, name)
                if got is not None:
                    have[name] = got
                    fresh.setdefault(k, {})[name] = got
                    self.inferred += 1
                    continue
                seen.add((k, o))
                work.append((params, k, o))
        if not work:
            self._store(params_list, tag, fresh)
            return
        if self._light is None:
            # sent to the workers once (a cluster keeps them for every evaluation)
            self._light = (self.executor.share(light_database(self.db)),
                           self.executor.share(self.space.features))
        light, feats = self._light
        outs = self.executor.map(
            select_one, [(light, feats, o, self.exclude_os + [o], self.selector_name,
                          self.selector_params, params, False) for params, _, o in work],
            failed=lambda e: {"ok": False, "error": e}, desc=desc, unit="seq",
            progress=progress if desc else False)
        for (params, k, o), out in zip(work, outs):
            if not out["ok"]:
                raise RuntimeError(f"selection failed on {self.names[o]}: {out['error']}")
            m = score_path(self.db, self.space.features, o, out["indices"], out["seconds"],
                           self._metrics)
            fresh.setdefault(k, {})[self.names[o]] = {
                "lip": lip_sync_error(m, self.objective), "smooth": smoothness(m),
                "jumps_per_s": m["jumps_per_s"], "mean_run": m["mean_run"],
                "path": path_digest(out["indices"])}
        self.selected += len(work)
        self._store(params_list, tag, fresh)

    def _store(self, params_list, tag, fresh) -> None:
        for params in params_list:
            k = self.key(params)
            if k in fresh:
                self.done[k].update(fresh[k])
                if self.store:
                    self._append({"ident": self.ident, "key": k, "tag": tag,
                                  "params": params.to_dict(), "per_sequence": fresh.pop(k)})

    def _append(self, rec: dict) -> None:
        self.store.parent.mkdir(parents=True, exist_ok=True)
        with open(self.store, "ab") as f:
            # a line cut by an interruption is ended first, so this record stays readable
            cut = f.tell() > 0 and self.store.read_bytes()[-1:] != b"\n"
            f.write((("\n" if cut else "") + json.dumps(rec) + "\n").encode("utf-8"))


def path_digest(indices) -> str:
    """16 hex digits of SHA-256 of a selected path's sample indices (int64)."""
    return hashlib.sha256(np.ascontiguousarray(indices, dtype=np.int64).tobytes()).hexdigest()[:16]


def bisection_levels(n: int) -> list[list[int]]:
    """Indices ``0 .. n-1`` in bisection order, level by level: the two ends, then the
    middle, then the middles of both halves, ... (every index once)."""
    if n <= 2:
        return [list(range(n))]
    levels, spans = [[0, n - 1]], [(0, n - 1)]
    while spans:
        mids, nxt = [], []
        for lo, hi in spans:
            if hi - lo > 1:
                m = (lo + hi) // 2
                mids.append(m)
                nxt += [(lo, m), (m, hi)]
        if mids:
            levels.append(mids)
        spans = nxt
    return levels


def grid_ratios(tc: dict) -> np.ndarray:
    """The log grid of ``alpha_c / alpha_t`` of a ``[train]`` table."""
    return np.logspace(np.log10(tc["ratio_min"]), np.log10(tc["ratio_max"]), tc["grid_points"])


def choose_params(ev: Evaluator, sequences, base, tc: dict, seed: int, progress=None,
                  what: str = "") -> dict:
    """The whole choice rule on ``sequences``: grid, refinement, further search, operating
    point.

    Parameters
    ----------
    ev : Evaluator
    sequences : list of int
        The sequences (os numbers) whose mean objectives decide.
    base : CostParams
        Everything not searched.
    tc : dict
        The ``[train]`` table.
    seed : int
        Seed of the further search.

    Returns
    -------
    dict
        ``chosen`` (the record of the chosen parameters), ``evaluated`` (every record, in
        order: grid, refinement, search) and ``grid``.
    """
    from scipy.optimize import minimize_scalar

    from toolkit.progress import progress as bar

    ratios = grid_ratios(tc)
    grid = ev.many([base.replace(alpha_t=1.0, alpha_c=float(r)) for r in ratios], "grid",
                   sequences, progress=progress, desc=f"ratio grid{what}")
    best_i = int(np.argmin(np.nan_to_num([g["lip"] for g in grid], nan=np.inf)))

    # derivative-free refinement in log r around the best grid point
    step = np.log10(ratios[1] / ratios[0])
    lo = np.log10(ratios[best_i - 1]) if best_i > 0 else np.log10(ratios[0]) - step
    hi = np.log10(ratios[best_i + 1]) if best_i < len(ratios) - 1 \
        else np.log10(ratios[-1]) + step
    refined = []
    if tc["refine_evals"] > 0:
        def f(lr):
            rec = ev(base.replace(alpha_t=1.0, alpha_c=float(10 ** lr)), "refine", sequences)
            refined.append(rec)
            return rec["lip"]
        minimize_scalar(f, bounds=(lo, hi), method="bounded",
                        options={"maxiter": int(tc["refine_evals"]), "xatol": 1e-3})

    evaluated = grid + refined
    chosen = _choose(evaluated, tc["pareto"])
    if tc["search"] and tc["budget"] > 0:
        srng = np.random.default_rng(seed + 1)
        start = chosen
        extra = []
        for _ in bar(range(int(tc["budget"])), desc=f"further search{what}", unit="eval",
                     show=progress):
            kw = {}
            for name in tc["search"]:
                kind, *spec = SEARCH_SPACE[name]
                if kind == "log":
                    kw[name] = float(np.exp(srng.uniform(np.log(spec[0]), np.log(spec[1]))))
                elif kind == "int":
                    kw[name] = int(srng.integers(spec[0], spec[1] + 1))
                else:
                    kw[name] = str(spec[0][srng.integers(len(spec[0]))])
            extra.append(ev(base.replace(**{**start["params"], **kw}), "search", sequences))
        evaluated = evaluated + extra
        chosen = _choose(evaluated, tc["pareto"])
    return {"chosen": chosen, "evaluated": evaluated, "grid": grid}


def cross_validate(ev: Evaluator, targets, fold_of: dict, base, tc: dict, seed: int,
                   progress=None) -> tuple[list, dict]:
    """The choice rule run inside each sequence fold and scored on the fold it left out.

    Returns
    -------
    folds : list of dict
        Per fold: ``chosen_ratio`` (and ``chosen_params``), the mean lip-sync error and
        smoothness of the trained and the default parameters on the fold's sequences,
        ``sequences`` and ``evaluations`` (how many parameter sets the rule tried).
    summary : dict
        Over every target, each scored by the rule that did not see it: mean ``trained_lip``
        and ``default_lip`` (and smoothness), ``n`` sequences and a paired Wilcoxon ``p``.
    """
    from toolkit.evaluation.stats import paired_wilcoxon

    names = ev.names
    folds, per_tr, per_def = [], {}, {}
    for fi in sorted(set(fold_of.values())):
        inner = [o for o in targets if fold_of[o] != fi]
        outer = [o for o in targets if fold_of[o] == fi]
        if not inner or not outer:
            continue
        rule = choose_params(ev, inner, base, tc, seed, progress,
                             what=f" (fold {fi + 1})")
        p = base.replace(**rule["chosen"]["params"])
        tr = ev(p, "cv", outer)
        de = ev(base, "default", outer)
        per_tr.update({s: v for s, v in tr["per_sequence"].items()})
        per_def.update({s: v for s, v in de["per_sequence"].items()})
        folds.append({"fold": fi, "chosen_ratio": p.alpha_c / p.alpha_t,
                      "chosen_params": p.to_dict(),
                      "trained_lip": tr["lip"], "default_lip": de["lip"],
                      "trained_smooth": tr["smooth"], "default_smooth": de["smooth"],
                      "sequences": [names[o] for o in outer],
                      "evaluations": len(rule["evaluated"])})
    seqs = sorted(per_tr)
    summary = {"n": len(seqs)}
    for m in ("lip", "smooth"):
        a = np.array([per_tr[s][m] for s in seqs], float)
        b = np.array([per_def[s][m] for s in seqs], float)
        summary[f"trained_{m}"] = float(np.nanmean(a)) if len(a) else float("nan")
        summary[f"default_{m}"] = float(np.nanmean(b)) if len(b) else float("nan")
        summary[f"p_{m}"] = paired_wilcoxon(a, b)[1]
    return folds, summary


def compare_trained_with_default(test: dict, n_boot: int, alpha: float, seed: int) -> dict:
    """Trained against default parameters on the held-out test sequences, per metric.

    The lip-sync error is the primary endpoint, tested at ``alpha`` as it is; the other
    metrics (:data:`SECONDARY`) are Holm-adjusted together. Each entry has the means with
    95% intervals, ``n``, ``p``, ``p_holm`` (= ``p`` for the primary endpoint), ``role``
    and ``significant`` (from ``p_holm``).
    """
    from toolkit.evaluation.stats import bootstrap_ci, holm, paired_wilcoxon

    seqs = sorted(test["trained"])
    comparison = {}
    for metric in (PRIMARY,) + SECONDARY:
        if not seqs or metric not in test["trained"][seqs[0]]:
            continue
        a = [test["trained"][s][metric] for s in seqs]
        b = [test["default"][s][metric] for s in seqs]
        _, pval, n = paired_wilcoxon(a, b)
        ma, la, ha, _ = bootstrap_ci(a, n_boot, seed=seed)
        mb, lb, hb, _ = bootstrap_ci(b, n_boot, seed=seed)
        comparison[metric] = {"trained": {"mean": ma, "ci_low": la, "ci_high": ha},
                              "default": {"mean": mb, "ci_low": lb, "ci_high": hb},
                              "p": pval, "n": n,
                              "role": "primary" if metric == PRIMARY else "secondary"}
    second = [m for m in comparison if m != PRIMARY]
    adjusted = dict(zip(second, holm([comparison[m]["p"] for m in second])))
    for m, c in comparison.items():
        c["p_holm"] = c["p"] if m == PRIMARY else float(adjusted[m])
        c["significant"] = bool(np.isfinite(c["p_holm"]) and c["p_holm"] < alpha)
    return comparison


def run_train(cfg: dict, feature_name: str, selector_name: str, out_dir, *, db=None,
              jobs=None, progress=None, log=print, executor=None) -> dict:
    """Train the cost parameters; returns the results dictionary (kind ``train``).

    ``executor`` (:class:`toolkit.evaluation.executor.Executor`) runs the selections;
    default: :func:`~toolkit.evaluation.executor.make_executor` of ``[run]``.
    """
    if executor is None:
        from toolkit.evaluation.executor import make_executor

        with make_executor(cfg["run"], jobs, log=log) as ex:
            return run_train(cfg, feature_name, selector_name, out_dir, db=db, jobs=jobs,
                             progress=progress, log=log, executor=ex)
    from toolkit.features import fit_feature_space
    from toolkit.registry import get_feature_extractor, get_selector

    t_start = time.perf_counter()
    tc = cfg["train"]
    get_feature_extractor(feature_name)
    get_selector(selector_name)
    if tc["grid_points"] < 2:
        raise ConfigError(f"train.grid_points must be at least 2, got {tc['grid_points']}")
    if not 0 < tc["ratio_min"] < tc["ratio_max"]:
        raise ConfigError("train.ratio_min and train.ratio_max must satisfy 0 < min < max, got "
                          f"{tc['ratio_min']} and {tc['ratio_max']}")
    unknown = [s for s in tc["search"] if s not in SEARCH_SPACE]
    if unknown:
        raise ConfigError(f"train.search: unknown parameter(s) {unknown}; valid: "
                          f"{', '.join(SEARCH_SPACE)}")
    lip_name = tc["objective"]
    lip_sync_error({"height_rmse": 0, "width_rmse": 0, "pixel_rmse": 0}, lip_name)
    jobs = cfg["run"]["jobs"] if jobs is None else jobs
    seed = cfg["run"]["seed"]
    out_dir = Path(out_dir)
    base = load_params(cfg["costs"])
    if db is None:
        db = open_database(cfg)
    sp = cfg["split"]
    test_os = split_sequences(db, sp["test_fraction"], sp["seed"], sp["test_sequences"])
    train_os = [o for o in range(db.n_sequences) if o not in set(test_os)]
    rng = np.random.default_rng(seed)
    k = tc["max_targets"] or len(train_os)
    targets = sorted(int(o) for o in rng.choice(train_os, size=min(k, len(train_os)),
                                                replace=False))
    folds = max(2, min(tc["folds"], len(targets)))
    fold_of = {o: i % folds for i, o in enumerate(rng.permutation(targets))}
    log(f"training {feature_name}/{selector_name} on {len(targets)} of {len(train_os)} training "
        f"sequences ({folds} folds); {len(test_os)} test sequences held out")

    fparams = cfg["features"]["params"].get(feature_name, {})
    space = fit_feature_space(db, feature_name, fparams, exclude_os=tuple(test_os),
                              progress=progress)
    sel_params = dict(cfg["selectors"]["params"].get(selector_name, {}))
    ev = Evaluator(db, space, targets, test_os, selector_name, sel_params, lip_name, jobs,
                   store=out_dir / "evaluations.jsonl", executor=executor)
    if ev.done:
        log(f"  resuming: {len(ev)} sequence evaluations already done in {ev.store}")

    # 1. the choice rule on all training targets
    rule = choose_params(ev, targets, base, tc, seed, progress)
    chosen, evaluated = rule["chosen"], rule["evaluated"]
    pts = np.array([[e["lip"], e["smooth"]] for e in evaluated])
    front = pareto_front(np.nan_to_num(pts, nan=np.inf)).tolist()
    trained = base.replace(**chosen["params"])

    # 2. cross-validated estimate of the procedure: the same rule inside every fold
    cv, cv_summary = cross_validate(ev, targets, fold_of, base, tc, seed, progress)

    if ev.inferred:
        log(f"  {ev.selected} training selections run; {ev.inferred} sequence evaluations "
            "given by the envelope rule (the same path at the ratios either side)")

    # 3. held-out test sequences: trained against default parameters
    light = executor.share(light_database(db))
    feats = executor.share(space.features)
    test = {"trained": {}, "default": {}}
    work = [(label, o, p) for label, p in (("trained", trained), ("default", base))
            for o in test_os]
    outs = executor.map(select_one, [(light, feats, o, test_os, selector_name, sel_params, p,
                                      False) for label, o, p in work],
                        failed=lambda e: {"ok": False, "error": e},
                        desc="held-out test", unit="seq", progress=progress)
    for (label, o, p), out in zip(work, outs):
        if not out["ok"]:
            raise RuntimeError(f"selection failed on {db.sequence_names[o]}: {out['error']}")
        m = score_path(db, space.features, o, out["indices"], out["seconds"])
        m["lip"] = lip_sync_error(m, lip_name)
        m["smooth"] = smoothness(m)
        m["selected"] = selected_runs(db, out["indices"])  # for the report's videos
        test[label][db.sequence_names[o]] = m
    comparison = compare_trained_with_default(test, cfg["metrics"]["bootstrap"],
                                              cfg["metrics"]["alpha"], seed)

    return {
        "schema": RESULTS_SCHEMA, "schema_version": RESULTS_VERSION, "kind": "train",
        "config": cfg, "features_name": feature_name, "feature_params": dict(fparams),
        "selector": selector_name,
        "environment": environment(),
        "plugins": plugin_versions([feature_name], [selector_name]),
        "metrics": metric_metadata(select_metrics((), provided_inputs(db))),
        "corpus": {"path": db.path, "content_hash": db.content_hash, "samples": len(db),
                   "sequences": db.n_sequences, "fps": db.fps, "synthetic": db.synthetic,
                   "provenance": db.provenance},
        "split": {"test": [db.sequence_names[o] for o in test_os],
                  "targets": [db.sequence_names[o] for o in targets],
                  "seed": sp["seed"], "test_fraction": sp["test_fraction"],
                  "named": bool(sp["test_sequences"])},
        "objective": lip_name, "pareto": tc["pareto"],
        "smoothness": "abs_log_change_p95_ratio",
        "default_params": base.to_dict(), "trained_params": trained.to_dict(),
        "chosen": {"ratio": trained.alpha_c / trained.alpha_t, "lip": chosen["lip"],
                   "smooth": chosen["smooth"], "tag": chosen["tag"]},
        "evaluations": [{"params": e["params"],
                         "ratio": e["params"]["alpha_c"] / e["params"]["alpha_t"],
                         "lip": e["lip"], "smooth": e["smooth"],
                         "jumps_per_s": e["jumps_per_s"], "mean_run": e["mean_run"],
                         "tag": e["tag"],
                         "lip_per_sequence": {s: v["lip"] for s, v in e["per_sequence"].items()}}
                        for e in evaluated],
        "pareto_front": front,
        "selections": {"run": ev.selected, "by_envelope": ev.inferred},
        "cv": cv,
        "cv_summary": cv_summary,
        "test": {"per_sequence": test, "comparison": comparison, "primary": PRIMARY},
        "wall_seconds": time.perf_counter() - t_start,
    }


def _choose(evaluated, pareto: bool) -> dict:
    pts = np.array([[e["lip"], e["smooth"]] for e in evaluated])
    pts = np.nan_to_num(pts, nan=np.inf)
    if not pareto:
        # lowest lip-sync error; among equal errors the smoother one (so it is on the front)
        return evaluated[int(np.lexsort((pts[:, 1], pts[:, 0]))[0])]
    front = pareto_front(pts)
    return evaluated[operating_point(pts, front)]


def training_record(res: dict) -> Training:
    """What a training run's parameters were trained with (``trained.toml``'s
    ``[training]`` table)."""
    return Training(database=res["corpus"]["content_hash"], features=res["features_name"],
                    feature_params=res.get("feature_params", {}), selector=res["selector"],
                    split_seed=res["split"]["seed"],
                    test_fraction=res["split"]["test_fraction"],
                    test_sequences=tuple(res["split"]["test"]),
                    targets=tuple(res["split"]["targets"]))


def trained_toml(res: dict) -> str:
    """The trained parameters as a TOML file that every command's ``--params`` accepts,
    with a ``[training]`` table saying what they were trained with."""
    def comment(text):  # one comment line, whatever the names hold
        return "# " + " ".join(str(text).split())

    head = [
        comment("Trained unit-selection parameters (toolkit train)."),
        comment(f"features = {res['features_name']}, selector = {res['selector']}, "
                f"objective = {res['objective']}, pareto = {res['pareto']}"),
        comment(f"chosen ratio alpha_c / alpha_t = {res['chosen']['ratio']:.6g}"),
        comment("Use: toolkit compare --params trained.toml / toolkit animate --params "
                "trained.toml / toolkit select --params trained.toml. compare refuses test "
                "sequences that [training] shows were used in training."),
        "",
    ]
    costs = costs_table(load_params(res["trained_params"]))
    return "\n".join(head) + dumps({"costs": costs, "training": training_record(res).table()})
