"""Feature-space benchmarks on the built-in speaker: fit time and peak memory of every plugin
at 5000 and 20000 samples, LLE quality against scikit-learn's exact dense LLE, and the reuse
of umap's numba compile cache between runs.

Run with ``pytest tests/benchmarks/test_bench_features.py --benchmarks -s`` (``-s`` shows the
printed tables). Each fit runs in a fresh subprocess, so that its peak resident memory
(``ru_maxrss``: numpy and torch allocate outside tracemalloc's view) is its own; the peak
includes the interpreter, the libraries and the loaded database images (reported separately
as ``base``). The database is ``$TOOLKIT_BENCH_DB``, else ``/tmp/bi20k.h5``, else the
built-in speaker generated once into ``~/.cache/toolkit/bench/``; ``$TOOLKIT_BENCH_DB`` may
list several (comma-separated), and each size then reads the first with enough samples.
The sizes are ``$TOOLKIT_BENCH_SIZES`` (default ``5000,20000``); after the fits, one table
prints every plugin's time and peak memory side by side with the growth exponent between
consecutive sizes, and LLE's time per stage (neighbours, weights, factorisation,
eigensolver). For the three sizes of issue 19::

    TOOLKIT_BENCH_DB=bi20k.h5,bi60k.h5,bi90k.h5 TOOLKIT_BENCH_SIZES=20000,60000,90000 \
        pytest tests/benchmarks/test_bench_features.py --benchmarks -s -k "fit"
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

#: Training sizes of the fit benchmark: ``$TOOLKIT_BENCH_SIZES`` (comma-separated, e.g.
#: ``20000,60000,90000``), else 5000 and 20000.
SIZES = tuple(int(x) for x in os.environ.get("TOOLKIT_BENCH_SIZES", "5000,20000").split(",")
              if x.strip())
#: (label, plugin, parameters): every plugin at its defaults, and LLE's landmark mode
CONFIGS = (("pca", "pca", {}), ("lle", "lle", {}),
           ("lle-landmarks", "lle", {"n_landmarks": 5000}), ("umap", "umap", {}),
           ("autoencoder", "autoencoder", {}))


def _bench_dbs() -> list[str]:
    env = os.environ.get("TOOLKIT_BENCH_DB")
    return [p.strip() for p in env.split(",") if p.strip()] if env else []


def _db_for(n: int, default: str) -> str:
    """The first of ``$TOOLKIT_BENCH_DB``'s databases with at least ``n`` samples."""
    import h5py

    for path in _bench_dbs():
        with h5py.File(path, "r") as f:
            if len(f["images"]) >= n:
                return path
    return default


