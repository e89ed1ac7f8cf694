"""Small neural maps h: Ω → R² (or Ω → Ω) that are composed with a fixed surface map φ."""
from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import Tensor, nn

from .networks import MLP, MLPConfig

__all__ = ["ResidualPlanarMap", "PlanarMapConfig"]


@dataclass
class PlanarMapConfig:
    """h(p) = p + MLP(p), ``layers`` Softplus layers of ``hidden`` units (paper: four of 128)."""

    hidden: int = 128
    layers: int = 4
    beta: float = 1.0


class ResidualPlanarMap(nn.Module):
    """h(p) = p + MLP(p), starting exactly at the identity (last layer zero).

    ``forward_with_jacobian(p) -> (h (N, 2), J_h (N, 2, 2))``, analytic.
    """

    def __init__(self, cfg: PlanarMapConfig | None = None):
        super().__init__()
        self.cfg = cfg or PlanarMapConfig()
        self.mlp = MLP(MLPConfig(in_dim=2, out_dim=2, hidden=self.cfg.hidden, layers=self.cfg.layers,
                                 beta=self.cfg.beta))
        with torch.no_grad():
            self.mlp.linears[-1].weight.zero_()
            self.mlp.linears[-1].bias.zero_()

    def forward(self, p: Tensor) -> Tensor:
        return p + self.mlp(p)

    def forward_with_jacobian(self, p: Tensor) -> tuple[Tensor, Tensor]:
        y, J = self.mlp.forward_with_jacobian(p)
        return p + y, J + torch.eye(2, dtype=p.dtype, device=p.device)

    def config(self) -> dict:
        return asdict(self.cfg)
