"""The dependencies the design card names are the ones installed and recorded."""

from __future__ import annotations

import tomllib
from importlib import metadata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_opencv_is_the_contrib_build_and_alone():
    cv2 = pytest.importorskip("cv2")
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    assert any(d.startswith("opencv-contrib-python-headless") for d in deps)
    assert not any(d.startswith(("opencv-python", "opencv-python-headless")) for d in deps)
    assert metadata.version("opencv-contrib-python-headless")
    # the two wheels write the same cv2 package: only one may be installed
    for other in ("opencv-python-headless", "opencv-python", "opencv-contrib-python"):
        with pytest.raises(metadata.PackageNotFoundError):
            metadata.version(other)
    assert hasattr(cv2, "ximgproc") and hasattr(cv2, "face")  # contrib-only modules


def test_results_record_the_opencv_that_is_installed():
    from toolkit.evaluation.results import environment

    pk = environment()["packages"]
    assert pk["opencv-contrib-python-headless"] == metadata.version(
        "opencv-contrib-python-headless")
    assert "opencv-python-headless" not in pk
