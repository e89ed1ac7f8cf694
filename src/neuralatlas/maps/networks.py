"""Networks R² → Rⁿ that return their exact Jacobian alongside their value.

Every network here implements ``forward(uv) -> y`` and
``forward_with_jacobian(uv) -> (y, J)`` with ``uv: (N, 2)``, ``y: (N, n)``,
``J: (N, n, 2)``. The Jacobian is propagated analytically (forward mode by
hand: J ← W J through a linear layer, J ← σ'(z) ⊙ J through an activation),
which costs about three forward passes and stays differentiable with respect
to the parameters, so distortion energies and normal losses can be trained.
This beats calling autograd once per output row, and works on any device
(plain tensor ops; no CUDA-only extension).

* :class:`ResidualMLP`: the Neural Surface Maps paper's network (ten residual
  fully-connected blocks of 256 units, Softplus).
* :class:`FeatureGridMLP`: the CPU-friendly default: multi-resolution 2D
  feature grids, bilinearly interpolated, followed by a small Softplus MLP.
* :class:`MLP`: a plain Softplus MLP (the small maps h of later stages).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
import torch.nn.functional as Fnn
from torch import Tensor, nn

__all__ = ["MLP", "ResidualMLP", "FeatureGridMLP", "GridConfig", "ResidualConfig", "MLPConfig", "build_network"]


def _softplus_with_grad(z: Tensor, beta: float) -> tuple[Tensor, Tensor]:
    return Fnn.softplus(z, beta=beta), torch.sigmoid(beta * z)


def _linear_jac(layer: nn.Linear, x: Tensor, J: Tensor) -> tuple[Tensor, Tensor]:
    """y = W x + b and J_y = W J_x, for x: (N, i), J: (N, i, 2)."""
    return layer(x), torch.einsum("oi,nid->nod", layer.weight, J)


@dataclass
class MLPConfig:
    """Plain MLP: ``in_dim`` → ``hidden`` × ``layers`` → ``out_dim``, Softplus(beta)."""

    in_dim: int = 2
    out_dim: int = 2
    hidden: int = 128
    layers: int = 4
    beta: float = 1.0
    kind: str = "mlp"


class MLP(nn.Module):
    """Softplus MLP with analytic Jacobian. ``uv: (N, in_dim)`` → ``(N, out_dim)``."""

    def __init__(self, cfg: MLPConfig):
        super().__init__()
        self.cfg = cfg
        dims = [cfg.in_dim] + [cfg.hidden] * cfg.layers + [cfg.out_dim]
        self.linears = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))

    def forward(self, x: Tensor) -> Tensor:
        for k, lin in enumerate(self.linears):
            x = lin(x)
            if k < len(self.linears) - 1:
                x = Fnn.softplus(x, beta=self.cfg.beta)
        return x

    def forward_with_jacobian(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """(y (N, out_dim), ∂y/∂(x₀, x₁) (N, out_dim, 2)): the derivative w.r.t. the first two inputs.

        The two tangent vectors travel as 2N extra rows through the same matrix products
        (N × width per layer, no per-point Jacobian product): after the first layer they are
        σ'(z) ⊙ W[:, k]; ``forward_with_jacobian_reference`` is the per-point version.
        """
        n = x.shape[0]
        lin = self.linears
        W0 = lin[0].weight
        z = lin[0](x)
        if len(lin) == 1:
            return z, W0[:, :2].to(x.dtype).expand(n, -1, -1)
        x, d = _softplus_with_grad(z, self.cfg.beta)
        T = torch.cat([d * W0[:, 0], d * W0[:, 1]])            # (2N, width): ∂/∂x₀ rows, then ∂/∂x₁
        for k in range(1, len(lin)):
            W = lin[k].weight
            Z = torch.cat([x, T]) @ W.T
            z, T = Z[:n] + lin[k].bias, Z[n:]
            if k < len(lin) - 1:
                x, d = _softplus_with_grad(z, self.cfg.beta)
                T = T * torch.cat([d, d])
        return z, torch.stack([T[:n], T[n:]], dim=-1)

    def forward_with_jacobian_reference(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """The same as :meth:`forward_with_jacobian` by per-point Jacobian products (slow; for tests)."""
        J = torch.eye(self.cfg.in_dim, 2, dtype=x.dtype, device=x.device).expand(x.shape[0], -1, -1)
        for k, lin in enumerate(self.linears):
            x, J = _linear_jac(lin, x, J)
            if k < len(self.linears) - 1:
                x, d = _softplus_with_grad(x, self.cfg.beta)
                J = d.unsqueeze(-1) * J
        return x, J


@dataclass
class ResidualConfig:
    """The paper's network: Linear(2→width), ``blocks`` residual blocks, Linear(width→out)."""

    out_dim: int = 3
    width: int = 256
    blocks: int = 10
    beta: float = 1.0
    kind: str = "residual_mlp"


