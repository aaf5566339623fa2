"""Speed-up of `toolkit compare` on a Dask LocalCluster of 1 and 2 worker processes (issue 15).

The default comparison (``configs/default.toml``: the built-in speaker, lle and pca, viterbi,
beam and greedy) or, with ``$TOOLKIT_BENCH_DB``, the same on that database. The feature
spaces are fitted (and cached) before timing, so both runs time the same work: the
selections on the cluster and the scoring here. Each cluster is started before its timing
and closed after. Nothing here asserts a time: the wall times, the speed-up and the
workers go to ``extra_info`` and are printed (run with ``-s``).

Run: ``pytest tests/benchmarks/test_bench_cluster.py --benchmarks -s``; on a shared or
loaded machine the speed-up says little (report the load with it).
"""

from __future__ import annotations

import os
import time

import pytest

from toolkit.config import load_config
from toolkit.evaluation.compare import run_compare
from toolkit.evaluation.executor import Executor
from toolkit.evaluation.protocol import open_database, split_sequences
from toolkit.features import fit_feature_space

pytest.importorskip("pytest_benchmark")
pytest.importorskip("distributed")

TIMES: dict[int, float] = {}


@pytest.fixture(scope="module")
def setup():
    ov = {"report": {"videos": 0}}
    if os.environ.get("TOOLKIT_BENCH_DB"):
        ov["corpus"] = {"db": os.environ["TOOLKIT_BENCH_DB"]}
    cfg = load_config(overrides=ov)
    db = open_database(cfg)
    test_os = split_sequences(db, cfg["split"]["test_fraction"], cfg["split"]["seed"],
                              cfg["split"]["test_sequences"])
    for name in cfg["features"]["names"]:  # fitted once, cached for both runs
        fit_feature_space(db, name, cfg["features"]["params"].get(name, {}),
                          exclude_os=tuple(test_os))
    return cfg, db


@pytest.mark.parametrize("workers", [1, 2])
def test_bench_compare_on_local_cluster(benchmark, setup, workers):
    cfg, db = setup
    with Executor(cluster=f"local:{workers}", log=lambda *a: None) as ex:
        def run():
            t0 = time.perf_counter()
            res = run_compare(cfg, db=db, executor=ex, log=lambda *a: None)
            TIMES[workers] = time.perf_counter() - t0
            return res

        res = benchmark.pedantic(run, rounds=1, iterations=1)
    n_tasks = sum(len(c["sequences"]) for c in res["combinations"].values())
    benchmark.extra_info.update(workers=workers, wall_seconds=TIMES[workers], tasks=n_tasks,
                                samples=len(db), load_average=os.getloadavg()[0])
    line = (f"\ncompare on LocalCluster({workers} workers): {TIMES[workers]:.1f} s, "
            f"{n_tasks} selections, load average {os.getloadavg()[0]:.1f} on "
            f"{os.cpu_count()} cores")
    if workers == 2 and 1 in TIMES:
        speedup = TIMES[1] / TIMES[2]
        benchmark.extra_info["speedup"] = speedup
        line += f"; speed-up 1 -> 2 workers: {speedup:.2f}x"
    print(line)
