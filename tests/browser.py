"""Headless Chromium for the browser tests: Debian's package, driven by Playwright.

The fixtures ``browser`` (a persistent Chromium context) and ``artefacts`` (where the
screenshots are kept: ``$TOOLKIT_TEST_ARTEFACTS`` when set, else pytest's temporary folder)
are imported by the test modules that need them. Set ``TOOLKIT_SKIP_BROWSER_TESTS=1`` to
skip the browser tests on a machine without Chromium; without that, a missing browser is a
failure that says how to install it.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

CHROMIUM = os.environ.get("TOOLKIT_CHROMIUM", "/usr/bin/chromium")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run",
         # the report tests play videos without a click
         "--autoplay-policy=no-user-gesture-required"]


def browser_or_fail(chromium: str | None = None):
    """Skip (``TOOLKIT_SKIP_BROWSER_TESTS=1``) or fail saying what to install."""
    chromium = chromium or CHROMIUM
    if os.environ.get("TOOLKIT_SKIP_BROWSER_TESTS") == "1":
        pytest.skip("TOOLKIT_SKIP_BROWSER_TESTS=1: the browser tests are switched off")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        pytest.fail("the browser tests need Playwright's Python package: pip install -e "
                    "'.[test]' (or set TOOLKIT_SKIP_BROWSER_TESTS=1 to skip them)")
    if not (Path(chromium).exists() or shutil.which(chromium)):
        pytest.fail(f"no Chromium at {chromium}: install Debian's package with `apt-get update "
                    "&& apt-get install -y chromium` (or point TOOLKIT_CHROMIUM at one, or set "
                    "TOOLKIT_SKIP_BROWSER_TESTS=1 to skip the browser tests)")


@pytest.fixture
def artefacts(tmp_path):
    d = Path(os.environ.get("TOOLKIT_TEST_ARTEFACTS") or tmp_path / "artefacts")
    d.mkdir(parents=True, exist_ok=True)
    return d


@pytest.fixture
def browser(tmp_path):
    browser_or_fail()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(tmp_path / "chromium-profile"), executable_path=CHROMIUM, headless=True,
            args=FLAGS, viewport={"width": 900, "height": 820})
        yield ctx
        ctx.close()


def watch_errors(page):
    """A list that collects the page's console errors and uncaught exceptions."""
    errors = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    return errors
