"""Metrics of maps from the 2D domain and closed-form 2×2 linear algebra.

Everything is written entry by entry (no ``torch.linalg.inv``/``svd``/``eigh``),
so it runs on any device, is cheap, batches over leading dimensions, and is
differentiable to any order. Shapes are written for one batch dimension N;
any leading dimensions ``...`` work the same.

Conventions: a Jacobian ``J: (N, n, 2)`` has columns ∂f/∂u, ∂f/∂v; its metric
(first fundamental form) is ``M = JᵀJ = [[E, F], [F, G]]``; a symmetric 2×2
tensor is always returned exactly symmetric.
"""
from __future__ import annotations

import torch
from torch import Tensor

__all__ = [
    "first_fundamental_form",
    "det_2x2",
    "inverse_2x2",
    "pseudo_inverse",
    "common_domain_jacobian",
    "relative_metric",
    "singular_values",
]


def _check(M: Tensor, rows: int | None, name: str) -> None:
    if M.dim() < 2 or M.shape[-1] != 2 or (rows is not None and M.shape[-2] != rows):
        want = f"(N, {rows}, 2)" if rows is not None else "(N, n, 2)"
        raise ValueError(f"{name} must have shape {want}, got {tuple(M.shape)}")


def _sym(a: Tensor, b: Tensor, c: Tensor) -> Tensor:
    """[[a, b], [b, c]] stacked to (..., 2, 2)."""
    return torch.stack((torch.stack((a, b), -1), torch.stack((b, c), -1)), -2)


def _tiny(x: Tensor) -> float:
    return float(torch.finfo(x.dtype).tiny)


def first_fundamental_form(J: Tensor) -> Tensor:
    """Metric of a map: ``J: (N, n, 2)`` → ``M = JᵀJ: (N, 2, 2)``.

    ``M = [[E, F], [F, G]]`` with ``E = ⟨f_u, f_u⟩``, ``F = ⟨f_u, f_v⟩``,
    ``G = ⟨f_v, f_v⟩`` (f_u, f_v the columns of J). Exactly symmetric.
    """
    _check(J, None, "J")
    fu, fv = J[..., 0], J[..., 1]
    return _sym((fu * fu).sum(-1), (fu * fv).sum(-1), (fv * fv).sum(-1))


def det_2x2(M: Tensor) -> Tensor:
    """Determinant ``m00 m11 − m01 m10`` of ``M: (N, 2, 2)`` → ``(N,)``."""
    _check(M, 2, "M")
    return M[..., 0, 0] * M[..., 1, 1] - M[..., 0, 1] * M[..., 1, 0]


def inverse_2x2(M: Tensor) -> Tensor:
    """Inverse of ``M: (N, 2, 2)`` → ``(N, 2, 2)`` by the adjugate formula.

    ``M⁻¹ = [[m11, −m01], [−m10, m00]] / det M``. No regularisation: singular
    matrices give inf/NaN (add ``εI`` beforehand where needed).
    """
    _check(M, 2, "M")
    a, b, c, d = M[..., 0, 0], M[..., 0, 1], M[..., 1, 0], M[..., 1, 1]
    det = (a * d - b * c)[..., None, None]
    adj = torch.stack((torch.stack((d, -b), -1), torch.stack((-c, a), -1)), -2)
    return adj / det


def pseudo_inverse(J: Tensor) -> Tensor:
    """Moore–Penrose pseudo-inverse of a full-rank ``J: (N, n, 2)`` → ``(N, 2, n)``.

    ``J⁺ = (JᵀJ)⁻¹ Jᵀ``, i.e. the inverse of a 3×2 Jacobian done through its
    2×2 metric (no SVD). ``J⁺ J = I₂``; ``J⁺`` annihilates the normal space of
    the image of J. For square J (n = 2) this is ``J⁻¹``. J must have rank 2.
    """
    _check(J, None, "J")
    return inverse_2x2(first_fundamental_form(J)) @ J.transpose(-1, -2)


def common_domain_jacobian(J_target: Tensor, J_source: Tensor) -> Tensor:
    """Jacobian of a surface-to-surface map defined through the common domain (Eq. 4).

    Shapes: ``J_target: (N, n_t, 2)``, ``J_source: (N, n_s, 2)`` → ``(N, n_t, n_s)``.

    The map f: S → T is defined implicitly by ``f ∘ φ = ψ ∘ h`` on Ω;
    ``J_source = J_p φ`` and ``J_target = J_p (ψ ∘ h)``. Then
    ``J_q f = J_target · (J_source)⁺`` at ``q = φ(p)``, with the pseudo-inverse
    of :func:`pseudo_inverse`: it satisfies ``J_f J_source = J_target`` on the
    tangent plane of S and maps the normal of S to 0, so its two nonzero
    singular values are those of df_q: T_qS → T_{f(q)}T. For intrinsic
    quantities prefer :func:`relative_metric` (2×2, no n_s-dimensional detour).
    """
    _check(J_target, None, "J_target")
    _check(J_source, None, "J_source")
    return J_target @ pseudo_inverse(J_source)


