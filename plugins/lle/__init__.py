"""The ``lle`` feature space: locally linear embedding (Roweis and Saul 2000), at database scale.

This is the source's parameterisation (Liu and Ostermann): the exact LLE of the 2 x 2
box-filtered mouth images, computed without scikit-learn's O(n^3) dense eigensolver.
One module per job:

* :mod:`toolkit_plugins.lle.neighbours`: the exact nearest neighbours in the box-filtered
  pixels (proposed by a PCA, certified by the fact that an orthonormal projection never
  lengthens a distance, the rest by brute force) and their barycentric weights;
* :mod:`toolkit_plugins.lle.eigensolver`: the bottom eigenvectors of the sparse
  ``M = (I - W)^T (I - W)``, by LOBPCG with nested-dissection sparse-LU preconditioners, or
  densely for small problems;
* :mod:`toolkit_plugins.lle.pardiso`: the LU of that preconditioner by Intel MKL PARDISO
  (the ``mkl`` wheel), solved plainly and transposed from one factor; scipy's SuperLU
  takes its place where MKL does not load;
* :mod:`toolkit_plugins.lle.estimator`: :class:`LLEFeatures`, the plugin, which ties them
  together and maps new images out of sample with LLE's own barycentric rule.

The result equals scikit-learn's ``LocallyLinearEmbedding(eigen_solver='dense')`` of the
same box-filtered images up to the eigensolver's tolerance (``tests/test_plugins_features.py``
checks it; ``tests/benchmarks/test_bench_features.py`` measures it on 5000 images and
scores the embedding on what the costs need). ``n_landmarks`` solves the eigenproblem on
a subset instead, which is faster but not the exact embedding, so it is off by default.
"""

from toolkit_plugins.lle.estimator import LLEFeatures

__all__ = ["LLEFeatures"]
