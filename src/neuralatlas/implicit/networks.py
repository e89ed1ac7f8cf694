"""Networks of a textured neural implicit surface.

* :class:`SDFNet`: OverfitSDF (Davies et al. 2020), a small fully connected
  network p ∈ R³ → f_θ(p) ≈ SDF(p), ``layers`` hidden layers of ``hidden``
  units (8 × 32 in the paper).
* :class:`FourierFeatures`: γ(p) = (sin 2⁰πp, cos 2⁰πp, …, sin 2^{L−1}πp,
  cos 2^{L−1}πp) per coordinate (L = 10 in the poster).
* :class:`SirenLayer` / :class:`Siren`: sinusoidal layers (Sitzmann et al. 2020).
* :class:`ChartClassifier`: γ(p) → logits over the K charts of the atlas.
* :class:`ChartUVNet`: (γ(p), one-hot chart) → uv in that chart; with
  ``charts=0`` it is the single UV network baseline (no decomposition).
* :class:`ColorNet`: γ(p) → rgb, the OverfitColor baseline.

Every network maps (N, 3) float32 points in the normalised frame (the
shape inside the unit ball) to (N, C).
"""
from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ["FourierFeatures", "SirenLayer", "Siren", "SDFNet", "ChartClassifier", "ChartUVNet", "ColorNet",
           "parameter_count", "model_bytes", "build"]


class FourierFeatures(nn.Module):
    """γ: (N, D) → (N, 2·L·D), ordered per frequency as (sin 2^k π p_d, cos 2^k π p_d).

    For p uniform on [−1, 1] every feature has mean 0 and variance 1/2 exactly
    (each frequency covers whole periods), which is what :class:`SirenLayer`'s
    initialisation expects of its inputs.
    """

    def __init__(self, in_dim: int = 3, frequencies: int = 10):
        super().__init__()
        if frequencies < 1:
            raise ValueError("frequencies must be >= 1")
        self.in_dim = in_dim
        self.frequencies = frequencies
        self.register_buffer("scales", (2.0 ** torch.arange(frequencies, dtype=torch.float32)) * math.pi,
                             persistent=False)

    @property
    def out_dim(self) -> int:
        return 2 * self.frequencies * self.in_dim

    def forward(self, p: torch.Tensor) -> torch.Tensor:
        x = p[..., None, :] * self.scales[:, None]                  # (N, L, D)
        return torch.stack([torch.sin(x), torch.cos(x)], dim=-2).flatten(-3)  # (N, L·2·D)


class SirenLayer(nn.Module):
    """y = sin(ω₀ (W x + b)), Sitzmann et al.'s initialisation.

    ``first=True``: W ~ U(−1/n, 1/n) (n = in_features), for raw coordinates.
    Otherwise W ~ U(−√(6/n)/ω₀, √(6/n)/ω₀): for inputs with E[x²] = 1/2
    (arcsine-distributed, e.g. Fourier features) the pre-activation ω₀ W x
    has variance 2·E[x²] = 1; through a stack the variances follow
    v ← 1 − e^{−2v} (E[sin² z] for z ~ N(0, v)) to a fixed point ≈ 0.80, so
    activations neither vanish nor blow up with depth, whatever ω₀.
    """

    def __init__(self, in_features: int, out_features: int, *, omega0: float = 30.0, first: bool = False):
        super().__init__()
        self.omega0 = float(omega0)
        self.linear = nn.Linear(in_features, out_features)
        bound = 1.0 / in_features if first else math.sqrt(6.0 / in_features) / self.omega0
        with torch.no_grad():
            self.linear.weight.uniform_(-bound, bound)
            self.linear.bias.uniform_(-1.0 / math.sqrt(in_features) / self.omega0,
                                      1.0 / math.sqrt(in_features) / self.omega0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sin(self.omega0 * self.linear(x))


class Siren(nn.Module):
    """``layers`` SIREN layers of ``hidden`` units and a linear output: (N, in) → (N, out)."""

    def __init__(self, in_features: int, out_features: int, *, hidden: int = 64, layers: int = 8,
                 omega0: float = 30.0, first_is_coordinates: bool = False):
        super().__init__()
        mods = [SirenLayer(in_features, hidden, omega0=omega0, first=first_is_coordinates)]
        mods += [SirenLayer(hidden, hidden, omega0=omega0) for _ in range(layers - 1)]
        self.body = nn.Sequential(*mods)
        self.head = nn.Linear(hidden, out_features)
        with torch.no_grad():
            b = math.sqrt(6.0 / hidden) / omega0
            self.head.weight.uniform_(-b, b)
            self.head.bias.zero_()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.body(x))


