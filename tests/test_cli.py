"""The command line: fast help, one error convention, plugin listing, corpus info."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from toolkit import FEATURES_GROUP, SELECTORS_GROUP, registry
from toolkit.cli import main

HEAVY = ("torch", "umap", "numba", "h5py", "cv2", "matplotlib", "sklearn", "scipy", "av",
         "pocketsphinx")


def test_help_imports_no_heavy_library():
    # `toolkit --help` must stay fast: building the parser imports none of the heavy libraries.
    code = ("import sys; from toolkit.cli import build_parser; build_parser().format_help(); "
            f"print([m for m in {HEAVY!r} if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_help_lists_the_commands(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for cmd in ("corpus", "plugins"):
        assert cmd in out


def test_noun_without_verb_prints_its_help(capsys):
    assert main(["corpus"]) == 2
    assert "make" in capsys.readouterr().out


def test_user_errors_are_one_line_with_exit_status_2(tmp_path, capsys):
    rc = main(["corpus", "info", str(tmp_path / "missing.h5")])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.startswith("toolkit: error: ") and "missing.h5" in err
    assert "Traceback" not in err


def test_corpus_info_prints_the_summary(tmp_path, capsys, random_db):
    p = random_db.save(tmp_path / "db.h5")
    assert main(["corpus", "info", str(p)]) == 0
    out = capsys.readouterr().out
    assert "samples    160" in out and "sequences  4" in out and "25 fps" in out
    assert "synthetic" in out
    assert "phones with fewer than 50 samples" in out
    assert main(["corpus", "info", str(p), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["samples"] == 160


@pytest.fixture
def fake_plugins():
    """Register a good and a broken plugin for the duration of one test."""
    registry.register_entry_point(SELECTORS_GROUP, "broken", "no_such_module_xyz:Selector")
    registry.register_entry_point(FEATURES_GROUP, "misnamed", "tests.fake_plugins:Misnamed")
    yield
    registry.unregister_entry_point(SELECTORS_GROUP, "broken")
    registry.unregister_entry_point(FEATURES_GROUP, "misnamed")
    registry.clear_cache()


def test_plugins_lists_broken_plugins_with_their_error(capsys, fake_plugins):
    assert main(["plugins"]) == 0
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("broken"))
    assert "FAILED" in line and "no_such_module_xyz" in line
    mis = next(ln for ln in out.splitlines() if ln.strip().startswith("misnamed"))
    assert "FAILED" in mis and "must be equal" in mis


def test_discovery_warns_and_unknown_names_list_the_installed(fake_plugins):
    registry.clear_cache()
    with pytest.warns(RuntimeWarning, match="plugin 'broken'"):
        registry.discover(SELECTORS_GROUP)
    from toolkit.errors import PluginError

    with pytest.raises(PluginError, match="unknown selector 'nope'; installed:"):
        registry.get_selector("nope")
    with pytest.raises(PluginError, match="'broken' is installed but failed to load"):
        registry.get_selector("broken")
