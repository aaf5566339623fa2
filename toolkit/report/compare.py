"""Reports rendered from a results file alone: ``report.html`` (self-contained, figures and
videos embedded) and ``report.md`` (figures beside it in ``figures/``, videos in ``videos/``).

The renderer only lays out what the results file holds: it computes no metric, statistic or
selection (STYLE.md: results are rendered from JSON, never computed inside the renderer).
The metrics, their order, labels and directions are the results' own (``results["metrics"]``).
The videos (:mod:`toolkit.report.videos`) are rendered from the selections the results
store and the database they were made from; without that database the report says so.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

from toolkit.evaluation.results import metric_names
from toolkit.files import write_bytes_atomic, write_text_atomic
from toolkit.report.page import fig_png, fmt, html_page, html_table, md_table
from toolkit.report.sweep import has_variants, sweep_figures, sweep_lines, variant_rows
from toolkit.report.videos import (
    Videos,
    compare_videos,
    html_section,
    markdown_section,
    render_or_note,
)

#: Built-in metrics the terminal table leaves out when no metrics were chosen explicitly
#: (each repeats another column, so the table fits a terminal); the reports show them all.
TERMINAL_OMITS = ("width_rmse", "width_corr", "change_mean_ratio", "change_p95_ratio",
                  "feature_distance", "select_seconds")
VISEME_COLOURS = {
    "silence": "#9e9e9e", "bilabial": "#d62728", "labiodental": "#ff7f0e", "dental": "#8c564b",
    "alveolar": "#bcbd22", "postalveolar": "#e377c2", "velar": "#7f7f7f", "rounded": "#1f77b4",
    "open": "#2ca02c", "spread": "#9467bd", "other": "#17becf",
}


def _ok_combos(res):
    return [k for k, c in res["combinations"].items() if c["status"] == "ok" or c["sequences"]]


def _scored_metrics(res, combos):
    """The results' metrics in their order, those with a mean for some combination."""
    means = res["summary"]["means"]
    return [m for m in metric_names(res) if any(m in means.get(k, {}) for k in combos)]


def _better(direction) -> str:
    return "higher" if direction > 0 else "lower" if direction < 0 else "neither (informational)"


def _not_worse_than_best(res, metric, key):
    """True when ``key`` is not significantly different from the best on ``metric``.

    From the tests against the best (``summary.vs_best``); never where those tests could
    not reach significance at all with this many sequences (the report says so instead).
    """
    vb = (res["summary"].get("vs_best") or {}).get(metric)
    if not vb or not vb["attainable"] or key == vb["best"]:
        return False
    for t in vb["tests"]:
        if t["b"] == key:
            return not t["significant"]
    return False


def _alpha(res) -> str:
    return f"{res['summary']['alpha']:g}"


def legend(res) -> str:
    """What the marks of the summary table mean."""
    return ("* best; ~ not significantly different from the best: a two-sided paired "
            "Wilcoxon signed-rank test of each combination against the best, over the test "
            "sequences, Holm-adjusted over those k - 1 tests of the metric, "
            f"alpha = {_alpha(res)}. Informational metrics have no best; timings are "
            "ranked but not tested.")


def statistics_notes(res) -> list:
    """Sentences on what the statistics cover: the common set of sequences, and metrics
    whose tests against the best cannot reach significance with that many sequences."""
    summ = res["summary"]
    out = []
    common = summ.get("common")
    if common is not None:
        n, of = common["n"], common["of"]
        if not n:
            out.append(f"No test sequence was completed by every combination (of {of}): no "
                       "means, ranks or tests.")
        else:
            out.append(f"Means, intervals, ranks and tests are over the {n} of {of} test "
                       "sequences that every combination completed"
                       + (": " + ", ".join(common["sequences"]) if n < of else "") + ".")
            fewer = [f"{m} ({k})" for m, k in (common.get("per_metric") or {}).items() if k < n]
            if fewer:
                out.append("Fewer where a metric has no value on some sequence for some "
                           "combination (failed, or undefined): " + ", ".join(fewer) + ".")
    groups: dict = {}
    for m, vb in (summ.get("vs_best") or {}).items():
        if not vb["attainable"]:
            groups.setdefault((vb["n_sequences"], vb["n_tests"], vb["sequences_needed"],
                               vb["min_p_holm"]), []).append(m)
    for (n, k1, need, pmin), ms in groups.items():
        out.append(f"Too few test sequences to test against the best: with {n} sequences and "
                   f"{k1} test{'s' if k1 != 1 else ''} against the best, the smallest "
                   f"Holm-adjusted p-value the exact signed-rank test can give is "
                   f"{fmt(pmin)}, not below alpha = {_alpha(res)}; so no difference is "
                   f"marked for {', '.join(ms)}. At least {need} test sequences are needed.")
    return out


