"""benchmarks/map_limbs.py and map_cut_variants.py: the tube floor, the limb split, the keypoint cells, the cuts."""
import sys
from pathlib import Path

import numpy as np
import pytest

from meshes import sphere

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.map_cut_variants import (landmark_boundary_tree, spread_through_vertices,  # noqa: E402
                                         tree_through_vertices)
from benchmarks.map_limbs import cell_means, limb_split, tube_floor  # noqa: E402
from neuralatlas.geometry.cut import cut_to_disk, path_through_vertices  # noqa: E402
from neuralatlas.geometry.topology import boundary_loops, euler_characteristic  # noqa: E402


def _tube_samples(L, c, n=4000):
    """Distances from the tip (1, n) and area shares (n,) of a tube of length L and circumference c."""
    d = (np.arange(n) + 0.5) / n * L
    return d[None], np.full(n, c * L / n)


@pytest.mark.parametrize("Ls, cs, Lt, ct", [(1.0, 1.0, 1.0, 1.0), (1.0, 1.0, 1.5, 0.5), (0.5, 2.0, 0.4, 1.0)])
def test_tube_floor_of_uniform_tubes_is_the_uniform_stretch(Ls, cs, Lt, ct):
    Ds, a_s = _tube_samples(Ls, cs)
    Dt, a_t = _tube_samples(Lt, ct)
    s1, s2 = Lt / Ls, ct / cs
    want = s1 ** 2 + s2 ** 2 + s1 ** -2 + s2 ** -2  # the uniform axial map, the best one between uniform tubes
    assert tube_floor(Ds, a_s, 0, Ls, Dt, a_t, 0, Lt) == pytest.approx(want, rel=0.02)


def test_tube_floor_follows_a_bulge_better_than_a_uniform_map():
    # the target's first half twice as wide: the uniform axial map pays for it, the best map moves less into it
    Ds, a_s = _tube_samples(1.0, 1.0)
    d = Ds[0]
    a_t = np.where(d < 0.5, 2.0, 1.0) * (1.0 / len(d))
    uniform = 0.5 * (1 + 4 + 1 + 0.25) + 0.5 * 4  # σ₁ = 1 everywhere, σ₂ = 2 on the first half
    f = tube_floor(Ds, a_s, 0, 1.0, Ds, a_t, 0, 1.0)
    assert 4.0 < f < uniform


def _cylinder(n_around=48, n_along=40, r=0.1, L=1.0):
    th = 2 * np.pi * np.arange(n_around) / n_around
    z = np.linspace(0, L, n_along)
    V = np.array([[r * np.cos(t), r * np.sin(t), zz] for zz in z for t in th])
    F = []
    for i in range(n_along - 1):
        for j in range(n_around):
            a, b = i * n_around + j, i * n_around + (j + 1) % n_around
            F += [[a, b, b + n_around], [a, b + n_around, a + n_around]]
    return V, np.array(F), th


def test_limb_split_measures_the_strips_between_two_cut_lines():
    V, F, th = _cylinder()
    D = V[:, 2][None]  # distance from the tip at z = 0
    j1, j2 = 6, 6 + 12  # two cut lines a quarter of the circumference apart
    cut = np.flatnonzero(np.isin(np.arange(len(V)) % len(th), [j1, j2]))
    fr = limb_split(V, F, cut, D, 0, 1.0)
    assert sorted(fr) == pytest.approx([0.25, 0.75], abs=1.5 / len(th))
    assert limb_split(V, F, cut[np.arange(len(V))[cut] % len(th) == j1], D, 0, 1.0) == [1.0]


def test_cell_means_partition_the_area_and_the_excess():
    V, F = sphere(3)
    c = V[F].mean(1)
    sd = np.where(c[:, 0] > 0.5, 9.0, 4.0)
    K = np.array([int(np.argmax(V[:, 0])), int(np.argmin(V[:, 0])), int(np.argmax(V[:, 1]))])
    cells = cell_means(V, F, sd, K)
    assert sum(v["area"] for v in cells.values()) == pytest.approx(1.0, abs=1e-3)
    assert sum(v["excess"] for v in cells.values()) == pytest.approx(1.0, abs=1e-3)
    assert cells[0]["excess"] > 0.9 and cells[1]["excess"] == 0.0  # the +x cap's cell holds the excess


@pytest.fixture(scope="module")
def ellipsoid():
    V, F = sphere(3)
    V = V * np.array([1.0, 0.7, 0.5])
    K = [int(np.argmax(V @ d)) for d in np.array([[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0], [0, 0, 1.0]])]
    return V, F, K


def test_tree_cut_is_a_tree_with_the_keypoints_as_leaves(ellipsoid):
    V, F, K = ellipsoid
    E = tree_through_vertices(V, F, K)
    verts = np.unique(E)
    assert len(E) == len(verts) - 1  # connected (below) with |E| = |V| − 1: a tree
    deg = np.bincount(E.ravel(), minlength=len(V))
    assert all(deg[k] == 1 for k in K)
    cut = cut_to_disk(V, F, cut_edges=E)
    assert len(boundary_loops(cut.F)) == 1 and euler_characteristic(cut.F) == 1
    bnd, pos, angles, uv = landmark_boundary_tree(cut, np.asarray(K), cut.V)
    assert [int(cut.J[bnd][p]) for p in pos] == [K[0], *K[:0:-1]]
    assert np.allclose(np.linalg.norm(uv, axis=1), 1.0)


def test_spread_cut_is_a_chain_and_with_no_spread_the_package_chain(ellipsoid):
    V, F, K = ellipsoid
    E = spread_through_vertices(V, F, K)
    deg = np.bincount(E.ravel(), minlength=len(V))
    assert deg[K[0]] == 1 and deg[K[-1]] == 1 and all(deg[k] == 2 for k in K[1:-1]) and deg.max() == 2
    assert np.array_equal(spread_through_vertices(V, F, K, spread=0.0), path_through_vertices(V, F, K))
    for a in (1.0, 4.0):  # the trials' spread cut is the package's path_through_vertices(spread=α)
        assert np.array_equal(spread_through_vertices(V, F, K, spread=a), path_through_vertices(V, F, K, spread=a))
    for prev in (False, True):
        Ep = spread_through_vertices(V, F, K, previous_only=prev)
        deg = np.bincount(Ep.ravel(), minlength=len(V))
        assert deg[K[0]] == 1 and deg[K[-1]] == 1 and deg.max() == 2
    # with three keypoints the cut so far is the previous path: both weightings give one cut
    assert np.array_equal(spread_through_vertices(V, F, K[:3], previous_only=True),
                          spread_through_vertices(V, F, K[:3]))


def test_guided_chain_follows_its_guides_and_without_them_is_the_package_chain(ellipsoid):
    from benchmarks.map_cut_variants import chain_segments, descriptor_guides, guided_chain_through_vertices

    V, F, K = ellipsoid
    segs = chain_segments(V, F, K)
    E = np.unique(np.sort(np.concatenate([np.c_[p[:-1], p[1:]] for p in segs]), axis=1), axis=0)
    assert np.array_equal(E, path_through_vertices(V, F, K))
    # the same surface rigidly moved: the descriptors send every cut vertex to itself, and the guided chain
    # on the copy is the source's chain
    Q, _ = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))
    W = V @ Q.T
    guides = descriptor_guides(V, F, K, W, F, K, segs)
    assert all(np.allclose(g, W[p]) for g, p in zip(guides, segs))
    assert np.array_equal(guided_chain_through_vertices(W, F, K, guides), E)