@pytest.fixture(scope="session")
def bench_db() -> str:
    env = _bench_dbs()
    if env:
        return env[0]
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
    stages = {k: float(v) for k, v in getattr(ext, "fit_timings_", {}).items()}
    print(json.dumps({"fit_s": fit, "peak_mb": peak, "base_mb": base, "shape": list(y.shape),
                      "stages": stages,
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
        result.update(_run_worker(_db_for(n, bench_db), n, name, params))

    benchmark.pedantic(run, rounds=1, iterations=1)
    benchmark.extra_info.update(result)
    _FITS[label, n] = result
    print(f"\n[bench] {label:<14} n={n:<6} fit {result['fit_s']:7.1f} s   peak "
          f"{result['peak_mb']:7.0f} MB (base {result['base_mb']:5.0f} MB: interpreter, "
          f"libraries, images)   warnings: {result['warnings'] or 'none'}")
    if result.get("stages"):
        print("[bench]   stages: " + ", ".join(f"{k} {v:.1f} s"
                                               for k, v in result["stages"].items()))
    assert result["shape"] == [n, 12]


#: (label, n) -> what the fit benchmark measured, for the side-by-side table
_FITS: dict = {}


def test_bench_fit_table_side_by_side(benchmark):
    """Every plugin's fit time and peak memory at every size, in one table, with the
    growth exponent ``log(t2 / t1) / log(n2 / n1)`` between consecutive sizes."""
    if not _FITS:
        pytest.skip("no fit benchmark ran (select them with -k fit)")
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)
    sizes = sorted({n for _, n in _FITS})
    labels = [c[0] for c in CONFIGS if any((c[0], n) in _FITS for n in sizes)]
    head = "".join(f"{f'n={n}':>22}" for n in sizes)
    print(f"\n[bench] fit time and peak memory (s / MB; growth exponent of the time)\n"
          f"[bench] {'':<14}{head}")
    for label in labels:
        cells, prev = [], None
        for n in sizes:
            r = _FITS.get((label, n))
            if r is None:
                cells.append(f"{'-':>22}")
                continue
            grow = ""
            if prev is not None:
                grow = f" ^{np.log(r['fit_s'] / prev[1]['fit_s']) / np.log(n / prev[0]):.1f}"
            cells.append(f"{r['fit_s']:7.1f} / {r['peak_mb']:6.0f}{grow:>5}")
            prev = (n, r)
        print(f"[bench] {label:<14}" + "".join(f"{c:>22}" for c in cells))
    for label in labels:
        stages = [(n, _FITS[label, n].get("stages")) for n in sizes if (label, n) in _FITS]
        if not any(s for _, s in stages):
            continue
        print(f"[bench] {label} time per stage (s):" + "".join(
            f"{f'n={n}':>10}" for n, _ in stages))
        for stage in stages[0][1]:
            print(f"[bench]   {stage:<18}" + "".join(
                f"{s.get(stage, float('nan')):>10.1f}" for _, s in stages))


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


def _downstream(y, db, n):
    """What the costs use an embedding for: 5-NN viseme accuracy and 5-NN regression error
    of the mouth height and width (px), both 5-fold by sequence, and the median step
    between consecutive frames relative to the spread (smaller: smoother trajectories)."""
    from sklearn.model_selection import GroupKFold, cross_val_predict, cross_val_score
    from sklearn.neighbors import KNeighborsClassifier, KNeighborsRegressor

    from toolkit.data.phones import viseme_of

    os_, geo = db.os[:n], db.geometry[:n, :2].astype(np.float64)
    vis = np.array([viseme_of(db.inventory[p]) for p in db.phone[:n]])
    y = (y - y.mean(axis=0)) / y.std(axis=0)
    cv = GroupKFold(5)
    acc = cross_val_score(KNeighborsClassifier(5), y, vis, groups=os_, cv=cv).mean()
    pred = cross_val_predict(KNeighborsRegressor(5), y, geo, groups=os_, cv=cv)
    rmse = np.sqrt(((pred - geo) ** 2).mean(axis=0))
    same = os_[1:] == os_[:-1]
    step = np.linalg.norm(np.diff(y, axis=0), axis=1)[same]
    return {"viseme_acc": float(acc), "height_rmse_px": float(rmse[0]),
            "width_rmse_px": float(rmse[1]),
            "step_over_spread": float(np.median(step) / np.linalg.norm(y, axis=1).mean())}


def test_bench_lle_quality_against_sklearn_exact_dense(benchmark, bench_db):
    """Ours vs scikit-learn's LocallyLinearEmbedding(eigen_solver='dense') on 5000 images.

    Two references: on the 2 x 2 box-filtered images our LLE works on (isolates the
    candidate search and the eigensolver: should be identical) and on the raw pixels (what
    the source would compute; the box filter changes the embedding). Our fit is measured
    with all 5000 samples as landmarks (the default) and with 1250 landmarks. Besides the
    geometric comparison, every embedding is scored on what the costs need from it.
    """
    from sklearn.manifold import LocallyLinearEmbedding
    from toolkit_plugins.lle import LLEFeatures
    from toolkit_plugins.pca import PCAFeatures

    from toolkit.data.database import load_database
    from toolkit.features.preprocessing import box_sums

    db = load_database(bench_db)
    n = 5000
    images = db.images[:n]
    rows, scores = {}, {}

    def run():
        full = LLEFeatures().fit(images)
        land = LLEFeatures(n_landmarks=1250).fit(images)
        scores["ours (all 5000)"] = _downstream(full.embedding_, db, n)
        scores["ours (1250 landmarks)"] = _downstream(land.embedding_, db, n)
        scores["pca (12 components)"] = _downstream(PCAFeatures().fit_transform(images), db, n)
        for label, x in (("box-filtered input", box_sums(images, 2).reshape(n, -1) / 1020.0),
                         ("raw pixels", images.reshape(n, -1) / 255.0)):
            ref = LocallyLinearEmbedding(n_neighbors=20, n_components=12, reg=1e-3,
                                         eigen_solver="dense").fit(x)
            m = _lle_cost(x, 20, 1e-3)
            rows[f"all 5000 vs sklearn dense on {label}"] = _compare(
                full.embedding_, ref.embedding_, m)
            rows[f"1250 landmarks vs sklearn dense on {label}"] = _compare(
                land.embedding_, ref.embedding_, m)
            scores[f"sklearn dense on {label}"] = _downstream(ref.embedding_, db, n)

    benchmark.pedantic(run, rounds=1, iterations=1)
    benchmark.extra_info.update(rows=rows, scores=scores)
    print("\n[bench] LLE quality on 5000 images (cost = trace(Y^T M Y), Y orthonormal; "
          "ratio 1 = as good as exact)")
    for label, r in rows.items():
        print(f"[bench]   {label:<48} subspace angles: max {r['max_angle_deg']:6.2f}, median "
              f"{r['median_angle_deg']:6.2f} deg   "
              f"Procrustes {r['procrustes']:.2e}   cost ratio {r['cost_ratio']:.4f}")
    print("[bench] what the embedding gives the costs (5-fold by sequence): viseme 5-NN "
          "accuracy, height/width 5-NN RMSE (px), median frame step / spread")
    for label, r in scores.items():
        print(f"[bench]   {label:<36} viseme {r['viseme_acc']:.3f}   height "
              f"{r['height_rmse_px']:.2f}  width {r['width_rmse_px']:.2f}   step "
              f"{r['step_over_spread']:.3f}")
    first = rows["all 5000 vs sklearn dense on box-filtered input"]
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


def _exact_knn(sums, scale, k):
    """Brute-force k nearest neighbours (self excluded) of block-sum rows, in float64."""
    x = sums * scale
    sq = np.einsum("ij,ij->i", x, x)
    out = np.empty((len(x), k), np.int64)
    for s in range(0, len(x), 1000):
        d = sq[s:s + 1000, None] + sq[None, :] - 2 * x[s:s + 1000] @ x.T
        d[np.arange(len(d)), np.arange(s, s + len(d))] = np.inf
        out[s:s + 1000] = np.argsort(d, axis=1)[:, :k]
    return out


def test_bench_lle_landmarks_against_the_full_solution_at_20000(benchmark, bench_db):
    """The landmark mode (5000 of 20000) against the exact sparse solution on all 20000,
    and the exact solution's neighbours against a float64 brute-force search."""
    import h5py
    from scipy.linalg import subspace_angles
    from toolkit_plugins.lle import LLEFeatures
    from toolkit_plugins.lle.eigensolver import reconstruction_operator
    from toolkit_plugins.lle.neighbours import (
        exact_neighbours,
        local_grams,
        query_blocks,
        weights_from_gram,
    )

    with h5py.File(bench_db, "r") as f:
        images = f["images"][:20000]
    out = {}

    def run():
        full = LLEFeatures().fit(images)
        land = LLEFeatures(n_landmarks=5000).fit(images)
        # the exact solution's own cost matrix, from brute-force neighbours
        sums, scale, z = full.landmark_sums_, full.scale_, full.landmark_reduced_
        ind = _exact_knn(sums, scale, 20)
        ours, settled = exact_neighbours(sums, z, sums, full.nn_, 20, 61, scale,
                                         self_index=np.arange(len(z)))
        out.update(same_neighbours=float(np.mean(
            (np.sort(ours, axis=1) == np.sort(ind, axis=1)).all(axis=1))),
            certified=settled)
        w = weights_from_gram(local_grams(sums, sums, ind, scale, query_blocks(ind)), 1e-3)
        a = reconstruction_operator(w, ind)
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
    print(f"[bench] LLE exact neighbours at 20000: {100 * out['same_neighbours']:.2f} % of "
          f"the samples have the brute-force float64 neighbour set; "
          f"{100 * out['certified']:.2f} % settled by the PCA bound, the rest by brute force")
    assert out["cost_ratio"] >= 1 - 1e-6  # the exact solution minimises the cost
    assert out["same_neighbours"] > 0.999