# --------------------------------------------------------------------------------------
# figures
# --------------------------------------------------------------------------------------

def figures(res) -> dict:
    """Name -> (PNG bytes, caption) for every figure the results allow."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    figs = {}
    means = res["summary"]["means"]
    combos = [k for k in _ok_combos(res) if means.get(k)]
    feats = sorted({res["combinations"][k]["features"] for k in combos})
    fcol = {f: plt.cm.tab10(i % 10) for i, f in enumerate(feats)}
    sels = sorted({res["combinations"][k]["selector"] for k in combos})
    hatches = {s: h for s, h in zip(sels, ["", "//", "..", "xx", "\\\\", "oo"])}

    # metric bar charts with 95% CIs
    metrics = _scored_metrics(res, combos)
    if metrics and combos:
        # many combinations (a sweep): fewer, wider panels, so the names stay readable
        ncol = 4 if len(combos) <= 8 else 2
        wide = max(4.2, 0.3 * len(combos) + 1.0) if ncol < 4 else 4.2
        nrow = int(np.ceil(len(metrics) / ncol))
        fig, axes = plt.subplots(nrow, ncol, figsize=(wide * ncol, (3.2 if ncol == 4 else 4.4)
                                                     * nrow), squeeze=False)
        for ax, m in zip(axes.flat, metrics):
            ks = [k for k in combos if m in means[k]]
            mu = np.array([means[k][m]["mean"] if means[k][m]["mean"] is not None else np.nan
                           for k in ks], float)
            lo = np.array([means[k][m]["ci_low"] if means[k][m]["ci_low"] is not None else np.nan
                           for k in ks], float)
            hi = np.array([means[k][m]["ci_high"] if means[k][m]["ci_high"] is not None else np.nan
                           for k in ks], float)
            err = np.vstack([np.nan_to_num(mu - lo), np.nan_to_num(hi - mu)])
            x = np.arange(len(ks))
            for i, k in enumerate(ks):
                c = res["combinations"][k]
                ax.bar(x[i], mu[i], color=fcol[c["features"]], hatch=hatches[c["selector"]],
                       edgecolor="black", linewidth=0.5)
            ax.errorbar(x, mu, yerr=err, fmt="none", ecolor="black", capsize=3)
            ax.set_xticks(x, ks, rotation=35 if ncol == 4 else 55, ha="right",
                          fontsize=8 if ncol == 4 else 7, rotation_mode="anchor")
            d = res["metrics"][m]["direction"]
            arrow = " (higher better)" if d > 0 else " (lower better)" if d < 0 else ""
            ax.set_title(res["metrics"][m]["label"] + arrow, fontsize=9)
            ax.tick_params(axis="y", labelsize=8)
        for ax in list(axes.flat)[len(metrics):]:
            ax.axis("off")
        top = 1 - 0.45 / fig.get_figheight()  # room for the title, in inches
        fig.suptitle("Means over the common test sequences with BCa bootstrap 95% confidence "
                     "intervals", fontsize=11, y=1 - 0.12 / fig.get_figheight(), va="top")
        fig.tight_layout(rect=(0, 0, 1, top))
        figs["metrics"] = (fig_png(fig), "Metric means over the test sequences every combination "
                           "completed, with BCa bootstrap 95% confidence intervals (colour: "
                           "feature space, hatching: selector).")
    figs.update(sweep_figures(res))

    ill = res.get("illustrations") or {}
    subset = (f" (the {len(ill['combinations'])} best of {ill['of']} combinations by "
              f"{(res.get('config') or {}).get('report', {}).get('video_metric')})"
              if ill.get("combinations") else "")
    # recorded vs synthesised mouth height
    if ill.get("synthesised_height"):
        fps = ill["fps"]
        rec = np.array(ill["recorded_height"], float)
        fig, ax = plt.subplots(figsize=(12, 3.8))
        rec_fn = np.array(ill.get("recorded_fn") or np.arange(len(rec)), float)
        # a gap in the recording (frames left out at ingest) is a gap in its line
        gap = np.flatnonzero(np.diff(rec_fn) != 1) + 1
        ax.plot(np.insert(rec_fn / fps, gap, np.nan), np.insert(rec, gap, np.nan),
                color="black", lw=2.2, label="recorded")
        for k, h in sorted(ill["synthesised_height"].items()):
            h = np.array(h, float)
            ax.plot(np.arange(len(h)) / fps, h, lw=1.2, label=k)
        ph = ill["phones"]
        change = [0] + [i for i in range(1, len(ph)) if ph[i] != ph[i - 1]]
        at = list(rec_fn) + [rec_fn[-1] + 1]
        spoken = 0
        for a, b in zip(change, change[1:] + [len(ph)]):
            ax.axvline(at[a] / fps, color="#dddddd", lw=0.6, zorder=0)
            if ph[a] not in ("SIL", "SP"):
                # two rows of labels, alternating, so that short phones do not overlap
                ax.text((at[a] + at[b]) / 2 / fps, 1.01 + 0.05 * (spoken % 2), ph[a],
                        ha="center", va="bottom", fontsize=7,
                        transform=ax.get_xaxis_transform())
                spoken += 1
        ax.set_xlabel("time (s)")
        ax.set_ylabel("mouth height (px)")
        ax.set_title(f"Mouth height of test sequence {ill['sequence']}: \"{ill['text']}\"",
                     fontsize=10, pad=26)
        ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.0, 0.5))
        figs["trajectory"] = (fig_png(fig), "Recorded versus synthesised mouth height of one "
                              f"test sequence, with its phones{subset}.")

    # frame strips (the source's Fig. 6)
    strip = ill.get("strip")
    if strip and strip.get("synthesised"):
        import cv2

        def dec(b64):
            arr = np.frombuffer(base64.b64decode(b64), np.uint8)
            return cv2.cvtColor(cv2.imdecode(arr, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)

        rows = [("recorded", dec(strip["recorded"]), None)]
        rows += [(k, dec(v["png"]), v["sources"]) for k, v in sorted(strip["synthesised"].items())]
        n = len(strip["phones"])
        h, w = rows[0][1].shape[:2]
        fig, axes = plt.subplots(len(rows), 1, figsize=(min(18, 1.05 * n), 1.35 * len(rows) + 0.4),
                                 squeeze=False)
        for ax, (label, img, src) in zip(axes[:, 0], rows):
            ax.imshow(img, interpolation="nearest")
            ax.set_yticks([])
            ax.set_ylabel(label, rotation=0, ha="right", va="center", fontsize=8)
            ax.set_xticks([(i + 0.5) * w / n for i in range(n)])
            if src is None:
                ax.set_xticklabels([f"{p}\n{strip['first_frame'] + i}"
                                    for i, p in enumerate(strip["phones"])], fontsize=7)
                ax.xaxis.tick_top()
            else:
                ax.set_xticklabels(src, fontsize=5.5, rotation=30)
        fig.suptitle(f"Frames {strip['first_frame']}-{strip['first_frame'] + n - 1} of "
                     f"{ill['sequence']}: phone and frame above, source sequence:frame of each "
                     "selected sample below", fontsize=9)
        fig.tight_layout()
        figs["strips"] = (fig_png(fig), f"Recorded and synthesised mouths, frame by frame{subset}.")

    # embedding scatter (the source's Fig. 3)
    sc = ill.get("scatter") or {}
    if sc:
        ncol = min(4, len(sc))
        nrow = int(np.ceil(len(sc) / ncol))
        fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 4.6 * nrow), squeeze=False)
        for ax in list(axes.flat)[len(sc):]:
            ax.axis("off")
        for ax, (fname, d) in zip(axes.flat, sorted(sc.items())):
            vis = np.array(d["viseme"])
            x, y = np.array(d["x"], float), np.array(d["y"], float)
            for v, col in VISEME_COLOURS.items():
                sel = vis == v
                if sel.any():
                    ax.scatter(x[sel], y[sel], s=4, color=col, label=v, alpha=0.6, linewidths=0)
            ax.set_title(f"{fname}: first two coordinates", fontsize=10)
            ax.set_xlabel(d["columns"][0] if d.get("columns") else "1")
            ax.set_ylabel(d["columns"][1] if d.get("columns") else "2")
        list(axes.flat)[len(sc) - 1].legend(fontsize=7, markerscale=3, loc="center left",
                                            bbox_to_anchor=(1, 0.5))
        fig.tight_layout()
        figs["scatter"] = (fig_png(fig), ("Every feature space's" if not subset else
                                          "The feature spaces'") + " first two coordinates, one "
                           f"point per sample, coloured by viseme class{subset}.")

    # cost breakdown per combination
    costs = {k: res["combinations"][k]["cost"] for k in combos if res["combinations"][k]["cost"]}
    if costs:
        ks = sorted(costs)
        # each combination's own cost setting where a sweep varies it
        cp = {k: res["combinations"][k].get("cost_params") or res["cost_params"] for k in ks}
        tc = np.array([cp[k]["alpha_t"] * costs[k]["tc"] for k in ks])
        g = np.array([cp[k]["alpha_c"] * costs[k]["g"] for k in ks])
        f = np.array([cp[k]["alpha_c"] * costs[k]["f"] for k in ks])
        fig, ax = plt.subplots(figsize=(max(5, 1.1 * len(ks) + 2), 3.8))
        x = np.arange(len(ks))
        ax.bar(x, tc, label="alpha_t * TC (target)", color="#4c72b0")
        ax.bar(x, g, bottom=tc, label="alpha_c * g (skips and jumps)", color="#dd8452")
        ax.bar(x, f, bottom=tc + g, label="alpha_c * f (feature step)", color="#55a868")
        ax.set_xticks(x, ks, rotation=30, ha="right", fontsize=8)
        ax.set_ylabel("mean cost per frame")
        ax.set_title("Where the cost goes (f is in each space's own units)", fontsize=10)
        ax.legend(fontsize=8)
        fig.tight_layout()
        figs["costs"] = (fig_png(fig), "Mean cost per frame of the selected paths, split into "
                         "target cost, skip/jump penalty and feature step.")

    # runtimes
    fi = {k: v for k, v in res["features"].items() if v.get("ok")}
    if fi or combos:
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
        names = sorted(fi)
        axes[0].bar(names, [fi[n]["fit_seconds"] for n in names], color=[fcol.get(n) for n in names])
        axes[0].set_ylabel("fit time (s)")
        axes[0].set_title("Feature-space fit (first fit; cached after)", fontsize=10)
        ks = [k for k in combos if "rtf" in means[k]]
        rtf = [means[k]["rtf"]["mean"] or 0 for k in ks]
        axes[1].bar(ks, rtf, color=[fcol[res["combinations"][k]["features"]] for k in ks])
        positive = [v for v in rtf if v > 0]
        if positive and max(positive) > 20 * min(positive):
            axes[1].set_yscale("log")  # only over a wide range: log bars hide ratios
        axes[1].set_ylabel("real-time factor")
        axes[1].set_title("Selection speed: seconds of speech per second", fontsize=10)
        axes[1].tick_params(axis="x", rotation=30, labelsize=8)
        fig.tight_layout()
        figs["runtimes"] = (fig_png(fig), "Fit times of the feature spaces and real-time factors "
                            "of the selections.")
    return figs


# --------------------------------------------------------------------------------------
# tables
# --------------------------------------------------------------------------------------
def summary_rows(res, metrics=None):
    """(header, rows) of the summary table: the mean per combination and metric.

    The best value per metric carries ``*``; ``~`` marks values not significantly different
    from the best (:func:`legend`).
    """
    means = res["summary"]["means"]
    combos = [k for k in _ok_combos(res) if means.get(k)]
    metrics = metrics or _scored_metrics(res, combos)
    header = ["combination"] + metrics
    rows = []
    for k in combos:
        rows.append([k] + [_mean_cell(res, means[k], m, k) for m in metrics])
    return header, rows


def _mean_cell(res, means: dict, metric: str, key: str) -> str:
    """A table cell: the mean of ``metric`` for combination ``key`` (``n/a`` where it has
    none), ``*`` on the best and ``~`` where not significantly different from it."""
    v = means.get(metric)
    if v is None:
        return "n/a"
    cell = fmt(v["mean"])
    if res["summary"]["best"].get(metric) == key:
        return cell + " *"
    if _not_worse_than_best(res, metric, key):
        return cell + " ~"
    return cell


def terminal_metrics(res) -> list:
    """The columns of the terminal table: the chosen metrics, or all but TERMINAL_OMITS."""
    means = res["summary"]["means"]
    combos = [k for k in _ok_combos(res) if means.get(k)]
    shown = _scored_metrics(res, combos)
    if (res.get("config") or {}).get("metrics", {}).get("names"):
        return shown
    return [m for m in shown if m not in TERMINAL_OMITS]


def terminal_table(res) -> str:
    header, rows = summary_rows(res, terminal_metrics(res))
    widths = [max(len(str(r[i])) for r in [header] + rows) for i in range(len(header))]
    lines = ["  ".join(str(c).ljust(w) for c, w in zip(header, widths))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(str(c).ljust(w) for c, w in zip(r, widths)) for r in rows]
    failed = [(k, c["error"]) for k, c in res["combinations"].items() if c["status"] != "ok"]
    for k, e in failed:
        lines.append(f"FAILED {k}: {e}")
    for k, seq, metric, e in failed_metrics(res):
        lines.append(f"FAILED metric {metric} on {k} {seq}: {e}")
    lines.append("* best   ~ not significantly different from the best (paired Wilcoxon "
                 f"against the best, Holm over the k-1 tests, alpha={_alpha(res)})")
    lines += statistics_notes(res)
    return "\n".join(lines)


def failed_metrics(res) -> list:
    """(combination, sequence, metric, error) of every metric that raised on a sequence."""
    return [[k, seq, metric, e] for k, c in res["combinations"].items()
            for seq, m in c["sequences"].items()
            for metric, e in (m.get("failed_metrics") or {}).items()]


def metric_rows(res):
    """(header, rows) of the table of metrics: what each one is and where it comes from."""
    header = ["metric", "label", "better", "needs", "plugin", "version"]
    rows = [[name, meta["label"], _better(meta["direction"]),
             ", ".join(meta.get("needs") or []) or "-", meta.get("plugin") or "n/a",
             meta.get("version") or "n/a"]
            for name, meta in (res.get("metrics") or {}).items()]
    return header, rows


def better_row(res, metrics) -> list:
    """The row under a table's header that says which way each metric is better."""
    arrow = {1: "higher", -1: "lower"}
    return ["(better)"] + [arrow.get(res["metrics"].get(m, {}).get("direction", 0), "-")
                           for m in metrics]


