"""COO triplets summed into CSR, many times over on one pattern, exactly as scipy sums them.

``scipy.sparse.csr_matrix((v, (i, j)))`` buckets the triplets by row (stably), sorts each row by
column (``std::sort`` on the columns alone: a permutation fixed by the columns, whatever the
values) and adds duplicates left to right. A contact Hessian is built on the same ``(i, j)``
at every Newton iteration until its candidate list changes, so :class:`CsrSum` records that
permutation once; later values are then summed in scipy's order — bit for bit its result,
which keeps runs repeatable across this shortcut — by one gather and one ``bincount``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

__all__ = ["CsrSum"]


class CsrSum:
    """The CSR pattern of triplets at ``(rows, cols)`` in a matrix of ``shape``, and how values
    given in triplet order sum into it (:meth:`values`, :meth:`matrix`)."""

    def __init__(self, rows: ArrayLike, cols: ArrayLike, shape: tuple[int, int]):
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        cols = np.asarray(cols, dtype=np.int64).reshape(-1)
        if rows.shape != cols.shape:
            raise ValueError(f"rows and cols differ in length: {rows.size} and {cols.size}")
        n_rows = int(shape[0])
        self.shape = (n_rows, int(shape[1]))
        order = np.argsort(rows, kind="stable")  # scipy's bucketing by row
        indptr = np.zeros(n_rows + 1, dtype=np.int64)
        np.cumsum(np.bincount(rows, minlength=n_rows), out=indptr[1:])
        # the triplet numbers as values: sorting them the way scipy sorts a row reveals its
        # permutation (exact in float64 below 2**53 triplets)
        probe = sp.csr_matrix((order.astype(np.float64), cols[order], indptr),
                              shape=self.shape)
        probe.sort_indices()
        self._perm = probe.data.astype(np.int64)
        row = np.repeat(np.arange(n_rows), np.diff(probe.indptr))
        first = np.ones(rows.size, dtype=bool)
        first[1:] = (probe.indices[1:] != probe.indices[:-1]) | (row[1:] != row[:-1])
        self._slot = np.cumsum(first) - 1  # the CSR entry of each sorted triplet
        self.nnz = int(np.count_nonzero(first))
        self.indices = probe.indices[first].astype(np.int64)
        self.indptr = np.zeros(n_rows + 1, dtype=np.int64)
        np.cumsum(np.bincount(row[first], minlength=n_rows), out=self.indptr[1:])

    def values(self, vals: ArrayLike) -> NDArray[np.float64]:
        """The CSR data of triplet values ``vals`` (duplicates added left to right in
        scipy's order; a sum of one ``-0.0`` comes out as ``+0.0``)."""
        vals = np.asarray(vals, dtype=np.float64).reshape(-1)
        if vals.size != self._perm.size:
            raise ValueError(f"expected {self._perm.size} values, got {vals.size}")
        return np.bincount(self._slot, vals[self._perm], self.nnz)

    def matrix(self, vals: ArrayLike) -> sp.csr_matrix:
        """``scipy.sparse.csr_matrix((vals, (rows, cols)), shape)``, without its sort."""
        return sp.csr_matrix((self.values(vals), self.indices, self.indptr), shape=self.shape)
