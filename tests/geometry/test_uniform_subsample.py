"""uniform_subsample: resampling a non-uniform sample of a surface to a uniform one."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from neuralatlas.geometry.sampling import uniform_subsample


def _skewed_square(n, rng):
    """n points of the unit square (z = 0) with density 1 / (2 √x) in x: 45 % of them in x < 0.2."""
    u = rng.random((n, 2))
    return np.c_[u[:, 0] ** 2, u[:, 1], np.zeros(n)]


def _bin_fractions(x, bins=5):
    return np.histogram(x, bins=bins, range=(0, 1))[0] / len(x)


def test_a_skewed_sample_becomes_uniform():
    rng = np.random.default_rng(0)
    X = _skewed_square(40_000, rng)
    assert _bin_fractions(X[:, 0])[0] > 0.4  # the input is far from uniform
    keep = uniform_subsample(X, 2000, seed=1)
    assert len(np.unique(keep)) == 2000
    frac = _bin_fractions(X[keep, 0])
    # uniform: 0.2 per bin; a multinomial of 2000 has std 0.009 per bin, the density estimate adds a bias
    assert np.abs(frac - 0.2).max() < 0.04, frac
    assert np.abs(_bin_fractions(X[keep, 1]) - 0.2).max() < 0.04


def test_a_uniform_sample_stays_uniform_on_a_curved_surface():
    rng = np.random.default_rng(2)
    v = rng.standard_normal((30_000, 3))
    X = v / np.linalg.norm(v, axis=1, keepdims=True)  # uniform on the sphere: z is uniform in [-1, 1]
    keep = uniform_subsample(X, 1500, seed=3)
    frac = np.histogram(X[keep, 2], bins=5, range=(-1, 1))[0] / 1500
    assert np.abs(frac - 0.2).max() < 0.04, frac


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1), scale=st.floats(0.1, 10.0))
def test_draw_is_invariant_under_rigid_motions_and_scaling(seed, scale):
    rng = np.random.default_rng(seed)
    X = _skewed_square(600, rng)
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    Y = scale * X @ Q.T + rng.standard_normal(3)
    # the weights are r_k², up to one factor for all points: the same draw
    assert np.array_equal(uniform_subsample(X, 50, k=8, seed=seed), uniform_subsample(Y, 50, k=8, seed=seed))


def test_coincident_samples_are_drawn_last():
    rng = np.random.default_rng(4)
    X = np.r_[rng.random((200, 3)), np.zeros((30, 3))]  # 30 copies of one point (r_k = 0)
    assert (uniform_subsample(X, 150, k=4, seed=0) < 200).all()
    keep = uniform_subsample(X, 220, k=4, seed=0)  # more than the distinct points: some copies too
    assert len(np.unique(keep)) == 220 and (keep >= 200).sum() == 20


@pytest.mark.parametrize("kwargs, match", [({"n": 0}, "1 ≤ n"), ({"n": 101}, "1 ≤ n"), ({"n": 5, "k": 100}, "1 ≤ k"),
                                           ({"n": 5, "k": 0}, "1 ≤ k")])
def test_bad_arguments_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        uniform_subsample(np.random.default_rng(0).random((100, 3)), **kwargs)
    with pytest.raises(ValueError, match="#X by 3"):
        uniform_subsample(np.zeros((100, 2)), 5)
