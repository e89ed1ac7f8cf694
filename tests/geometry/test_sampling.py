import numpy as np
import pytest

from meshes import sphere
from neuralatlas.geometry import (area_normalization, cut_to_disk, locate_uv, parameterize_disk,
                                  sample_domain, sample_surface, triangle_areas, uv_of_points)
from neuralatlas.geometry.sampling import face_normals


@pytest.fixture(scope="module")
def param():
    V, F = sphere(3)
    cut = cut_to_disk(V, F)
    V = area_normalization(cut.V, cut.F).apply(cut.V)
    return V, cut.F, parameterize_disk(V, cut.F).UV


def test_normalization_gives_area_pi_and_round_trips():
    V, F = sphere(2)
    V = V * 3.7 + np.array([1.0, 2.0, -5.0])
    T = area_normalization(V, F)
    Vn = T.apply(V)
    assert triangle_areas(Vn, F).sum() == pytest.approx(np.pi, rel=1e-12)
    assert np.allclose(T.invert(Vn), V, atol=1e-12)
    H = T.matrix()
    assert np.allclose((np.c_[V, np.ones(len(V))] @ H.T)[:, :3], Vn)


def test_domain_samples_are_uniform_on_the_disk(param):
    V, F, UV = param
    s = sample_domain(V, F, UV, 40000, seed=0)
    r2 = (s.uv**2).sum(1)
    # uniform on the unit disk: r² is uniform on [0, 1]
    assert abs(r2.mean() - 0.5) < 0.01
    assert abs((s.uv[:, 0] > 0).mean() - 0.5) < 0.01
    # the 3D point is the PL image of the uv
    assert np.allclose(np.einsum("nk,nkd->nd", s.bary, V[F[s.faces]]), s.points)
    assert np.allclose(s.normals, face_normals(V, F)[s.faces])
    assert np.allclose(s.bary.sum(1), 1) and (s.bary >= 0).all()


def test_surface_samples_are_uniform_by_area(param):
    V, F, UV = param
    s = sample_surface(V, F, UV, 60000, seed=1)
    A = triangle_areas(V, F)
    counts = np.bincount(s.faces, minlength=F.shape[0])
    # frequency of the 10% largest faces matches their area share
    big = A > np.quantile(A, 0.9)
    assert counts[big].sum() / counts.sum() == pytest.approx(A[big].sum() / A.sum(), abs=0.01)


def test_sampling_is_deterministic(param):
    V, F, UV = param
    a, b = sample_domain(V, F, UV, 100, seed=3), sample_domain(V, F, UV, 100, seed=3)
    assert np.array_equal(a.uv, b.uv)


def test_locate_uv_inverts_sampling(param):
    V, F, UV = param
    s = sample_domain(V, F, UV, 2000, seed=2)
    faces, bary = locate_uv(F, UV, s.uv)
    assert (faces >= 0).all()
    pts = np.einsum("nk,nkd->nd", bary, V[F[faces]])
    assert np.abs(pts - s.points).max() < 1e-9
    out, _ = locate_uv(F, UV, np.array([[2.0, 0.0]]))
    assert out[0] == -1


def test_uv_of_points_lands_on_the_same_3d_point(param):
    V, F, UV = param
    s = sample_surface(V, F, UV, 500, seed=4)
    uv, faces, d = uv_of_points(V, F, UV, s.points)
    assert d.max() < 1e-9
    f2, bary = locate_uv(F, UV, uv)
    back = np.einsum("nk,nkd->nd", bary, V[F[f2]])
    diag = np.linalg.norm(V.max(0) - V.min(0))
    assert np.abs(back - s.points).max() < 1e-6 * diag


def test_locate_uv_snaps_outside_points_to_the_closest_triangle(param):
    V, F, UV = param
    B = UV[np.unique(F)]
    far = B[np.argmax(np.linalg.norm(B, axis=1))]
    q = far * 1.01                                   # just outside the boundary polygon
    raw, _ = locate_uv(F, UV, q[None])
    faces, bary = locate_uv(F, UV, q[None], snap=True)
    assert raw[0] == -1 and faces[0] >= 0
    # reference: the triangle whose closest point (brute force over all triangles) is nearest to q
    def dist(t):
        best = min(np.linalg.norm(q - t[k]) for k in range(3))
        for a, b in ((0, 1), (1, 2), (2, 0)):
            e = t[b] - t[a]
            s = np.clip(np.dot(q - t[a], e) / np.dot(e, e), 0, 1)
            best = min(best, np.linalg.norm(q - t[a] - s * e))
        return best
    d = np.array([dist(UV[f]) for f in F])
    assert dist(UV[F[faces[0]]]) == pytest.approx(d.min(), abs=1e-12)
    # the barycentrics are those of the closest point: on the triangle, at the closest distance
    assert (bary[0] >= 0).all() and bary[0].sum() == pytest.approx(1.0)
    x = np.einsum("k,kd->d", bary[0], UV[F[faces[0]]])
    assert np.linalg.norm(q - x) == pytest.approx(d.min(), abs=1e-9)


def test_a_reused_locator_answers_like_a_fresh_one(param):
    """UVLocator keeps its trapezoid map and AABB tree across queries; answers must not depend on history."""
    from neuralatlas.geometry import UVLocator

    V, F, UV = param
    loc = UVLocator(F, UV)
    rng = np.random.default_rng(8)
    for _ in range(3):
        q = rng.uniform(-1.1, 1.1, (300, 2))
        f1, b1 = loc(q, snap=True)
        f2, b2 = locate_uv(F, UV, q, snap=True)
        assert np.array_equal(f1, f2) and np.allclose(b1, b2, atol=1e-12)
        assert (f1 >= 0).all()
