"""metric.py: closed-form 2×2 algebra, pseudo-inverse, common-domain Jacobian, relative metric."""
from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dg_maps import DT, catenoid, enneper, graph_surface, warp
from neuralatlas.diffgeo import (
    common_domain_jacobian,
    det_2x2,
    first_fundamental_form,
    inverse_2x2,
    jacobian,
    normals,
    pseudo_inverse,
    relative_metric,
    singular_values,
)

SETTINGS = settings(deadline=None, max_examples=25)
seeds = st.integers(0, 100_000)


def _randn(seed: int, *shape: int) -> torch.Tensor:
    return torch.randn(*shape, generator=torch.Generator().manual_seed(seed), dtype=DT)


def _svdvals(A: torch.Tensor) -> torch.Tensor:
    """Slow reference (tests only)."""
    return torch.linalg.svdvals(A)


@SETTINGS
@given(seed=seeds, n=st.sampled_from([2, 3]))
def test_first_fundamental_form(seed, n):
    J = _randn(seed, 10, n, 2)
    M = first_fundamental_form(J)
    assert M.shape == (10, 2, 2)
    torch.testing.assert_close(M, J.transpose(1, 2) @ J, rtol=1e-14, atol=1e-14)
    assert torch.equal(M, M.transpose(1, 2))


@SETTINGS
@given(seed=seeds)
def test_det_and_inverse_2x2(seed):
    M = _randn(seed, 20, 2, 2)
    torch.testing.assert_close(det_2x2(M), torch.linalg.det(M), rtol=1e-12, atol=1e-12)
    Minv = inverse_2x2(M)
    eye = torch.eye(2, dtype=DT).expand(20, 2, 2)
    keep = det_2x2(M).abs() > 1e-3
    torch.testing.assert_close((Minv @ M)[keep], eye[keep], rtol=1e-8, atol=1e-8)
    # leading batch dimensions
    assert inverse_2x2(M.reshape(4, 5, 2, 2)).shape == (4, 5, 2, 2)
    assert det_2x2(M.reshape(4, 5, 2, 2)).shape == (4, 5)


def _rel(A, B):
    """Per-row relative error ‖A − B‖ / ‖B‖ of (15, ·, ·) batches: (15,)."""
    return (A - B).flatten(1).norm(dim=1) / B.flatten(1).norm(dim=1)


def _normal_equations_tol(J):
    """50 κ²ε per row: the accuracy of (JᵀJ)⁻¹Jᵀ for J of condition number κ: (15,)."""
    return 50 * torch.finfo(DT).eps * torch.linalg.cond(J) ** 2


@SETTINGS
@given(seed=seeds, n=st.sampled_from([2, 3]))
def test_pseudo_inverse(seed, n):
    """Against SVD's pinv (and inv for n = 2) within the accuracy of the normal equations.

    ``(JᵀJ)⁻¹Jᵀ`` squares J's condition number κ: its relative error is about κ²·ε (at most
    3.5 κ²ε over 90 000 random rows), so a fixed 10⁻⁸ failed for one random J in ~150
    (κ ≈ 5·10³). Each row is held to 50 κ²ε; rows where that bound is looser than 10⁻⁶
    (κ > 1.5·10⁴, about one random row in 5000) are left out, so the check stays sharp.
    """
    J = _randn(seed, 15, n, 2)
    Jp = pseudo_inverse(J)
    assert Jp.shape == (15, 2, n)
    tol = _normal_equations_tol(J)
    judged = tol < 1e-6
    assert judged.sum() >= 13

    assert (_rel(Jp, torch.linalg.pinv(J)) <= tol)[judged].all()
    assert (_rel(Jp @ J, torch.eye(2, dtype=DT).expand(15, 2, 2)) <= tol)[judged].all()
    if n == 2:
        assert (_rel(Jp, torch.linalg.inv(J)) <= tol)[judged].all()


