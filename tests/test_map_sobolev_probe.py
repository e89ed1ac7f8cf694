"""benchmarks/map_sobolev_probe.py: the smoother (I + αL)⁻¹ against a dense reference."""
import sys
from pathlib import Path

import numpy as np
import pytest

from meshes import sphere

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.map_sobolev_probe import sobolev_smoother  # noqa: E402


def _dense_laplacian(F, n):
    W = np.zeros((n, n))
    for f in F:
        for i, j in ((0, 1), (1, 2), (2, 0)):
            W[f[i], f[j]] = W[f[j], f[i]] = 1.0
    return np.diag(W.sum(1)) - W


@pytest.mark.parametrize("alpha", [0.5, 20.0])
def test_smoother_is_the_dense_solve_keeps_constants_and_smooths(alpha):
    V, F = sphere(2)
    n = len(V)
    L = _dense_laplacian(F, n)
    g = np.random.default_rng(0).normal(size=(n, 2))
    S = sobolev_smoother(F, n, alpha)
    got = S(g)
    np.testing.assert_allclose(got, np.linalg.solve(np.eye(n) + alpha * L, g), rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(S(np.full((n, 2), 3.0)), 3.0, rtol=1e-10)   # L1 = 0
    # smoother: its Dirichlet energy per unit norm falls, the more the larger α
    ratio = lambda x: np.trace(x.T @ L @ x) / np.trace(x.T @ x)  # noqa: E731
    assert ratio(got) < ratio(g)
    assert ratio(sobolev_smoother(F, n, 4 * alpha)(g)) < ratio(got)
    assert np.allclose(got.sum(0), g.sum(0))                                 # the mean step is kept