class SDFNet(nn.Module):
    """OverfitSDF: (N, 3) → (N,) signed distance estimate, ``layers`` × ``hidden`` ReLU (or Softplus) layers."""

    def __init__(self, *, hidden: int = 32, layers: int = 8, activation: str = "relu"):
        super().__init__()
        acts = {"relu": nn.ReLU, "softplus": lambda: nn.Softplus(beta=100.0)}
        if activation not in acts:
            raise ValueError(f"unknown activation {activation!r}; choose one of {', '.join(acts)}")
        mods: list[nn.Module] = []
        d = 3
        for _ in range(layers):
            mods += [nn.Linear(d, hidden), acts[activation]()]
            d = hidden
        mods.append(nn.Linear(d, 1))
        self.net = nn.Sequential(*mods)
        self.hidden, self.layers, self.activation = hidden, layers, activation
        # geometric initialisation (Atzmon & Lipman): starts close to the SDF of a sphere of radius 0.5
        lin = [m for m in mods if isinstance(m, nn.Linear)]
        with torch.no_grad():
            for m in lin[:-1]:
                nn.init.normal_(m.weight, 0.0, math.sqrt(2.0) / math.sqrt(m.out_features))
                m.bias.zero_()
            nn.init.normal_(lin[-1].weight, math.sqrt(math.pi) / math.sqrt(d), 1e-4)
            lin[-1].bias.fill_(-0.5)

    def forward(self, p: torch.Tensor) -> torch.Tensor:
        return self.net(p)[..., 0]


class _EncodedSiren(nn.Module):
    def __init__(self, out: int, *, extra_in: int = 0, frequencies: int = 10, hidden: int = 64, layers: int = 8,
                 omega0: float = 30.0):
        super().__init__()
        self.encoding = FourierFeatures(3, frequencies)
        self.extra_in = extra_in
        self.net = Siren(self.encoding.out_dim + extra_in, out, hidden=hidden, layers=layers, omega0=omega0)


class ChartClassifier(_EncodedSiren):
    """(N, 3) → (N, K) chart logits (softmax gives the chart probabilities)."""

    def __init__(self, charts: int, **kw):
        super().__init__(charts, **kw)
        self.charts = charts

    def forward(self, p: torch.Tensor) -> torch.Tensor:
        return self.net(self.encoding(p))


class ChartUVNet(_EncodedSiren):
    """(p (N, 3), chart (N,) int64) → uv (N, 2) in the chart; ``charts=0`` ignores the chart (single UV net)."""

    def __init__(self, charts: int, **kw):
        super().__init__(2, extra_in=charts, **kw)
        self.charts = charts

    def forward(self, p: torch.Tensor, chart: torch.Tensor | None = None) -> torch.Tensor:
        x = self.encoding(p)
        if self.charts:
            if chart is None:
                raise ValueError("a chart-conditioned UV net needs chart labels")
            x = torch.cat([x, nn.functional.one_hot(chart, self.charts).to(x.dtype)], dim=-1)
        return self.net(x)


class ColorNet(_EncodedSiren):
    """OverfitColor baseline: (N, 3) → rgb (N, 3) in [0, 1] (not clamped during training)."""

    def __init__(self, **kw):
        super().__init__(3, **kw)

    def forward(self, p: torch.Tensor) -> torch.Tensor:
        return self.net(self.encoding(p)) + 0.5


def parameter_count(module: nn.Module) -> int:
    """Number of trainable scalars."""
    return int(sum(p.numel() for p in module.parameters()))


def model_bytes(module: nn.Module, *, sparse: bool = False) -> int:
    """Bytes of the weights as float32; ``sparse`` counts non-zeros plus a one-bit mask per weight."""
    if not sparse:
        return 4 * parameter_count(module)
    total = 0
    for p in module.parameters():
        nz = int((p != 0).sum())
        total += 4 * nz + (p.numel() + 7) // 8
    return total


def build(kind: str, arch: dict) -> nn.Module:
    """A network from its kind and architecture dict (as stored in a result file)."""
    a = dict(arch)
    if kind == "sdf":
        return SDFNet(**a)
    if kind == "classifier":
        return ChartClassifier(**a)
    if kind == "uv":
        return ChartUVNet(**a)
    if kind == "color":
        return ColorNet(**a)
    raise ValueError(f"unknown network kind {kind!r}")