def test_pseudo_inverse_of_a_badly_conditioned_jacobian():
    """Seed 189 (κ ≈ 5·10³) broke the old fixed tolerance (J⁺J − I was 1.4·10⁻⁹ against 10⁻⁹).

    It is within the κ² bound, while (JᵀJ)⁻¹ put on the wrong side of Jᵀ is far outside it.
    """
    J = _randn(189, 15, 2, 2)
    Jp = pseudo_inverse(J)
    tol = _normal_equations_tol(J)
    eye = torch.eye(2, dtype=DT).expand(15, 2, 2)
    err = _rel(Jp @ J, eye)
    assert (Jp @ J - eye).abs().max() > 1e-9 and (err <= tol).all()
    inv = torch.linalg.inv(J)
    wrong = J.transpose(-1, -2) @ inverse_2x2(first_fundamental_form(J))
    bad = _rel(wrong, inv)
    assert (bad > tol).all()


@SETTINGS
@given(seed=seeds, n=st.sampled_from([2, 3]))
def test_singular_values_match_svd(seed, n):
    J = _randn(seed, 30, n, 2)
    s = singular_values(first_fundamental_form(J))
    assert s.shape == (30, 2)
    assert (s[:, 0] >= s[:, 1]).all() and (s[:, 1] >= 0).all()
    torch.testing.assert_close(s, _svdvals(J), rtol=1e-9, atol=1e-9)


def test_singular_values_special_cases_are_safe():
    M = torch.stack([
        torch.eye(2, dtype=DT) * 4.0,                  # isotropic: σ1 = σ2 = 2
        torch.tensor([[1.0, 1.0], [1.0, 1.0]], dtype=DT),  # rank 1: σ = (√2, 0)
        torch.zeros(2, 2, dtype=DT),                   # zero map
        torch.diag(torch.tensor([1e8, 1e-8], dtype=DT)),   # strongly anisotropic
    ]).requires_grad_(True)
    s = singular_values(M)
    expect = torch.tensor([[2.0, 2.0], [2**0.5, 0.0], [0.0, 0.0], [1e4, 1e-4]], dtype=DT)
    torch.testing.assert_close(s, expect, rtol=1e-12, atol=1e-12)
    (g,) = torch.autograd.grad(s.sum(), M)
    assert torch.isfinite(g).all()


@SETTINGS
@given(seed=seeds)
def test_relative_metric_eigenvalues_are_squared_singular_values(seed):
    Jt, Js = _randn(seed, 25, 3, 2), _randn(seed + 1, 25, 3, 2)
    G = relative_metric(Jt, Js)
    assert G.shape == (25, 2, 2) and torch.equal(G, G.transpose(1, 2))
    Jf = common_domain_jacobian(Jt, Js)
    assert Jf.shape == (25, 3, 3)
    sv = _svdvals(Jf)
    torch.testing.assert_close(singular_values(G), sv[:, :2], rtol=1e-8, atol=1e-8)
    torch.testing.assert_close(sv[:, 2], torch.zeros(25, dtype=DT), rtol=0, atol=1e-8)
    # eigenvalues of G = eigenvalues of M_s⁻¹ M_t
    Ms, Mt = first_fundamental_form(Js), first_fundamental_form(Jt)
    ev = torch.linalg.eigvals(torch.linalg.solve(Ms, Mt)).real.sort(dim=1, descending=True).values
    torch.testing.assert_close(torch.linalg.eigvalsh(G).flip(1), ev, rtol=1e-8, atol=1e-8)


def test_relative_metric_from_the_plane_is_the_metric():
    Jt = _randn(0, 12, 3, 2)
    eye = torch.eye(2, dtype=DT).expand(12, 2, 2)
    torch.testing.assert_close(relative_metric(Jt, eye), first_fundamental_form(Jt), rtol=1e-14, atol=1e-14)


def test_common_domain_jacobian_on_tangent_and_normal():
    Jt, Js = _randn(3, 10, 3, 2), _randn(4, 10, 3, 2)
    Jf = common_domain_jacobian(Jt, Js)
    torch.testing.assert_close(Jf @ Js, Jt, rtol=1e-10, atol=1e-10)
    n = normals(Js)
    torch.testing.assert_close((Jf @ n[:, :, None])[:, :, 0], torch.zeros(10, 3, dtype=DT), rtol=0, atol=1e-10)
    # 2D → 2D source: J_f = J_t J_s⁻¹
    A, B = _randn(5, 10, 2, 2), _randn(6, 10, 2, 2)
    torch.testing.assert_close(common_domain_jacobian(A, B), A @ torch.linalg.inv(B), rtol=1e-9, atol=1e-9)


