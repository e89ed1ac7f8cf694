"""Parametrisation φ, chart map ψ and per-shape latent codes (Sec. 3.1 and 3.4).

* ``φ_S: R² → R³`` is a Softplus MLP (:class:`neuralatlas.maps.networks.MLP`)
  evaluated with its exact Jacobian ``J: (N, 3, 2)`` (Eq. 1); the normal is
  ``α (J_u × J_v)/‖J_u × J_v‖`` (Eq. 2, :func:`neuralatlas.diffgeo.normals`)
  and ``φ̃_S(x) = [φ_S(x), n]`` is the 6D output of Eq. 3.
* ``ψ_S: R⁶ → R²`` takes a point and its α-scaled normal.
* Collections (auto-decoder, Sec. 3.4): φ and ψ are shared and conditioned on
  per-shape codes ``f_φ,i`` and ``f_ψ,i`` (concatenated to the input; the
  Jacobian is taken w.r.t. the two domain coordinates only).
* ``patches`` > 1 (AtlasNet baselines): one φ per patch, selected per point.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Optional

import torch
from torch import Tensor, nn

from ..diffgeo import normals as unit_normals
from ..maps.networks import MLP, MLPConfig
from .domain import GaussianMixtureDomain

__all__ = ["AtlasSpec", "AtlasModel"]


@dataclass
class AtlasSpec:
    """What it takes to rebuild an :class:`AtlasModel` (stored in the result file)."""

    n_shapes: int = 1
    K: int = 1000
    domain: str = "gaussians"
    patches: int = 1
    hidden: int = 128
    layers: int = 4
    beta: float = 10.0
    latent_dim: int = 0
    chart_map: bool = True
    alpha: float = 0.01


class AtlasModel(nn.Module):
    """Domain + φ (per patch) + ψ + latent codes for ``spec.n_shapes`` shapes."""

    def __init__(self, spec: AtlasSpec, *, generator: Optional[torch.Generator] = None):
        super().__init__()
        self.spec = spec
        L = spec.latent_dim
        self.domain = GaussianMixtureDomain(spec.K, kind=spec.domain, patches=spec.patches, generator=generator)
        self.phis = nn.ModuleList(
            MLP(MLPConfig(in_dim=2 + L, out_dim=3, hidden=spec.hidden, layers=spec.layers, beta=spec.beta))
            for _ in range(spec.patches))
        self.psi = (MLP(MLPConfig(in_dim=6 + L, out_dim=2, hidden=spec.hidden, layers=spec.layers, beta=spec.beta))
                    if spec.chart_map else None)
        if L:
            std = 1.0 / math.sqrt(L)
            self.codes_phi = nn.Parameter(std * torch.randn(spec.n_shapes, L, generator=generator))
            self.codes_psi = nn.Parameter(std * torch.randn(spec.n_shapes, L, generator=generator))
        else:
            self.register_parameter("codes_phi", None)
            self.register_parameter("codes_psi", None)

    def _with_code(self, x: Tensor, codes: Optional[Tensor], shape: int) -> Tensor:
        if codes is None:
            return x
        return torch.cat([x, codes[shape].expand(x.shape[0], -1)], dim=1)

    def phi(self, x: Tensor, shape: int = 0, patch: Optional[Tensor] = None) -> tuple[Tensor, Tensor, Tensor]:
        """φ̃ of shape ``shape`` at domain points ``x: (N, 2)`` (``patch: (N,)`` int64 for patched domains).

        Returns ``(xyz (N, 3), n (N, 3) α-scaled normals, J (N, 3, 2))``; differentiable
        w.r.t. ``x``, the networks and the codes.
        """
        inp = self._with_code(x, self.codes_phi, shape)
        if len(self.phis) == 1 or patch is None:
            y, J = self.phis[0].forward_with_jacobian(inp)
        else:
            y = x.new_zeros(x.shape[0], 3)
            J = x.new_zeros(x.shape[0], 3, 2)
            for p, net in enumerate(self.phis):
                m = patch == p
                if m.any():
                    yp, Jp = net.forward_with_jacobian(inp[m])
                    y = y.index_put((m,), yp)
                    J = J.index_put((m,), Jp)
        return y, self.spec.alpha * unit_normals(J), J

    def chart(self, xyz: Tensor, n: Tensor, shape: int = 0) -> Tensor:
        """ψ of shape ``shape``: points ``xyz: (N, 3)`` with α-scaled normals ``n: (N, 3)`` → ``(N, 2)``."""
        if self.psi is None:
            raise RuntimeError("this atlas has no chart map ψ (chart_map=False)")
        return self.psi(self._with_code(torch.cat([xyz, n], dim=1), self.codes_psi, shape))

    def spec_dict(self) -> dict:
        return asdict(self.spec)

    @torch.no_grad()
    def warm_start_from(self, single: "AtlasModel") -> None:
        """Ours (not in the paper): start every shape of this collection as the single-shape atlas ``single``.

        The domain (means), φ and ψ are copied; the first layer's weights on the latent-code
        inputs are set to zero, so at step 0 every ``φ_i = φ`` and ``ψ_i = ψ`` of ``single``
        (the codes keep their random values and start to matter as those weights move away from
        zero). ``single`` must have the same sizes and switches and no codes.
        """
        a, b = self.spec, single.spec
        same = ("K", "domain", "patches", "hidden", "layers", "beta", "chart_map")
        bad = [k for k in same if getattr(a, k) != getattr(b, k)]
        if bad or b.latent_dim != 0:
            from ..errors import NeuralAtlasError

            raise NeuralAtlasError("a warm start needs a single-shape atlas of the same sizes and switches"
                                   + (f" (differs in {', '.join(bad)})" if bad else " (it has latent codes)"))
        if self.domain.learnable:
            self.domain.means.copy_(single.domain.means)
        for dst, src in zip(self.phis, single.phis):
            _copy_mlp(dst, src, 2)
        if self.psi is not None:
            _copy_mlp(self.psi, single.psi, 6)


def _copy_mlp(dst: MLP, src: MLP, n_in: int) -> None:
    """Copy ``src`` into ``dst`` whose first layer has extra (code) inputs after the first ``n_in``: zeroed."""
    for k, (a, b) in enumerate(zip(dst.linears, src.linears)):
        if k == 0:
            a.weight.zero_()
            a.weight[:, :n_in].copy_(b.weight)
        else:
            a.weight.copy_(b.weight)
        a.bias.copy_(b.bias)
