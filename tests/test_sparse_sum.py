"""CsrSum: triplets summed on a fixed pattern exactly as scipy sums them."""

import numpy as np
import pytest
import scipy.sparse as sp

from hydrogel_dolfinx.contact.sparse_sum import CsrSum


def _triplets(rng, m=20000, shape=(60, 80)):
    # few distinct positions, so that most entries are sums of many terms
    rows = rng.integers(0, shape[0] - 5, m)  # the last rows stay empty
    cols = rng.integers(0, 40, m)
    return rows, cols, shape


def _values(rng, m):
    # magnitudes over 16 decades: the sums depend on their order in the last bits
    return rng.normal(size=m) * 10.0 ** rng.uniform(-8, 8, m)


def test_sums_bit_for_bit_as_scipy_on_every_value_set():
    rng = np.random.default_rng(5)
    rows, cols, shape = _triplets(rng)
    plan = CsrSum(rows, cols, shape)
    for _ in range(3):
        vals = _values(rng, rows.size)
        ref = sp.csr_matrix((vals, (rows, cols)), shape=shape)
        got = plan.matrix(vals)
        assert np.array_equal(got.indptr, ref.indptr)
        assert np.array_equal(got.indices, ref.indices)
        assert np.array_equal(got.data, ref.data)
        # the comparison can fail: the same terms in another order give other sums
        order = np.argsort(np.abs(vals))
        other = sp.csr_matrix((vals[order], (rows[order], cols[order])), shape=shape)
        assert not np.array_equal(other.data, ref.data)


def test_no_triplets_and_wrong_value_counts():
    empty = CsrSum(np.zeros(0, int), np.zeros(0, int), (3, 3))
    assert empty.nnz == 0 and empty.matrix(np.zeros(0)).shape == (3, 3)
    plan = CsrSum([0, 1, 1], [1, 0, 0], (2, 2))
    assert plan.matrix([1.0, 2.0, 3.0]).toarray().tolist() == [[0.0, 1.0], [5.0, 0.0]]
    with pytest.raises(ValueError, match="expected 3 values"):
        plan.values([1.0, 2.0])
    with pytest.raises(ValueError, match="differ in length"):
        CsrSum([0, 1], [0], (2, 2))