def _explicit_f(q: torch.Tensor) -> torch.Tensor:
    """f = ψ ∘ h ∘ φ⁻¹ with φ = graph_surface (φ⁻¹ = projection to (x, y)), ψ = catenoid: R³ → R³."""
    return catenoid(warp(q[:, :2]))


@SETTINGS
@given(seed=seeds)
def test_surface_to_surface_against_explicit_composition(seed):
    """σ(df_q) from finite differences of an explicit f: S → T equal those from Eq. 4 / relative_metric."""
    p = (torch.rand(8, 2, generator=torch.Generator().manual_seed(seed), dtype=DT) - 0.5)
    _, Js = jacobian(graph_surface, p)                          # J_p φ
    _, Jt = jacobian(lambda x: catenoid(warp(x)), p)            # J_p (ψ ∘ h)
    q = graph_surface(p)

    # orthonormal frame (e1, e2) of T_qS from Gram–Schmidt on φ_u, φ_v
    e1 = Js[:, :, 0] / Js[:, :, 0].norm(dim=1, keepdim=True)
    w = Js[:, :, 1] - (Js[:, :, 1] * e1).sum(1, keepdim=True) * e1
    e2 = w / w.norm(dim=1, keepdim=True)
    h = 1e-5
    D = torch.stack([(_explicit_f(q + h * e) - _explicit_f(q - h * e)) / (2 * h) for e in (e1, e2)], dim=-1)
    sv_ref = _svdvals(D)  # (8, 2): singular values of df_q : T_qS → R³

    G = relative_metric(Jt, Js)
    torch.testing.assert_close(singular_values(G), sv_ref, rtol=1e-7, atol=1e-8)
    Jf = common_domain_jacobian(Jt, Js)
    torch.testing.assert_close(_svdvals(Jf)[:, :2], sv_ref, rtol=1e-7, atol=1e-8)
    # and J_f itself acts on tangent vectors like the explicit map's differential
    torch.testing.assert_close(Jf @ torch.stack((e1, e2), -1), D, rtol=1e-7, atol=1e-8)


def test_same_surface_identity_map_gives_identity_metric():
    p = torch.rand(30, 2, generator=torch.Generator().manual_seed(1), dtype=DT) * 2 - 1
    _, Js = jacobian(enneper, p)
    _, Jt = jacobian(lambda x: enneper(x), p)  # ψ = φ, h = id
    eye = torch.eye(2, dtype=DT).expand(30, 2, 2)
    torch.testing.assert_close(relative_metric(Jt, Js), eye, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(singular_values(relative_metric(Jt, Js)), torch.ones(30, 2, dtype=DT))


def test_relative_metric_invariant_under_common_reparametrisation():
    """Reparametrising the common domain (φ∘r, ψ∘h∘r) leaves the singular values of f unchanged."""
    p = torch.rand(20, 2, generator=torch.Generator().manual_seed(2), dtype=DT) - 0.5
    r = lambda x: torch.stack((x[:, 0] + 0.3 * x[:, 1] ** 2, 0.8 * x[:, 1] + 0.1 * torch.sin(x[:, 0])), 1)  # noqa: E731
    _, Js_r = jacobian(lambda x: graph_surface(r(x)), p)
    _, Jt_r = jacobian(lambda x: enneper(warp(r(x))), p)
    # the point p of the reparametrised maps corresponds to r(p) of the original ones
    rp = r(p)
    _, Js_at = jacobian(graph_surface, rp)
    _, Jt_at = jacobian(lambda x: enneper(warp(x)), rp)
    torch.testing.assert_close(singular_values(relative_metric(Jt_r, Js_r)),
                               singular_values(relative_metric(Jt_at, Js_at)), rtol=1e-10, atol=1e-12)


def test_relative_metric_gradients_and_shapes():
    Jt = _randn(0, 6, 3, 2).requires_grad_(True)
    Js = _randn(1, 6, 3, 2).requires_grad_(True)
    assert torch.autograd.gradcheck(relative_metric, (Jt, Js))
    with pytest.raises(ValueError):
        relative_metric(torch.zeros(6, 3, 3), Js)
