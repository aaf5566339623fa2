"""The report's part for variants and sweeps: the table of variants and one figure per swept
parameter, laid out from the results alone.

A sweep figure has one panel per ranked metric: the mean of every swept combination over
the common test sequences, with its BCa 95% interval, against the values of the parameter
(evenly spaced, in the order swept), one line per setting of the other swept parameters
(and selector). The best combination of the metric is a star; a filled point is not
significantly different from the best and an open one is (the tests against the best of
``summary.vs_best``: paired Wilcoxon, Holm over the k - 1 tests). Combinations outside the
sweep (a plugin compared beside it) are dashed horizontal lines.
"""

from __future__ import annotations

import re

from toolkit.evaluation.variants import value_text
from toolkit.report.page import fig_png, fmt

#: Most reference lines (combinations outside the sweep) a panel draws, and their styles.
MAX_REFERENCES = 3
REF_STYLES = [(0, (5, 2)), (0, (1, 1.5)), (0, (7, 2, 1, 2))]


def _short(path: str) -> str:
    return path.split(".")[-1]


def _significant(res, metric, key):
    """True / False: (not) significantly different from the best; None: no test (the
    best itself, a timing, or too few sequences to reach alpha)."""
    vb = (res["summary"].get("vs_best") or {}).get(metric)
    if not vb or not vb["attainable"] or key == vb["best"]:
        return None
    for t in vb["tests"]:
        if t["b"] == key:
            return bool(t["significant"])
    return None


def variant_rows(res):
    """(header, rows) of the table of variants: name, kind, plugin, parameters, and how it
    was fitted (the same parameters as another name: fitted once)."""
    var = res.get("variants") or {}
    header = ["name", "kind", "plugin", "parameters", "defined by", "fit"]
    rows = []
    for group, kind in (("features", "feature space"), ("selectors", "selector")):
        for name, v in (var.get(group) or {}).items():
            params = ", ".join(f"{k}={value_text(x)}" for k, x in v["params"].items()) or "defaults"
            note = ""
            if group == "features":
                fi = (res.get("features") or {}).get(name, {})
                if not fi.get("ok", True):
                    note = f"FAILED: {fi.get('error')}"
                elif fi.get("same_as"):
                    note = f"same plugin and parameters as {fi['same_as']}: fitted once"
                elif fi:
                    note = "cached" if fi.get("cache_hit") else \
                        f"fitted in {fmt(float(fi.get('fit_seconds', 0.0)))} s"
            by = {"plugin": "plugin", "variant": f"[{group}.variants.{name}]",
                  "sweep": "[sweep]"}.get(v["source"], v["source"])
            rows.append([name, kind, v["plugin"], params, by, note])
    for label, over in (var.get("costs") or {}).items():
        rows.append([label, "cost setting", "[costs]",
                     ", ".join(f"{k}={value_text(x)}" for k, x in over.items()), "[sweep]", ""])
    return header, rows


def has_variants(res) -> bool:
    """Whether the table of variants says more than the plugin names: a named variant, a
    sweep, or parameters."""
    var = res.get("variants") or {}
    return bool(var.get("costs")) or any(
        v["source"] != "plugin" or v["params"]
        for g in ("features", "selectors") for v in (var.get(g) or {}).values())


def sweep_lines(res) -> list:
    """Sentences on the sweep: its parameters, mode and size."""
    sw = res.get("sweep")
    if not sw:
        return []
    params = "; ".join(f"{p} = {', '.join(value_text(v) for v in vals)}"
                       for p, vals in sw["parameters"].items())
    how = "every combination" if sw["mode"] == "product" else "the i-th values together"
    return [f"Sweep ({sw['mode']}: {how}): {params}. {sw['points']} points, "
            f"{len(sw['combinations'])} combinations, one split."]


