"""Map algebra: composition of neural maps and the common-domain surface-to-surface map.

Any module with ``forward_with_jacobian(p) -> (y (N, n), J (N, n, 2))`` is a
map here (neural surface maps, h maps, analytic surfaces, compositions).

>>> phi_h = Composition(phi, h)                  # doctest: +SKIP
>>> x, J = phi_h.forward_with_jacobian(p)        # φ(h(p)), J_φ(h(p)) J_h(p)
>>> f = CommonDomainMap(phi, psi, h)             # f ∘ φ = ψ ∘ h
>>> Jf = f.jacobian(p)                           # Eq. 4: J_{ψ∘h}(p) J_φ(p)⁺, (N, 3, 3)
>>> M = f.metric(p)                              # (N, 2, 2): plug into any energy
>>> loss = symmetric_dirichlet(M).mean()         # a new objective in three lines
"""
from __future__ import annotations

from torch import Tensor, nn

from ..diffgeo import common_domain_jacobian, relative_metric

__all__ = ["Composition", "CommonDomainMap"]


class Composition(nn.Module):
    """(outer ∘ inner)(p) with the chain rule J = J_outer(inner(p)) J_inner(p)."""

    def __init__(self, outer: nn.Module, inner: nn.Module):
        super().__init__()
        self.outer, self.inner = outer, inner

    def forward(self, p: Tensor) -> Tensor:
        return self.outer(self.inner(p))

    def forward_with_jacobian(self, p: Tensor) -> tuple[Tensor, Tensor]:
        q, Ji = self.inner.forward_with_jacobian(p)
        y, Jo = self.outer.forward_with_jacobian(q)
        return y, Jo @ Ji

    def jacobian(self, p: Tensor) -> Tensor:
        return self.forward_with_jacobian(p)[1]


class CommonDomainMap(nn.Module):
    """f: S → T defined by f ∘ φ = ψ ∘ h over the common domain Ω (Neural Surface Maps, Sec. 3.5).

    ``forward(p)`` gives the pair (φ(p), ψ(h(p))) of corresponding points (N, 3) each.
    """

    def __init__(self, phi: nn.Module, psi: nn.Module, h: nn.Module):
        super().__init__()
        self.phi, self.psi, self.h = phi, psi, h
        self.psi_h = Composition(psi, h)

    def forward(self, p: Tensor) -> tuple[Tensor, Tensor]:
        return self.phi(p), self.psi_h(p)

    def jacobian(self, p: Tensor) -> Tensor:
        """J_f at φ(p) (Eq. 4), (N, 3, 3), rank 2, mapping S's tangent plane to T's."""
        return common_domain_jacobian(self.psi_h.jacobian(p), self.phi.forward_with_jacobian(p)[1])

    def metric(self, p: Tensor) -> Tensor:
        """The 2×2 metric of f in an orthonormal tangent frame of S, (N, 2, 2)."""
        return relative_metric(self.psi_h.jacobian(p), self.phi.forward_with_jacobian(p)[1])
