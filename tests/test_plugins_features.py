"""The built-in feature plugins: conformance checks, scikit-learn's own checks, and what each
plugin promises beyond the contract (PCA and LLE against scikit-learn, out-of-sample LLE,
a reproducible and reloadable autoencoder, clear errors for missing dependencies)."""

from __future__ import annotations

import importlib.util
import pickle
import platform
import sys

import numpy as np
import pytest
from sklearn.utils.estimator_checks import parametrize_with_checks as sklearn_checks
from toolkit_plugins.autoencoder import AutoencoderFeatures
from toolkit_plugins.lle import LLEFeatures, pardiso
from toolkit_plugins.lle.eigensolver import (
    DENSE_BELOW,
    bottom_eigenvectors,
    fill_reducing_order,
    preconditioner_lu,
    reconstruction_operator,
    resolve_factorisation,
)
from toolkit_plugins.lle.neighbours import (
    barycenter_weights,
    exact_neighbours,
    local_grams,
    query_blocks,
)
from toolkit_plugins.pca import PCAFeatures
from toolkit_plugins.umap_ import UMAPFeatures

from toolkit.errors import MissingDependencyError, PluginError
from toolkit.features.preprocessing import box_sums
from toolkit.testing import parametrize_with_checks
from toolkit.testing.features import make_check_images

# Small settings keep the conformance run to seconds; the checks clone these, parameters
# included, so they test exactly these configurations.
BUILTINS = [PCAFeatures(), LLEFeatures(), UMAPFeatures(n_epochs=30),
            AutoencoderFeatures(epochs=2)]


@parametrize_with_checks(BUILTINS)
def test_builtin_plugins_pass_the_conformance_checks(obj, check):
    check()


# --- scikit-learn's own estimator checks ----------------------------------------------
# Our extractors take uint8 images (n, h, w, 3); scikit-learn's data checks feed 2-D float
# X (n_samples, n_features). Those checks are expected to fail, each for the reason below;
# the API checks (cloning, parameters, repr, tags, unfitted errors) must pass.
_TWO_D = ("feeds 2-D X (n_samples, n_features); a FeatureExtractor takes uint8 images "
          "(n, h, w, 3) by contract and rejects 2-D input with a ValueError")
_MESSAGE = ("expects scikit-learn's wording for bad 2-D input; ours rejects the 2-D array "
            "first, with a message naming the image contract")
SKLEARN_EXPECTED_FAILURES = {
    **{name: _TWO_D for name in (
        "check_fit_score_takes_y", "check_estimators_overwrite_params",
        "check_dont_overwrite_parameters", "check_estimators_fit_returns_self",
        "check_readonly_memmap_input", "check_n_features_in_after_fitting",
        "check_estimators_dtypes", "check_dtype_object", "check_pipeline_consistency",
        "check_estimators_pickle", "check_f_contiguous_array_estimator",
        "check_transformer_data_not_an_array", "check_transformer_general",
        "check_transformer_preserve_dtypes", "check_methods_sample_order_invariance",
        "check_methods_subset_invariance", "check_dict_unchanged", "check_fit_idempotent",
        "check_fit_check_is_fitted", "check_n_features_in", "check_fit2d_predict1d")},
    **{name: _MESSAGE for name in (
        "check_complex_data", "check_estimators_empty_data_messages", "check_fit2d_1sample",
        "check_fit2d_1feature", "check_positive_only_tag_during_fit")},
    "check_estimators_nan_inf": "uint8 images cannot hold NaN or inf; the float 2-D X it "
                                "passes is refused for its shape before any NaN test",
    "check_estimator_sparse_tag": "sparse 2-D input is not images; refused for its shape",
    "check_estimator_sparse_array": "sparse 2-D input is refused for its shape, and the "
                                    "message names the image contract, not sparsity",
    "check_estimator_sparse_matrix": "as check_estimator_sparse_array",
}


@sklearn_checks([PCAFeatures(), LLEFeatures(), UMAPFeatures(), AutoencoderFeatures(epochs=1)],
                expected_failed_checks=lambda est: SKLEARN_EXPECTED_FAILURES, xfail_strict=True)
