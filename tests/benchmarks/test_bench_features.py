"""Feature-space benchmarks on the built-in speaker: fit time and peak memory of every plugin
at 5000 and 20000 samples, LLE quality against scikit-learn's exact dense LLE, and the reuse
of umap's numba compile cache between runs.

Run with ``pytest tests/benchmarks/test_bench_features.py --benchmarks -s`` (``-s`` shows the
printed tables). Each fit runs in a fresh subprocess, so that its peak resident memory
(``ru_maxrss``: numpy and torch allocate outside tracemalloc's view) is its own; the peak
includes the interpreter, the libraries and the loaded database images (reported separately
as ``base``). The database is ``$TOOLKIT_BENCH_DB``, else ``/tmp/bi20k.h5``, else the
built-in speaker generated once into ``~/.cache/toolkit/bench/``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

SIZES = (5000, 20000)
#: (label, plugin, parameters): every plugin at its defaults, and LLE's landmark mode
CONFIGS = (("pca", "pca", {}), ("lle", "lle", {}),
           ("lle-landmarks", "lle", {"n_landmarks": 5000}), ("umap", "umap", {}),
           ("autoencoder", "autoencoder", {}))


@pytest.fixture(scope="session")
def bench_db() -> str:
    env = os.environ.get("TOOLKIT_BENCH_DB")
    if env:
        return env
    if Path("/tmp/bi20k.h5").exists():
        return "/tmp/bi20k.h5"
    path = Path.home() / ".cache" / "toolkit" / "bench" / "speaker20k.h5"
    if not path.exists():
        from toolkit.speaker import make_corpus

        # 20000 frames at 25 fps
        make_corpus(path, minutes=20000 / 25 / 60, fps=25.0, size=64, seed=0)
    return str(path)


WORKER = textwrap.dedent("""
    import json, resource, sys, time, warnings
    db_path, n, name, params = sys.argv[1], int(sys.argv[2]), sys.argv[3], json.loads(sys.argv[4])
    import h5py
    from toolkit.registry import make_feature_extractor
    # only the n images are read (not the whole database), so that the base memory is the
    # interpreter, the libraries and these images
    with h5py.File(db_path, "r") as f:
        if len(f["images"]) < n:
            raise SystemExit(f"{db_path} has only {len(f['images'])} samples, {n} asked")
        images = f["images"][:n]
    ext = make_feature_extractor(name, **params)
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        y = ext.fit_transform(images)
    fit = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"fit_s": fit, "peak_mb": peak, "base_mb": base, "shape": list(y.shape),
                      "warnings": [str(x.message)[:200] for x in w
                                   if issubclass(x.category, RuntimeWarning)]}))
""")


def _run_worker(db, n, name, params=None, env=None):
    out = subprocess.run([sys.executable, "-c", WORKER, db, str(n), name,
                          json.dumps(params or {})], capture_output=True, text=True,
                         env=env, timeout=1800)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("label, name, params", CONFIGS, ids=[c[0] for c in CONFIGS])
def test_bench_fit_time_and_peak_memory(benchmark, bench_db, label, name, params, n):
    result = {}

    def run():
        result.update(_run_worker(bench_db, n, name, params))

    benchmark.pedantic(run, rounds=1, iterations=1)
    benchmark.extra_info.update(result)
    print(f"\n[bench] {label:<14} n={n:<6} fit {result['fit_s']:7.1f} s   peak "
          f"{result['peak_mb']:7.0f} MB (base {result['base_mb']:5.0f} MB: interpreter, "
          f"libraries, images)   warnings: {result['warnings'] or 'none'}")
    assert result["shape"] == [n, 12]


def _lle_cost(x, n_neighbors, reg):
    """LLE's cost matrix M on input x, built as scikit-learn builds it."""
    from scipy import sparse
    from sklearn.manifold._locally_linear import barycenter_kneighbors_graph

    w = barycenter_kneighbors_graph(x, n_neighbors=n_neighbors, reg=reg)
    a = sparse.identity(len(x), format="csr") - w
    return (a.T @ a).tocsr()


def _compare(y, ref, m):
    """Max subspace angle (degrees), Procrustes disparity and cost ratio of y against ref."""
    from scipy.linalg import subspace_angles
    from scipy.spatial import procrustes

    yc = y - y.mean(axis=0)
    q, _ = np.linalg.qr(yc)  # the cost is defined for orthonormal coordinates
    cost = float(np.trace(q.T @ (m @ q)))
    rq, _ = np.linalg.qr(ref - ref.mean(axis=0))
    ref_cost = float(np.trace(rq.T @ (m @ rq)))
    angles = np.degrees(subspace_angles(yc, ref))
    return {"max_angle_deg": float(angles.max()), "median_angle_deg": float(np.median(angles)),
            "procrustes": float(procrustes(ref, y)[2]),
            "cost": cost, "exact_cost": ref_cost, "cost_ratio": cost / ref_cost}


