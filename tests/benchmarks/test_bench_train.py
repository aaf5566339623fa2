"""Speed of the default ``toolkit train`` on the built-in speaker (issue 15, Faster
evaluations: at most 60 s on 2 cores, 136 s before), and of what it repeats per lattice.

Training builds one lattice per re-synthesised sequence and parameter set (hundreds); the
per-database tables (sample contexts, same-sequence neighbour table) are now cached per
database (:func:`toolkit.selection.neighbours.cached_table`) instead of being rebuilt for
each. ``test_bench_lattice_tables`` times one lattice of a training sequence with a warm
and with an emptied cache; ``test_bench_train_default`` runs the whole default command once
(``$TOOLKIT_BENCH_TRAIN_DB`` picks the database; default: the cached built-in speaker).

Run: ``pytest tests/benchmarks/test_bench_train.py --benchmarks -s``.
"""

from __future__ import annotations

import os

import pytest

pytest.importorskip("pytest_benchmark")


@pytest.fixture(scope="module")
def db_path(tmp_path_factory):
    path = os.environ.get("TOOLKIT_BENCH_TRAIN_DB")
    if path:
        return path
    from toolkit.speaker import make_corpus

    path = str(tmp_path_factory.mktemp("train") / "bi.h5")
    make_corpus(path, minutes=10.0, fps=25.0, size=64, seed=0)
    return path


@pytest.mark.parametrize("warm", [True, False], ids=["cached", "rebuilt"])
def test_bench_lattice_tables(benchmark, db_path, warm):
    from toolkit.data.database import load_database
    from toolkit.features import fit_feature_space
    from toolkit.selection import (
        CostParams,
        lattice_from_database,
        neighbours,
        sequence_targets,
    )

    db = load_database(db_path)
    space = fit_feature_space(db, "pca", {"n_components": 12}, exclude_os=[0])
    t = sequence_targets(db, 1)

    def one():
        if not warm:
            neighbours._TABLES.clear()
        return lattice_from_database(db, space, t, CostParams(), exclude_os=[0, 1])

    one()
    benchmark.pedantic(one, rounds=20, iterations=1, warmup_rounds=1)
    print(f"\nlattice of one training sequence ({len(t)} targets, {len(db)} samples), "
          f"tables {'cached' if warm else 'rebuilt'}: {benchmark.stats.stats.mean * 1000:.1f} ms")


def test_bench_train_default(benchmark, db_path, tmp_path):
    from toolkit.cli import main

    def run():
        out = tmp_path / f"out{len(list(tmp_path.iterdir()))}"
        assert main(["train", "--db", db_path, "--out", str(out)]) == 0

    benchmark.pedantic(run, rounds=1, iterations=1)
    print(f"\ntoolkit train (default) on {db_path}: {benchmark.stats.stats.mean:.1f} s "
          "(issue 15 target: <= 60 s on 2 cores)")
