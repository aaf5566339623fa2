"""A sparse LU by Intel MKL PARDISO, solved plainly and transposed from one factorisation.

PARDISO (a parallel supernodal direct solver, in the ``mkl`` wheel's ``mkl_rt`` library)
factorises LLE's ``I - W + eps I`` at 60000 samples in 73 to 96 s here (two runs), against
421 s for scipy's SuperLU in a METIS order, and solves a block of 17 right-hand sides in
1.5 s; at 20000 samples SuperLU took about 0.12 s per vector. The binding is
ctypes over the documented ``pardiso`` entry point (the approach of the ``pypardiso``
package, which cannot solve transposed systems from one factor):
https://www.intel.com/content/www/us/en/docs/onemkl/developer-reference-c/2025-0/pardiso.html

:func:`available` says whether the library loads; :class:`PardisoLU` holds one factor and
frees it on :meth:`PardisoLU.close` (or at garbage collection).
"""

from __future__ import annotations

import ctypes
import glob
import os
import site
import sys
from functools import lru_cache

import numpy as np

#: PARDISO's matrix type for a real unsymmetric matrix.
REAL_UNSYMMETRIC = 11


@lru_cache(maxsize=1)
def _library():
    """The ``mkl_rt`` shared library, or None (no ``mkl`` wheel, or another platform)."""
    def candidates():
        if os.environ.get("TOOLKIT_MKL_RT"):
            yield os.environ["TOOLKIT_MKL_RT"]
        # the wheel's own places first (lib/ on Linux, Library/bin on Windows): a recursive
        # search of the environment takes over a second
        for pattern in ("[Ll]ib*/*mkl_rt*", "Library/bin/*mkl_rt*", "[Ll]ib*/**/*mkl_rt*"):
            for prefix in (sys.prefix, site.USER_BASE):
                yield from sorted(glob.glob(f"{prefix}/{pattern}", recursive=True), key=len)

    seen = set()
    for path in candidates():
        # the recursive pattern finds the wheel's own files again: each is tried once
        if path in seen:
            continue
        seen.add(path)
        try:
            lib = ctypes.CDLL(path)
            fn = lib.pardiso
        except (OSError, AttributeError):
            continue
        i32 = ctypes.POINTER(ctypes.c_int32)
        fn.argtypes = [ctypes.POINTER(ctypes.c_int64), i32, i32, i32, i32, i32,
                       ctypes.c_void_p, i32, i32, i32, i32, i32, i32, ctypes.c_void_p,
                       ctypes.c_void_p, i32]
        fn.restype = None
        return fn
    return None


def available() -> bool:
    """Whether MKL PARDISO can be loaded (the ``mkl`` wheel, on x86-64)."""
    return _library() is not None


#: PARDISO's error codes (its documentation's table).
ERRORS = {-1: "input inconsistent", -2: "not enough memory", -3: "reordering problem",
          -4: "zero pivot, numerical factorisation or iterative refinement problem",
          -5: "unclassified (internal) error", -6: "reordering failed",
          -7: "diagonal matrix is singular", -8: "32-bit integer overflow problem",
          -9: "not enough memory for OOC", -10: "error opening OOC files",
          -11: "read/write error with OOC files", -12: "pardiso_64 called from 32-bit library",
          -13: "interrupted by the (mkl_progress) callback", -15: "internal error"}


