"""A selector written from plugins/README.md alone works exactly like a built-in one.

The package is built in a temporary folder from the code blocks of the README's "Writing a
selector" section, nothing else, so the README cannot rot: its pyproject's entry point
becomes a ``.dist-info`` with ``entry_points.txt`` on sys.path (what ``pip install`` writes),
so the registry, ``toolkit plugins`` and the comparison's worker processes find it the way
they find an installed package. The conformance checks must pass on it (the README's own
test file too, run by pytest), and ``run_compare`` must run it beside Viterbi.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
import warnings
from pathlib import Path

import pytest

from toolkit import SELECTORS_GROUP, registry
from toolkit.cli import main
from toolkit.config import load_config
from toolkit.evaluation.compare import run_compare
from toolkit.testing import check_selector

README = Path(__file__).resolve().parents[1] / "plugins" / "README.md"
SECTION = "## Writing a selector"


def readme_files(text: str) -> dict[str, str]:
    """The files of the section's package: every fenced block whose preceding paragraph
    names a file in backticks (`` `pyproject.toml`: ``), keyed by that path."""
    start = text.index(SECTION)
    end = text.find("\n## ", start + len(SECTION))
    lines = text[start:end if end >= 0 else None].splitlines()
    files, paragraph, ended, i = {}, [], False, 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("```"):
            j = i + 1
            while not lines[j].startswith("```"):
                j += 1
            names = re.findall(r"`([\w./-]+\.(?:py|toml))`", " ".join(paragraph))
            if names:
                files[names[0]] = "\n".join(lines[i + 1:j]) + "\n"
            paragraph, i = [], j + 1
        elif not line.strip():
            ended, i = True, i + 1
        else:
            paragraph = [line] if ended else paragraph + [line]
            ended, i = False, i + 1
    return files


@pytest.fixture
def package(tmp_path, monkeypatch):
    """The README's package, 'installed': sources and a dist-info on sys.path."""
    files = readme_files(README.read_text(encoding="utf-8"))
    assert set(files) == {"pyproject.toml", "src/toolkit_lookahead/__init__.py",
                          "tests/test_conformance.py"}
    root = tmp_path / "toolkit-lookahead"
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text, encoding="utf-8")
    project = tomllib.loads(files["pyproject.toml"])["project"]
    eps = project["entry-points"][SELECTORS_GROUP]
    src = root / "src"
    info = src / f"{project['name'].replace('-', '_')}-{project['version']}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {project['name']}\n"
                                   f"Version: {project['version']}\n")
    (info / "entry_points.txt").write_text(
        f"[{SELECTORS_GROUP}]\n" + "".join(f"{k} = {v}\n" for k, v in eps.items()))
    monkeypatch.syspath_prepend(str(src))
    # worker processes of the comparison find it the same way
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(
        [str(src)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    registry.clear_cache()
    yield root
    sys.modules.pop("toolkit_lookahead", None)
    registry.clear_cache()


def test_the_readme_selector_is_discovered_and_listed(package, capsys):
    info = registry.discover(SELECTORS_GROUP)["lookahead"]
    assert info.ok and info.package == "toolkit-lookahead" and info.version == "0.1.0"
    assert info.cls.__module__ == "toolkit_lookahead"
    assert main(["plugins"]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if x.strip().startswith("lookahead"))
    assert "toolkit-lookahead" in line and line.endswith("ok")


def test_the_readme_selector_passes_the_conformance_checks(package):
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no plugin may fail to load
        cls = registry.get_selector("lookahead")
    results = {r.name: r for r in check_selector(cls)}
    skipped = {n for n, r in results.items() if r.status == "skipped"}
    assert skipped == {"check_selector_matches_brute_force"}
    assert all(r.status == "passed" for n, r in results.items() if n not in skipped)
    assert "check_selector_entry_point_name" in results


def test_the_readme_conformance_test_file_passes_under_pytest(package):
    out = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rs",
         str(package / "tests" / "test_conformance.py")],
        cwd=package, capture_output=True, text=True, timeout=600,
        env={**os.environ, "TOOLKIT_PROGRESS": "0"})
    tail = out.stdout[-2000:] + out.stderr[-2000:]
    assert out.returncode == 0, tail
    assert re.search(r"\b11 passed, 1 skipped\b", out.stdout), tail
    assert "approximate" in out.stdout  # the skip says why


def test_the_readme_selector_runs_in_a_comparison(package, small_corpus_path):
    cfg = load_config(overrides={
        "corpus": {"db": str(small_corpus_path)}, "features": {"names": ["pca"]},
        "selectors": {"names": ["viterbi", "lookahead"], "params": {"lookahead":
                                                                    {"shortlist": 8}}},
        "metrics": {"bootstrap": 100, "scatter_samples": 200, "strip_frames": 4},
        "split": {"test_fraction": 0.25}})
    res = run_compare(cfg, jobs=2, log=lambda *a: None)
    la, vi = res["combinations"]["pca/lookahead"], res["combinations"]["pca/viterbi"]
    assert la["status"] == "ok", la["error"]
    assert len(la["sequences"]) == len(res["split"]["test"]) >= 1
    assert all(m["status"] == "ok" and m["rtf"] > 0 for m in la["sequences"].values())
    # an approximate selector of the same objective cannot beat the exact one
    assert la["cost"]["total_per_frame"] >= vi["cost"]["total_per_frame"] - 1e-9
    assert "pca/lookahead" in res["summary"]["means"]
    assert res["plugins"]["lookahead"]["package"] == "toolkit-lookahead"
    assert res["plugins"]["lookahead"]["version"] == "0.1"