def sweep_figures(res) -> dict:
    """Figure name -> (PNG bytes, caption): one figure per swept parameter."""
    sw = res.get("sweep")
    if not sw:
        return {}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    summ = res["summary"]
    means = summ["means"]
    assign = sw["combinations"]
    combos = res["combinations"]
    metrics = [m for m in res["metrics"] if m in summ.get("best", {})]
    if not metrics:
        return {}
    alpha = summ["alpha"]
    figs = {}
    for pi, (path, values) in enumerate(sw["parameters"].items()):
        members = [k for k in assign if path in assign[k] and means.get(k)]
        if not members:
            continue
        others = [p for p in sw["parameters"] if p != path]
        sels = sorted({combos[k]["selector"] for k in members})
        fvar = (res.get("variants") or {}).get("features") or {}

        def base(k):  # a swept variant's plugin-or-variant name, else its own name
            f = combos[k]["features"]
            return f.split("[")[0] if (fvar.get(f) or {}).get("source") == "sweep" else f

        bases = sorted({base(k) for k in members})

        def group_of(k):  # the colour: the other swept values (and feature space)
            parts = [base(k)] if len(bases) > 1 else []
            parts += [f"{_short(p)}={value_text(assign[k][p])}" for p in others if p in assign[k]]
            return ", ".join(parts)

        # a line per colour group and selector (the selector: line style and marker)
        series: dict = {}
        for k in members:
            series.setdefault((group_of(k), combos[k]["selector"]), []).append(k)
        groups = list(dict.fromkeys(g for g, _ in series))
        ng = len(groups)
        gcol = {g: plt.cm.viridis(0.9 * i / max(1, ng - 1)) if ng > 1 else plt.cm.tab10(0)
                for i, g in enumerate(groups)}
        sstyle = {s: st for s, st in zip(sels, [("-", "o"), ("--", "s"), (":", "^"),
                                                ("-.", "D"), ("-", "v"), ("--", "P")])}
        refs = [k for k in assign if k not in members and means.get(k)][:MAX_REFERENCES]
        x_of = {value_text(v): i for i, v in enumerate(values)}
        ns = len(series)
        width = 0.6 if ns > 1 else 0.0
        offs = {s: (i - (ns - 1) / 2) * (width / max(1, ns - 1) if ns > 1 else 0)
                for i, s in enumerate(series)}
        ncol = min(4, len(metrics))
        nrow = int(np.ceil(len(metrics) / ncol))
        fig, axes = plt.subplots(nrow, ncol, figsize=(4.3 * ncol, 3.3 * nrow), squeeze=False)
        for ax, m in zip(axes.flat, metrics):
            meta = res["metrics"][m]
            best = summ["best"].get(m)
            vb = (summ.get("vs_best") or {}).get(m)
            for s, ks in series.items():
                pts = []
                for k in ks:
                    v = means[k].get(m)
                    if v is None or v["mean"] is None:
                        continue
                    pts.append((x_of[value_text(assign[k][path])] + offs[s], v, k))
                pts.sort(key=lambda t: t[0])
                if not pts:
                    continue
                x = np.array([p[0] for p in pts])
                mu = np.array([p[1]["mean"] for p in pts], float)
                lo = np.array([p[1]["ci_low"] if p[1]["ci_low"] is not None else np.nan
                               for p in pts], float)
                hi = np.array([p[1]["ci_high"] if p[1]["ci_high"] is not None else np.nan
                               for p in pts], float)
                col = gcol[s[0]]
                ls, mk = sstyle[s[1]]
                ax.errorbar(x, mu, yerr=np.vstack([np.nan_to_num(mu - lo),
                                                   np.nan_to_num(hi - mu)]),
                            color=col, lw=1.2, ls=ls, capsize=2.5, zorder=2)
                for xi, mi, (_, _, k) in zip(x, mu, pts):
                    sig = _significant(res, m, k)
                    ax.plot(xi, mi, mk, ms=5.5, color=col, zorder=3,
                            markerfacecolor="white" if sig else col)
                    if k == best:
                        ax.plot(xi, mi, "*", ms=17, color="#f2b01e", markeredgecolor="black",
                                markeredgewidth=0.8, zorder=4)
            for j, k in enumerate(refs):
                v = means[k].get(m)
                if v is None or v["mean"] is None:
                    continue
                ax.axhline(v["mean"], color="0.35" if k == best else "0.55", lw=1.1,
                           ls=REF_STYLES[j], zorder=1)
            ax.set_xticks(range(len(values)), [value_text(v) for v in values], fontsize=8)
            ax.set_xlim(-0.5, len(values) - 0.5)
            ax.set_xlabel(_short(path), fontsize=8)
            d = meta["direction"]
            arrow = " (higher better)" if d > 0 else " (lower better)" if d < 0 else ""
            note = ""
            if "timing" in meta["needs"]:
                note = "\nnot tested (a timing)"
            elif vb and not vb["attainable"]:
                note = f"\ntoo few sequences to reach alpha={alpha:g}"
            elif best not in members and best is not None:
                note = f"\nbest: {best}" + (" (a line)" if best in refs else "")
            ax.set_title(meta["label"] + arrow + note, fontsize=8.5)
            ax.tick_params(axis="y", labelsize=7.5)
            ax.grid(axis="y", color="0.92", lw=0.6, zorder=0)
        for ax in list(axes.flat)[len(metrics):]:
            ax.axis("off")
        from matplotlib.lines import Line2D

        handles = [Line2D([], [], color=gcol[g], lw=2.5, label=g) for g in groups if g]
        if len(sels) > 1 or not any(groups):
            handles += [Line2D([], [], color="0.2", ls=sstyle[s][0], marker=sstyle[s][1],
                               lw=1.2, label=f"selector {s}") for s in sels]
        handles += [Line2D([], [], color="black", marker="*", ms=12, lw=0,
                           markerfacecolor="#f2b01e", label="best of the metric"),
                    Line2D([], [], color="0.3", marker="o", lw=0, label="not significantly "
                           "different from the best"),
                    Line2D([], [], color="0.3", marker="o", lw=0, markerfacecolor="white",
                           label="significantly different from the best")]
        handles += [Line2D([], [], color="0.5", ls=REF_STYLES[j], lw=1.1,
                           label=f"{k} (outside the sweep)") for j, k in enumerate(refs)]
        what = (["feature space"] if len(bases) > 1 else []) + [_short(p) for p in others] \
            + (["selector"] if len(sels) > 1 else [])
        title = f"Sweep of {path}" + (f" (lines: {', '.join(what)})" if what else "")
        fig.suptitle(title, fontsize=11)
        fig.tight_layout(rect=(0, 0, 1, 0.97))
        fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.0),
                   ncol=min(4, len(handles)), fontsize=8, frameon=False)
        name = "sweep-" + re.sub(r"[^A-Za-z0-9._-]", "_", path)
        figs[name] = (fig_png(fig), f"Sweep of {path}: every ranked metric's mean over the "
                      "common test sequences with its BCa bootstrap 95% confidence interval, "
                      f"against the values of {_short(path)}"
                      + (f", one line per {', '.join(what)}" if what else "")
                      + (f"; dashed: up to {MAX_REFERENCES} combinations without this "
                         "parameter, as reference lines" if refs else "")
                      + ". Star: the best combination of the metric; filled: not "
                      "significantly different from the best, open: significantly different "
                      "(two-sided paired Wilcoxon signed-rank test against the best, Holm over "
                      f"the k - 1 tests, alpha = {alpha:g}); no open points where the tests "
                      "cannot reach alpha or for timings (not tested).")
    return figs
