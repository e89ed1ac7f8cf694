"""Differential geometry of neural maps, batched and differentiable (torch).

Conventions

* A *map* is a pointwise torch callable ``f: (N, 2) → (N, n)``, n = 2 (maps
  Ω → R², e.g. the reparametrisation h) or n = 3 (surfaces φ, ψ).
* ``jacobian(f, uv)`` returns ``(values (N, n), J (N, n, 2))`` with
  ``J[i, k, j] = ∂f_k/∂uv_j``; columns ∂f/∂u, ∂f/∂v. Forward mode by default;
  ``method="auto"`` falls back to reverse mode for ops without forward-mode AD
  (``F.grid_sample``). Results stay differentiable w.r.t. the map's parameters.
* Metric (first fundamental form) ``M = JᵀJ: (N, 2, 2)``; singular values
  σ₁ ≥ σ₂ ≥ 0 are the square roots of its eigenvalues. All 2×2 algebra is closed
  form (no SVD/inverse kernels). Normals are ``f_u × f_v`` normalised.
* Surface-to-surface maps f: S → T with ``f ∘ φ = ψ ∘ h`` (the common domain,
  Eq. 4): ``J_source = J φ``, ``J_target = J (ψ ∘ h)``;
  ``common_domain_jacobian`` gives ``J_f = J_target J_source⁺ (N, n_t, n_s)``,
  ``relative_metric`` gives its intrinsic 2×2 metric, on which every energy works.
* Energies return per-point values ``(N,)``; the integral is the caller's mean.

Typical use::

    hp, J = jacobian(h, p)                     # h: Ω → Ω, J: (N, 2, 2)
    _, Js = jacobian(phi, p)                   # φ frozen: (N, 3, 2)
    _, Jpsi = jacobian(psi, hp, method="auto") # ψ at h(p), differentiable w.r.t. h
    G = relative_metric(Jpsi @ J, Js)          # chain rule: J(ψ∘h) = Jψ(h(p)) J_h
    loss = symmetric_dirichlet(G).mean() + fold_barrier(J).mean()
"""
from __future__ import annotations

from .energies import (
    arap_energy,
    area_distortion,
    conformal_energy,
    fold_barrier,
    signed_area_factor,
    symmetric_dirichlet,
)
from .jacobian import JACOBIAN_METHODS, jacobian, normals
from .metric import (
    common_domain_jacobian,
    det_2x2,
    first_fundamental_form,
    inverse_2x2,
    pseudo_inverse,
    relative_metric,
    singular_values,
)

__all__ = [
    # jacobian
    "jacobian", "normals", "JACOBIAN_METHODS",
    # metric
    "first_fundamental_form", "det_2x2", "inverse_2x2", "pseudo_inverse",
    "common_domain_jacobian", "relative_metric", "singular_values",
    # energies
    "symmetric_dirichlet", "conformal_energy", "arap_energy", "area_distortion",
    "signed_area_factor", "fold_barrier",
]
