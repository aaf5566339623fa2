"""Training the unit selection (SYSTEM.md section 4): choose the cost parameters that make
re-synthesised recorded sequences closest to their recordings.

Protocol
--------
* The test sequences of the configured split (the same as ``toolkit compare``'s) take no
  part in training: they are excluded from the candidates and from the feature fit, and
  are used only for the final held-out comparison of trained and default parameters.
* Training targets are (up to ``train.max_targets``) training sequences; each is
  re-synthesised from its own alignment with its own frames excluded.
* The best path depends only on ``r = alpha_c / alpha_t`` (``alpha_t`` is fixed to 1): ``r``
  is searched on a log grid, then refined with a bounded derivative-free scalar search
  (scipy's ``minimize_scalar``, method ``bounded``, in log r) around the best grid point: the
  objective is piecewise constant, so gradients are useless.
* Objectives: the lip-sync error (``train.objective``: ``geometry`` = mean of the mouth
  height and width RMSE in pixels, or ``pixel`` = pixel RMSE) and, with ``train.pareto``,
  the smoothness: the 95th percentile of frame-to-frame pixel change relative to the
  recording's own (1 = as smooth as the recording; visible jumps raise it).
* Operating point: by default (``pareto = false``) the evaluated point with the lowest
  lip-sync error (ties broken by smoothness). With ``pareto = true`` (documented rule): each
  objective is normalised to 0..1 over the Pareto front, and the front point nearest the
  utopia point (0, 0) is chosen. The front is computed and reported either way.
* Cross-validation: the training targets are split into ``train.folds`` sequence folds; for
  each fold the grid ratio is chosen on the other folds and scored on this one, giving an
  estimate of the trained error on sequences that took no part in choosing it.
* Optionally ``train.search`` (beta1, beta2, p, n, w_form) is searched after the ratio, by a
  seeded random search of ``train.budget`` evaluations at the chosen ratio.
* Every evaluation is appended to ``evaluations.jsonl`` in the output folder as soon as it is
  done; an interrupted training run resumes from it.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np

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
)
from toolkit.selection.params import costs_table, load_params

#: Ranges of the optional further search (sampled uniformly; log-uniform for the betas).
SEARCH_SPACE = {
    "beta1": ("log", 0.1, 3.0),
    "beta2": ("log", 0.1, 3.0),
    "p": ("int", 2, 10),
    "n": ("int", 0, 15),
    "w_form": ("choice", ("bounded", "exponential")),
}


def lip_sync_error(m: dict, objective: str) -> float:
    if objective == "geometry":
        return 0.5 * (m["height_rmse"] + m["width_rmse"])
    if objective == "pixel":
        return m["pixel_rmse"]
    raise ConfigError(f"train.objective must be 'geometry' or 'pixel', got {objective!r}")


def smoothness(m: dict) -> float:
    return m.get("change_p95_ratio", float("nan"))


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
    """Re-synthesises a fixed set of sequences for given cost parameters and scores them.

    Results are kept in memory and appended to ``store`` (JSON lines), keyed by the
    parameters, so no parameter set is evaluated twice, even across interrupted runs.
    """

    def __init__(self, db, space, targets_os, exclude_os, selector_name, selector_params,
                 objective, jobs=1, store=None):
        self.db = db
        self.space = space
        self.targets_os = list(targets_os)
        self.exclude_os = list(exclude_os)
        self.selector_name = selector_name
        self.selector_params = dict(selector_params)
        self.objective = objective
        self.jobs = jobs
        self.store = Path(store) if store else None
        self.done: dict[str, dict] = {}
        self._light = None
        # the code and the feature values too: an edited plugin or toolkit, or a refitted
        # space, never serves the old evaluations
        code = code_fingerprint(selector_name, select_metrics((), provided_inputs(db)))
        ident = json.dumps([db.content_hash, space.name, space.params, self.targets_os,
                            self.exclude_os, selector_name, self.selector_params, objective,
                            code, features_digest(space.features)],
                           sort_keys=True, default=str)
        self.ident = hashlib.sha256(ident.encode()).hexdigest()[:16]
        if self.store and self.store.exists():
            for line in self.store.read_text().splitlines():
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    continue  # a line cut by an interruption
                if rec.get("ident") == self.ident:
                    self.done[rec["key"]] = rec

    @staticmethod
    def key(params) -> str:
        return json.dumps(params.to_dict(), sort_keys=True)

    def __call__(self, params, tag: str = "") -> dict:
        from joblib import Parallel, delayed

        k = self.key(params)
        if k in self.done:
            return self.done[k]
        if self._light is None:
            self._light = light_database(self.db)
        work = (delayed(select_one)(self._light, self.space.features, o,
                                     self.exclude_os + [o], self.selector_name,
                                     self.selector_params, params, False)
                for o in self.targets_os)
        outs = Parallel(n_jobs=self.jobs)(work)
        per = {}
        for o, out in zip(self.targets_os, outs):
            if not out["ok"]:
                raise RuntimeError(f"selection failed on {self.db.sequence_names[o]}: {out['error']}")
            m = score_path(self.db, self.space.features, o, out["indices"], out["seconds"])
            per[self.db.sequence_names[o]] = {"lip": lip_sync_error(m, self.objective),
                                              "smooth": smoothness(m),
                                              "jumps_per_s": m["jumps_per_s"],
                                              "mean_run": m["mean_run"]}
        rec = {"ident": self.ident, "key": k, "tag": tag, "params": params.to_dict(),
               "per_sequence": per,
               "lip": float(np.mean([v["lip"] for v in per.values()])),
               "smooth": float(np.nanmean([v["smooth"] for v in per.values()]))}
        self.done[k] = rec
        if self.store:
            self.store.parent.mkdir(parents=True, exist_ok=True)
            with open(self.store, "a", encoding="utf-8") as f:
                f.write(json.dumps(rec) + "\n")
        return rec


def run_train(cfg: dict, feature_name: str, selector_name: str, out_dir, *, db=None,
              jobs=None, progress=None, log=print) -> dict:
    """Train the cost parameters; returns the results dictionary (kind ``train``)."""
    from scipy.optimize import minimize_scalar

    from toolkit.evaluation.stats import bootstrap_ci, paired_wilcoxon
    from toolkit.features import fit_feature_space
    from toolkit.progress import progress as bar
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
    out_dir = Path(out_dir)
    base = load_params(cfg["costs"])
    if db is None:
        db = open_database(cfg)
    test_os = split_sequences(db, cfg["split"]["test_fraction"], cfg["split"]["seed"],
                              cfg["split"]["test_sequences"])
    train_os = [o for o in range(db.n_sequences) if o not in set(test_os)]
    rng = np.random.default_rng(cfg["run"]["seed"])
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
                   store=out_dir / "evaluations.jsonl")
    if ev.done:
        log(f"  resuming: {len(ev.done)} evaluations already done in {ev.store}")

    # 1. log grid of the ratio
    ratios = np.logspace(np.log10(tc["ratio_min"]), np.log10(tc["ratio_max"]), tc["grid_points"])
    grid = []
    for r in bar(ratios, desc="ratio grid", unit="pt", show=progress):
        grid.append(ev(base.replace(alpha_t=1.0, alpha_c=float(r)), tag="grid"))
    lips = np.array([g["lip"] for g in grid])
    best_i = int(np.argmin(lips))

    # 2. derivative-free refinement in log r around the best grid point
    step = np.log10(ratios[1] / ratios[0])
    lo = np.log10(ratios[max(best_i - 1, 0)]) if best_i > 0 else np.log10(ratios[0]) - step
    hi = np.log10(ratios[min(best_i + 1, len(ratios) - 1)]) if best_i < len(ratios) - 1 \
        else np.log10(ratios[-1]) + step
    refined = []
    if tc["refine_evals"] > 0:
        def f(lr):
            rec = ev(base.replace(alpha_t=1.0, alpha_c=float(10 ** lr)), tag="refine")
            refined.append(rec)
            return rec["lip"]
        minimize_scalar(f, bounds=(lo, hi), method="bounded",
                        options={"maxiter": int(tc["refine_evals"]), "xatol": 1e-3})

    # 3. cross-validated estimate over sequence folds (grid points only)
    cv = []
    names = {o: db.sequence_names[o] for o in targets}
    for fi in range(folds):
        inner = [names[o] for o in targets if fold_of[o] != fi]
        outer = [names[o] for o in targets if fold_of[o] == fi]
        if not inner or not outer:
            continue
        inner_err = [np.mean([g["per_sequence"][s]["lip"] for s in inner]) for g in grid]
        j = int(np.argmin(inner_err))
        default_j = int(np.argmin(np.abs(np.log(ratios / (base.alpha_c / base.alpha_t)))))
        cv.append({"fold": fi, "chosen_ratio": float(ratios[j]),
                   "trained_lip": float(np.mean([grid[j]["per_sequence"][s]["lip"] for s in outer])),
                   "default_grid_ratio": float(ratios[default_j]),
                   "default_lip": float(np.mean([grid[default_j]["per_sequence"][s]["lip"]
                                                for s in outer])),
                   "sequences": outer})

    # 4. choose the operating point (ratio), then the optional further search
    evaluated = grid + refined
    chosen = _choose(evaluated, tc["pareto"])
    extra = []
    if tc["search"] and tc["budget"] > 0:
        srng = np.random.default_rng(cfg["run"]["seed"] + 1)
        start = chosen
        for _ in bar(range(int(tc["budget"])), desc="further search", unit="eval",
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
            p = base.replace(**{**start["params"], **kw})
            extra.append(ev(p, tag="search"))
        evaluated = evaluated + extra
        chosen = _choose(evaluated, tc["pareto"])
    pts = np.array([[e["lip"], e["smooth"]] for e in evaluated])
    front = pareto_front(np.nan_to_num(pts, nan=np.inf)).tolist()
    trained = base.replace(**chosen["params"])

    # 5. held-out test sequences: trained against default parameters
    light = light_database(db)
    test = {"trained": {}, "default": {}}
    work = []
    for label, p in (("trained", trained), ("default", base)):
        for o in test_os:
            work.append((label, o, p))
    from joblib import Parallel, delayed

    outs = Parallel(n_jobs=jobs)(delayed(select_one)(light, space.features, o, test_os,
                                                      selector_name, sel_params, p, False)
                                 for label, o, p in work)
    for (label, o, p), out in zip(work, outs):
        if not out["ok"]:
            raise RuntimeError(f"selection failed on {db.sequence_names[o]}: {out['error']}")
        m = score_path(db, space.features, o, out["indices"], out["seconds"])
        m["lip"] = lip_sync_error(m, lip_name)
        m["smooth"] = smoothness(m)
        m["selected"] = selected_runs(db, out["indices"])  # for the report's videos
        test[label][db.sequence_names[o]] = m
    comparison = {}
    seqs = sorted(test["trained"])
    for metric in ("lip", "smooth", "pixel_rmse", "ssim", "height_rmse", "width_rmse",
                   "height_corr", "articulation_rmse", "jumps_per_s", "mean_run"):
        if metric not in test["trained"][seqs[0]]:
            continue
        a = [test["trained"][s][metric] for s in seqs]
        b = [test["default"][s][metric] for s in seqs]
        stat, pval, n = paired_wilcoxon(a, b)
        ma, la, ha, _ = bootstrap_ci(a, cfg["metrics"]["bootstrap"], seed=cfg["run"]["seed"])
        mb, lb, hb, _ = bootstrap_ci(b, cfg["metrics"]["bootstrap"], seed=cfg["run"]["seed"])
        comparison[metric] = {"trained": {"mean": ma, "ci_low": la, "ci_high": ha},
                              "default": {"mean": mb, "ci_low": lb, "ci_high": hb},
                              "p": pval, "n": n,
                              "significant": bool(np.isfinite(pval) and pval < cfg["metrics"]["alpha"])}

    return {
        "schema": RESULTS_SCHEMA, "schema_version": RESULTS_VERSION, "kind": "train",
        "config": cfg, "features_name": feature_name, "selector": selector_name,
        "environment": environment(),
        "plugins": plugin_versions([feature_name], [selector_name]),
        "metrics": metric_metadata(select_metrics((), provided_inputs(db))),
        "corpus": {"path": db.path, "content_hash": db.content_hash, "samples": len(db),
                   "sequences": db.n_sequences, "fps": db.fps, "synthetic": db.synthetic,
                   "provenance": db.provenance},
        "split": {"test": [db.sequence_names[o] for o in test_os],
                  "targets": [db.sequence_names[o] for o in targets]},
        "objective": lip_name, "pareto": tc["pareto"],
        "default_params": base.to_dict(), "trained_params": trained.to_dict(),
        "chosen": {"ratio": trained.alpha_c / trained.alpha_t, "lip": chosen["lip"],
                   "smooth": chosen["smooth"], "tag": chosen["tag"]},
        "evaluations": [{"params": e["params"], "ratio": e["params"]["alpha_c"] / e["params"]["alpha_t"],
                         "lip": e["lip"], "smooth": e["smooth"], "tag": e["tag"],
                         "lip_per_sequence": {s: v["lip"] for s, v in e["per_sequence"].items()}}
                        for e in evaluated],
        "pareto_front": front,
        "cv": cv,
        "test": {"per_sequence": test, "comparison": comparison},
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


def trained_toml(res: dict) -> str:
    """The trained parameters as a TOML file that every command's ``--params`` accepts."""
    def comment(text):  # one comment line, whatever the names hold
        return "# " + " ".join(str(text).split())

    head = [
        comment("Trained unit-selection parameters (toolkit train)."),
        comment(f"features = {res['features_name']}, selector = {res['selector']}, "
                f"objective = {res['objective']}, pareto = {res['pareto']}"),
        comment(f"corpus content hash = {res['corpus']['content_hash']}"),
        comment(f"chosen ratio alpha_c / alpha_t = {res['chosen']['ratio']:.6g}"),
        comment("Use: toolkit compare --params trained.toml / toolkit animate --params "
                "trained.toml / toolkit select --params trained.toml"),
        "",
    ]
    costs = costs_table(load_params(res["trained_params"]))
    return "\n".join(head) + dumps({"costs": costs})
