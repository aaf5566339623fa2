"""A real browser opens the reports: headless Chromium (Debian's package) via Playwright.

Every video element loads, lasts its frames / fps (within a frame) and plays (its current
time advances); every figure decodes; the page logs no error. Both the self-contained page
(videos as data URIs) and the one that links ``videos/`` are opened, and neither scrolls
sideways at 1300 px. A full-page screenshot of each is kept as a test artefact (its path is
printed; see :mod:`tests.browser`).
"""

from __future__ import annotations

import pytest

from tests.browser import artefacts, browser, watch_errors  # noqa: F401 - fixtures
from tests.test_report_videos import compare_run, report  # noqa: F401 - fixtures
from toolkit.evaluation.results import load_results
from toolkit.report.compare import render_report
from toolkit.video import read_video_info

VIDEOS = "() => [...document.querySelectorAll('video')].map(v => ({readyState: v.readyState, " \
         "duration: v.duration, error: v.error && v.error.code, width: v.videoWidth, " \
         "height: v.videoHeight}))"
IMAGES = "() => [...document.querySelectorAll('img')].map(i => ({alt: i.alt, " \
         "complete: i.complete, width: i.naturalWidth}))"
PLAY = """async () => {
  const out = [];
  for (const v of document.querySelectorAll('video')) {
    v.muted = true;
    await v.play();
    const t0 = performance.now();
    while (v.currentTime < 0.3 && performance.now() - t0 < 5000) {
      await new Promise(r => setTimeout(r, 50));
    }
    out.push(v.currentTime);
    v.pause();
  }
  return out;
}"""


def check_report_page(browser, page_path, vids, shot):  # noqa: F811
    """Open a report in Chromium and check its videos, figures and console."""
    page = browser.new_page()
    page.set_viewport_size({"width": 1300, "height": 900})
    errors = watch_errors(page)
    page.goto(page_path.resolve().as_uri())
    n = len(vids.videos)
    page.wait_for_function(f"() => document.querySelectorAll('video').length === {n} && "
                           "[...document.querySelectorAll('video')].every(v => v.readyState >= 1"
                           " || v.error)", timeout=20000)
    got = page.evaluate(VIDEOS)
    assert len(got) == n
    for v, g in zip(vids.videos, got):
        assert g["error"] is None and g["readyState"] >= 1, (v.file, g)
        frames = read_video_info(v.path)["frames"]
        assert frames == v.frames
        assert abs(g["duration"] - v.frames / v.fps) <= 1.0 / v.fps, (v.file, g["duration"])
        assert (g["width"], g["height"]) == (v.width, v.height)
    played = page.evaluate(PLAY)
    assert all(t >= 0.3 for t in played), played  # the current time advanced: it plays
    page.evaluate("() => { for (const v of document.querySelectorAll('video')) "
                  "v.currentTime = 1.0; }")
    page.wait_for_function("() => [...document.querySelectorAll('video')].every(v => "
                           "!v.seeking && v.readyState >= 2)", timeout=10000)
    imgs = page.evaluate(IMAGES)
    assert all(i["complete"] and i["width"] > 0 for i in imgs), imgs  # every figure decodes
    # the page never scrolls sideways: a wide table scrolls inside its own box
    wide = page.evaluate("() => [document.documentElement.scrollWidth, window.innerWidth]")
    assert wide[0] <= wide[1], wide
    page.screenshot(path=str(shot), full_page=True)
    print(f"screenshot of {page_path}: {shot}")
    page.close()
    assert errors == []
    return imgs


def test_the_report_videos_load_last_their_frames_and_play_in_chromium(
        report, browser, artefacts):  # noqa: F811
    res, paths = report
    vids = paths["videos"]
    assert len(vids.videos) == 3
    imgs = check_report_page(browser, paths["html"], vids, artefacts / "report.png")
    assert {"metrics", "trajectory", "strips", "scatter", "costs", "runtimes"} <= \
        {i["alt"] for i in imgs}


def test_the_linked_videos_play_too(compare_run, small_corpus, tmp_path, browser,  # noqa: F811
                                    artefacts):
    out = tmp_path / "linked"
    paths = render_report(load_results(compare_run), out, small_corpus, embed=False)
    assert "data:video" not in paths["html"].read_text()
    imgs = check_report_page(browser, paths["html"], paths["videos"],
                             artefacts / "report-linked.png")
    assert len(imgs) >= 6


@pytest.mark.parametrize("suffix", [".webm", ".mp4"])
def test_chromium_plays_both_formats_the_toolkit_writes(tmp_path, browser, suffix,  # noqa: F811
                                                        small_corpus):
    """WebM (VP9 + Opus) is what the reports embed; H.264 + AAC is what animate and the
    survey write: Debian's Chromium plays both."""
    import numpy as np

    from toolkit.animate.render import Tile, write_tiles
    from toolkit.report.videos import Video, Videos

    f = tmp_path / f"clip{suffix}"
    rate = 16000
    tone = (0.2 * np.sin(2 * np.pi * 440 * np.arange(2 * rate) / rate)).astype(np.float32)
    info = write_tiles(f, small_corpus, [Tile("recording", small_corpus.sequence_indices(0)[:40])],
                       audio=tone, sample_rate=rate, size=128)
    (tmp_path / "page.html").write_text(
        f'<!DOCTYPE html><html><body><video controls src="{f.name}"></video></body></html>')
    v = Video(sequence="s", rank="", value=None, file=f.name, path=f, bytes=info["bytes"],
              frames=info["frames"], fps=info["fps"], width=info["width"],
              height=info["height"], tiles=[], audio=True)
    check_report_page(browser, tmp_path / "page.html", Videos([v]), tmp_path / "page.png")
