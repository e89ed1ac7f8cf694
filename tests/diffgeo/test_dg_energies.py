"""energies.py: closed-form values, invariances, mesh PL agreement, fold barrier, gradients."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dg_maps import DT, rotation2, rotation3
from neuralatlas.diffgeo import (
    arap_energy,
    area_distortion,
    conformal_energy,
    first_fundamental_form,
    fold_barrier,
    jacobian,
    signed_area_factor,
    singular_values,
    symmetric_dirichlet,
)
from neuralatlas.geometry.distortion import conformal_distortion as mesh_conformal_distortion
from neuralatlas.geometry.distortion import symmetric_dirichlet as mesh_symmetric_dirichlet

SETTINGS = settings(deadline=None, max_examples=25)
seeds = st.integers(0, 100_000)
angles = st.floats(-math.pi, math.pi)
scales = st.floats(0.2, 5.0)
METRIC_ENERGIES = (symmetric_dirichlet, conformal_energy, arap_energy, area_distortion)

PLANE = torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]], dtype=DT)  # J of (u, v) ↦ (u, v, 0)


def _M(J: torch.Tensor) -> torch.Tensor:
    return first_fundamental_form(J)


def _close(a, b, tol=1e-12):
    torch.testing.assert_close(a, torch.as_tensor(b, dtype=DT).expand_as(a), rtol=tol, atol=tol)


@SETTINGS
@given(seed=seeds, theta=angles, eps=st.sampled_from([0.0, 0.01, 0.1]))
def test_isometries(seed, theta, eps):
    """(u, v) ↦ R3 (R2 (u, v), 0) + t: every energy at its ideal value."""
    J = (rotation3(seed) @ PLANE @ rotation2(theta))[None]
    M = _M(J)
    _close(symmetric_dirichlet(M, eps=eps), 2 + 2 / (1 + eps))
    _close(conformal_energy(M), 0.0)
    _close(arap_energy(M), 0.0)
    _close(area_distortion(M), 2.0)
    _close(singular_values(M), 1.0)


def test_isometry_paper_values():
    M = _M(PLANE[None])
    _close(symmetric_dirichlet(M), 2 + 2 / 1.01)  # ≈ 3.980
    assert abs(float(symmetric_dirichlet(M)) - 3.980198) < 1e-6
    _close(symmetric_dirichlet(M, eps=0.0), 4.0)


@SETTINGS
@given(a=scales, b=scales, theta=angles, phi=angles, eps=st.sampled_from([0.0, 0.01]))
def test_closed_forms_for_scalings(a, b, theta, phi, eps):
    """J = R(θ) diag(a, b) R(φ): closed forms in a, b only."""
    J = (rotation2(theta) @ torch.diag(torch.tensor([a, b], dtype=DT)) @ rotation2(phi))[None]
    M = _M(J)
    _close(symmetric_dirichlet(M, eps=eps), a * a + b * b + 1 / (a * a + eps) + 1 / (b * b + eps), 1e-10)
    # conformal: ‖ tr/‖M‖² M − I ‖² with M ~ diag(a², b²) gives (a² − b²)² / (a⁴ + b⁴)
    _close(conformal_energy(M), (a * a - b * b) ** 2 / (a**4 + b**4), 1e-10)
    _close(arap_energy(M), (a - 1) ** 2 + (b - 1) ** 2, 1e-10)
    _close(area_distortion(M), a * b + 1 / (a * b), 1e-10)
    _close(signed_area_factor(J), a * b, 1e-10)
    torch.testing.assert_close(singular_values(M)[0], torch.tensor([max(a, b), min(a, b)], dtype=DT))


def test_conformal_energy_definition_literally():
    """Compare the cancellation-free closed form with Eq. 3 written out."""
    J = torch.randn(50, 3, 2, generator=torch.Generator().manual_seed(0), dtype=DT)
    M = _M(J)
    tr = M.diagonal(dim1=1, dim2=2).sum(1)
    fro2 = (M * M).sum((1, 2))
    R = tr[:, None, None] / fro2[:, None, None] * M - torch.eye(2, dtype=DT)
    torch.testing.assert_close(conformal_energy(M), (R * R).sum((1, 2)), rtol=1e-12, atol=1e-12)
    assert (conformal_energy(M) <= 1 + 1e-12).all()


def test_anisotropic_scaling_value():
    M = _M(torch.diag(torch.tensor([2.0, 1.0], dtype=DT))[None])
    _close(conformal_energy(M), 9 / 17)  # (4 − 1)² / (16 + 1)
    _close(arap_energy(M), 1.0)
    _close(symmetric_dirichlet(M, eps=0.0), 5 + 1.25)


@SETTINGS
@given(s=scales, theta=angles)
def test_similarity_is_conformal(s, theta):
    M = _M((s * rotation2(theta))[None])
    _close(conformal_energy(M), 0.0)
    _close(symmetric_dirichlet(M), 2 * s * s + 2 / (s * s + 0.01), 1e-10)


@pytest.mark.parametrize("method", ["forward", "backward"])
def test_z_squared_is_conformal(method):
    """z ↦ z² as a map R² → R² away from 0: J = [[2u, −2v], [2v, 2u]]."""
    g = torch.Generator().manual_seed(0)
    r = 0.3 + torch.rand(64, generator=g, dtype=DT)
    t = 2 * math.pi * torch.rand(64, generator=g, dtype=DT)
    uv = torch.stack((r * torch.cos(t), r * torch.sin(t)), 1)
    sq = lambda x: torch.stack((x[:, 0] ** 2 - x[:, 1] ** 2, 2 * x[:, 0] * x[:, 1]), 1)  # noqa: E731
    _, J = jacobian(sq, uv, method=method)
    torch.testing.assert_close(conformal_energy(_M(J)), torch.zeros(64, dtype=DT), rtol=0, atol=1e-13)
    torch.testing.assert_close(signed_area_factor(J), 4 * r * r)  # |2z|²
    assert torch.equal(fold_barrier(J), torch.zeros(64, dtype=DT))


@SETTINGS
@given(seed=seeds, theta=angles)
def test_invariance_under_rigid_motions(seed, theta):
    """Target rotations (3D) and domain rotations leave every energy unchanged."""
    g = torch.Generator().manual_seed(seed)
    J = torch.randn(20, 3, 2, generator=g, dtype=DT)
    J = J[torch.linalg.matrix_rank(J) == 2]
    R = rotation3(seed + 1)
    M0, M_target, M_domain = _M(J), _M(R @ J), _M(J @ rotation2(theta))
    for energy in METRIC_ENERGIES:
        e0 = energy(M0)
        torch.testing.assert_close(energy(M_target), e0, rtol=1e-9, atol=1e-9)
        torch.testing.assert_close(energy(M_domain), e0, rtol=1e-9, atol=1e-9)
    J2 = J[:, :2, :]  # 2×2 maps: det is invariant under proper rotations only
    torch.testing.assert_close(signed_area_factor(rotation2(theta) @ J2), signed_area_factor(J2))


def _bumped_grid(n: int = 9):
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="xy")
    x, y = x.ravel(), y.ravel()
    V = np.stack([x, y, 0.3 * np.sin(3 * x) * np.cos(2 * y)], axis=1)
    UV = np.stack([x + 0.15 * y**2, y * (1 + 0.25 * x)], axis=1)  # a distorted, still injective layout
    F = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, i * n + j + 1, (i + 1) * n + j, (i + 1) * n + j + 1
            F += [[a, b, d], [a, d, c]]
    return V, np.asarray(F, dtype=np.int64), UV


def _pl_jacobians_uv_to_3d(V, F, UV):
    """Slow reference: per triangle, J (3×2) with J [UV1−UV0, UV2−UV0] = [V1−V0, V2−V0]."""
    out = np.empty((len(F), 3, 2))
    for t, (i, j, k) in enumerate(F):
        E3 = np.column_stack([V[j] - V[i], V[k] - V[i]])
        E2 = np.column_stack([UV[j] - UV[i], UV[k] - UV[i]])
        out[t] = E3 @ np.linalg.inv(E2)
    return out


def test_matches_mesh_piecewise_linear_distortion():
    V, F, UV = _bumped_grid()
    J = torch.from_numpy(_pl_jacobians_uv_to_3d(V, F, UV))
    M = first_fundamental_form(J)
    ours = symmetric_dirichlet(M, eps=0.0).numpy()
    ref = mesh_symmetric_dirichlet(V, F, UV)  # of the inverse (3D → UV) map: the energy is inversion-symmetric
    assert np.isfinite(ref).all()
    assert ours.min() > 4.01  # the layout really is distorted
    np.testing.assert_allclose(ours, ref, rtol=1e-9, atol=1e-9)
    s = singular_values(M).numpy()
    np.testing.assert_allclose(s[:, 0] / s[:, 1] + s[:, 1] / s[:, 0], mesh_conformal_distortion(V, F, UV),
                               rtol=1e-9, atol=1e-9)


def test_fold_barrier_values():
    dets = torch.tensor([2.0, 0.5, 1e-9, 0.0, -1e-9, -0.5, -2.0], dtype=DT)
    J = torch.diag_embed(torch.stack((dets, torch.ones_like(dets)), 1))  # det J = dets
    torch.testing.assert_close(signed_area_factor(J), dets)
    expect = torch.where(dets < 0, torch.exp(dets.abs()), torch.zeros_like(dets))
    torch.testing.assert_close(fold_barrier(J), expect, rtol=1e-14, atol=0)
    torch.testing.assert_close(fold_barrier(J, weight=3.0), 3.0 * expect, rtol=1e-14, atol=0)
    assert (fold_barrier(J)[:4] == 0).all()


def test_fold_barrier_gradient_unfolds():
    J = torch.tensor([[[-0.5, 0.2], [0.1, 0.8]], [[1.0, 0.0], [0.0, 1.0]]], dtype=DT, requires_grad=True)
    barrier = fold_barrier(J).sum()
    (g,) = torch.autograd.grad(barrier, J)
    assert torch.isfinite(g).all()
    assert torch.equal(g[1], torch.zeros(2, 2, dtype=DT))  # unfolded point: no force
    before = signed_area_factor(J.detach())
    after = signed_area_factor(J.detach() - 0.05 * g)
    assert after[0] > before[0]
    # d barrier / d det = −exp(−det) at a fold
    d = torch.tensor([-0.7], dtype=DT, requires_grad=True)
    Jd = torch.diag_embed(torch.stack((d, torch.ones_like(d)), 1))
    (gd,) = torch.autograd.grad(fold_barrier(Jd).sum(), d)
    torch.testing.assert_close(gd, -torch.exp(torch.tensor([0.7], dtype=DT)))


def test_fold_barrier_rejects_non_square():
    with pytest.raises(ValueError):
        fold_barrier(torch.zeros(3, 3, 2))
    with pytest.raises(ValueError):
        signed_area_factor(torch.zeros(3, 3, 2))


@pytest.mark.parametrize("energy", METRIC_ENERGIES, ids=lambda e: e.__name__)
def test_energy_gradients_are_correct(energy):
    J = torch.randn(8, 3, 2, generator=torch.Generator().manual_seed(1), dtype=DT, requires_grad=True)
    assert torch.autograd.gradcheck(lambda J: energy(first_fundamental_form(J)), (J,))


def test_degenerate_metrics_are_finite():
    M = torch.zeros(2, 2, 2, dtype=DT)
    M[1] = torch.tensor([[1.0, 1.0], [1.0, 1.0]])
    M.requires_grad_(True)
    for energy in METRIC_ENERGIES:
        e = energy(M)
        assert torch.isfinite(e).all(), energy.__name__
        (g,) = torch.autograd.grad(e.sum(), M)
        assert torch.isfinite(g).all(), energy.__name__
    _close(symmetric_dirichlet(M.detach())[0], 2 / 0.01, 1e-10)