def test_builtin_plugins_with_sklearn_estimator_checks(estimator, check):
    check(estimator)


# --- PCA ------------------------------------------------------------------------------


def test_pca_matches_sklearn_exact_pca():
    from sklearn.decomposition import PCA

    images = make_check_images(120, size=16)
    ours = PCAFeatures(n_components=5).fit(images)
    ref = PCA(5, svd_solver="full").fit(images.reshape(120, -1) / 255.0)
    np.testing.assert_allclose(ours.explained_variance_, ref.explained_variance_, rtol=1e-4)
    np.testing.assert_allclose(ours.explained_variance_ratio_, ref.explained_variance_ratio_,
                               rtol=1e-4)
    cosines = np.abs(np.sum(ours.components_ * ref.components_, axis=1))
    np.testing.assert_allclose(cosines, 1.0, atol=1e-4)
    y = ours.transform(images)
    np.testing.assert_allclose(np.abs(y), np.abs(ref.transform(images.reshape(120, -1) / 255)),
                               atol=1e-4)


def test_pca_rejects_more_components_than_images():
    with pytest.raises(ValueError, match="n_components=50 must be between 1 and"):
        PCAFeatures(n_components=50).fit(make_check_images(20))


# --- LLE ------------------------------------------------------------------------------


def test_lle_solver_matches_sklearn_dense_lle_on_the_same_input():
    from scipy.linalg import subspace_angles
    from sklearn.manifold import LocallyLinearEmbedding

    images = make_check_images(300, size=16)
    ours = LLEFeatures(n_components=4, n_neighbors=12, pca_components=0, downscale=1)
    ours.fit(images)
    x = images.reshape(300, -1) / 255.0
    ref = LocallyLinearEmbedding(n_neighbors=12, n_components=4, eigen_solver="dense",
                                 reg=1e-3).fit(x)
    angles = np.degrees(subspace_angles(ours.embedding_, ref.embedding_))
    assert angles.max() < 1.0, angles
    # the reconstruction error (LLE's own objective) must not be worse than the exact one
    assert ours.reconstruction_error_ <= ref.reconstruction_error_ * (1 + 1e-3) + 1e-12


def test_lle_default_equals_sklearn_dense_lle_of_the_box_filtered_images():
    """The PCA only proposes candidates: neighbours and weights are those of the 2 x 2
    box-filtered pixels, so the result is scikit-learn's exact LLE of those images."""
    from scipy.linalg import subspace_angles
    from sklearn.manifold import LocallyLinearEmbedding

    images = make_check_images(400, size=32)
    ours = LLEFeatures(n_components=4, n_neighbors=12, pca_components=10).fit(images)
    x = box_sums(images, 2).reshape(400, -1) / (4 * 255.0)
    ref = LocallyLinearEmbedding(n_neighbors=12, n_components=4, eigen_solver="dense",
                                 reg=1e-3).fit(x)
    angles = np.degrees(subspace_angles(ours.embedding_, ref.embedding_))
    assert angles.max() < 0.1, angles
    np.testing.assert_allclose(ours.reconstruction_error_, ref.reconstruction_error_,
                               rtol=1e-4)