def ci_rows(res):
    """(header, rows) of the interval table: one row per metric, one column per combination,
    with the number of sequences the statistics of that metric are over."""
    means = res["summary"]["means"]
    combos = [k for k in _ok_combos(res) if means.get(k)]
    header = ["metric", "n"] + combos
    rows = []
    for m in _scored_metrics(res, combos):
        ns = {means[k][m]["n"] for k in combos if m in means[k]}
        rows.append([m, ", ".join(str(n) for n in sorted(ns))]
                    + [_ci_cell(means[k].get(m)) for k in combos])
    return header, rows


def _ci_cell(v):
    if v is None:
        return "n/a"
    if v["ci_low"] is None:
        return fmt(v["mean"])
    return f"{fmt(v['mean'])} [{fmt(v['ci_low'])}, {fmt(v['ci_high'])}]"


VS_BEST_HEAD = ["metric", "best", "other", "n", "non-zero", "median best - other", "p",
                "p (Holm)", "significant", "can reach alpha"]
PAIRS_HEAD = ["metric", "a", "b", "n", "non-zero", "median a - b", "p",
              "p (Holm, all pairs)", "significant"]
FAILED_METRICS_HEAD = ["combination", "sequence", "metric", "error"]
VARIANTS_TEXT = ("The feature spaces, selectors and cost settings the combinations are named "
                 "after: each name's plugin and the parameters it was given (the plugin's "
                 "defaults for the rest). The same plugin and parameters under two names are "
                 "fitted and selected once.")
