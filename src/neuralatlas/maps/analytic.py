"""Analytic target surfaces Ω → R³ (Neural Surface Maps, Figure 5), with exact Jacobians by forward-mode AD.

Ω's point p = (x, y) ∈ unit disk is scaled to the surface's own (u, v).
Any callable ``f: (N, 2) → (N, 3)`` can be wrapped with :class:`AnalyticSurface`.
"""
from __future__ import annotations

import math
from typing import Callable

import torch
from torch import Tensor, nn

__all__ = ["AnalyticSurface", "catenoid", "enneper", "peano", "ANALYTIC_TARGETS", "analytic_target"]


def catenoid(p: Tensor, c: float = 1.0) -> Tensor:
    """x(u, v) = (cosh(v/c) cos u, cosh(v/c) sin u, v) with u = π x, v = y."""
    u, v = math.pi * p[:, 0], p[:, 1]
    return torch.stack([torch.cosh(v / c) * torch.cos(u), torch.cosh(v / c) * torch.sin(u), v], dim=1)


def enneper(p: Tensor, scale: float = 2.0) -> Tensor:
    """x(u, v) = (u(1 − u²/3 + v²)/3, v(1 − v²/3 + u²)/3, (u² − v²)/3) with (u, v) = 2 (x, y)."""
    u, v = scale * p[:, 0], scale * p[:, 1]
    return torch.stack([u * (1 - u * u / 3 + v * v) / 3, v * (1 - v * v / 3 + u * u) / 3, (u * u - v * v) / 3], dim=1)


def peano(p: Tensor) -> Tensor:
    """x(u, v) = (u, v, (2u² − v)(v − u²)) with (u, v) = (x, y)."""
    u, v = p[:, 0], p[:, 1]
    return torch.stack([u, v, (2 * u * u - v) * (v - u * u)], dim=1)


class AnalyticSurface(nn.Module):
    """A closed-form surface usable wherever a neural surface map is (value, Jacobian, normals)."""

    def __init__(self, fn: Callable[[Tensor], Tensor], name: str = "analytic"):
        super().__init__()
        self.fn, self.name = fn, name
        self.surface = None
        self.register_buffer("_dtype_probe", torch.zeros(1))

    def forward(self, p: Tensor) -> Tensor:
        return self.fn(p)

    def forward_with_jacobian(self, p: Tensor) -> tuple[Tensor, Tensor]:
        from ..diffgeo import jacobian

        return jacobian(self.fn, p, method="forward", create_graph=True)

    def jacobian(self, p: Tensor) -> Tensor:
        return self.forward_with_jacobian(p)[1]


ANALYTIC_TARGETS = {"catenoid": catenoid, "enneper": enneper, "peano": peano}


def analytic_target(name: str) -> AnalyticSurface:
    """One of ``catenoid``, ``enneper``, ``peano`` (others raise)."""
    if name not in ANALYTIC_TARGETS:
        from ..errors import NeuralAtlasError

        raise NeuralAtlasError(f"unknown analytic target {name!r}; choose one of {', '.join(ANALYTIC_TARGETS)}")
    return AnalyticSurface(ANALYTIC_TARGETS[name], name)
