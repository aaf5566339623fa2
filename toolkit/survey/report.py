"""The survey report: ``results.json`` rendered as ``report.md`` and a self-contained
``report.html`` with one figure (``figures/survey.png``). Nothing is computed here."""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

from toolkit.evaluation.results import clean_json
from toolkit.files import write_bytes_atomic, write_text_atomic
from toolkit.report.page import fig_png, html_page, html_table, md_table


def _f(v, digits=3):
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return "n/a" if v != v else f"{v:.{digits}g}"
    return str(v)


def _ci(e, digits=3):
    return f"{_f(e['ci_low'], digits)} .. {_f(e['ci_high'], digits)}"


def _pct(v):
    return "n/a" if v is None or v != v else f"{100 * v:.0f} %"


def sections(res: dict) -> list[tuple[str, list, list[list], str]]:
    """The report's tables: (title, header, rows, note) per table."""
    out = []
    r = res["raters"]
    out.append(("Raters", ["raters", "started", "finished", "failed attention checks",
                           "no check answered", "kept"],
                [[r["total"], r["started"], r["finished"], r["failed_attention"],
                  r["no_check_answered"], r["kept"]]],
                f"A rater is kept when it answered at least one attention check and passed at "
                f"least {_pct(r['min_check_pass'])} of those it answered; the answers of "
                f"excluded raters are not used. {res['answers']['used']} of "
                f"{res['answers']['total']} answers used (check answers never are); median "
                f"{_f(res['answers']['median_seconds'])} s from showing a stimulus to its "
                f"answer."))
    level = f"{100 * (1 - res['params']['alpha']):.0f} %"
    if res["design"] == "turing":
        t = res["turing"]
        rows = []
        for c, e in t["conditions"].items():
            ind = e.get("indistinguishable")
            rows.append([c, e["n"], e["judged_real"], _f(e["proportion"]), _ci(e),
                         _f(e.get("p_value_vs_recorded")) if c != "recorded" else "(reference)",
                         f"{ind['sentences']} / {ind['of']} ({_pct(ind['share'])})"
                         if ind else ""])
        out.append(("Judged a recording", ["condition", "answers", "judged a recording",
                                           "proportion", f"{level} Wilson interval",
                                           "p (exact binomial vs recorded)",
                                           "sentences indistinguishable"], rows,
                    f"The binomial test compares each combination's count with the "
                    f"recordings' own proportion ({_f(t['reference_rate'])}), taken as known. "
                    f"Indistinguishable: {t['indistinguishable_definition']}."))
        conds = list(t["conditions"])
        rows = [[s] + [f"{d[c]['judged_real']} / {d[c]['n']}" if c in d else "" for c in conds]
                for s, d in t["sentences"].items()]
        out.append(("Per sentence (judged a recording / answers)", ["sentence"] + conds, rows,
                    ""))
    elif res["design"] == "mos":
        for key, per in res["mos"].items():
            q = next(x for x in res["survey"]["questions"] if x["key"] == key)
            rows = [[c, e["n"], _f(e["mean"]), _ci(e)] + [e["counts"][str(v)]
                                                           for v, _ in q["choices"]]
                    for c, e in per.items()]
            out.append((f"Mean opinion score: {q['text']}",
                        ["condition", "ratings", "mean", f"{level} interval"]
                        + [lab for _, lab in q["choices"]], rows,
                        "Intervals: percentile bootstrap over raters and sentences."))
    else:
        for key, e in res["ab"].items():
            q = next(x for x in res["survey"]["questions"] if x["key"] == key)
            if not e:
                continue
            rows = [[c, _f(s["log_strength"]), _ci(s), _f(s["share"])]
                    for c, s in sorted(e["strengths"].items(),
                                       key=lambda kv: -kv[1]["log_strength"])]
            out.append((f"Bradley-Terry strengths: {q['text']}",
                        ["condition", "log-strength", f"{level} interval", "share"], rows,
                        "Log-strengths sum to 0; P(a preferred to b) = 1 / (1 + exp(t_b - "
                        "t_a)). A \"no difference\" answer counts half a win each way. "
                        "Intervals: percentile bootstrap over raters and sentences."))
            rows = [[p["a"], p["b"], p["n"], _f(p["a_preferred"]), _f(p["b_preferred"]),
                     p["no_difference"], _f(p["p_a_preferred"]), _f(p["difference"]),
                     _ci(p), "yes" if p["significant"] else "no"]
                    for p in e["pairs"].values()]
            out.append((f"Pairs: {q['text']}", ["a", "b", "answers", "a preferred",
                                                 "b preferred", "no difference",
                                                 "P(a preferred), fitted", "t_a - t_b",
                                                 f"{level} interval", "interval excludes 0"],
                        rows, ""))
    return out