class ResidualMLP(nn.Module):
    """x ← x + Lin₂(softplus(Lin₁(x))) then softplus, ``blocks`` times; analytic Jacobian."""

    def __init__(self, cfg: ResidualConfig):
        super().__init__()
        self.cfg = cfg
        self.inp = nn.Linear(2, cfg.width)
        self.blocks_a = nn.ModuleList(nn.Linear(cfg.width, cfg.width) for _ in range(cfg.blocks))
        self.blocks_b = nn.ModuleList(nn.Linear(cfg.width, cfg.width) for _ in range(cfg.blocks))
        self.out = nn.Linear(cfg.width, cfg.out_dim)

    def forward(self, uv: Tensor) -> Tensor:
        b = self.cfg.beta
        x = Fnn.softplus(self.inp(uv), beta=b)
        for la, lb in zip(self.blocks_a, self.blocks_b):
            x = Fnn.softplus(x + lb(Fnn.softplus(la(x), beta=b)), beta=b)
        return self.out(x)

    def forward_with_jacobian(self, uv: Tensor) -> tuple[Tensor, Tensor]:
        b = self.cfg.beta
        J = torch.eye(2, dtype=uv.dtype, device=uv.device).expand(uv.shape[0], 2, 2)
        x, J = _linear_jac(self.inp, uv, J)
        x, d = _softplus_with_grad(x, b)
        J = d.unsqueeze(-1) * J
        for la, lb in zip(self.blocks_a, self.blocks_b):
            y, Jy = _linear_jac(la, x, J)
            y, d = _softplus_with_grad(y, b)
            Jy = d.unsqueeze(-1) * Jy
            y, Jy = _linear_jac(lb, y, Jy)
            x, d = _softplus_with_grad(x + y, b)
            J = d.unsqueeze(-1) * (J + Jy)
        return _linear_jac(self.out, x, J)


@dataclass
class GridConfig:
    """Multi-resolution feature grids on [−1, 1]² + a small Softplus MLP.

    ``resolutions``: grid sizes (vertices per side) of the levels;
    ``channels``: features per level; the MLP sees all levels' features
    concatenated with uv itself. ``direct_resolution`` > 0 adds a grid of
    ``out_dim`` channels at that resolution whose bilinear interpolant is
    added to the output (a linear decoder that a least-squares solve can
    warm-start; see :func:`neuralatlas.maps.fit.warm_start_direct_grid`).
    """

    out_dim: int = 3
    resolutions: list = field(default_factory=lambda: [16, 32, 64, 128])
    channels: int = 4
    hidden: int = 64
    layers: int = 2
    beta: float = 1.0
    init_scale: float = 1e-2
    direct_resolution: int = 0
    kind: str = "feature_grid_mlp"