class PardisoLU:
    """The LU of a square sparse matrix by MKL PARDISO, in its METIS nested-dissection order.

    Parameters
    ----------
    a : scipy sparse matrix of shape (n, n), float64
        Pivots stay on the diagonal (no matching or scaling), with PARDISO's pivot
        perturbation of 1e-13 as a last resort; ``perturbed_pivots`` counts them.
    """

    def __init__(self, a):
        from scipy import sparse

        fn = _library()
        if fn is None:
            raise RuntimeError("MKL PARDISO is not available: run 'pip install mkl'")
        a = sparse.csr_matrix(a, dtype=np.float64)
        a.sort_indices()
        if a.shape[0] != a.shape[1]:
            raise ValueError(f"PardisoLU needs a square matrix, got shape {a.shape}")
        if not np.diff(a.indptr).all():  # PARDISO crashes on an empty row
            raise ValueError(f"PardisoLU: row {int(np.argmin(np.diff(a.indptr)))} of the "
                             f"{a.shape[0]} x {a.shape[0]} matrix is empty (it is singular)")
        if not np.isfinite(a.data).all():  # PARDISO would factorise it without a word
            raise ValueError(f"PardisoLU: the {a.shape[0]} x {a.shape[0]} matrix has "
                             f"{int((~np.isfinite(a.data)).sum())} NaN or infinite entries")
        self._fn, self.n = fn, a.shape[0]
        self._data = np.ascontiguousarray(a.data)
        self._ia = (a.indptr + 1).astype(np.int32)  # one-based, as PARDISO's default
        self._ja = (a.indices + 1).astype(np.int32)
        self._pt = np.zeros(64, np.int64)
        self._iparm = np.zeros(64, np.int32)
        ip = self._iparm
        ip[0] = 1    # these values, not the defaults
        ip[1] = 2    # METIS nested dissection
        ip[7] = 0    # no iterative refinement
        ip[9] = 13   # pivot perturbation 1e-13
        ip[10] = 0   # no scaling
        ip[12] = 0   # no weighted matching: keep the unit diagonal as pivots
        ip[17] = -1  # report the factor's non-zeros
        self._open = True
        try:
            self._call(12, np.zeros((self.n, 1), order="F"))  # analysis and factorisation
        except RuntimeError:
            try:
                self.close()  # what PARDISO allocated before it failed
            except RuntimeError:
                pass
            raise
        #: non-zeros of L and U
        self.nnz = int(ip[17])
        #: pivots PARDISO had to perturb (0 for a well-posed ``I - W + eps I``)
        self.perturbed_pivots = int(ip[13])

    def _call(self, phase, b):
        c = ctypes.c_int32
        x = np.zeros_like(b)
        err = c(0)
        ptr = lambda v: v.ctypes.data_as(ctypes.POINTER(ctypes.c_int32))  # noqa: E731
        self._fn(self._pt.ctypes.data_as(ctypes.POINTER(ctypes.c_int64)), ctypes.byref(c(1)),
                 ctypes.byref(c(1)), ctypes.byref(c(REAL_UNSYMMETRIC)), ctypes.byref(c(phase)),
                 ctypes.byref(c(self.n)), self._data.ctypes.data, ptr(self._ia), ptr(self._ja),
                 None, ctypes.byref(c(b.shape[1])), ptr(self._iparm), ctypes.byref(c(0)),
                 b.ctypes.data, x.ctypes.data, ctypes.byref(err))
        if err.value:
            raise RuntimeError(f"MKL PARDISO failed in phase {phase} on a {self.n} x {self.n} "
                               f"matrix: error {err.value} "
                               f"({ERRORS.get(err.value, 'undocumented')})")
        return x

    def solve(self, b, trans: bool = False):
        """``a^-1 b`` (or ``a^-T b`` with ``trans``) for a vector or an (n, m) block."""
        if not self._open:
            raise RuntimeError("this PardisoLU was closed")
        b = np.asarray(b, np.float64)
        vector = b.ndim == 1
        rhs = np.asfortranarray(b.reshape(self.n, -1))
        self._iparm[11] = 2 if trans else 0
        x = self._call(33, rhs)
        return x[:, 0] if vector else np.ascontiguousarray(x)

    def close(self):
        """Free PARDISO's memory for the factor."""
        if self._open:
            self._open = False
            self._call(-1, np.zeros((self.n, 1), order="F"))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:  # pragma: no cover - interpreter shutdown
            pass
