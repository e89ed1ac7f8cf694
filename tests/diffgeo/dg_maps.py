"""Small maps for the diffgeo tests: MLPs, a grid_sample model, analytic surfaces, rotations."""
from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

DT = torch.float64


def mlp(n_out: int, *, seed: int = 0, width: int = 16, depth: int = 2, act: type[nn.Module] = nn.Softplus,
        n_in: int = 2) -> nn.Module:
    """A small random MLP R^n_in → R^n_out in float64 (deterministic in seed)."""
    g = torch.Generator().manual_seed(seed)
    layers: list[nn.Module] = []
    d = n_in
    for _ in range(depth):
        lin = nn.Linear(d, width)
        layers += [lin, act()]
        d = width
    layers.append(nn.Linear(d, n_out))
    net = nn.Sequential(*layers).to(DT)
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.randn(p.shape, generator=g, dtype=DT) * (1.0 / math.sqrt(p.shape[-1])))
    return net


class GridMap(nn.Module):
    """Learned 2D feature grids sampled with F.grid_sample (bilinear, align_corners, border) + MLP."""

    def __init__(self, n_out: int = 3, *, res=(4, 9), channels: int = 3, seed: int = 0):
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.grids = nn.ParameterList(
            [nn.Parameter(torch.randn(1, channels, r, r, generator=g, dtype=DT)) for r in res]
        )
        self.head = mlp(n_out, seed=seed + 1, width=8, depth=1, n_in=len(res) * channels)

    def forward(self, uv: torch.Tensor) -> torch.Tensor:
        g = uv.reshape(1, -1, 1, 2)
        feats = [
            F.grid_sample(grid, g, mode="bilinear", align_corners=True, padding_mode="border")[0, :, :, 0].T
            for grid in self.grids
        ]
        return self.head(torch.cat(feats, dim=1))


def catenoid(uv: torch.Tensor) -> torch.Tensor:
    """x(u, v) = (cosh v cos u, cosh v sin u, v)."""
    u, v = uv[:, 0], uv[:, 1]
    return torch.stack((torch.cosh(v) * torch.cos(u), torch.cosh(v) * torch.sin(u), v), dim=1)


def catenoid_jacobian(uv: torch.Tensor) -> torch.Tensor:
    u, v = uv[:, 0], uv[:, 1]
    xu = torch.stack((-torch.cosh(v) * torch.sin(u), torch.cosh(v) * torch.cos(u), torch.zeros_like(u)), dim=1)
    xv = torch.stack((torch.sinh(v) * torch.cos(u), torch.sinh(v) * torch.sin(u), torch.ones_like(u)), dim=1)
    return torch.stack((xu, xv), dim=-1)


def catenoid_normal(uv: torch.Tensor) -> torch.Tensor:
    """x_u × x_v / |·| = (cos u / cosh v, sin u / cosh v, −tanh v): points away from the axis."""
    u, v = uv[:, 0], uv[:, 1]
    return torch.stack((torch.cos(u) / torch.cosh(v), torch.sin(u) / torch.cosh(v), -torch.tanh(v)), dim=1)


def graph_surface(uv: torch.Tensor) -> torch.Tensor:
    """φ(u, v) = (u, v, g(u, v)): explicitly invertible on its image by (x, y, z) ↦ (x, y)."""
    u, v = uv[:, 0], uv[:, 1]
    return torch.stack((u, v, 0.4 * torch.sin(2 * u) * torch.cos(v) + 0.3 * u * v), dim=1)


def enneper(uv: torch.Tensor) -> torch.Tensor:
    u, v = uv[:, 0], uv[:, 1]
    return torch.stack((u * (1 - u**2 / 3 + v**2) / 3, v * (1 - v**2 / 3 + u**2) / 3, (u**2 - v**2) / 3), dim=1)


def warp(uv: torch.Tensor) -> torch.Tensor:
    """A smooth local diffeomorphism h: R² → R² near [-0.5, 0.5]²."""
    u, v = uv[:, 0], uv[:, 1]
    return torch.stack((0.9 * u + 0.15 * torch.sin(2 * v) + 0.3, 1.2 * v + 0.2 * u * u - 0.1), dim=1)


def rotation3(seed: int) -> torch.Tensor:
    """A random rotation in SO(3) (QR of a Gaussian matrix, det fixed to +1)."""
    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return torch.tensor(q, dtype=DT)


def rotation2(theta: float) -> torch.Tensor:
    c, s = math.cos(theta), math.sin(theta)
    return torch.tensor([[c, -s], [s, c]], dtype=DT)