@pytest.mark.parametrize("n_candidates", [6, 40], ids=["few-candidates", "default-like"])
def test_lle_exact_neighbours_equal_a_brute_force_search(n_candidates):
    from sklearn.neighbors import NearestNeighbors

    images = make_check_images(600, size=16, seed=4)
    sums = box_sums(images, 1).reshape(600, -1)
    x = sums / 255.0
    # a 3-D orthonormal projection proposes the candidates
    basis = np.linalg.qr(np.random.default_rng(0).standard_normal((x.shape[1], 3)))[0]
    z = x @ basis
    index = NearestNeighbors().fit(z)
    got, settled = exact_neighbours(sums, z, sums, index, 5, n_candidates, 1 / 255.0,
                                    self_index=np.arange(600))
    d = ((x[:, None, :] - x[None, :, :]) ** 2).sum(-1)
    np.fill_diagonal(d, np.inf)
    want = np.argsort(d, axis=1, kind="stable")[:, :5]
    np.testing.assert_array_equal(np.sort(got, axis=1), np.sort(want, axis=1))
    if n_candidates == 6:
        assert settled < 0.9  # the brute-force search did the rest
    # held-out queries (no self to exclude) against the first 400 as training rows
    index = NearestNeighbors().fit(z[:400])
    got, _ = exact_neighbours(sums[400:], z[400:], sums[:400], index, 5, n_candidates,
                              1 / 255.0)
    want = np.argsort(d[400:, :400], axis=1, kind="stable")[:, :5]
    np.testing.assert_array_equal(np.sort(got, axis=1), np.sort(want, axis=1))
    assert len(query_blocks(want, 128, graph=False)) == 2


def test_lle_local_grams_equal_the_direct_products():
    images = make_check_images(300, size=16, seed=5)
    sums = box_sums(images, 2).reshape(300, -1)
    x = sums / (4 * 255.0)
    nbr = np.random.default_rng(1).integers(0, 300, size=(300, 7))
    gram = local_grams(sums, sums, nbr, 1 / (4 * 255.0), query_blocks(nbr, 64))
    diff = x[nbr] - x[:, None, :]
    want = np.einsum("nkd,njd->nkj", diff, diff)
    np.testing.assert_allclose(gram, want, rtol=1e-4, atol=1e-4 * np.abs(want).max())


def test_lle_lobpcg_and_dense_solvers_agree():
    images = make_check_images(DENSE_BELOW + 200, size=8)
    a = LLEFeatures(n_components=3, eigen_solver="lobpcg").fit(images)
    b = LLEFeatures(n_components=3, eigen_solver="dense").fit(images)
    np.testing.assert_allclose(a.eigenvalues_, b.eigenvalues_, rtol=1e-5, atol=1e-12)
    np.testing.assert_allclose(a.embedding_, b.embedding_, atol=1e-5)


def _random_lle_operator(n=400, k=8, seed=0):
    """``I - W`` of LLE on random 3-D points (in random order)."""
    from sklearn.neighbors import NearestNeighbors

    x = np.random.default_rng(seed).standard_normal((n, 3))
    ind = NearestNeighbors(n_neighbors=k + 1).fit(x).kneighbors(x, return_distance=False)[:, 1:]
    return reconstruction_operator(barycenter_weights(x, x[ind], 1e-3), ind)


def test_lle_nested_dissection_order_is_a_permutation_that_reduces_fill():
    from scipy import sparse
    from scipy.sparse.linalg import splu

    a = _random_lle_operator(n=1500, k=10)
    perm = fill_reducing_order(a)
    np.testing.assert_array_equal(np.sort(perm), np.arange(1500))
    shifted = (a + 1e-6 * sparse.identity(1500)).tocsc()
    natural = splu(shifted, permc_spec="NATURAL")
    ordered = splu(shifted.tocsr()[perm][:, perm].tocsc(), permc_spec="NATURAL",
                   diag_pivot_thresh=1e-3, options={"SymmetricMode": True})
    assert ordered.L.nnz + ordered.U.nnz < 0.5 * (natural.L.nnz + natural.U.nnz)


