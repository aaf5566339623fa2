"""A landmark source written from plugins/README.md alone works like a built-in one.

The package is written into a temporary folder from the code blocks of the README's
"Writing a landmark source" section (each block goes to the path that starts the paragraph
before it), and is installed the way pip installs it: a ``.dist-info`` with its entry points
beside it on sys.path. Its own conformance test must pass, `toolkit plugins` must list it,
and `toolkit ingest --landmarks NAME` must use it.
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

from toolkit import LANDMARKS_GROUP, registry
from toolkit.cli import main
from toolkit.testing import check_landmark_source

pytest.importorskip("skimage")

README = Path(__file__).resolve().parents[1] / "plugins" / "README.md"
FENCE = re.compile(r"^```(\w+)\n(.*?)^```", re.M | re.S)
PATH = re.compile(r"^`([\w./-]+\.(?:py|toml))`")


def readme_files() -> dict:
    """Path -> text of every toml/python block of the section, named by the paragraph
    before it (which starts with the path in backquotes)."""
    text = README.read_text(encoding="utf-8")
    start = text.index("\n## Writing a landmark source")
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
def package(tmp_path, monkeypatch):
    """The README's package, installed into tmp_path/pkg/src (the module and its dist-info)."""
    files = readme_files()
    project = tomllib.loads(files["pyproject.toml"])["project"]
    eps = project["entry-points"][LANDMARKS_GROUP]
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
        f"[{LANDMARKS_GROUP}]\n" + "".join(f"{k} = {v}\n" for k, v in eps.items()))
    monkeypatch.syspath_prepend(str(src))
    registry.clear_cache()
    modules = {v.split(":")[0] for v in eps.values()}
    yield {"root": root, "src": src, "project": project, "entry_points": eps}
    for mod in modules:
        sys.modules.pop(mod, None)
    registry.clear_cache()


def test_the_readme_names_every_file_of_the_package():
    assert sorted(readme_files()) == ["pyproject.toml", "src/toolkit_template_match/__init__.py",
                                      "tests/test_conformance.py"]


def test_readme_source_passes_its_conformance_checks(package):
    (name, value), = package["entry_points"].items()
    info = registry.discover(LANDMARKS_GROUP)[name]
    assert info.ok and info.value == value and info.package == package["project"]["name"]
    assert len(check_landmark_source(info.cls, name)) == 9  # a detector with requires
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(package["src"])] + [p for p in sys.path if p])
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                          str(package["root"] / "tests" / "test_conformance.py")],
                         cwd=package["root"], capture_output=True, text=True, env=env,
                         timeout=300)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    assert "9 passed" in out.stdout


def test_toolkit_plugins_lists_it_and_ingest_uses_it(package, tmp_path, capsys):
    from toolkit.data.alignment import Alignment
    from toolkit.data.database import Database
    from toolkit.testing import check_video
    from toolkit.video import write_mp4

    assert main(["plugins"]) == 0
    line = next(ln for ln in capsys.readouterr().out.splitlines()
                if ln.strip().startswith("template-match"))
    assert "toolkit-template-match 0.1.0" in line and "v0.1" in line and line.endswith("ok")
    frames = check_video()
    write_mp4(tmp_path / "talk.mp4", frames, 25.0, crf=12)
    edges = np.linspace(0, len(frames) / 25.0, 3)
    (tmp_path / "talk.TextGrid").write_text(
        Alignment(edges[:-1], edges[1:], ["SIL", "AA"]).to_textgrid())
    rc = main(["ingest", "--video", str(tmp_path / "talk.mp4"), "--alignment",
               str(tmp_path / "talk.TextGrid"), "--db", str(tmp_path / "db.h5"),
               "--landmarks", "template-match", "--json"])
    assert rc == 0
    db = Database.load(tmp_path / "db.h5")
    assert db.provenance["sources"][0]["landmark_source"] == "template-match"
    assert len(db) == len(frames) - 2 and db.landmarks is None  # no lip points: none kept
