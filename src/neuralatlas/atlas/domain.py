"""The learned 2D domain: a mixture of K Gaussians with learnable means (Sec. 3.2, Eq. 4).

``P(x) = 1/K Σ_k N(x | μ_k, σ² I)`` with ``σ = 1/√K`` (fixed) and equal weights.
Samples are drawn with the reparameterisation trick: ``x = μ_i + σ ε``,
``i ~ U{1..K}``, ``ε ~ N(0, I)``, so ``∂x/∂μ_i = I`` and the means learn from
any loss on the samples.

The same class, with switches, is every domain of Table 1:

* ``kind="gaussians"``: the paper's learned density (``p`` in Table 1);
* ``kind="points"``: a learned fixed set of point positions (no noise;
  AtlasNet-v2 "points", and rows 6-8 of Table 1);
* ``kind="squares"``: AtlasNet's fixed unit squares (nothing learned; uniform
  samples in [0, 1]²).

``patches`` > 1 splits the K means/points evenly into that many patches (one φ
each, see :mod:`neuralatlas.atlas.model`); ``sample`` returns each point's patch.
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np
import torch
from torch import Tensor, nn

from ..errors import NeuralAtlasError

__all__ = ["GaussianMixtureDomain", "DOMAIN_KINDS", "repulsion"]

DOMAIN_KINDS = ("gaussians", "points", "squares")


def repulsion(mu: Tensor, sigma: float, *, cutoff: Optional[float] = 12.0, chunk: int = 2048) -> Tensor:
    """Eq. 11: ``1/K² Σ_{i,j} exp(−‖μ_i − μ_j‖ / σ)`` over all ordered pairs (diagonal included).

    Shapes: ``mu: (K, 2)`` → scalar. The diagonal contributes the constant ``1/K``.
    With ``cutoff`` (in units of σ), pairs farther apart than ``cutoff·σ`` are
    skipped (their terms are below ``exp(−cutoff)``; 6e-6 for the default):
    the pairs are found without gradient by a k-d tree and only those are
    differentiated, so K = 10⁴ costs O(K) instead of 10⁸ exponentials. With
    ``cutoff=None`` all pairs are evaluated exactly, in row chunks.
    """
    K = mu.shape[0]
    if K < 2:
        return mu.sum() * 0.0 + 1.0
    if cutoff is None:
        total = mu.new_zeros(())
        for a in range(0, K, chunk):
            d2 = ((mu[a:a + chunk, None, :] - mu[None, :, :]) ** 2).sum(-1)
            # sqrt with a floor: finite gradient on the diagonal (where the term is constant anyway)
            total = total + torch.exp(-torch.sqrt(d2 + 1e-20) / sigma).sum()
        return total / (K * K)
    from scipy.spatial import cKDTree

    pts = mu.detach().cpu().double().numpy()
    pairs = cKDTree(pts).query_pairs(cutoff * sigma, output_type="ndarray")
    if len(pairs) == 0:
        return mu.sum() * 0.0 + 1.0 / K
    pi = torch.as_tensor(pairs[:, 0], device=mu.device)
    pj = torch.as_tensor(pairs[:, 1], device=mu.device)
    d = torch.sqrt(((mu[pi] - mu[pj]) ** 2).sum(-1) + 1e-20)
    return (K + 2.0 * torch.exp(-d / sigma).sum()) / (K * K)


class GaussianMixtureDomain(nn.Module):
    """A 2D sampling distribution with K components (see the module docstring).

    Parameters
    ----------
    K : number of mixture components (or learned points, or samples of the squares).
    kind : ``"gaussians"``, ``"points"`` or ``"squares"``.
    patches : number of patches the K components are split into.
    sigma : standard deviation; default ``1/√K`` (Eq. 4). For ``"points"`` it is
        only used by the repulsion term and by :meth:`density` (mesh extraction).
    generator : torch.Generator for the initial means (uniform in [0, 1]², as the
        released code does).
    """

    def __init__(self, K: int, *, kind: str = "gaussians", patches: int = 1, sigma: Optional[float] = None,
                 generator: Optional[torch.Generator] = None):
        super().__init__()
        if kind not in DOMAIN_KINDS:
            raise NeuralAtlasError(f"unknown domain kind {kind!r}; choose one of {', '.join(DOMAIN_KINDS)}")
        if K < 1 or patches < 1 or K < patches:
            raise NeuralAtlasError(f"need K ≥ patches ≥ 1 (got K={K}, patches={patches})")
        self.K, self.kind, self.patches = int(K), kind, int(patches)
        self.sigma = float(sigma) if sigma is not None else 1.0 / math.sqrt(K)
        means = torch.rand(K, 2, generator=generator, dtype=torch.float32)
        if kind == "squares":
            self.register_buffer("means", means)  # unused placeholders: squares have nothing to learn
        else:
            self.means = nn.Parameter(means)
        # component k belongs to patch k * patches // K
        self.register_buffer("patch_of", (torch.arange(K) * self.patches) // K)

    @property
    def learnable(self) -> bool:
        return self.kind != "squares"

    def sample(self, n: int, *, generator: Optional[torch.Generator] = None, per_component: bool = False
               ) -> tuple[Tensor, Tensor]:
        """``n`` points of the domain: ``(x (n, 2), patch (n,) int64)``, differentiable w.r.t. the means.

        ``per_component=True`` (only when ``n`` is a multiple of K) draws the same
        number of points from every component (stratified, as the released code
        does with n = K); otherwise components are chosen i.i.d. uniformly.
        """
        dev = self.means.device
        if self.kind == "squares":
            x = torch.rand(n, 2, generator=generator).to(dev)
            patch = torch.randint(0, self.patches, (n,), generator=generator).to(dev)
            return x, patch
        if per_component:
            if n % self.K:
                raise NeuralAtlasError(f"per-component sampling needs n a multiple of K={self.K} (got {n})")
            idx = torch.arange(self.K, device=dev).repeat(n // self.K)
        else:
            idx = torch.randint(0, self.K, (n,), generator=generator).to(dev)
        x = self.means[idx]
        if self.kind == "gaussians":
            x = x + self.sigma * torch.randn(n, 2, generator=generator).to(dev)
        return x, self.patch_of[idx]

    def repulsion(self, *, cutoff: Optional[float] = 12.0) -> Tensor:
        """Eq. 11 over the means of each patch (averaged over patches); 0 for squares."""
        if not self.learnable:
            return self.means.new_zeros(())
        vals = [repulsion(self.means[self.patch_of == p], self.sigma, cutoff=cutoff) for p in range(self.patches)]
        return torch.stack(vals).mean()

    @torch.no_grad()
    def density(self, x: Tensor, *, patch: int = 0, chunk: int = 4096) -> Tensor:
        """The mixture's probability density at ``x: (N, 2)`` → ``(N,)`` (of one patch's components).

        For ``"squares"``: 1 inside [0, 1]², 0 outside.
        """
        if self.kind == "squares":
            return ((x >= 0) & (x <= 1)).all(dim=1).to(x.dtype)
        mu = self.means[self.patch_of == patch]
        s2 = self.sigma ** 2
        out = []
        for a in range(0, x.shape[0], chunk):
            d2 = torch.cdist(x[a:a + chunk], mu) ** 2
            out.append(torch.exp(-0.5 * d2 / s2).sum(1) / (mu.shape[0] * 2 * math.pi * s2))
        return torch.cat(out) if out else x.new_zeros(0)

    def bounds(self, patch: int = 0, margin: float = 3.0) -> np.ndarray:
        """``[[xmin, ymin], [xmax, ymax]]`` of a patch's means, ± ``margin`` σ (unit square for squares)."""
        if self.kind == "squares":
            return np.array([[0.0, 0.0], [1.0, 1.0]])
        mu = self.means[self.patch_of == patch].detach().cpu().double().numpy()
        pad = margin * self.sigma if self.kind == "gaussians" else margin * self.sigma
        return np.stack([mu.min(0) - pad, mu.max(0) + pad])
