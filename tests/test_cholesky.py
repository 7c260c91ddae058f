"""The shared numpy Cholesky loop: fast path untouched, repair called only where needed."""

import numpy as np
import pytest

from ipcc_sim.core.cholesky import cholesky_each


def test_pd_batch_is_factored_in_one_call_and_repair_never_runs():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(3, 4, 4))
    cov = a @ np.swapaxes(a, -1, -2) + np.eye(4)
    L, repaired = cholesky_each(cov, lambda c, k: pytest.fail("repair called on a PD batch"))
    assert repaired == [] and np.array_equal(L, np.linalg.cholesky(cov))


def test_only_non_pd_matrices_are_repaired_with_their_flat_index():
    bad = np.array([[1.0, 2.0], [2.0, 1.0]])  # eigenvalues 3, -1
    cov = np.stack([np.stack([np.eye(2), bad]), np.stack([bad, 2 * np.eye(2)])])  # (2, 2, 2, 2)
    seen = []

    def repair(c, k):
        seen.append(k)
        assert np.array_equal(c, c.T)
        return np.eye(2) * 7

    L, repaired = cholesky_each(cov, repair, np.float64)
    assert repaired == seen == [1, 2] and L.shape == cov.shape
    assert np.array_equal(L[0, 1], 7 * np.eye(2)) and np.allclose(L[1, 1], np.sqrt(2) * np.eye(2))
