"""The rater's web page: a static HTML shell, its style sheet and its script.

The script asks the server for the rater's state, shows the stimulus's clips (each with its
own play button and no seek bar, so a clip is watched from its start), reports each clip's
``ended`` event, enables the answer buttons only once every clip has played to its end, and
posts the answers; the server checks all of it again (:mod:`toolkit.survey.store`).
"""

from __future__ import annotations

import html

STYLE = """
*{box-sizing:border-box}
body{font-family:system-ui,sans-serif;margin:0;background:#f4f4f2;color:#222}
main{max-width:860px;margin:0 auto;padding:1.2em 1.2em 3em}
h1{font-size:1.3em;margin:.2em 0 .4em}
p.instr{margin:.2em 0 1em;line-height:1.4;color:#333}
#progress{display:flex;align-items:center;gap:.8em;margin:0 0 1.2em;font-size:.95em}
#track{flex:1;height:10px;background:#ddd;border-radius:5px;overflow:hidden}
#bar{height:100%;width:0;background:#3a7d44}
#clips{display:flex;gap:1.5em;justify-content:center;flex-wrap:wrap;margin-bottom:1.2em}
.tile{background:#fff;border:2px solid #ccc;border-radius:8px;padding:.7em;text-align:center}
.tile.played{border-color:#3a7d44}
.tile .label{font-weight:bold;font-size:1.2em;margin-bottom:.3em}
video{display:block;width:320px;height:320px;background:#000;object-fit:contain;
      border-radius:4px}
.tile button{margin-top:.6em;width:100%}
button{font:inherit;padding:.5em 1.1em;border-radius:6px;border:1px solid #888;
       background:#fff;cursor:pointer}
button:disabled{opacity:.45;cursor:not-allowed}
button.choice.on{background:#2f5f9e;color:#fff;border-color:#2f5f9e}
.question{background:#fff;border-radius:8px;padding:.8em 1em;margin:.6em 0}
.question .text{margin-bottom:.5em;font-weight:600}
.choices{display:flex;gap:.5em;flex-wrap:wrap}
#next{display:block;margin:1em auto 0;padding:.7em 2.5em;background:#3a7d44;color:#fff;
      border-color:#3a7d44;font-weight:bold}
#hint{text-align:center;color:#8a5a00;min-height:1.3em;margin:.6em 0 0}
#message{text-align:center;color:#b00020;min-height:1.3em}
#done{text-align:center;font-size:1.2em;margin-top:3em}
"""

