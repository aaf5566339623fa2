"""Named variants and sweeps: what a comparison runs, under the names it reports.

A *variant* is a plugin with parameters under a name of its own. The config defines them in
``[features.variants.NAME]`` (``plugin = "lle"`` and the plugin's parameters) and
``[selectors.variants.NAME]``; ``features.names`` then lists ``NAME`` like a plugin. A plain
plugin name is the variant of that plugin with its ``[features.params.PLUGIN]`` table.

A ``[sweep]`` lists values for paths ``features.NAME.PARAM``, ``selectors.NAME.PARAM`` and
``costs.KEY`` (``NAME`` a plugin or a variant). Its *points* are every combination of the
values (``mode = "product"``) or the i-th values of every list together (``"zip"``). At
each point every swept feature space and selector becomes a variant named after the values
it takes (``lle[n_neighbors=8,n_components=6]``), a swept cost setting is named the same way
(``alpha_c=0.1``), and the point's combinations are its feature spaces x selectors at its
cost setting. The comparison runs the union of the points' combinations, on one split.

Every plugin and parameter is checked before anything runs (:func:`check_params`): an
unknown plugin, an unknown parameter or a value of the wrong type is a one-line
:class:`~toolkit.errors.ConfigError` naming the variant's table. Variants are identified by
their plugin and full parameters, never by their name (:attr:`Variant.identity`): two names
for the same parameters are fitted once, selected once and score the same
(:func:`fit_spaces`).
"""

from __future__ import annotations

import inspect
import itertools
import json
import time
from dataclasses import dataclass, field

from toolkit import FEATURES_GROUP, SELECTORS_GROUP
from toolkit.errors import ConfigError
from toolkit.progress import progress as bar
from toolkit.registry import get_plugin
from toolkit.selection.params import load_params

__all__ = ["Variant", "Plan", "check_params", "plan_comparison", "sweep_points", "fit_spaces",
           "value_text", "combination_key"]

GROUP_OF = {"features": FEATURES_GROUP, "selectors": SELECTORS_GROUP}
KIND = {"features": "feature space", "selectors": "selector"}


@dataclass(frozen=True)
class Variant:
    """One feature space or selector of a comparison.

    Attributes
    ----------
    name : str
        What the results and reports call it.
    group : str
        ``"features"`` or ``"selectors"``.
    plugin : str
        The plugin's entry-point name.
    params : dict
        The parameters given (the plugin's defaults fill the rest).
    full_params : dict
        Every constructor parameter, defaults included.
    swept : dict
        Parameter -> value that a sweep set (empty for a named or plain variant).
    source : str
        ``"plugin"``, ``"variant"`` (a ``[*.variants]`` table) or ``"sweep"``.
    """

    name: str
    group: str
    plugin: str
    params: dict = field(hash=False)
    full_params: dict = field(hash=False)
    swept: dict = field(default_factory=dict, hash=False)
    source: str = "plugin"

    @property
    def identity(self) -> str:
        """The plugin and its full parameters as JSON: equal for the same computation."""
        return json.dumps([self.plugin, self.full_params], sort_keys=True, default=repr)

    def record(self) -> dict:
        """What the results keep of it."""
        return {"plugin": self.plugin, "params": dict(self.params), "swept": dict(self.swept),
                "source": self.source}