VS_BEST_TEXT = ("Each combination against the best one, per metric: two-sided paired Wilcoxon "
                "signed-rank test over the test sequences (n pairs; zero differences are "
                "dropped, so the test uses the non-zero ones), Holm-adjusted over the k - 1 "
                "tests of the metric. These give the marks of the summary. \"can reach "
                "alpha\": whether that many non-zero differences could give a significant "
                "result at all.")
PAIRS_TEXT = ("Supplementary: every two combinations, Holm-adjusted over all pairs of a metric "
              "(a stricter correction than the tests against the best, which alone give the "
              "marks). A metric in each feature space's own units is paired only within a "
              "feature space.")


def _fps(fps) -> str:
    """A frame rate, or the several of pooled speakers."""
    return ", ".join(f"{x:g}" for x in fps) if isinstance(fps, list) else f"{fps:g}"


def _yes(v) -> str:
    return "yes" if v else "no"


def _sections(res):
    """The report's text content, as plain strings and tables for both renderers."""
    corpus = res["corpus"]
    synthetic = "SYNTHETIC: the built-in procedural speaker" if corpus["synthetic"] else "recorded"
    intro = [
        f"Corpus: `{corpus['path']}` ({synthetic}), {corpus['samples']} samples, "
        f"{corpus['sequences']} sequences at {_fps(corpus['fps'])} fps, content hash "
        f"`{corpus['content_hash'][:16]}`.",
        f"Test sequences ({len(res['split']['test'])}, held out of the candidates and of every "
        f"feature fit): {', '.join(res['split']['test'])}.",
        "Cost parameters: " + ", ".join(f"{k}={v}" for k, v in res["cost_params"].items())
        + (" (the swept ones as each combination's name says)." if (res.get("variants") or {})
           .get("costs") else "."),
    ] + sweep_lines(res)
    if res.get("allow_own"):
        intro.append("**Sanity run: each test sequence's own frames were allowed as candidates.**")
    vs_best = []
    for m, vb in (res["summary"].get("vs_best") or {}).items():
        for t in vb["tests"]:
            vs_best.append([m, t["a"], t["b"], t["n"], t.get("n_nonzero", "n/a"),
                            fmt(t["median_diff"]), fmt(t["p"]), fmt(t["p_holm"]),
                            _yes(t["significant"]), _yes(t.get("attainable", True))])
    pairs = [[m, t["a"], t["b"], t["n"], t.get("n_nonzero", "n/a"), fmt(t["median_diff"]),
              fmt(t["p"]), fmt(t["p_holm"]), _yes(t["significant"])]
             for m, ts in res["summary"]["tests"].items() for t in ts]
    failed = [[k, c["error"]] for k, c in res["combinations"].items() if c["status"] != "ok"]
    header, rows = summary_rows(res)
    if res.get("speakers"):
        intro.append(f"{len(res['speakers'])} speakers pooled: " + "; ".join(
            f"{n} (`{sp['corpus']['path']}`, {len(sp['split']['test'])} test sequences)"
            for n, sp in res["speakers"].items()) + ". Each has its own split and feature fits; "
            "the pooled statistics take the speaker as a block (intervals resample within "
            "speakers, paired tests rank within speakers).")
    return {"intro": intro, "summary": (header, [better_row(res, header[1:])] + rows),
            "variants": variant_rows(res) if has_variants(res) else None,
            "notes": statistics_notes(res), "ci": ci_rows(res), "vs_best": vs_best,
            "pairs": pairs, "failed": failed, "speakers": speaker_rows(res, header[1:])}


