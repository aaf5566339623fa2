"""Shared fixtures. Benchmarks under tests/benchmarks run only with --benchmarks."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("TOOLKIT_PROGRESS", "0")


def pytest_addoption(parser):
    parser.addoption("--benchmarks", action="store_true", default=False,
                     help="also collect tests/benchmarks (pytest-benchmark)")


def pytest_ignore_collect(collection_path, config):
    if "benchmarks" in collection_path.parts and not config.getoption("--benchmarks"):
        return True
    return None


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    """Each test session caches into its own folder, never the user's ~/.cache/toolkit."""
    monkeypatch.setenv("TOOLKIT_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


@pytest.fixture
def random_db():
    from toolkit.testing import random_database

    return random_database()
