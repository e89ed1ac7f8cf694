"""shortest_common_chain: the exact order against brute force, the heuristic on cases with a known answer."""
import itertools

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from neuralatlas.geometry.cut import shortest_common_chain


def _length(P, order, scales):
    return sum(float(np.linalg.norm(np.diff(p[order], axis=0), axis=1).sum()) / s for p, s in zip(P, scales))


def _scales(P):
    return [float(np.linalg.norm(p.max(0) - p.min(0))) for p in P]


@settings(max_examples=25, deadline=None)
@given(k=st.integers(3, 7), shapes=st.integers(1, 3), seed=st.integers(0, 2 ** 31))
def test_held_karp_finds_the_brute_force_optimum(k, shapes, seed):
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(k, 3))
    P = [base * rng.uniform(0.5, 3.0) + 0.3 * rng.normal(size=(k, 3)) for _ in range(shapes)]
    sc = _scales(P)
    order = shortest_common_chain(P)
    assert sorted(order.tolist()) == list(range(k)) and order[0] <= order[-1]
    best = min(_length(P, list(o), sc) for o in itertools.permutations(range(k)))
    assert _length(P, order, sc) == pytest.approx(best, rel=1e-9, abs=1e-12)


def test_the_order_is_invariant_under_rigid_motions_and_scale():
    rng = np.random.default_rng(3)
    P = rng.normal(size=(8, 3))
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    moved = 7.5 * P @ Q.T + np.array([3.0, -2.0, 1.0])
    assert shortest_common_chain([P]).tolist() == shortest_common_chain([moved]).tolist()
    # a shape counts by its own size: scaling one shape does not change the common order
    R = P + 0.05 * rng.normal(size=P.shape)
    assert shortest_common_chain([P, R]).tolist() == shortest_common_chain([P, 100.0 * R]).tolist()


@pytest.mark.parametrize("k", [5, 16])  # exact and heuristic
def test_points_on_a_line_are_chained_in_order(k):
    rng = np.random.default_rng(k)
    x = rng.permutation(k).astype(float)
    P = np.c_[x, np.zeros(k), np.zeros(k)]
    order = shortest_common_chain([P])
    assert np.all(np.diff(x[order]) == 1) or np.all(np.diff(x[order]) == -1)


def test_ring_of_limbs_is_chained_around_the_body():
    # 9 "extremities" on a circle given in a scrambled order: the chain goes round, broken once
    ang = 2 * np.pi * np.arange(9) / 9 + np.r_[0, 0, 0, 0, 0.3, 0, 0, 0, 0]  # one gap wider: the break
    scramble = np.array([4, 0, 7, 2, 8, 5, 1, 6, 3])
    P = np.c_[np.cos(ang), np.sin(ang), np.zeros(9)][scramble]
    order = shortest_common_chain([P, P * 2.0])
    around = scramble[order]  # positions on the circle, in chain order
    steps = np.diff(around) % 9
    assert np.all(steps == 1) or np.all(steps == 8)


def test_bad_input():
    with pytest.raises(ValueError):
        shortest_common_chain([np.zeros((4, 3)), np.zeros((5, 3))])
    assert shortest_common_chain([np.zeros((2, 3))]).tolist() == [0, 1]
