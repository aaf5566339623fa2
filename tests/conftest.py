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


@pytest.fixture(scope="session")
def small_corpus_path(tmp_path_factory):
    """A one-minute built-in speaker with 32x32 mouths, generated once per test session."""
    from toolkit.speaker import make_corpus

    path = tmp_path_factory.mktemp("corpus") / "small.h5"
    make_corpus(path, minutes=1.0, fps=25.0, size=32, seed=3)
    return path


@pytest.fixture(scope="session")
def small_corpus(small_corpus_path):
    from toolkit.data.database import load_database

    return load_database(small_corpus_path)