@dataclass
class Plan:
    """Everything a comparison runs.

    Attributes
    ----------
    features, selectors : dict of {name: Variant}
        In the order of the report.
    costs : dict of {label: dict}
        Cost settings: label -> the ``[costs]`` keys a sweep sets (``{"": {}}`` when costs
        are not swept: the config's ``[costs]`` alone).
    combinations : dict of {key: dict}
        Combination key -> ``features``, ``selector``, ``costs`` (a label of ``costs``, or
        None) and ``sweep`` (path -> value of the swept parameters that apply to it).
    sweep : dict or None
        ``mode``, ``parameters`` (path -> values) and ``points`` (how many), for a sweep.
    """

    features: dict
    selectors: dict
    costs: dict
    combinations: dict
    sweep: dict | None = None

    def cost_params(self, cfg_costs: dict) -> dict:
        """Label -> CostParams of every cost setting (the config's ``[costs]`` updated)."""
        out = {}
        for label, over in self.costs.items():
            try:
                out[label] = load_params({**cfg_costs, **over})
            except ConfigError as e:
                where = f"[sweep] {label}: " if label else ""
                raise ConfigError(f"{where}{e}") from None
        return out

    def record(self) -> dict:
        """The results' ``variants`` table."""
        return {"features": {n: v.record() for n, v in self.features.items()},
                "selectors": {n: v.record() for n, v in self.selectors.items()},
                "costs": {k: dict(v) for k, v in self.costs.items() if k}}

    def sweep_record(self) -> dict | None:
        """The results' ``sweep`` table: ``mode``, ``parameters``, ``points`` and
        ``combinations`` (key -> the swept values that apply to it); None without a sweep."""
        if not self.sweep:
            return None
        return {**self.sweep, "combinations": {k: dict(c["sweep"])
                                               for k, c in self.combinations.items()}}