SPEAKERS_TEXT = ("Each speaker alone: the mean over that speaker's test sequences, the best "
                 "of the speaker marked * and those not significantly different from it ~ "
                 "(tests within the speaker).")


def speaker_rows(res, metrics):
    """(header, rows) of the per-speaker table of pooled results (None for one database)."""
    if not res.get("speakers"):
        return None
    header = ["speaker", "combination"] + list(metrics)
    rows = []
    for name, sp in res["speakers"].items():
        summ = sp["summary"]
        one = {"summary": summ, "combinations": res["combinations"]}
        for k in res["combinations"]:
            means = summ["means"].get(k) or {}
            if not means:
                continue
            rows.append([name, k] + [_mean_cell(one, means, m, k) for m in metrics])
    return header, rows


def render_markdown(res, fig_names: dict, vids: Videos | None = None) -> str:
    sec = _sections(res)
    md = ["# Comparison report", ""] + [f"- {x}" for x in sec["intro"]] + [""]
    md += ["## Summary", "", legend(res).replace("* best", "`*` best").replace(
        "; ~ not", "; `~` not"), ""] + [f"{x}" for x in sec["notes"]] + [""]
    md += [md_table(*sec["summary"]), ""]
    if sec["variants"]:
        md += ["## Variants", "", VARIANTS_TEXT, "", md_table(*sec["variants"]), ""]
    if sec["speakers"]:
        md += ["## Per speaker", "", SPEAKERS_TEXT, "", md_table(*sec["speakers"]), ""]
    if vids is not None:
        md += markdown_section(vids)
    md += ["## Means with BCa bootstrap 95% confidence intervals", "",
           "Resampling the test sequences (one value per sequence).", "",
           md_table(*sec["ci"]), ""]
    md += ["## Metrics", "", md_table(*metric_rows(res)), ""]
    for name, (fname, caption) in fig_names.items():
        md += [f"## {caption.split(':')[0].split(',')[0]}", "", f"![{caption}](figures/{fname})",
               "", caption, ""]
    if sec["vs_best"]:
        md += ["## Tests against the best", "", VS_BEST_TEXT, "",
               md_table(VS_BEST_HEAD, sec["vs_best"]), ""]
    if sec["pairs"]:
        md += ["## All pairs (supplementary)", "", PAIRS_TEXT, "",
               md_table(PAIRS_HEAD, sec["pairs"]), ""]
    if sec["failed"]:
        md += ["## Failed combinations", "", md_table(["combination", "error"], sec["failed"]), ""]
    if failed_metrics(res):
        md += ["## Failed metrics", "", md_table(FAILED_METRICS_HEAD, failed_metrics(res)), ""]
    md += ["## Reproduction", "", "```json", json.dumps({"config": res["config"],
           "environment": res["environment"], "plugins": res["plugins"],
           "metrics": res.get("metrics")}, indent=1), "```", ""]
    return "\n".join(md)