def _figure(res: dict) -> bytes | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if res["design"] == "turing":
        items = [(c, e["proportion"], e["ci_low"], e["ci_high"])
                 for c, e in res["turing"]["conditions"].items() if e["n"]]
        xlabel = "proportion judged a recording"
    elif res["design"] == "mos":
        key = next(iter(res["mos"]), None)
        items = [(c, e["mean"], e["ci_low"], e["ci_high"])
                 for c, e in (res["mos"].get(key) or {}).items()]
        xlabel = "mean opinion score (naturalness)"
    else:
        key = next(iter(res["ab"]), None)
        e = res["ab"].get(key) or {}
        items = [(c, s["log_strength"], s["ci_low"], s["ci_high"])
                 for c, s in (e.get("strengths") or {}).items()]
        xlabel = "Bradley-Terry log-strength (naturalness)"
    items = [x for x in items if x[1] == x[1]]
    if not items:
        return None
    fig, ax = plt.subplots(figsize=(6.5, 0.45 * len(items) + 1.2))
    ys = range(len(items))
    vals = [x[1] for x in items]
    lo = [x[1] - x[2] if x[2] == x[2] else 0 for x in items]
    hi = [x[3] - x[1] if x[3] == x[3] else 0 for x in items]
    ax.errorbar(vals, ys, xerr=[lo, hi], fmt="o", capsize=4, color="#2f5f9e")
    ax.set_yticks(list(ys), [x[0] for x in items])
    ax.invert_yaxis()
    if res["design"] == "turing":
        ax.set_xlim(0, 1)
        ref = res["turing"]["reference_rate"]
        if ref is not None:
            ax.axvline(ref, color="#999", lw=1, ls="--")
    ax.set_xlabel(xlabel)
    ax.grid(axis="x", alpha=0.3)
    return fig_png(fig)


def _intro(res: dict) -> list[str]:
    s = res["survey"]
    corpus = (s.get("source") or {}).get("corpus") or {}
    lines = [f"Design: {res['design']}; {len(res['sentences'])} sentences; conditions: "
             f"{', '.join(s['conditions'])}; clips {'with' if s.get('audio') else 'without'} "
             f"sound; survey made {s.get('created')} (seed {s.get('seed')}), from "
             f"{(s.get('source') or {}).get('results')}."]
    if corpus.get("synthetic"):
        lines.append("SYNTHETIC corpus: the \"recordings\" are the built-in procedural speaker's "
                     "renderings, not video of a person.")
    return lines


def render_report(res: dict, out_dir) -> dict:
    """Write ``results.json``, ``report.md``, ``report.html`` (and the figure) into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    res = clean_json(res)
    write_text_atomic(out / "results.json", json.dumps(res, indent=1) + "\n")
    png = _figure(res)
    if png is not None:
        write_bytes_atomic(out / "figures" / "survey.png", png)
    title = f"Subjective test ({res['design']})"
    tables = sections(res)

    md = [f"# {title}", ""] + [x + "\n" for x in _intro(res)]
    if png is not None:
        md += ["![results](figures/survey.png)", ""]
    for name, header, rows, note in tables:
        md += [f"## {name}", "", md_table(header, rows)]
        md += ["", note, ""] if note else [""]
    write_text_atomic(out / "report.md", "\n".join(md))

    e = html.escape
    body = [f"<h1>{e(title)}</h1>"] + [f"<p>{e(x)}</p>" for x in _intro(res)]
    if png is not None:
        body.append(f"<img alt='results' src='data:image/png;base64,"
                    f"{base64.b64encode(png).decode()}'>")
    for name, header, rows, note in tables:
        body.append(f"<h2>{e(name)}</h2>" + html_table(header, rows))
        if note:
            body.append(f"<p class='note'>{e(note)}</p>")
    write_text_atomic(out / "report.html", html_page(title, body))
    return {"json": out / "results.json", "md": out / "report.md", "html": out / "report.html"}
