"""The pieces both reports are made of: number formatting, figures as PNG, Markdown and
HTML tables, and the self-contained HTML page around them."""

from __future__ import annotations

import html
import io


def fmt(v, digits=3):
    if v is None:
        return "n/a"
    if isinstance(v, float):
        if abs(v) >= 1000:
            return f"{v:.0f}"
        return f"{v:.{digits}g}"
    return str(v)


def fig_png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def md_table(header, rows):
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def html_table(header, rows, cls="") -> str:
    """An HTML table; a cell ending in `` *`` is shown bold with a star, `` ~`` with a ≈.

    Header names may break after an underscore (``lip_closure_error``), and a table wider
    than the page scrolls inside its own box with the first column kept in view, so that
    the page itself never scrolls sideways.
    """
    e = html.escape
    out = [f'<div class="wide"><table class="{cls}"><tr>'
           + "".join(f"<th>{e(str(x)).replace('_', '_<wbr>')}</th>" for x in header)
           + "</tr>"]
    for r in rows:
        cells = []
        for c in r:
            s = e(str(c))
            if s.endswith(" *"):
                s = f"<b>{s[:-2]}</b>&nbsp;&#9733;"
            elif s.endswith(" ~"):
                s = f"{s[:-2]}&nbsp;&asymp;"
            cells.append(f"<td>{s}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    return "\n".join(out) + "</table></div>"


_STYLE = ("body{font-family:sans-serif;max-width:1400px;margin:2em auto;padding:0 1em;}"
          "div.wide{overflow-x:auto;margin:1em 0}"
          "table{border-collapse:collapse;font-size:13px}"
          "div.wide td:first-child,div.wide th:first-child{position:sticky;left:0;"
          "background:#fff}div.wide th:first-child{background:#f0f0f0}"
          "td,th{border:1px solid #ccc;padding:3px 7px;text-align:right}"
          "th{background:#f0f0f0}td:first-child{text-align:left}"
          "figure{margin:1.5em 0}img,video{max-width:100%;height:auto}"
          "figcaption{color:#555;font-size:13px}"
          "p.note{color:#555;font-size:13px}"
          "pre{background:#f7f7f7;padding:1em;overflow:auto;font-size:12px}")


def html_page(title: str, body: list) -> str:
    """A self-contained HTML page around ``body`` (a list of HTML fragments)."""
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
            f"</title><style>{_STYLE}</style></head><body>" + "\n".join(body)
            + "</body></html>\n")
