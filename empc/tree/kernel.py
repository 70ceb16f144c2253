"""The tree build's split sweep in C (``native/tree.c``, declared in ``native/tree.h``), bound with ctypes
through :mod:`empc.native`; None where empc was installed without a C compiler (then numpy does it)."""

from __future__ import annotations

import ctypes

import numpy as np

from empc import tolerances as tol
from empc.native import Function, load

_INT, _DOUBLE, _POINTER = ctypes.c_int, ctypes.c_double, ctypes.c_void_p

#: tree.h's functions, as it declares them (tests/test_native.py compares).
_TREE_FUNCTIONS = (
    Function("sweep", _INT, (("m", _INT), ("k", _INT), ("L", _INT), ("lo", _POINTER), ("hi", _POINTER),
                             ("law", _POINTER), ("redundancy", _DOUBLE), ("work", _POINTER), ("key", _POINTER),
                             ("b", _POINTER))),
    Function("extents", None, (("m", _INT), ("k", _INT), ("first", _POINTER), ("P", _POINTER), ("lo", _POINTER),
                               ("hi", _POINTER), ("work", _POINTER))),
)

#: Every function the Python binds, by header.
FUNCTIONS = {"tree.h": _TREE_FUNCTIONS}


class _Kernel:
    """The compiled split sweep."""

    def __init__(self, lib):
        self._sweep, self._extents = lib.sweep, lib.extents

    def sweep(self, lo, hi, law, n_laws):
        """_sweep without sample points: the same (key, row, b), or None."""
        m, k = lo.shape
        lo, hi = np.ascontiguousarray(lo, float), np.ascontiguousarray(hi, float)
        law = np.ascontiguousarray(law, np.intc)
        work, key, b = np.empty(2 * (k + n_laws)), np.empty(5), ctypes.c_double()
        row = self._sweep(m, k, n_laws, lo.ctypes.data, hi.ctypes.data, law.ctypes.data, tol.REDUNDANCY,
                          work.ctypes.data, key.ctypes.data, ctypes.addressof(b))
        return None if row < 0 else ((0.0, *key.tolist()), row, b.value)

    def extents(self, P, first, lo, hi):
        """lo, hi (m, k; contiguous, written) the min and max of the columns of P (points x m) over the
        rows first[r] .. first[r + 1] - 1 (first: k + 1 intc)."""
        P = np.ascontiguousarray(P, float)
        work = np.empty(2 * P.shape[1])
        self._extents(P.shape[1], len(first) - 1, first.ctypes.data, P.ctypes.data, lo.ctypes.data, hi.ctypes.data,
                      work.ctypes.data)


_LIB = load("empc.tree._tree", _TREE_FUNCTIONS)

#: The compiled split sweep, None where empc was installed without a C compiler.
KERNEL = None if _LIB is None else _Kernel(_LIB)