def value_text(v) -> str:
    """A swept value as names show it: ``8``, ``0.1``, ``true``, ``lobpcg``."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def combination_key(features: str, selector: str, costs: str | None) -> str:
    """``features/selector``, with ``/costs`` where a sweep varies the cost setting."""
    return f"{features}/{selector}" + (f"/{costs}" if costs else "")


# --------------------------------------------------------------------------------------
# checking parameters


def _type_ok(value, default) -> bool:
    if default is None or default is inspect.Parameter.empty:
        return True
    if isinstance(default, bool):
        return isinstance(value, bool)
    if isinstance(value, bool):
        return False
    if isinstance(default, int):
        return isinstance(value, int)
    if isinstance(default, float):
        return isinstance(value, (int, float))
    if isinstance(default, str):
        return isinstance(value, str)
    if isinstance(default, (list, tuple)):
        return isinstance(value, (list, tuple))
    return True


def check_params(group: str, plugin: str, params: dict, where: str) -> dict:
    """Check a plugin's parameters as a config gives them; return the full parameters.

    Each key must be a parameter of the plugin's constructor, and a value must have the
    type of that parameter's default (an int where a float is expected is fine; a default
    of None takes anything). Then the plugin is constructed, which its own checks may refuse.

    Parameters
    ----------
    group : str
        ``"features"`` or ``"selectors"``.
    plugin : str
        Its entry-point name (unknown: :class:`~toolkit.errors.PluginError` listing the
        installed ones).
    params : dict
    where : str
        The table the parameters come from, for the message (``[features.variants.lle_k10]``).

    Returns
    -------
    dict
        Every constructor parameter, defaults included (``get_params(deep=False)``).

    Raises
    ------
    ConfigError
        One line naming ``where``, the parameter and the fix.
    """
    cls = get_plugin(GROUP_OF[group], plugin)
    sig = inspect.signature(cls.__init__)
    accepted = {n: p for n, p in sig.parameters.items() if n != "self"
                and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)}
    for k, v in params.items():
        if k not in accepted:
            raise ConfigError(f"{where}: unknown parameter {k!r} of {KIND[group]} {plugin!r}; "
                              f"its parameters are {', '.join(accepted) or 'none'}")
        default = accepted[k].default
        if not _type_ok(v, default):
            raise ConfigError(f"{where}: {k} must be {type(default).__name__} like the "
                              f"default {default!r} of {KIND[group]} {plugin!r}, got {v!r}")
    try:
        obj = cls(**params)
    except (TypeError, ValueError, ConfigError) as e:
        raise ConfigError(f"{where}: {KIND[group]} {plugin!r} refuses these parameters: "
                          f"{e}") from None
    full = obj.get_params(deep=False) if callable(getattr(obj, "get_params", None)) \
        else dict(params)
    return {k: full[k] for k in sorted(full)}


def _base_variants(cfg: dict, group: str) -> dict:
    """Name -> (plugin, params, source, where) of every plain and named variant the config
    can use (plugin names are resolved lazily: any installed plugin may be named)."""
    out = {}
    for name, table in (cfg[group].get("variants") or {}).items():
        t = dict(table)
        plugin = t.pop("plugin")
        out[name] = (plugin, t, "variant", f"[{group}.variants.{name}]")
    return out


def _resolve(cfg: dict, group: str, name: str, named: dict) -> tuple:
    if name in named:
        return named[name]
    return (name, dict((cfg[group].get("params") or {}).get(name, {})), "plugin",
            f"[{group}.params.{name}]")


def _variant(group, name, plugin, params, source, where, swept=None, checked=None) -> Variant:
    key = json.dumps([plugin, params], sort_keys=True, default=repr)
    if checked is not None and key in checked:
        full = checked[key]
    else:
        full = check_params(group, plugin, params, where)
        if checked is not None:
            checked[key] = full
    return Variant(name=name, group=group, plugin=plugin, params=dict(params),
                   full_params=full, swept=dict(swept or {}), source=source)


# --------------------------------------------------------------------------------------
# sweeps


def sweep_points(sweep: dict) -> list[dict]:
    """The points of a ``[sweep]`` table: a list of {path: value}.

    ``mode = "product"``: every combination, the first path varying slowest; ``"zip"``: the
    i-th values of every list together (the lists must have one length).
    """
    mode = sweep.get("mode", "product")
    paths = [k for k in sweep if k != "mode"]
    if not paths:
        return []
    lists = [list(sweep[p]) for p in paths]
    if mode == "zip":
        lengths = {p: len(v) for p, v in zip(paths, lists)}
        if len(set(lengths.values())) != 1:
            raise ConfigError("[sweep] mode = \"zip\" needs lists of one length, got "
                              + ", ".join(f"{p}: {n}" for p, n in lengths.items())
                              + "; use mode = \"product\" for every combination")
        return [dict(zip(paths, vals)) for vals in zip(*lists)]
    if mode != "product":
        raise ConfigError(f"[sweep] mode must be \"product\" or \"zip\", got {mode!r}")
    return [dict(zip(paths, vals)) for vals in itertools.product(*lists)]


def _swept_name(base: str, swept: dict) -> str:
    return f"{base}[{','.join(f'{k}={value_text(v)}' for k, v in swept.items())}]"


def plan_comparison(cfg: dict) -> Plan:
    """The feature spaces, selectors, cost settings and combinations a config asks for.

    Without a sweep: every name of ``features.names`` x ``selectors.names``. With one: the
    union of every point's combinations (a swept feature space or selector not in the
    names joins them), named after the swept values.

    Raises
    ------
    ConfigError, PluginError
        Naming the variant's table (or the sweep path) and what is wrong.
    """
    sweep = {k: v for k, v in (cfg.get("sweep") or {}).items()}
    points = sweep_points(sweep)
    checked: dict = {}
    named = {g: _base_variants(cfg, g) for g in ("features", "selectors")}
    for g in ("features", "selectors"):
        kind = GROUP_OF[g]
        for name in named[g]:
            try:
                get_plugin(kind, name)
            except Exception:  # noqa: BLE001 - not installed: the name is free
                continue
            raise ConfigError(f"[{g}.variants.{name}]: {name!r} is an installed "
                              f"{KIND[g]}; give the variant a name of its own")
    names = {g: list(cfg[g]["names"]) for g in ("features", "selectors")}
    for g in names:
        if len(set(names[g])) != len(names[g]):
            raise ConfigError(f"{g}.names lists a name twice: {names[g]}")

    # which sweep paths belong to which name
    swept_of: dict = {"features": {}, "selectors": {}}
    cost_paths = []
    for path in (p for p in sweep if p != "mode"):
        parts = path.split(".")
        if parts[0] == "costs":
            cost_paths.append(path)
            continue
        g, base, param = parts
        swept_of[g].setdefault(base, []).append((path, param))
        if base not in names[g]:
            names[g].append(base)
    if cost_paths:
        from toolkit.selection.costs import CostParams
        for path in cost_paths:
            key = path.split(".")[1]
            if key not in CostParams.keys():
                raise ConfigError(f"[sweep] {path!r}: unknown cost parameter {key!r}; valid: "
                                  + ", ".join(CostParams.keys()))

    base = {g: {n: _resolve(cfg, g, n, named[g]) for n in names[g]} for g in names}
    variants: dict = {"features": {}, "selectors": {}}

    def add(g, name, plugin, params, source, where, swept=None):
        v = variants[g].get(name)
        if v is None:
            variants[g][name] = _variant(g, name, plugin, params, source, where, swept, checked)
        return name

    combos: dict = {}
    costs: dict = {}
    for point in (points or [{}]):
        chosen = {}
        for g in ("features", "selectors"):
            chosen[g] = []
            for n in names[g]:
                plugin, params, source, where = base[g][n]
                swept = {param: point[path] for path, param in swept_of[g].get(n, [])
                         if path in point}
                if swept:
                    vname = _swept_name(n, swept)
                    add(g, vname, plugin, {**params, **swept}, "sweep",
                        f"[sweep] {', '.join(f'{g}.{n}.{k}' for k in swept)} = "
                        f"{', '.join(value_text(v) for v in swept.values())}", swept)
                else:
                    vname = add(g, n, plugin, params, source, where)
                chosen[g].append((vname, {f"{g}.{n}.{k}": v for k, v in swept.items()}))
        over = {p.split(".")[1]: point[p] for p in cost_paths}
        label = ",".join(f"{k}={value_text(v)}" for k, v in over.items()) if over else ""
        costs.setdefault(label, over)
        cost_sweep = {p: point[p] for p in cost_paths}
        for f, fs in chosen["features"]:
            for s, ss in chosen["selectors"]:
                key = combination_key(f, s, label or None)
                combos.setdefault(key, {"features": f, "selector": s, "costs": label or None,
                                        "sweep": {**fs, **ss, **cost_sweep}})
    info = None
    if points:
        info = {"mode": sweep.get("mode", "product"),
                "parameters": {p: list(v) for p, v in sweep.items() if p != "mode"},
                "points": len(points)}
    return Plan(features=variants["features"], selectors=variants["selectors"], costs=costs,
                combinations=combos, sweep=info)


# --------------------------------------------------------------------------------------
# fitting the feature spaces


def _fit_one(db, plugin, params, exclude_os, progress):
    from toolkit.features import fit_feature_space

    t0 = time.perf_counter()
    try:
        space = fit_feature_space(db, plugin, params, exclude_os=exclude_os, progress=progress)
    except Exception as e:  # noqa: BLE001 - a failed variant is recorded, the rest go on
        return {"ok": False, "error": f"{type(e).__name__}: {e}"}
    return {"ok": True, "space": space, "wall_seconds": time.perf_counter() - t0}


def fit_spaces(db, features: dict, exclude_os, *, jobs: int = 1, progress=None,
               log=print, executor=None) -> tuple[dict, dict]:
    """Fit every feature-space variant once per identity, in parallel (joblib, or the
    workers of a Dask cluster).

    Variants of the same plugin and full parameters share one fit (and the on-disk cache,
    keyed by plugin and parameters, serves later runs). A variant whose fit raises is
    recorded with its error and the others go on.

    Parameters
    ----------
    db : Database
    features : dict of {name: Variant}
    exclude_os : sequence of int
        The held-out test sequences.
    jobs : int
        joblib workers over the distinct fits (1: in this process).
    progress : bool or None
        A progress bar over the variants (None: only on a terminal).
    executor : toolkit.evaluation.executor.Executor, optional
        A distributed one runs two or more distinct fits on its workers (the database,
        images included, sent once); each worker uses its own feature cache.

    Returns
    -------
    spaces : dict of {name: FeatureSpace}
        The variants that fitted.
    info : dict of {name: dict}
        Per variant: ``ok``, ``plugin``, and ``params``, ``version``, ``dim``,
        ``fit_seconds``, ``cache_hit``, ``wall_seconds``, ``same_as`` (the first name of
        the same identity, or None); or ``error``.
    """
    from joblib import Parallel, delayed

    first: dict = {}
    for name, v in features.items():
        first.setdefault(v.identity, name)
    todo = list(first.items())
    exclude = tuple(int(o) for o in exclude_os)
    if executor is not None and executor.distributed and len(todo) > 1:
        shared = executor.share(db)
        outs = executor.map(_fit_one, [(shared, features[n].plugin, features[n].params,
                                        exclude, False) for _, n in todo],
                            failed=lambda e: {"ok": False, "error": e},
                            desc="feature spaces", unit="space", progress=progress)
        it, progress = iter(outs), False  # the executor's bar followed the fits
    else:
        inner = progress if len(todo) == 1 else False
        n_jobs = 1 if len(todo) <= 1 else jobs
        it = Parallel(n_jobs=n_jobs, return_as="generator")(
            delayed(_fit_one)(db, features[n].plugin, features[n].params, exclude, inner)
            for _, n in todo)
    done = {}
    for (ident, name), out in zip(todo, bar(it, total=len(todo), desc="feature spaces",
                                            unit="space",
                                            show=progress if len(todo) > 1 else False)):
        done[ident] = out
        space = out.get("space")
        log(f"  feature space {name}: " + (
            f"FAILED ({out['error']})" if not out["ok"] else
            f"d={space.features.shape[1]}, "
            + ("cached" if space.cache_hit else f"fitted in {space.fit_seconds:.1f} s")))
    spaces, info = {}, {}
    for name, v in features.items():
        out = done[v.identity]
        same = first[v.identity]
        if not out["ok"]:
            info[name] = {"ok": False, "plugin": v.plugin, "error": out["error"]}
            continue
        space = out["space"]
        spaces[name] = space
        info[name] = {"ok": True, "plugin": v.plugin, "params": space.params,
                      "version": space.plugin_version, "dim": int(space.features.shape[1]),
                      "fit_seconds": float(space.fit_seconds),
                      "cache_hit": bool(space.cache_hit),
                      "wall_seconds": float(out["wall_seconds"]),
                      "same_as": None if same == name else same}
        if same != name:
            log(f"  feature space {name}: the same plugin and parameters as {same} (fitted once)")
    return spaces, info


#: At most this many combinations are drawn in the trajectory, frame-strip and scatter
#: figures and tiled in the videos; a sweep's others are in its tables and sweep figures.
ILLUSTRATED = 6


def illustrated(results: dict, metric: str, limit: int = ILLUSTRATED) -> list | None:
    """The combinations the illustrations show when there are more than ``limit``: the
    ``limit`` best by ``metric`` (the report's video metric) among those that have a
    mean, in the results' order; None when all are shown (or nothing ranks them)."""
    keys = [k for k, c in results["combinations"].items() if c["status"] == "ok"]
    if len(keys) <= limit:
        return None
    meta = (results.get("metrics") or {}).get(metric)
    means = results["summary"]["means"]
    have = {k: means.get(k, {}).get(metric, {}).get("mean") for k in keys}
    have = {k: v for k, v in have.items() if v is not None and v == v}
    if not meta or not meta["direction"] or not have:
        return keys[:limit]
    best = sorted(have, key=lambda k: -meta["direction"] * have[k])[:limit]
    return [k for k in keys if k in best]