@pytest.mark.parametrize("with_metis", [True, False], ids=["metis", "colamd"])
def test_lle_preconditioner_inverts_the_shifted_cost_matrix(monkeypatch, with_metis):
    from scipy import sparse

    a = _random_lle_operator()
    n = a.shape[0]
    if not with_metis:
        monkeypatch.setitem(sys.modules, "pymetis", None)  # import pymetis -> ImportError
    shift = 1e-3
    if with_metis:
        solve = preconditioner_lu(a, shift, "superlu")
    else:
        with pytest.warns(RuntimeWarning, match="pymetis is not installed"):
            solve = preconditioner_lu(a, shift, "superlu")
    s = (a + shift * sparse.identity(n)).tocsc()
    x = np.random.default_rng(1).standard_normal((n, 3))
    b = s.T @ (s @ x)
    np.testing.assert_allclose(solve(b), x, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(solve(b[:, 0]), x[:, 0], rtol=1e-6, atol=1e-6)


PARDISO_EXPECTED = sys.platform.startswith("linux") and platform.machine() == "x86_64"
needs_pardiso = pytest.mark.skipif(not pardiso.available() and not PARDISO_EXPECTED,
                                   reason="Intel MKL PARDISO is x86-64 only")


@needs_pardiso
def test_lle_pardiso_preconditioner_inverts_the_shifted_cost_matrix():
    # on x86-64 Linux the mkl wheel is a dependency: not loading it is a failure, not a skip
    from scipy import sparse

    a = _random_lle_operator()
    n = a.shape[0]
    s = (a + 1e-3 * sparse.identity(n)).tocsc()
    solve = preconditioner_lu(a, 1e-3, "pardiso")
    x = np.random.default_rng(1).standard_normal((n, 3))
    b = s.T @ (s @ x)
    np.testing.assert_allclose(solve(b), x, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(solve(b[:, 0]), x[:, 0], rtol=1e-6, atol=1e-6)
    assert solve.nnz >= a.nnz
    solve.close()
    with pytest.raises(RuntimeError, match="closed"):
        solve(b)


@needs_pardiso
def test_pardiso_lu_solves_plainly_and_transposed_from_one_factor():
    from scipy import sparse
    from scipy.sparse.linalg import spsolve
    from toolkit_plugins.lle.pardiso import PardisoLU

    rng = np.random.default_rng(3)
    # unsymmetric values and pattern, diagonally dominant
    a = sparse.random(300, 300, density=0.02, random_state=4, format="csr")
    a = (a + 5 * sparse.identity(300)).tocsr()
    b = rng.standard_normal((300, 4))
    with PardisoLU(a) as lu:
        assert lu.perturbed_pivots == 0
        np.testing.assert_allclose(lu.solve(b), spsolve(a.tocsc(), b), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(lu.solve(b, trans=True), spsolve(a.T.tocsc(), b),
                                   rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(lu.solve(b[:, 1], trans=True), spsolve(a.T.tocsc(), b[:, 1]),
                                   rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="square"):
        PardisoLU(sparse.random(4, 5, density=0.5, format="csr"))
    empty = sparse.identity(5, format="lil")
    empty[2, 2] = 0
    with pytest.raises(ValueError, match="row 2 .* is empty"):
        PardisoLU(empty.tocsr())
    bad = sparse.identity(5, format="csr")
    bad.data[3] = np.nan
    with pytest.raises(ValueError, match="1 NaN or infinite entries"):
        PardisoLU(bad)


@needs_pardiso
def test_lle_pardiso_and_superlu_fits_agree():
    images = make_check_images(DENSE_BELOW + 500, size=8)
    a = LLEFeatures(n_components=3, factorisation="pardiso").fit(images)
    b = LLEFeatures(n_components=3, factorisation="superlu").fit(images)
    assert (a.factorisation_, b.factorisation_) == ("pardiso", "superlu")
    np.testing.assert_allclose(a.eigenvalues_, b.eigenvalues_, rtol=1e-6, atol=1e-13)
    np.testing.assert_allclose(a.embedding_, b.embedding_, atol=1e-6)


def test_lle_factorisation_names_a_bad_value_and_a_missing_library(monkeypatch):
    images = make_check_images(60, size=8)
    with pytest.raises(ValueError, match="factorisation must be one of .*'umfpack'"):
        LLEFeatures(factorisation="umfpack").fit(images)
    monkeypatch.setattr(pardiso, "available", lambda: False)
    with pytest.raises(ValueError, match="pip install mkl"):
        LLEFeatures(factorisation="pardiso").fit(images)
    assert resolve_factorisation("auto") == "superlu"


def test_lle_embedding_is_orthogonal_to_the_constant_vector():
    y = LLEFeatures(n_components=4).fit(make_check_images(150)).embedding_
    np.testing.assert_allclose(y.sum(axis=0), 0.0, atol=1e-8)
    np.testing.assert_allclose(y.T @ y, np.eye(4), atol=1e-8)


def test_lle_out_of_sample_maps_a_training_image_near_its_own_coordinates():
    images = make_check_images(200)
    lle = LLEFeatures(n_components=3).fit(images)
    y = lle.transform(images[50:60])
    err = np.linalg.norm(y - lle.embedding_[50:60], axis=1)
    step = np.linalg.norm(np.diff(lle.embedding_, axis=0), axis=1)
    assert np.median(err) < np.median(step)


def test_lle_landmarks_solve_on_a_subset_and_map_the_rest():
    images = make_check_images(200)
    lle = LLEFeatures(n_components=3, n_landmarks=80).fit(images)
    assert lle.landmarks_.shape == (80,) and len(np.unique(lle.landmarks_)) == 80
    np.testing.assert_array_equal(lle.embedding_[lle.landmarks_], lle.landmark_embedding_)
    others = np.setdiff1d(np.arange(200), lle.landmarks_)
    np.testing.assert_allclose(lle.embedding_[others], lle.transform(images[others]),
                               atol=1e-12)
    # the mapped samples follow the smooth path between the landmarks around them
    step = np.linalg.norm(np.diff(lle.embedding_, axis=0), axis=1)
    assert np.percentile(step, 95) < 10 * np.median(step)


def test_lle_fit_transform_returns_the_embedding():
    images = make_check_images(100)
    lle = LLEFeatures(n_components=3)
    np.testing.assert_array_equal(lle.fit_transform(images), lle.embedding_)


def _two_sessions(small_corpus, n=600):
    """Images of the built-in speaker where the later sequences were recorded in other
    lighting (half as bright): two sessions whose neighbour graphs never meet."""
    images = np.array(small_corpus.images[:n])
    second = small_corpus.os[:n] >= small_corpus.os[n - 1] // 2 + 1
    images[second] = (images[second] * 0.5 + 10).astype(np.uint8)
    return images, second


def test_lle_joins_a_disconnected_neighbour_graph_and_says_so(small_corpus):
    from toolkit_plugins.lle.estimator import part_share

    images, second = _two_sessions(small_corpus)
    assert 0 < second.sum() < len(images)
    with pytest.warns(RuntimeWarning, match="disconnected parts .*joined by"):
        lle = LLEFeatures().fit(images)
    assert lle.n_graph_components_ >= 2
    assert lle.component_sizes_.sum() == len(images)
    pairs = lle.n_graph_components_ * (lle.n_graph_components_ - 1) // 2
    assert lle.bridges_.shape == (pairs, 2)  # one edge per pair of parts, as Isomap
    # the bridges make the graph one: the cost has a single null vector, the embedding
    # is unique (orthonormal, centred, eigenvalues above zero)
    y = lle.embedding_
    np.testing.assert_allclose(y.T @ y, np.eye(12), atol=1e-8)
    np.testing.assert_allclose(y.sum(axis=0), 0.0, atol=1e-8)
    assert lle.eigenvalues_[0] > 1e-12
    assert any("joined by" in n for n in lle.fit_notes_)
    assert lle.part_share_.shape == (12,) and lle.part_share_.max() <= 1 + 1e-12
    assert any("part indicator" in n for n in lle.fit_notes_)
    # without the bridges the first coordinates would be exact part indicators
    assert part_share(np.eye(3)[[0, 0, 1, 1, 2]], np.array([0, 0, 1, 1, 2]))[:2] == \
        pytest.approx([1.0, 1.0])


def test_lle_bridged_graph_is_connected_and_its_weights_sum_to_one(small_corpus):
    from toolkit_plugins.lle.neighbours import (
        bridged_neighbours,
        component_bridges,
        graph_components,
    )

    images, second = _two_sessions(small_corpus, 400)
    sums = box_sums(images, 2).reshape(400, -1)
    x = sums / (4 * 255.0)
    d = ((x[:, None] - x[None]) ** 2).sum(-1)
    np.fill_diagonal(d, np.inf)
    ind = np.argsort(d, axis=1)[:, :10]
    count, labels = graph_components(ind)
    assert count >= 2
    for c in range(count):  # each part lies in one session
        assert len(np.unique(second[labels == c])) == 1
    bridges = component_bridges(labels, x, sums, 1 / (4 * 255.0))
    assert bridges.shape == (count * (count - 1) // 2, 2)
    assert all(labels[i] != labels[j] for i, j in bridges)
    # between the two sessions the bridge is the closest cross pair (exact here: the
    # proposals are measured in the pixels themselves)
    first, other = labels[np.flatnonzero(~second)[0]], labels[np.flatnonzero(second)[0]]
    for i, j in bridges:
        if {labels[i], labels[j]} == {first, other}:
            cross = d[np.ix_(labels == labels[i], labels == labels[j])]
            assert d[i, j] == pytest.approx(cross.min())
    wide = bridged_neighbours(ind, bridges)
    np.testing.assert_array_equal(wide[:, :10], ind)
    assert graph_components(wide)[0] == 1
    for i, j in bridges:
        assert j in wide[i] and i in wide[j]
    w = np.where(wide >= 0, 1.0 / (wide >= 0).sum(axis=1, keepdims=True), 0.0)
    a = reconstruction_operator(w, wide)
    np.testing.assert_allclose(a @ np.ones(400), 0.0, atol=1e-12)


def test_lle_refuses_a_disconnected_graph_when_asked(small_corpus):
    images, _ = _two_sessions(small_corpus)
    with pytest.raises(ValueError, match=r"graph of the 600 .*images has \d+ disconnected "
                                         r"parts \(\d+, \d+.*set disconnected='connect'"):
        LLEFeatures(disconnected="raise").fit(images)


@pytest.mark.parametrize("kwargs, message", [
    ({"n_neighbors": 200}, "n_neighbors=200 must be at least 1 and below"),
    ({"eigen_solver": "arpack"}, "eigen_solver must be one of"),
    ({"n_neighbors": 30, "n_landmarks": 25}, "and of landmarks \\(25\\)"),
    ({"n_components": 79}, "n_components=79 must be between 1 and"),
    ({"disconnected": "drop"}, "disconnected must be one of"),
])
def test_lle_rejects_bad_parameters(kwargs, message):
    with pytest.raises(ValueError, match=message):
        LLEFeatures(**kwargs).fit(make_check_images(80))


def test_reconstruction_operator_annihilates_constants():
    w = np.full((5, 2), 0.5)
    ind = np.array([[1, 2], [0, 2], [1, 3], [2, 4], [3, 0]])
    a = reconstruction_operator(w, ind)
    np.testing.assert_allclose(a @ np.ones(5), 0.0, atol=1e-12)
    vecs, vals = bottom_eigenvectors(a, 2, solver="dense")
    np.testing.assert_allclose(np.ones(5) @ vecs, 0.0, atol=1e-10)
    assert np.all(np.diff(vals) >= -1e-12)


# --- UMAP -----------------------------------------------------------------------------


def test_umap_missing_dependency_names_the_extra(monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "umap" else real(name, *a))
    with pytest.raises(MissingDependencyError) as info:
        UMAPFeatures().fit(make_check_images(40))
    assert "pip install 'toolkit[umap]'" in str(info.value)
    assert "the 'umap' feature space" in str(info.value)


def test_umap_same_seed_same_embedding_and_out_of_sample():
    images = make_check_images(60)
    a = UMAPFeatures(n_components=2, n_epochs=30, random_state=3)
    ya = a.fit_transform(images[:50])
    yb = UMAPFeatures(n_components=2, n_epochs=30, random_state=3).fit_transform(images[:50])
    np.testing.assert_array_equal(ya, yb)
    assert a.transform(images[50:]).shape == (10, 2)


# --- autoencoder ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def fitted_ae():
    return AutoencoderFeatures(n_components=4, epochs=3).fit(make_check_images(100))


def test_autoencoder_is_deterministic_for_a_seed(fitted_ae):
    images = make_check_images(100)
    again = AutoencoderFeatures(n_components=4, epochs=3).fit(images)
    np.testing.assert_array_equal(again.transform(images), fitted_ae.transform(images))
    other = AutoencoderFeatures(n_components=4, epochs=3, random_state=1).fit(images)
    assert not np.allclose(other.transform(images), fitted_ae.transform(images))


def test_autoencoder_training_lowers_the_loss():
    ae = AutoencoderFeatures(n_components=4, epochs=6).fit(make_check_images(100))
    assert ae.loss_curve_[-1] < ae.loss_curve_[0]


def test_autoencoder_restores_torch_global_settings():
    import torch

    threads, det = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    state = torch.random.get_rng_state()
    AutoencoderFeatures(n_components=2, epochs=1, n_threads=1).fit(make_check_images(40))
    assert torch.get_num_threads() == threads
    assert torch.are_deterministic_algorithms_enabled() == det
    assert torch.equal(torch.random.get_rng_state(), state)


def test_autoencoder_weights_round_trip_with_weights_only(fitted_ae, tmp_path):
    import torch

    path = tmp_path / "ae.pt"
    fitted_ae.save_weights(path)
    blob = torch.load(path, weights_only=True)  # loads without unpickling any code
    assert set(blob["encoder"]) == set(fitted_ae.encoder_.state_dict())
    loaded = AutoencoderFeatures.load_weights(path)
    assert loaded.get_params() == fitted_ae.get_params()
    images = make_check_images(20, seed=5)
    np.testing.assert_array_equal(loaded.transform(images), fitted_ae.transform(images))


def test_autoencoder_load_rejects_a_foreign_file(tmp_path):
    import torch

    path = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, path)
    with pytest.raises(PluginError, match="not an autoencoder weights file"):
        AutoencoderFeatures.load_weights(path)


def test_autoencoder_pickle_round_trip(fitted_ae):
    images = make_check_images(20, seed=5)
    copy = pickle.loads(pickle.dumps(fitted_ae))
    np.testing.assert_array_equal(copy.transform(images), fitted_ae.transform(images))


def test_autoencoder_reconstructs_images_of_its_working_size(fitted_ae):
    out = fitted_ae.reconstruct(make_check_images(5))
    assert out.shape == (5, 32, 32, 3) and out.dtype == np.uint8


def test_autoencoder_rejects_image_size_not_multiple_of_8():
    with pytest.raises(ValueError, match="image_size must be a positive multiple of 8"):
        AutoencoderFeatures(image_size=30).fit(make_check_images(20))


def test_autoencoder_missing_torch_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)  # makes `import torch` fail
    with pytest.raises(MissingDependencyError, match=r"pip install 'toolkit\[torch\]'"):
        AutoencoderFeatures().fit(make_check_images(20))


@pytest.mark.parametrize("side", [32, 20], ids=["box-sums", "float-resize"])
def test_autoencoder_compact_images_are_the_area_averages(side):
    """The images stay uint16 box sums (or float32 where the sizes do not divide) and
    each batch equals torch's area resize of the float images."""
    import torch

    images = make_check_images(40, size=side, seed=3)
    ae = AutoencoderFeatures(image_size=8)
    compact, scale = ae._prepare(torch, images)
    assert compact.dtype == (np.uint16 if side % 8 == 0 else np.float32)
    assert compact.shape == (40, 3, 8, 8)
    want = torch.nn.functional.interpolate(
        torch.from_numpy(images).permute(0, 3, 1, 2).float() / 255.0, size=(8, 8),
        mode="area")
    got = ae._batch(torch, compact, scale, np.arange(5, 17))
    np.testing.assert_allclose(got.numpy(), want[5:17].numpy(), atol=1e-6)
    mean = ae._mean(torch, compact, scale)
    np.testing.assert_allclose(mean.numpy(), want.mean(dim=0, keepdim=True).numpy(),
                               atol=1e-6)
