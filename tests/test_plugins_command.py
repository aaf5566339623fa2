"""`toolkit plugins`: every kind listed, columns aligned whatever the package names."""

from __future__ import annotations

import sys

import pytest

from toolkit import FEATURES_GROUP, LANDMARKS_GROUP, METRICS_GROUP, SELECTORS_GROUP, registry
from toolkit.cli import main
from toolkit.commands.plugins import HEADER

LONG = "toolkit-plugin-with-a-really-remarkably-long-distribution-name"


@pytest.fixture
def long_named_package(tmp_path, monkeypatch):
    """An installed package (a dist-info on sys.path) with a long name and a metric."""
    (tmp_path / "long_metric.py").write_text(
        "from toolkit.evaluation.metrics import Metric\n\n\n"
        "class Long(Metric):\n"
        "    name = 'long'\n    direction = 0\n    label = 'frames'\n    needs = ()\n"
        "    version = '2.5'\n\n"
        "    def _score(self, pair):\n        return float(pair.frames)\n")
    dist = tmp_path / "toolkit_plugin_long-10.20.30.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {LONG}\nVersion: 10.20.30\n")
    (dist / "entry_points.txt").write_text(f"[{METRICS_GROUP}]\nlong = long_metric:Long\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    registry.clear_cache()
    yield
    sys.modules.pop("long_metric", None)
    registry.clear_cache()


def test_plugins_lists_every_kind_in_aligned_columns(long_named_package, capsys):
    assert main(["plugins"]) == 0
    lines = capsys.readouterr().out.splitlines()
    titles = [ln for ln in lines if not ln.startswith(" ")]
    assert titles == [f"feature spaces ({FEATURES_GROUP}):", f"selectors ({SELECTORS_GROUP}):",
                      f"metrics ({METRICS_GROUP}):",
                      f"landmark sources ({LANDMARKS_GROUP}):"]
    rows = [ln for ln in lines if ln.startswith("  ")]
    long_row = next(ln for ln in rows if ln.split()[0] == "long")
    assert f"{LONG} 10.20.30" in long_row and "v2.5" in long_row and long_row.endswith("ok")
    # every column starts at the same place on every line, header included
    starts = [rows[0].index(h) for h in HEADER]
    assert starts == sorted(starts)
    found = {n: info for g in registry.GROUPS.values() for n, info in registry.discover(g).items()}
    assert len(rows) == 1 + len(found)
    for ln in rows[1:]:
        info = found[ln.split()[0]]
        assert ln[starts[1]:].startswith(info.package or "-"), ln
        assert ln[starts[2]:].startswith("v"), ln
        assert ln[starts[3]:].startswith(info.value), ln
        assert ln[starts[4]:].startswith("ok" if info.ok else "FAILED"), ln
    for builtin in ("pca", "viterbi", "pixel_rmse", "rtf"):
        assert any(ln.split()[0] == builtin and ln.endswith("ok") for ln in rows), builtin