SCRIPT = r"""
"use strict";
const token = location.pathname.split("/")[2];
const $ = (id) => document.getElementById(id);
let current = null, chosen = {}, played = new Set(), busy = false;

async function call(path, body) {
  const opt = body === undefined ? {cache: "no-store"} : {
    method: "POST", headers: {"Content-Type": "application/json"}, body: JSON.stringify(body)};
  const r = await fetch(`/api/${token}/${path}`, opt);
  let data = {};
  try { data = await r.json(); } catch (e) { /* not JSON */ }
  if (!r.ok) throw new Error(data.error || `the server answered ${r.status}`);
  return data;
}

function el(tag, attrs, ...kids) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (k === "class") e.className = v; else e.setAttribute(k, v);
  }
  for (const k of kids) e.append(k);
  return e;
}

function update() {
  if (!current || current.done) return;
  const n = current.stimulus.clips.length;
  const ready = played.size === n;
  document.querySelectorAll("button.choice").forEach((b) => { b.disabled = !ready || busy; });
  const all = current.questions.every((q) => q.key in chosen);
  $("next").disabled = !(ready && all) || busy;
  $("hint").textContent = ready ? (all ? "" : "Choose an answer.")
    : (n > 1 ? "Play both clips to the end to answer." : "Play the clip to the end to answer.");
  document.querySelectorAll(".tile").forEach((t, i) => t.classList.toggle("played", played.has(i)));
}

function show(s) {
  current = s; chosen = {}; busy = false;
  $("message").textContent = "";
  $("bar").style.width = `${(100 * s.answered) / s.total}%`;
  $("count").textContent = s.done ? `${s.total} of ${s.total}` : `${s.answered + 1} of ${s.total}`;
  if (s.done) { $("task").hidden = true; $("done").hidden = false; return; }
  $("task").hidden = false; $("done").hidden = true;
  const st = s.stimulus;
  $("task").dataset.stimulus = st.id;
  played = new Set(st.played);
  const videos = [];
  $("clips").replaceChildren(...st.clips.map((c, i) => {
    const v = el("video", {preload: "auto", playsinline: "", src: c.url});
    if (!s.audio) v.muted = true;
    const b = el("button", {type: "button", class: "play"}, played.has(i) ? "\u25B6 Play again" : "\u25B6 Play");
    videos.push(v);
    b.addEventListener("click", () => {
      videos.forEach((o) => { if (o !== v) o.pause(); });
      v.currentTime = 0;
      v.play().catch((e) => { $("message").textContent = `The clip does not play: ${e.message}`; });
    });
    v.addEventListener("ended", () => {
      b.textContent = "\u25B6 Play again";
      if (played.has(i)) return;
      call("played", {stimulus: st.id, position: i})
        .then((r) => { played = new Set(r.played); update(); })
        .catch((e) => { $("message").textContent = e.message; });
    });
    v.addEventListener("error", () => {
      $("message").textContent = "This browser cannot play the clip (H.264 video); please use another browser.";
    });
    const tile = el("div", {class: "tile"}, v, b);
    if (c.label) tile.prepend(el("div", {class: "label"}, c.label));
    return tile;
  }));
  $("questions").replaceChildren(...s.questions.map((q) => el("div", {class: "question"},
    el("div", {class: "text"}, q.text),
    el("div", {class: "choices"}, ...q.choices.map(([value, label]) => {
      const b = el("button", {type: "button", class: "choice", "data-q": q.key, "data-v": String(value)}, label);
      b.addEventListener("click", () => {
        chosen[q.key] = value;
        document.querySelectorAll(`button.choice[data-q="${q.key}"]`).forEach(
          (o) => o.classList.toggle("on", o === b));
        update();
      });
      return b;
    })))));
  update();
}

async function load() {
  try { show(await call("state")); } catch (e) { $("message").textContent = e.message; }
}

$("next").addEventListener("click", async () => {
  if (busy) return;
  busy = true; update();
  try {
    show(await call("answer", {stimulus: current.stimulus.id, answers: chosen}));
  } catch (e) {
    $("message").textContent = e.message;
    busy = false;
    load();
  }
});
load();
"""


def rater_page(title: str, instructions: str) -> str:
    """The HTML shell of a rater's page (the script fills it in)."""
    e = html.escape
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{e(title)}</title><link rel="icon" href="data:,"><link rel="stylesheet" href="/static/survey.css"></head>
<body><main>
<h1>{e(title)}</h1>
<p class="instr">{e(instructions)}</p>
<div id="progress"><span id="count"></span><div id="track"><div id="bar"></div></div></div>
<div id="task" hidden>
<div id="clips"></div>
<div id="questions"></div>
<p id="hint"></p>
<button id="next" type="button" disabled>Next</button>
</div>
<p id="message" role="alert"></p>
<div id="done" hidden>Thank you: that was the last one. You can close this page.</div>
</main><script src="/static/survey.js"></script></body></html>
"""


def info_page(text: str) -> str:
    """A one-paragraph page (the server's front door, or an unknown link)."""
    return (f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>Survey</title>"
            f"<link rel='icon' href='data:,'><link rel='stylesheet' href='/static/survey.css'></head><body><main>"
            f"<h1>Survey</h1><p class='instr'>{html.escape(text)}</p></main></body></html>\n")