def render_html(res, figs: dict, vids: Videos | None = None, embed: bool = True) -> str:
    sec = _sections(res)
    e = html.escape

    def md_inline(s):
        s = e(s)
        parts = s.split("`")
        s = "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))
        parts = s.split("**")
        return "".join(f"<b>{p}</b>" if i % 2 else p for i, p in enumerate(parts))

    marks = e(legend(res)).replace("* best", "&#9733; best", 1).replace(
        "; ~ not", "; &asymp; not", 1)
    body = ["<h1>Comparison report</h1>",
            "<ul>" + "".join(f"<li>{md_inline(x)}</li>" for x in sec["intro"]) + "</ul>",
            "<h2>Summary</h2>", f"<p>{marks}</p>"]
    body += [f'<p class="note">{e(x)}</p>' for x in sec["notes"]]
    body += [html_table(*sec["summary"], "summary")]
    if sec["variants"]:
        body += ["<h2>Variants</h2>", f'<p class="note">{e(VARIANTS_TEXT)}</p>',
                 html_table(*sec["variants"])]
    if sec["speakers"]:
        body += ["<h2>Per speaker</h2>", f'<p class="note">{e(SPEAKERS_TEXT)}</p>',
                 html_table(*sec["speakers"])]
    if vids is not None:
        body += html_section(vids, embed)
    body += ["<h2>Means with BCa bootstrap 95% confidence intervals</h2>",
             '<p class="note">Resampling the test sequences (one value per sequence).</p>',
             html_table(*sec["ci"]), "<h2>Metrics</h2>", html_table(*metric_rows(res))]
    for name, (png, caption) in figs.items():
        b64 = base64.b64encode(png).decode("ascii")
        body += [f'<figure><img alt="{e(name)}" src="data:image/png;base64,{b64}">'
                 f"<figcaption>{e(caption)}</figcaption></figure>"]
    if sec["vs_best"]:
        body += ["<h2>Tests against the best</h2>", f'<p class="note">{e(VS_BEST_TEXT)}</p>',
                 html_table(VS_BEST_HEAD, sec["vs_best"])]
    if sec["pairs"]:
        body += ["<h2>All pairs (supplementary)</h2>", f'<p class="note">{e(PAIRS_TEXT)}</p>',
                 f"<details><summary>{len(sec['pairs'])} paired tests</summary>"
                 + html_table(PAIRS_HEAD, sec["pairs"]) + "</details>"]
    if sec["failed"]:
        body += ["<h2>Failed combinations</h2>",
                 html_table(["combination", "error"], sec["failed"])]
    if failed_metrics(res):
        body += ["<h2>Failed metrics</h2>", html_table(FAILED_METRICS_HEAD, failed_metrics(res))]
    repro = json.dumps({"config": res["config"], "environment": res["environment"],
                        "plugins": res["plugins"], "metrics": res.get("metrics"),
                        "corpus": res["corpus"]}, indent=1)
    body += ["<h2>Reproduction</h2>", f"<pre>{e(repro)}</pre>"]
    return html_page("toolkit comparison", body)