def test_bench_lle_quality_against_sklearn_exact_dense(benchmark, bench_db):
    """Ours vs scikit-learn's LocallyLinearEmbedding(eigen_solver='dense') on 5000 images.

    Two references: on our reduced input (downscaled, 50 PCA components: isolates the
    eigensolver and the landmarks) and on the raw pixels (what the source would compute).
    Our fit is measured with all 5000 samples as landmarks (the default at this size) and
    with 1250 landmarks (the same 1:4 ratio the default uses at 20000 samples).
    """
    from sklearn.manifold import LocallyLinearEmbedding

    from toolkit.database import load_database
    from toolkit_plugins.lle import LLEFeatures

    images = load_database(bench_db).images[:5000]
    rows = {}

    def run():
        full = LLEFeatures().fit(images)
        land = LLEFeatures(n_landmarks=1250).fit(images)
        z = full.landmark_reduced_  # all 5000 are landmarks, in sample order
        for label, x in (("reduced input", z),
                         ("raw pixels", images.reshape(len(images), -1) / 255.0)):
            ref = LocallyLinearEmbedding(n_neighbors=20, n_components=12, reg=1e-3,
                                         eigen_solver="dense").fit(x)
            m = _lle_cost(x, 20, 1e-3)
            rows[f"all 5000 landmarks vs sklearn dense on {label}"] = _compare(
                full.embedding_, ref.embedding_, m)
            rows[f"1250 landmarks vs sklearn dense on {label}"] = _compare(
                land.embedding_, ref.embedding_, m)

    benchmark.pedantic(run, rounds=1, iterations=1)
    benchmark.extra_info.update(rows)
    print("\n[bench] LLE quality on 5000 images (cost = trace(Y^T M Y), Y orthonormal; "
          "ratio 1 = as good as exact)")
    for label, r in rows.items():
        print(f"[bench]   {label:<52} subspace angles: max {r['max_angle_deg']:6.2f}, median "
              f"{r['median_angle_deg']:6.2f} deg   "
              f"Procrustes {r['procrustes']:.2e}   cost ratio {r['cost_ratio']:.4f}")
    first = rows["all 5000 landmarks vs sklearn dense on reduced input"]
    assert first["max_angle_deg"] < 1.0 and first["cost_ratio"] < 1.001


def test_bench_umap_numba_cache_is_reused_between_runs(benchmark, tmp_path):
    """Import + fit of UMAP on 200 images, in a fresh process, with an empty numba cache
    (first run: compiles) and again with the cache the first run left."""
    code = textwrap.dedent("""
        import json, time
        t0 = time.perf_counter()
        from toolkit_plugins.umap_ import UMAPFeatures, _import_umap
        _import_umap()
        t1 = time.perf_counter()
        from toolkit.testing.features import make_check_images
        UMAPFeatures(n_epochs=50).fit(make_check_images(200))
        t2 = time.perf_counter()
        print(json.dumps({"import_s": t1 - t0, "fit_s": t2 - t1}))
    """)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    times = {}

    def run():
        for label in ("first run (empty cache)", "second run (cache reused)"):
            out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                 env=env, timeout=900)
            assert out.returncode == 0, out.stderr[-2000:]
            times[label] = json.loads(out.stdout.strip().splitlines()[-1])

    benchmark.pedantic(run, rounds=1, iterations=1)
    benchmark.extra_info.update(times)
    for label, t in times.items():
        print(f"\n[bench] umap {label:<26} import {t['import_s']:6.1f} s   fit of 200 images "
              f"{t['fit_s']:6.1f} s")
    assert any((tmp_path / "numba").rglob("*.nbi")), "numba wrote no cache index"
    first, second = times.values()
    assert second["import_s"] + second["fit_s"] < first["import_s"] + first["fit_s"]


def test_bench_lle_landmarks_against_the_full_solution_at_20000(benchmark, bench_db):
    """The landmark mode (5000 of 20000) against the exact sparse solution on all 20000."""
    import h5py
    from scipy.linalg import subspace_angles

    from toolkit_plugins.lle import LLEFeatures, barycenter_weights, reconstruction_operator

    with h5py.File(bench_db, "r") as f:
        images = f["images"][:20000]
    out = {}

    def run():
        full = LLEFeatures().fit(images)
        land = LLEFeatures(n_landmarks=5000).fit(images)
        z = full.landmark_reduced_
        ind = full.nn_.kneighbors(z, n_neighbors=21, return_distance=False)[:, 1:]
        a = reconstruction_operator(barycenter_weights(z, z[ind], 1e-3), ind)
        m = (a.T @ a).tocsr()

        def cost(y):
            q, _ = np.linalg.qr(y - y.mean(axis=0))
            return float(np.trace(q.T @ (m @ q)))

        angles = np.degrees(subspace_angles(land.embedding_ - land.embedding_.mean(axis=0),
                                            full.embedding_))
        out.update(min_angle_deg=float(angles.min()), max_angle_deg=float(angles.max()),
                   cost_ratio=cost(land.embedding_) / cost(full.embedding_))

    benchmark.pedantic(run, rounds=1, iterations=1)
    benchmark.extra_info.update(out)
    print(f"\n[bench] LLE 5000 landmarks vs exact on 20000: subspace angles "
          f"{out['min_angle_deg']:.1f} .. {out['max_angle_deg']:.1f} deg, "
          f"cost ratio {out['cost_ratio']:.3g}")
    assert out["cost_ratio"] >= 1 - 1e-6  # the exact solution minimises the cost