class FeatureGridMLP(nn.Module):
    """φ(uv) = D(uv) + MLP([uv, bilinear(G₁, uv), …, bilinear(G_L, uv)]).

    D is the optional direct grid (``direct_resolution``), bilinear too; with
    it the MLP's last layer starts at zero so φ starts as D.

    Grids are stored as ``(R·R, C)`` tables so interpolation is four row
    gathers per level; points outside [−1, 1]² are clamped to the border.
    """

    def __init__(self, cfg: GridConfig):
        super().__init__()
        self.cfg = cfg
        self.grids = nn.ParameterList(
            nn.Parameter(cfg.init_scale * torch.randn(r * r, cfg.channels)) for r in cfg.resolutions
        )
        dims = [2 + cfg.channels * len(cfg.resolutions)] + [cfg.hidden] * cfg.layers + [cfg.out_dim]
        self.linears = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))
        if cfg.direct_resolution:
            r = cfg.direct_resolution
            self.direct = nn.Parameter(torch.zeros(r * r, cfg.out_dim))
            with torch.no_grad():
                self.linears[-1].weight.zero_()
                self.linears[-1].bias.zero_()
        else:
            self.register_parameter("direct", None)

    def _level(self, table: Tensor, res: int, uv: Tensor, with_jac: bool):
        s = 0.5 * (res - 1)
        x = ((uv + 1.0) * s).clamp(0.0, res - 1.0)
        i0 = x.detach().floor().clamp(0, res - 2)
        a = x - i0  # (N, 2) in [0, 1]
        i0 = i0.long()
        base = i0[:, 1] * res + i0[:, 0]
        c00, c10 = table[base], table[base + 1]
        c01, c11 = table[base + res], table[base + res + 1]
        au, av = a[:, :1], a[:, 1:]
        val = (1 - au) * (1 - av) * c00 + au * (1 - av) * c10 + (1 - au) * av * c01 + au * av * c11
        if not with_jac:
            return val, None
        # d/du and d/dv of the bilinear interpolant (zero outside the grid where clamped)
        inside = ((uv > -1.0) & (uv < 1.0)).to(uv.dtype) * s
        du = ((1 - av) * (c10 - c00) + av * (c11 - c01)) * inside[:, :1]
        dv = ((1 - au) * (c01 - c00) + au * (c11 - c10)) * inside[:, 1:]
        return val, torch.stack([du, dv], dim=-1)

    def features(self, uv: Tensor, with_jac: bool = False):
        if not torch.isfinite(uv).all():
            from ..errors import NeuralAtlasError

            raise NeuralAtlasError("non-finite domain points given to a feature-grid map")
        vals, jacs = [uv], []
        if with_jac:
            jacs.append(torch.eye(2, dtype=uv.dtype, device=uv.device).expand(uv.shape[0], 2, 2))
        for table, res in zip(self.grids, self.cfg.resolutions):
            v, j = self._level(table, res, uv, with_jac)
            vals.append(v)
            if with_jac:
                jacs.append(j)
        x = torch.cat(vals, dim=1)
        return (x, torch.cat(jacs, dim=1)) if with_jac else (x, None)

    def forward(self, uv: Tensor) -> Tensor:
        x, _ = self.features(uv)
        for k, lin in enumerate(self.linears):
            x = lin(x)
            if k < len(self.linears) - 1:
                x = Fnn.softplus(x, beta=self.cfg.beta)
        if self.direct is not None:
            x = x + self._level(self.direct, self.cfg.direct_resolution, uv, False)[0]
        return x


    def forward_with_jacobian(self, uv: Tensor) -> tuple[Tensor, Tensor]:
        x, J = self.features(uv, with_jac=True)
        for k, lin in enumerate(self.linears):
            x, J = _linear_jac(lin, x, J)
            if k < len(self.linears) - 1:
                x, d = _softplus_with_grad(x, self.cfg.beta)
                J = d.unsqueeze(-1) * J
        if self.direct is not None:
            v, j = self._level(self.direct, self.cfg.direct_resolution, uv, True)
            x, J = x + v, J + j
        return x, J


_KINDS = {"mlp": (MLPConfig, MLP), "residual_mlp": (ResidualConfig, ResidualMLP),
          "feature_grid_mlp": (GridConfig, FeatureGridMLP)}


def build_network(config: dict) -> nn.Module:
    """Rebuild a network from its config dict (as stored in a map file).

    Raises ``ValueError`` for an unknown ``kind`` or unknown keys (no silent typos).
    """
    kind = config.get("kind")
    if kind not in _KINDS:
        raise ValueError(f"unknown network kind {kind!r}; known: {', '.join(_KINDS)}")
    cfg_cls, net_cls = _KINDS[kind]
    allowed = set(cfg_cls.__dataclass_fields__)
    unknown = set(config) - allowed
    if unknown:
        raise ValueError(f"unknown {kind} options: {', '.join(sorted(unknown))}")
    return net_cls(cfg_cls(**config))


def network_config(net: nn.Module) -> dict:
    """The config dict of a network built here."""
    return asdict(net.cfg)
