"""A metric written from plugins/README.md alone works like a built-in one.

The package is written into a temporary folder from the code blocks of the README's
"Writing a metric" section (each block goes to the path that starts the paragraph before it), and is
installed the way pip installs it: a ``.dist-info`` with its entry points beside it on
sys.path. Its own conformance test must pass, `toolkit plugins` must list it, and a
comparison must score with it, record it and show it in the report.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from toolkit import METRICS_GROUP, registry
from toolkit.cli import main
from toolkit.config import load_config
from toolkit.evaluation.compare import run_compare
from toolkit.report.compare import render_report
from toolkit.testing import check_metric

README = Path(__file__).resolve().parents[1] / "plugins" / "README.md"
FENCE = re.compile(r"^```(\w+)\n(.*?)^```", re.M | re.S)
PATH = re.compile(r"^`([\w./-]+\.(?:py|toml))`")


def readme_files() -> dict:
    """Path -> text of every toml/python block of the section, named by the paragraph
    before it (which starts with the path in backquotes)."""
    text = README.read_text(encoding="utf-8")
    start = text.index("\n## Writing a metric")
    end = text.find("\n## ", start + 1)
    section = text[start:end if end > 0 else len(text)]
    files = {}
    for m in FENCE.finditer(section):
        paragraph = section[:m.start()].rstrip().split("\n\n")[-1]
        named = PATH.match(paragraph)
        if named:
            files[named.group(1)] = m.group(2)
    return files


@pytest.fixture
def lipspeed(tmp_path, monkeypatch):
    """The README's package, installed into tmp_path/site (the module and its dist-info)."""
    files = readme_files()
    assert set(files) >= {"pyproject.toml", "tests/test_conformance.py"}, sorted(files)
    project = tomllib.loads(files["pyproject.toml"])["project"]
    eps = project["entry-points"][METRICS_GROUP]
    root = tmp_path / "pkg"
    for rel, code in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(code, encoding="utf-8")
    src = root / "src"
    dist = src / f"{project['name'].replace('-', '_')}-{project['version']}.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {project['name']}\n"
                                   f"Version: {project['version']}\n")
    (dist / "entry_points.txt").write_text(
        f"[{METRICS_GROUP}]\n" + "".join(f"{k} = {v}\n" for k, v in eps.items()))
    monkeypatch.syspath_prepend(str(src))
    registry.clear_cache()
    modules = {v.split(":")[0] for v in eps.values()}
    yield {"root": root, "src": src, "project": project, "entry_points": eps}
    for mod in modules:
        sys.modules.pop(mod, None)
    registry.clear_cache()


def test_the_readme_names_every_file_of_the_package():
    files = readme_files()
    assert sorted(files) == ["pyproject.toml", "src/toolkit_lipspeed/__init__.py",
                             "tests/test_conformance.py"]


def test_readme_metric_passes_its_conformance_checks(lipspeed):
    (name, value), = lipspeed["entry_points"].items()
    info = registry.discover(METRICS_GROUP)[name]
    assert info.ok and info.value == value and info.package == lipspeed["project"]["name"]
    passed = check_metric(info.cls, name)
    assert len(passed) == 9  # a ranked metric with needs: no check is skipped
    # and the README's own test file, run by pytest as its author runs it
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(lipspeed["src"])] + [p for p in sys.path if p])
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                          str(lipspeed["root"] / "tests" / "test_conformance.py")],
                         cwd=lipspeed["root"], capture_output=True, text=True, env=env,
                         timeout=300)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    assert "9 passed" in out.stdout


def test_toolkit_plugins_lists_the_readme_metric(lipspeed, capsys):
    assert main(["plugins"]) == 0
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("opening_speed_rmse"))
    assert "toolkit-lipspeed 0.1.0" in line and "v0.1" in line and line.endswith("ok")


def test_readme_metric_runs_in_a_comparison_and_shows_in_the_report(lipspeed, tmp_path,
                                                                    small_corpus_path):
    cfg = load_config(overrides={
        "corpus": {"db": str(small_corpus_path)}, "features": {"names": ["pca"]},
        "selectors": {"names": ["greedy"]}, "split": {"test_fraction": 0.25},
        "metrics": {"bootstrap": 200, "scatter_samples": 300, "strip_frames": 8}})
    assert registry.discover(METRICS_GROUP)["opening_speed_rmse"].ok
    res = run_compare(cfg, log=lambda *a: None)
    meta = res["metrics"]["opening_speed_rmse"]
    assert meta == {"direction": -1, "label": "mouth opening speed RMSE (px/s)",
                    "needs": ["geometry"], "plugin": "toolkit_lipspeed:OpeningSpeedRMSE",
                    "package": "toolkit-lipspeed", "version": "0.1"}
    # every installed metric the corpus can feed, the built-ins first, then this one
    assert list(res["metrics"])[-1] == "opening_speed_rmse"
    assert "articulation_rmse" in res["metrics"]  # the built-in speaker stores articulation
    seqs = res["combinations"]["pca/greedy"]["sequences"]
    assert len(seqs) == len(res["split"]["test"])
    for m in seqs.values():
        assert "failed_metrics" not in m
        assert np.isfinite(m["opening_speed_rmse"]) and m["opening_speed_rmse"] > 0
    assert res["summary"]["means"]["pca/greedy"]["opening_speed_rmse"]["n"] == len(seqs)
    paths = render_report(res, tmp_path / "report")
    for kind in ("md", "html"):
        text = paths[kind].read_text()
        assert "opening_speed_rmse" in text and "mouth opening speed RMSE (px/s)" in text
        assert "toolkit_lipspeed:OpeningSpeedRMSE" in text
