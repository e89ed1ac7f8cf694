"""g⁻¹ of a planar map of the disk, and the pair map H_{i→j} = g_j ∘ g_i⁻¹ it induces.

A collection (:mod:`neuralatlas.maps.collection`) defines every pairwise map through the common
domain, H_{i→j} = g_j ∘ g_i⁻¹; training never inverts anything, but transfer and evaluation do.
:class:`DomainInverse` computes g⁻¹ in float64 by chord and Newton steps from a tabulated start;
:class:`InducedPairMap` is a drop-in H for :func:`~neuralatlas.maps.surface_to_surface.evaluate_pair`
and :class:`~neuralatlas.maps.pair.SurfacePair`.
"""
from __future__ import annotations

import copy

import numpy as np
import torch

from ..diffgeo import inverse_2x2
from .surface_to_surface import CompositeMap

__all__ = ["forward_with_jacobian", "DomainInverse", "InducedPairMap"]


def forward_with_jacobian(g: CompositeMap, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(g(u) (N, 2), J_g(u) (N, 2, 2)) for g = h ∘ R: ``g.forward_with_jacobian(u)``, kept as a function
    (the MLP carries the tangent vectors as extra rows of its matrix products)."""
    return g.forward_with_jacobian(u)


# ----------------------------------------------------------------------------- inversion
def _disk_grid(n: int, radius: float) -> np.ndarray:
    t = np.linspace(-radius, radius, n)
    X, Y = np.meshgrid(t, t)
    U = np.c_[X.ravel(), Y.ravel()]
    return U[(U ** 2).sum(1) <= radius ** 2]


class DomainInverse:
    """g⁻¹ for a map g: Ω_c → Ω (a :class:`CompositeMap`), in float64.

    ``inverse(p)``: p (N, 2) → (u (N, 2), residual |g(u) − p| (N,)). Start: the nearest
    of g's values on a ``grid`` × ``grid`` table over the disk of radius 1.05; then
    ``chord_iterations`` chord steps u ← u − J_g(u₀)⁻¹ (g(u) − p) with the tabulated Jacobian
    (one forward pass each), then Newton u ← u − J_g(u)⁻¹ (g(u) − p) on the points not yet
    converged (steps capped at 0.25, iterates kept within radius 1.25) until the residual is
    below ``tol`` or ``iterations`` are done.
    """

    def __init__(self, g: torch.nn.Module, *, grid: int = 192, iterations: int = 20, tol: float = 1e-10,
                 chord_iterations: int = 8):
        from scipy.spatial import cKDTree

        self.g = copy.deepcopy(g).double().eval()
        for q in self.g.parameters():
            q.requires_grad_(False)
        self.iterations, self.tol, self.chord_iterations = iterations, tol, chord_iterations
        self.cache: dict = {}  # preimages of the last few inputs (see InducedPairMap)
        self.U = _disk_grid(grid, 1.05)
        with torch.no_grad():
            G, J = forward_with_jacobian(self.g, torch.from_numpy(self.U))
            self.Jinv = torch.nan_to_num(inverse_2x2(J), nan=0.0, posinf=0.0, neginf=0.0)
        self.tree = cKDTree(G.numpy())

    @torch.no_grad()
    def __call__(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(p, dtype=np.float64).reshape(-1, 2)
        _, idx = self.tree.query(p)
        u = torch.from_numpy(self.U[idx].copy())
        pt = torch.from_numpy(p)
        # chord iterations with the table's Jacobian at the start point (forward passes only; the
        # contraction factor is |J(u₀)⁻¹ (J(u₀) − J(u))|, small at the table's spacing), then Newton
        Jinv = self.Jinv[idx]
        res = torch.full((len(p),), np.inf, dtype=torch.float64)
        active = torch.arange(len(p))
        for it in range(self.chord_iterations + self.iterations + 1):
            r = self.g(u[active]) - pt[active]
            res[active] = r.norm(dim=1)
            keep = res[active] > self.tol
            active, r = active[keep], r[keep]
            if active.numel() == 0 or it == self.chord_iterations + self.iterations:
                break
            if it < self.chord_iterations:
                du = (Jinv[active] @ r.unsqueeze(-1)).squeeze(-1)
            else:
                _, J = forward_with_jacobian(self.g, u[active])
                du = (inverse_2x2(J) @ r.unsqueeze(-1)).squeeze(-1)
            du = torch.nan_to_num(du, nan=0.0, posinf=0.0, neginf=0.0)
            du = du * torch.clamp(0.25 / du.norm(dim=1, keepdim=True).clamp_min(1e-300), max=1.0)
            un = u[active] - du
            rn = un.norm(dim=1, keepdim=True)
            u[active] = torch.where(rn > 1.25, un / rn * 1.25, un)
        return u.numpy(), res.numpy()


class InducedPairMap(torch.nn.Module):
    """H_{i→j} = g_j ∘ g_i⁻¹: Ω_i → Ω_j with ``forward_with_jacobian`` (J = J_{g_j}(u) J_{g_i}(u)⁻¹, u = g_i⁻¹(p)).

    Evaluated without gradients, in float64, returned in the input's dtype; g_i⁻¹ of the
    last few inputs is cached (an evaluation asks for H and its Jacobian at the same points,
    and every target j of one source i at the same samples).
    """

    def __init__(self, inv_i: DomainInverse, g_j: torch.nn.Module):
        super().__init__()
        self.inv_i, self.gj = inv_i, g_j

    def preimage(self, p: torch.Tensor) -> torch.Tensor:
        a = p.detach().cpu().double().numpy()
        key = (a.shape, hash(a.tobytes()))
        cache = self.inv_i.cache
        if key not in cache:
            if len(cache) >= 8:
                cache.pop(next(iter(cache)))
            cache[key] = torch.from_numpy(self.inv_i(a)[0])
        return cache[key]

    @torch.no_grad()
    def forward(self, p: torch.Tensor) -> torch.Tensor:
        return self.gj(self.preimage(p)).to(p.dtype)

    @torch.no_grad()
    def forward_with_jacobian(self, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        u = self.preimage(p)
        y, Jj = forward_with_jacobian(self.gj, u)
        _, Ji = forward_with_jacobian(self.inv_i.g, u)
        return y.to(p.dtype), (Jj @ inverse_2x2(Ji)).to(p.dtype)


def _clamp_disk(q: np.ndarray) -> np.ndarray:
    r = np.linalg.norm(q, axis=1)
    return np.where((r > 1)[:, None], q / np.maximum(r, 1e-12)[:, None] * (1 - 1e-9), q)