def render_report(res: dict, out_dir, db=None, *, embed: bool = True,
                  db_missing: str = "no database was given to render them from",
                  log=None) -> dict:
    """Write report.html, report.md, figures/*.png and videos/*.webm into ``out_dir``.

    Parameters
    ----------
    res : dict
        A compare run's results.
    out_dir : str or Path
    db : Database, optional
        The database the results were made from (checked by content hash by the caller,
        see :func:`toolkit.report.videos.results_database`); without it the report has no
        videos and says why (``db_missing``).
    embed : bool
        Embed the videos in report.html as data URIs (else it links ``videos/``).
    log : callable, optional
        Told about every video written.

    Returns
    -------
    dict
        ``html``, ``md`` (paths) and ``videos`` (:class:`toolkit.report.videos.Videos`).
    """
    out = Path(out_dir)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    figs = figures(res)
    names = {}
    for name, (png, caption) in figs.items():
        write_bytes_atomic(out / "figures" / f"{name}.png", png)
        names[name] = (f"{name}.png", caption)
    vids = render_or_note(compare_videos, res, db, out, db_missing, log=log)
    write_text_atomic(out / "report.md", render_markdown(res, names, vids))
    write_text_atomic(out / "report.html", render_html(res, figs, vids, embed))
    return {"html": out / "report.html", "md": out / "report.md", "videos": vids}