def relative_metric(J_target: Tensor, J_source: Tensor) -> Tensor:
    """The metric of f: S → T in an orthonormal frame of S: ``(N, n_t, 2), (N, n_s, 2)`` → ``(N, 2, 2)``.

    With ``M_s = J_sᵀJ_s = L Lᵀ`` (closed-form 2×2 Cholesky, L lower triangular)
    and ``M_t = J_tᵀJ_t``::

        G = L⁻¹ M_t L⁻ᵀ.

    G is symmetric positive semi-definite; it is the first fundamental form of
    ``J_t L⁻ᵀ``, the Jacobian of f expressed in the orthonormal tangent frame
    ``J_s L⁻ᵀ`` of S. Its eigenvalues (those of ``M_s⁻¹ M_t``) are the squared
    singular values of df restricted to the tangent planes, i.e. the squares of
    the nonzero singular values of :func:`common_domain_jacobian`. Every
    energy of :mod:`neuralatlas.diffgeo.energies` can be applied to G. For a
    map from the plane (``J_source = I``) G is just ``M_t``.

    Cholesky: ``l11 = √E_s``, ``l21 = F_s / l11``, ``l22 = √(det M_s / E_s)``.
    J_source must have rank 2; E_s and det M_s are clamped at the dtype's
    smallest normal number so degenerate points give large finite values.
    """
    _check(J_target, None, "J_target")
    _check(J_source, None, "J_source")
    Ms = first_fundamental_form(J_source)
    Mt = first_fundamental_form(J_target)
    tiny = _tiny(Ms)
    a, b, c = Ms[..., 0, 0], Ms[..., 0, 1], Ms[..., 1, 1]
    a = torch.clamp(a, min=tiny)
    det = torch.clamp(a * c - b * b, min=tiny)
    l11 = torch.sqrt(a)
    l22 = torch.sqrt(det / a)
    # L⁻¹ = [[p, 0], [q, r]]
    p = 1.0 / l11
    r = 1.0 / l22
    q = -(b / a) * r  # −l21 / (l11 l22) with l21 = b / l11
    E, F, G = Mt[..., 0, 0], Mt[..., 0, 1], Mt[..., 1, 1]
    g11 = p * p * E
    g12 = p * (q * E + r * F)
    g22 = q * q * E + 2.0 * q * r * F + r * r * G
    return _sym(g11, g12, g22)


def singular_values(M: Tensor) -> Tensor:
    """Singular values of the map whose metric is ``M: (N, 2, 2)`` → ``(N, 2)``, σ₁ ≥ σ₂ ≥ 0.

    M is symmetric positive semi-definite (``JᵀJ`` or :func:`relative_metric`);
    only its upper triangle ``[[a, b], [·, c]]`` is read. Eigenvalues in closed
    form::

        λ₁ = (a + c)/2 + √(((a − c)/2)² + b²),   λ₂ = det M / λ₁,
        σᵢ = √λᵢ.

    λ₂ = det/λ₁ avoids the cancellation of (a + c)/2 − √… when σ₂ ≪ σ₁.
    Square roots are taken of arguments clamped at the dtype's smallest normal
    number, so values are finite everywhere and gradients are finite (the
    subgradient 0 is used at the non-differentiable points: σ₁ = σ₂, σ₂ = 0).
    """
    _check(M, 2, "M")
    tiny = _tiny(M)
    a, b, c = M[..., 0, 0], M[..., 0, 1], M[..., 1, 1]
    half_diff = 0.5 * (a - c)
    disc = torch.sqrt(torch.clamp(half_diff * half_diff + b * b, min=tiny))
    lam1 = torch.clamp(0.5 * (a + c) + disc, min=tiny)
    lam2 = torch.clamp((a * c - b * b) / lam1, min=0.0)
    lam2 = torch.minimum(lam2, lam1)
    s1 = torch.sqrt(lam1)
    s2 = torch.sqrt(torch.clamp(lam2, min=tiny))
    return torch.stack((s1, s2), dim=-1)
