"""A real browser takes a survey: headless Chromium (Debian's package) driven by Playwright.

Two raters complete a short turing survey through the page; their answers land in SQLite,
a reload resumes where the rater was, and export and analysis read the answers back. The
screenshots are kept as test artefacts. The browser, its switches and the artefact folder
are :mod:`tests.browser`'s (``TOOLKIT_SKIP_BROWSER_TESTS=1`` skips these tests).
"""

from __future__ import annotations

import csv
import json
import threading

import pytest

from tests import browser as chromium
from tests.browser import artefacts, browser, watch_errors  # noqa: F401 - fixtures
from tests.test_survey import compare_results, make_folder  # noqa: F401 - fixtures
from toolkit.cli import main
from toolkit.survey import SurveyServer
from toolkit.survey.design import RECORDED


@pytest.fixture
def serving():
    servers = []

    def start(folder):
        server = SurveyServer(folder, port=0)
        threading.Thread(target=server.serve_forever, daemon=True).start()
        servers.append(server)
        return server

    yield start
    for s in servers:
        s.shutdown()
        s.server_close()


def answer_one(page, store, rater, value_of, screenshot=None):
    """Play the shown stimulus's clips through the page and answer it; returns its id."""
    sid = store.state(rater)["stimulus"]
    page.wait_for_selector(f'#task[data-stimulus="{sid}"]')
    st = store.manifest["stimuli"][sid]
    choices = page.locator("button.choice")
    assert choices.count() == 2 and all(choices.nth(i).is_disabled() for i in range(2))
    assert page.locator("#next").is_disabled()
    plays = page.locator(".tile button.play")
    for i in range(plays.count()):
        plays.nth(i).click()
        page.wait_for_selector(f".tile:nth-child({i + 1}).played")  # the server acknowledged
    value = value_of(st)
    page.locator(f'button.choice[data-v="{value}"]').click()
    assert page.locator("#next").is_enabled()
    if screenshot:
        page.screenshot(path=str(screenshot), full_page=True)
    page.locator("#next").click()
    # the page's strict CSP forbids evaluated strings, so wait with a selector
    page.wait_for_selector(f'#task:not([data-stimulus="{sid}"]):not([hidden]), '
                           f'#done:not([hidden])')
    return sid


def test_two_raters_take_a_survey_in_chromium(tmp_path, compare_results, small_corpus,  # noqa: F811
                                              browser, serving, artefacts):
    folder = make_folder(tmp_path, compare_results, small_corpus, combinations=["pca/viterbi"])
    server = serving(folder)
    store = server.store
    links = server.links()
    n = len(store.lists["r1"])
    assert n == 5  # 2 sentences x (recorded, pca/viterbi) + 1 check

    def rater1(st):  # right every time
        return 0 if st["check"] or st["conditions"][0] != RECORDED else 1

    def rater2(st):  # calls everything a recording, but passes the check
        return 0 if st["check"] else 1

    page = browser.new_page()
    errors = watch_errors(page)
    page.goto(links["r1"])
    assert page.locator("h1").inner_text() == "Recording or computer-made?"
    page.wait_for_selector("#task:not([hidden])")  # the page has fetched its state
    assert page.locator("#count").inner_text() == f"1 of {n}"
    assert page.locator("#hint").inner_text() == "Play the clip to the end to answer."
    page.screenshot(path=str(artefacts / "survey-start.png"), full_page=True)
    done = [answer_one(page, store, "r1", rater1, screenshot=artefacts / "survey-turing.png")]
    done.append(answer_one(page, store, "r1", rater1))
    assert [a["stimulus"] for a in store.answers()] == done  # in SQLite already
    # the rater closes the page and comes back: it resumes at the third stimulus
    page.close()
    page = browser.new_page()
    errors += watch_errors(page)
    page.goto(links["r1"])
    page.wait_for_selector(f'#task[data-stimulus="{store.lists["r1"][2]}"]')
    assert page.locator("#count").inner_text() == f"3 of {n}"
    page.reload()
    page.wait_for_selector(f'#task[data-stimulus="{store.lists["r1"][2]}"]')
    while len(done) < n:
        done.append(answer_one(page, store, "r1", rater1))
    page.wait_for_selector("#done:not([hidden])")
    assert page.locator("#task").is_hidden() and page.locator("#count").inner_text() == \
        f"{n} of {n}"
    page.screenshot(path=str(artefacts / "survey-done.png"))
    assert done == store.lists["r1"]

    other = browser.new_page()
    errors += watch_errors(other)
    other.goto(links["r2"])
    for _ in range(n):
        answer_one(other, store, "r2", rater2)
    other.wait_for_selector("#done:not([hidden])")
    assert errors == []

    # export and analysis read the answers back
    assert main(["survey", "export", str(folder)]) == 0
    with open(folder / "answers.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * n and {r["rater"] for r in rows} == {"r1", "r2"}
    assert all(float(r["seconds_after_play"]) >= 0 and float(r["seconds"]) >= 0.9 for r in rows)
    out = tmp_path / "report"
    assert main(["survey", "analyse", str(folder), "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["raters"]["kept"] == 2 and res["raters"]["finished"] == 2
    t = res["turing"]["conditions"]
    assert (t[RECORDED]["judged_real"], t[RECORDED]["n"]) == (4, 4)
    assert (t["pca/viterbi"]["judged_real"], t["pca/viterbi"]["n"]) == (2, 4)


def test_ab_page_shows_two_labelled_clips_and_waits_for_both(tmp_path, compare_results,  # noqa: F811
                                                             small_corpus, browser, serving,
                                                             artefacts):
    folder = make_folder(tmp_path, compare_results, small_corpus, design="ab", raters=1,
                         sentences=1, combinations=["pca/viterbi"], checks=0)
    server = serving(folder)
    store = server.store
    page = browser.new_page()
    errors = watch_errors(page)
    page.goto(server.links()["r1"])
    sid = store.lists["r1"][0]
    page.wait_for_selector(f'#task[data-stimulus="{sid}"]')
    assert page.locator(".tile .label").all_inner_texts() == ["A", "B"]
    assert page.locator("button.choice").all_inner_texts() == ["A", "B", "No difference"]
    page.locator(".tile button.play").nth(0).click()
    page.wait_for_selector(".tile:nth-child(1).played")
    # one clip played: still no answer
    assert page.locator("button.choice").nth(0).is_disabled()
    assert page.locator("#hint").inner_text() == "Play both clips to the end to answer."
    page.locator(".tile button.play").nth(1).click()
    page.wait_for_selector(".tile:nth-child(2).played")
    page.locator('button.choice[data-v="2"]').click()
    page.screenshot(path=str(artefacts / "survey-ab.png"), full_page=True)
    page.locator("#next").click()
    page.wait_for_selector("#done:not([hidden])")
    assert [(a["stimulus"], a["value"]) for a in store.answers()] == [(sid, 2)]
    assert errors == []


def test_a_missing_browser_fails_saying_how_to_install_it(monkeypatch):
    monkeypatch.delenv("TOOLKIT_SKIP_BROWSER_TESTS", raising=False)
    monkeypatch.setattr(chromium, "CHROMIUM", "/nonexistent/chromium")
    with pytest.raises(pytest.fail.Exception, match="apt-get install -y chromium"):
        chromium.browser_or_fail()
    monkeypatch.setenv("TOOLKIT_SKIP_BROWSER_TESTS", "1")
    with pytest.raises(pytest.skip.Exception):
        chromium.browser_or_fail()
