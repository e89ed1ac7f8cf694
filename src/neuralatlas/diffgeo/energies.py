"""Per-point distortion energies of maps, from their metric M (or Jacobian J).

Every energy returns one value per point, shape ``(N,)`` (any leading
dimensions work); the integral over the domain is the caller's (Monte-Carlo)
mean. The metric-based energies take ``M: (N, 2, 2)``: ``JᵀJ`` for a map from
the plane (:func:`~neuralatlas.diffgeo.metric.first_fundamental_form`), or
:func:`~neuralatlas.diffgeo.metric.relative_metric` for a surface-to-surface
map. They depend on the singular values σ₁ ≥ σ₂ of the map only, hence are
invariant under rigid motions of the target and rotations of the domain.

Summary (λᵢ = σᵢ² the eigenvalues of M):

=====================  ==========================================  ===========
energy                 formula                                      ideal value
=====================  ==========================================  ===========
symmetric_dirichlet    tr M + tr (M + εI)⁻¹                         2 + 2/(1+ε)
conformal_energy       ‖ tr M / ‖M‖²_F · M − I ‖²_F                 0
arap_energy            (σ₁ − 1)² + (σ₂ − 1)²                        0
area_distortion        σ₁σ₂ + 1/(σ₁σ₂)                              2
fold_barrier           max(−sign(det J) exp(−det J), 0), 2×2 J      0
=====================  ==========================================  ===========
"""
from __future__ import annotations

import torch
from torch import Tensor

from .metric import _check, det_2x2, singular_values

__all__ = [
    "symmetric_dirichlet",
    "conformal_energy",
    "arap_energy",
    "area_distortion",
    "signed_area_factor",
    "fold_barrier",
]


def _tiny(x: Tensor) -> float:
    return float(torch.finfo(x.dtype).tiny)


def symmetric_dirichlet(M: Tensor, *, eps: float = 0.01) -> Tensor:
    """Regularised symmetric Dirichlet energy (Eq. 2): ``M: (N, 2, 2)`` → ``(N,)``.

    ``D_iso = tr(M) + tr((M + εI)⁻¹) = σ₁² + σ₂² + 1/(σ₁² + ε) + 1/(σ₂² + ε)``,
    computed as ``(a + c) + (a + c + 2ε) / ((a + ε)(c + ε) − b²)`` for
    ``M = [[a, b], [b, c]]``. The paper's ε = 0.01 keeps the inverse finite at
    degenerate points. At an isometry the value is ``2 + 2/(1 + ε)`` (≈ 3.980),
    exactly 4 with ``eps=0``; with ``eps=0`` it equals ``‖J‖²_F + ‖J⁺‖²_F``.
    """
    _check(M, 2, "M")
    if eps < 0:
        raise ValueError(f"eps must be non-negative, got {eps}")
    a, b, c = M[..., 0, 0], M[..., 0, 1], M[..., 1, 1]
    tr = a + c
    det_reg = (a + eps) * (c + eps) - b * b
    return tr + (tr + 2.0 * eps) / det_reg


def conformal_energy(M: Tensor) -> Tensor:
    """Conformal distortion (Eq. 3): ``M: (N, 2, 2)`` → ``(N,)``.

    ``D_conf = ‖ tr(M)/‖M‖²_F · M − I ‖²_F``. Expanding the square gives
    ``2 − tr(M)²/‖M‖²_F``, which is evaluated without cancellation as::

        ((a − c)² + 4b²) / (a² + 2b² + c²)  =  (σ₁² − σ₂²)² / (σ₁⁴ + σ₂⁴)  ∈ [0, 1].

    0 exactly for conformal maps (M = s²I), 1 for a rank-1 map; scale
    invariant. The denominator is clamped at the dtype's smallest normal
    number (M = 0 gives 0, not NaN).
    """
    _check(M, 2, "M")
    a, b, c = M[..., 0, 0], M[..., 0, 1], M[..., 1, 1]
    num = (a - c) ** 2 + 4.0 * b * b
    den = torch.clamp(a * a + 2.0 * b * b + c * c, min=_tiny(M))
    return num / den


def arap_energy(M: Tensor) -> Tensor:
    """As-rigid-as-possible energy: ``M: (N, 2, 2)`` → ``(N,)``.

    ``(σ₁ − 1)² + (σ₂ − 1)²`` with σ from
    :func:`~neuralatlas.diffgeo.metric.singular_values` (= ``‖J − R‖²_F`` for
    the closest rotation R of a 2×2 J with det J > 0). 0 exactly at isometries.
    """
    s = singular_values(M)
    return ((s - 1.0) ** 2).sum(dim=-1)


def area_distortion(M: Tensor) -> Tensor:
    """Symmetric area distortion: ``M: (N, 2, 2)`` → ``(N,)``.

    ``σ₁σ₂ + 1/(σ₁σ₂)`` with ``σ₁σ₂ = √det M`` (the local area scale factor).
    Chosen because, like the symmetric Dirichlet energy, it is symmetric under
    inversion of the map (scale s and 1/s cost the same), has its minimum 2
    exactly at area preservation, and is a barrier against collapse
    (→ ∞ as σ₁σ₂ → 0); it needs only the determinant, no eigenvalues. It is
    blind to shape (any area-preserving shear scores 2): combine with
    :func:`conformal_energy` for isometry. det M is clamped at the dtype's
    smallest normal number.
    """
    _check(M, 2, "M")
    area = torch.sqrt(torch.clamp(det_2x2(M), min=_tiny(M)))
    return area + 1.0 / area


def signed_area_factor(J: Tensor) -> Tensor:
    """Signed area scale ``det J`` of a map Ω → R²: ``J: (N, 2, 2)`` → ``(N,)``.

    The fold indicator: ``det J ≤ 0`` means the map folds over (orientation
    reversal) or collapses at that point. Only defined for square Jacobians
    (for maps into R³ use :func:`~neuralatlas.diffgeo.metric.det_2x2` of the
    metric, which is unsigned, ``= (σ₁σ₂)²``).
    """
    if J.dim() < 2 or J.shape[-2:] != (2, 2):
        raise ValueError(f"signed_area_factor needs square Jacobians (N, 2, 2), got {tuple(J.shape)}")
    return det_2x2(J)


def fold_barrier(J: Tensor, *, weight: float = 1.0) -> Tensor:
    """Fold barrier of a map Ω → R² (Eq. 6): ``J: (N, 2, 2)`` → ``(N,)``.

    ``weight · max(−sign(det J) · exp(−det J), 0)``, i.e. 0 where ``det J ≥ 0``
    and ``weight · exp(|det J|)`` where ``det J < 0``. Its derivative w.r.t.
    det J is ``−weight · exp(−det J) < 0`` on folds, so gradient descent
    increases the determinant. (Written with ``torch.where`` so no ``inf·0``
    appears in the gradient of positive-determinant points.)
    """
    d = signed_area_factor(J)
    neg = d < 0
    safe = torch.where(neg, d, torch.zeros_like(d))
    return weight * torch.where(neg, torch.exp(-safe), torch.zeros_like(d))
