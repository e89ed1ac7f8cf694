"""Exact signed distances and the importance sampler."""
import numpy as np
import pytest

from meshes import grid_disk, sphere, sphere_with_holes, torus
from neuralatlas.errors import MeshError
from neuralatlas.implicit.sdf import (check_sign, importance_samples, importance_weights, signed_distance,
                                      unit_ball_frame)


def _box(half=(0.5, 0.3, 0.2)):
    import trimesh

    m = trimesh.creation.box(extents=2 * np.asarray(half))
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64), np.asarray(half)


def _box_sdf(P, h):
    q = np.abs(P) - h
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


def test_sphere_sign_and_magnitude():
    V, F = sphere(4)                       # unit icosphere: its faces lie within 1 - cos(edge/2) of the sphere
    P = np.random.default_rng(0).uniform(-1.5, 1.5, (3000, 3))
    r = np.linalg.norm(P, axis=1)
    S = signed_distance(P, V, F)
    far = np.abs(r - 1) > 0.01
    assert np.array_equal(np.sign(S[far]), np.sign(r[far] - 1))
    assert np.abs(S - (r - 1)).max() < 5e-3


def test_box_exact():
    V, F, h = _box()
    P = np.random.default_rng(1).uniform(-1, 1, (3000, 3))
    np.testing.assert_allclose(signed_distance(P, V, F), _box_sdf(P, h), atol=1e-9)


def test_watertight_mesh_against_brute_force():
    V, F = torus()
    P = np.random.default_rng(2).uniform(-1.6, 1.6, (400, 3))
    S = signed_distance(P, V, F)
    # brute force: distance to every triangle by dense sampling is too coarse; use the winding number for the
    # sign and the distance to the closest of many surface points as an upper bound
    import igl

    w = igl.winding_number(V, F, P)
    assert np.array_equal(S < 0, w > 0.5)
    from neuralatlas.implicit.sdf import surface_points

    sp, _, _ = surface_points(V, F, 200_000, np.random.default_rng(3))
    from scipy.spatial import cKDTree

    d, _ = cKDTree(sp).query(P)
    assert np.all(np.abs(S) <= d + 1e-12)
    assert np.all(d - np.abs(S) < 0.02)


def test_small_holes_keep_a_usable_sign_and_open_surfaces_are_refused():
    V, F = sphere_with_holes(4, holes=2)
    assert check_sign(V, F) < 0.05
    P = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -0.5], [0.0, 2.0, 0.0]])
    assert np.array_equal(np.sign(signed_distance(P, V, F)), [-1, -1, 1])
    Vd, Fd = grid_disk(12)
    with pytest.raises(MeshError, match="inside/outside"):
        check_sign(Vd, Fd, name="disk.obj")


def test_unit_ball_frame():
    V, F = torus()
    c, s = unit_ball_frame(V * 3 + 7)
    np.testing.assert_allclose(np.linalg.norm((V * 3 + 7 - c) / s, axis=1).max(), 1.0)


def test_sampler_concentrates_as_w_predicts():
    """Kept points have density ∝ w(p) = exp(-β|SDF|) over the cube: the ratio of the counts in two |SDF| shells
    equals the ratio of w-weighted uniform counts in those shells."""
    V, F = sphere(3)
    V = V * 0.6
    beta = 60.0
    s = importance_samples(V, F, 20_000, beta=beta, oversample=10, seed=0)
    d = np.abs(s.sdf)
    assert s.uniform_points == 200_000
    # a reference: fresh uniform points, weighted by w
    U = np.random.default_rng(9).uniform(-1, 1, (200_000, 3))
    du = np.abs(signed_distance(U, V, F))
    wu = importance_weights(du, beta)
    edges = np.array([0, 0.01, 0.02, 0.04, 0.08, 0.16])
    h, _ = np.histogram(d, edges)
    hw, _ = np.histogram(du, edges, weights=wu)
    expect = hw / wu.sum() * d.size
    np.testing.assert_allclose(h, expect, rtol=0.1)
    # and they are far more concentrated than uniform points
    assert (d < 0.02).mean() > 10 * (du < 0.02).mean()


def test_sampler_surface_points():
    V, F = sphere(3)
    s = importance_samples(V * 0.5, F, 1000, surface_fraction=0.2, seed=1)
    assert s.points.shape == (1200, 3) and s.surface_points == 200
    np.testing.assert_allclose(np.abs(signed_distance(s.points[-200:], V * 0.5, F)), 0, atol=1e-6)
