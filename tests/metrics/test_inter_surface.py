"""The inter-surface vertex-map metric against closed forms and a per-face reference."""
import numpy as np
import pytest

from meshes import grid_disk, sphere
from neuralatlas.metrics import face_symmetric_dirichlet, vertex_map_distortion


def _rotation(seed=0):
    Q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    return Q * np.sign(np.linalg.det(Q))


def _plane(n=21):
    """A flat grid on [-1, 1]² in z = 0 (x = 0 is a grid line)."""
    V, F = grid_disk(n)
    V = np.c_[2 * V[:, :2] - 1, np.zeros(len(V))]
    return V, F


def test_a_rigid_motion_and_a_scaling_give_four_everywhere():
    V, F = sphere(2)
    V = V * np.array([1.0, 0.7, 0.5])
    img = 3.0 * V @ _rotation().T + np.array([1.0, -2.0, 0.5])  # scale is removed by unit-area normalisation
    d = face_symmetric_dirichlet(V, F, V @ _rotation().T)
    assert np.allclose(d, 4.0, atol=1e-9)
    m = vertex_map_distortion(V, F, img, V_tgt=img, F_tgt=F)
    assert m["sd_mean"] == pytest.approx(4.0, abs=1e-9) and m["sd_p99"] == pytest.approx(4.0, abs=1e-9)
    assert m["flipped_area"] == 0.0 and m["collapsed_area"] == 0.0
    assert m["coverage"] == pytest.approx(1.0, abs=1e-3)


@pytest.mark.parametrize("a,b", [(2.0, 0.5), (1.5, 3.0), (0.3, 0.3)])
def test_an_anisotropic_stretch_gives_its_closed_form(a, b):
    V, F = _plane()
    img = V * np.array([a, b, 1.0]) @ _rotation(1).T
    R = _rotation(1)
    # against a target of the source's own area, the raw stretch
    m = vertex_map_distortion(V, F, img, V_tgt=V @ R.T, F_tgt=F)
    assert m["sd_median"] == pytest.approx(a ** 2 + b ** 2 + a ** -2 + b ** -2, rel=1e-9)
    assert m["sd_mean"] == pytest.approx(a ** 2 + b ** 2 + a ** -2 + b ** -2, rel=1e-9)
    # both at unit area: diag(a, b) / sqrt(ab)
    s = np.sqrt(a * b)
    m = vertex_map_distortion(V, F, img)
    assert m["sd_mean"] == pytest.approx((a / s) ** 2 + (b / s) ** 2 + (s / a) ** 2 + (s / b) ** 2, rel=1e-9)
    assert m["flipped_area"] is None and m["coverage"] is None


def test_flips_collapse_and_coverage_of_a_fold():
    V, F = _plane()
    folded = V.copy()
    folded[:, 0] = np.abs(folded[:, 0])  # the left half is mirrored onto the right half: flipped there
    m = vertex_map_distortion(V, F, folded, V_tgt=V, F_tgt=F)
    assert m["flipped_area"] == pytest.approx(0.5, abs=1e-9)
    assert m["coverage"] == pytest.approx(0.5, abs=0.03)   # only the right half of the target is reached
    assert m["sd_mean"] == pytest.approx(4.0, abs=1e-9)    # a reflection is an isometry: the flip is reported apart
    crushed = V.copy()
    crushed[V[:, 0] < -0.5] = [-0.5, 0.0, 0.0]             # the left quarter collapses to a point
    m = vertex_map_distortion(V, F, crushed, V_tgt=V, F_tgt=F)
    assert m["collapsed_area"] == pytest.approx(0.25 - 0.0, abs=0.03)
    assert np.isfinite(m["sd_mean"])


def _slow_sd(Vs, F, Vi):
    """Reference: an orthonormal frame per triangle, J = D S⁻¹, singular values by SVD."""
    out = []
    for f in F:
        a, b, c = Vs[f]
        t = (b - a) / np.linalg.norm(b - a)
        n = np.cross(b - a, c - a)
        n /= np.linalg.norm(n)
        s = np.cross(n, t)
        S = np.array([[(b - a) @ t, (c - a) @ t], [(b - a) @ s, (c - a) @ s]])
        D = np.stack([Vi[f[1]] - Vi[f[0]], Vi[f[2]] - Vi[f[0]]], axis=1)
        sv = np.linalg.svd(D @ np.linalg.inv(S), compute_uv=False)
        out.append((sv ** 2).sum() + (sv ** -2).sum())
    return np.array(out)


def test_fast_per_face_energy_matches_the_slow_reference():
    V, F = sphere(1)
    rng = np.random.default_rng(3)
    img = V @ rng.standard_normal((3, 3)) + 0.05 * rng.standard_normal(V.shape)
    assert np.allclose(face_symmetric_dirichlet(V, F, img), _slow_sd(V, F, img), rtol=1e-8)


def test_shape_mismatch_is_an_error():
    V, F = sphere(1)
    with pytest.raises(ValueError):
        vertex_map_distortion(V, F, V[:-1])
