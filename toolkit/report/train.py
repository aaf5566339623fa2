"""Reports of a training run (``toolkit train``), rendered from its results file alone.

Metric labels are the results' own (``results["metrics"]``); the two objectives are named
after the objective and the smoothness measure they are. The report says which smoothness
objective was used and why, what the cross-validation folds estimate, and which endpoint of
the trained-vs-default comparison is primary. The videos show held-out test sequences with
the trained and the default parameters beside the recording
(:func:`toolkit.report.videos.train_videos`), rendered from the selections the results store
and the database they were made from.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

from toolkit.files import write_bytes_atomic, write_text_atomic
from toolkit.report.page import fig_png, fmt, html_page, html_table, md_table
from toolkit.report.videos import (
    html_section,
    markdown_section,
    render_or_note,
    train_videos,
)


def label(res, metric: str) -> str:
    """What the report calls ``metric``: its label in the results, or its name."""
    if metric == "lip":
        return f"lip-sync error ({res['objective']})"
    if metric == "smooth":
        return f"smoothness: |log({label(res, 'change_p95_ratio')})|"
    meta = (res.get("metrics") or {}).get(metric)
    return meta["label"] if meta else metric


def objective_text(res) -> list[str]:
    """Which objectives training used, and why the smoothness one cannot be won by freezing."""
    pareto = ("both are objectives: the operating point is the Pareto front's point nearest "
              "the utopia point after normalising each over the front" if res["pareto"] else
              "the operating point is the lowest lip-sync error (ties: the smoother); the "
              "Pareto front is shown, not used")
    return [f"Lip-sync objective: {label(res, 'lip')}; smoothness objective: "
            f"{label(res, 'smooth')}, 0 where the synthesis's 95th percentile frame change "
            "equals its recording's. Its optimum is the recording itself: a frozen mouth "
            "(ratio near 0) scores as badly as a jumpy one (ratio above 1), so the Pareto "
            f"front cannot be won by freezing. {pareto[0].upper()}{pareto[1:]}."]


def cv_text(res) -> list[str]:
    """What the cross-validation folds estimate."""
    s = res.get("cv_summary") or {}
    out = [f"Each fold runs the whole choice rule (grid, refinement, further search, "
           f"operating point) on the other folds' training sequences and scores its choice "
           f"on this fold's, which took no part in choosing. The folds estimate the lip-sync "
           f"error of the training procedure on new sequences of this speaker (trained on "
           f"{len(res['cv']) - 1} of {len(res['cv'])} folds), not the error of the one ratio "
           f"finally chosen on all training sequences; the default parameters are scored on "
           f"the same sequences."]
    if s.get("n"):
        out.append(f"Over all {s['n']} training sequences, each scored by a rule that did not "
                   f"see it: trained {fmt(s['trained_lip'])} against default "
                   f"{fmt(s['default_lip'])} (paired Wilcoxon p = {fmt(s['p_lip'])}); "
                   f"smoothness {fmt(s['trained_smooth'])} against "
                   f"{fmt(s['default_smooth'])} (p = {fmt(s['p_smooth'])}).")
    return out


def test_text(res) -> list[str]:
    """Which endpoint is primary."""
    return [f"Primary endpoint: {label(res, 'lip')}, tested alone (paired Wilcoxon over the "
            f"test sequences, alpha = {fmt(res['config']['metrics']['alpha'])}). The other "
            "metrics are secondary: their p-values are Holm-adjusted together, and "
            "'significant' uses the adjusted value."]


def figures(res) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    figs = {}
    ev = res["evaluations"]
    r = np.array([e["ratio"] for e in ev])
    lip = np.array([e["lip"] for e in ev])
    sm = np.array([e["smooth"] if e["smooth"] is not None else np.nan for e in ev], float)
    tags = np.array([e["tag"] for e in ev])
    # points that differ from the defaults in the weights only (not the further search)
    ratio_only = np.array([all(v == res["default_params"][k] for k, v in e["params"].items()
                               if k not in ("alpha_c", "alpha_t")) for e in ev])

    fig, ax = plt.subplots(figsize=(8, 4))
    sel = ratio_only
    order = np.argsort(r[sel])
    ax.plot(r[sel][order], lip[sel][order], "o-", color="#4c72b0", label=label(res, "lip"))
    ax.set_xscale("log")
    ax.set_xlabel("alpha_c / alpha_t")
    ax.set_ylabel("lip-sync error", color="#4c72b0")
    ax2 = ax.twinx()
    ax2.plot(r[sel][order], sm[sel][order], "s--", color="#dd8452", label=label(res, "smooth"))
    ax2.set_ylabel("smoothness |log change ratio| (0: like the recording)", color="#dd8452")
    ax.axvline(res["chosen"]["ratio"], color="black", ls=":", label="chosen")
    d = res["default_params"]
    ax.axvline(d["alpha_c"] / d["alpha_t"], color="grey", ls="--", lw=0.8, label="default")
    ax.set_title("Objectives on the training sequences against the weight ratio", fontsize=10)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="upper center")
    fig.tight_layout()
    figs["objective"] = (fig_png(fig), "Lip-sync error and smoothness of the training "
                         "re-syntheses against alpha_c / alpha_t (grid and refinement points).")

    fig, ax = plt.subplots(figsize=(6, 4.5))
    for t, m in (("grid", "o"), ("refine", "^"), ("search", "x")):
        s = tags == t
        if s.any():
            ax.scatter(lip[s], sm[s], marker=m, s=30, label=f"{t} evaluations", alpha=0.7)
    front = res["pareto_front"]
    if front:
        ax.plot(lip[front], sm[front], "k-", lw=1, label="Pareto front")
    ax.scatter([res["chosen"]["lip"]], [res["chosen"]["smooth"]], s=180, facecolors="none",
               edgecolors="red", linewidths=2, label="chosen operating point")
    ax.set_xlabel(label(res, "lip") + ", lower is better")
    ax.set_ylabel(label(res, "smooth"))
    ax.set_title("Pareto front on the training sequences", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    rule = ("nearest the utopia point after normalising both objectives over the front"
            if res["pareto"] else "the lowest lip-sync error")
    figs["pareto"] = (fig_png(fig), "All evaluated parameter sets, the Pareto front and the "
                      f"chosen operating point ({rule}).")

    per = res["test"]["per_sequence"]
    seqs = sorted(per["trained"])
    if seqs:
        a = np.array([per["trained"][s]["lip"] for s in seqs])
        b = np.array([per["default"][s]["lip"] for s in seqs])
        fig, ax = plt.subplots(figsize=(5, 4.5))
        ax.scatter(b, a, color="#4c72b0")
        lim = [min(a.min(), b.min()) * 0.95, max(a.max(), b.max()) * 1.05]
        ax.plot(lim, lim, "k--", lw=0.8)
        ax.set_xlabel("default parameters: lip-sync error")
        ax.set_ylabel("trained parameters: lip-sync error")
        ax.set_title("Held-out test sequences (below the diagonal: trained is better)", fontsize=9)
        fig.tight_layout()
        figs["heldout"] = (fig_png(fig), "Per test sequence, the lip-sync error with trained "
                           "against default parameters.")
    return figs


def _tables(res):
    comp = res["test"]["comparison"]
    rows = []
    for m, c in comp.items():
        role = c.get("role", "primary" if m == "lip" else "secondary")
        rows.append([label(res, m), role,
                     f"{fmt(c['trained']['mean'])} [{fmt(c['trained']['ci_low'])}, "
                     f"{fmt(c['trained']['ci_high'])}]",
                     f"{fmt(c['default']['mean'])} [{fmt(c['default']['ci_low'])}, "
                     f"{fmt(c['default']['ci_high'])}]",
                     c["n"], fmt(c["p"]), fmt(c.get("p_holm", c["p"])) if role != "primary"
                     else "(not adjusted)", "yes" if c["significant"] else "no"])
    cv = [[c["fold"], fmt(c["chosen_ratio"]), fmt(c["trained_lip"]), fmt(c["default_lip"]),
           fmt(c.get("trained_smooth")), fmt(c.get("default_smooth")), len(c["sequences"]),
           c.get("evaluations", "")] for c in res["cv"]]
    params = [[k, fmt(res["default_params"][k]), fmt(res["trained_params"][k])]
              for k in res["trained_params"]]
    grid = [[fmt(e["ratio"]), fmt(e["lip"]), fmt(e["smooth"]), fmt(e.get("jumps_per_s")),
             fmt(e.get("mean_run"))]
            for e in sorted((e for e in res["evaluations"] if e["tag"] == "grid"),
                            key=lambda e: e["ratio"])]
    return rows, cv, params, grid


HEAD_TEST = ["metric", "endpoint", "trained mean [95% CI]", "default mean [95% CI]", "n",
             "p (Wilcoxon)", "p (Holm)", "significant"]
HEAD_CV = ["fold", "chosen ratio", "trained error", "default error", "trained smoothness",
           "default smoothness", "sequences", "evaluations"]
HEAD_GRID = ["alpha_c / alpha_t", "lip-sync error", "smoothness", "jumps per second",
             "mean run (frames)"]


def _intro(res):
    c = res["corpus"]
    kind = "SYNTHETIC (built-in procedural speaker)" if c["synthetic"] else "recorded"
    return [f"Corpus: `{c['path']}` ({kind}), {c['samples']} samples, {c['sequences']} sequences.",
            f"Feature space `{res['features_name']}`, selector `{res['selector']}`, objective "
            f"`{res['objective']}`{' + smoothness (Pareto)' if res['pareto'] else ''}.",
            f"{len(res['split']['targets'])} training sequences re-synthesised per evaluation; "
            f"{len(res['split']['test'])} test sequences held out of everything: "
            f"{', '.join(res['split']['test'])}.",
            f"Chosen alpha_c / alpha_t = {fmt(res['chosen']['ratio'])} "
            f"({res['chosen']['tag']} point), {len(res['evaluations'])} evaluations, "
            f"{res['wall_seconds']:.0f} s."]


def render_train_report(res: dict, out_dir, db=None, *, embed: bool = True,
                        db_missing: str = "no database was given to render them from",
                        log=None) -> dict:
    """Write report.html, report.md, figures/train-*.png and videos/train-*.webm.

    Parameters as :func:`toolkit.report.compare.render_report`; returns ``html``, ``md``
    and ``videos``.
    """
    out = Path(out_dir)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    figs = figures(res)
    vids = render_or_note(train_videos, res, db, out, db_missing, log=log)
    for name, (png, _) in figs.items():
        write_bytes_atomic(out / "figures" / f"train-{name}.png", png)
    rows, cv, params, grid = _tables(res)
    md = ["# Training report", ""] + [f"- {x}" for x in _intro(res) + objective_text(res)] + [""]
    md += ["## Held-out test sequences: trained against default parameters", ""]
    md += test_text(res) + ["", md_table(HEAD_TEST, rows), ""]
    md += markdown_section(vids)
    md += ["## Parameters", "", md_table(["parameter", "default", "trained"], params), ""]
    md += ["## Cross-validation over sequence folds (the whole choice rule)", ""]
    md += cv_text(res) + ["", md_table(HEAD_CV, cv), ""]
    md += ["## The ratio grid on the training sequences", "", md_table(HEAD_GRID, grid), ""]
    for name, (_, cap) in figs.items():
        md += [f"![{cap}](figures/train-{name}.png)", "", cap, ""]
    md += ["## Reproduction", "", "```json", json.dumps({"config": res["config"],
           "environment": res["environment"]}, indent=1), "```", ""]
    write_text_atomic(out / "report.md", "\n".join(md))
    e = html.escape

    def paras(lines):
        return "".join(f"<p>{e(x)}</p>" for x in lines)

    body = ["<h1>Training report</h1>",
            "<ul>" + "".join(f"<li>{e(x).replace('`', '')}</li>"
                             for x in _intro(res) + objective_text(res)) + "</ul>",
            "<h2>Held-out test sequences: trained against default parameters</h2>",
            paras(test_text(res)), html_table(HEAD_TEST, rows)]
    body += html_section(vids, embed)
    body += ["<h2>Parameters</h2>", html_table(["parameter", "default", "trained"], params),
             "<h2>Cross-validation over sequence folds (the whole choice rule)</h2>",
             paras(cv_text(res)), html_table(HEAD_CV, cv),
             "<h2>The ratio grid on the training sequences</h2>", html_table(HEAD_GRID, grid)]
    for name, (png, cap) in figs.items():
        body.append(f'<figure><img alt="{name}" src="data:image/png;base64,'
                    f'{base64.b64encode(png).decode()}"><figcaption>{e(cap)}</figcaption></figure>')
    repro = json.dumps({"config": res["config"], "environment": res["environment"]}, indent=1)
    body.append(f"<h2>Reproduction</h2><pre>{e(repro)}</pre>")
    write_text_atomic(out / "report.html", html_page("toolkit training", body))
    return {"html": out / "report.html", "md": out / "report.md", "videos": vids}
