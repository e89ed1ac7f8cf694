"""Configuration of a textured implicit surface fit, with the ``fast`` and ``paper`` presets.

``paper`` follows the poster and OverfitSDF: an 8 × 32 SDF network, 8 × 64
SIREN layers with L = 10 Fourier features for the chart classifier and the
UV network, 10⁶ importance samples, Adam with learning rate 5·10⁻⁴ (it runs
for its whole budget; 2000 epochs do not fit on two CPU cores).
``fast`` keeps the architecture of the SDF network, halves the width of
the SIREN networks and uses fewer samples, so that spot fits in about a
minute and a half on two cores.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Optional

from ..maps.presets import named_preset

__all__ = ["ImplicitConfig", "PRESETS", "preset", "texture_budgets"]


@dataclass
class ImplicitConfig:
    """Everything that defines a fit of :func:`neuralatlas.implicit.fit_implicit`."""

    name: str
    # geometry (OverfitSDF)
    sdf_hidden: int = 32
    sdf_layers: int = 8
    sdf_activation: str = "relu"
    sdf_points: int = 1_000_000          # n: importance samples kept
    sdf_oversample: int = 10             # m = oversample · n uniform candidates
    sdf_surface_fraction: float = 0.1    # extra points on the surface (SDF = 0), as a share of n
    beta: float = 60.0                   # w(p) = exp(−β |SDF(p)|), in the unit-ball frame
    sdf_lr: float = 5e-4
    sdf_batch: int = 8192
    # texture (chart classifier + UV net), SIREN with Fourier features
    frequencies: int = 10                # L
    hidden: int = 64
    layers: int = 8
    omega0: float = 30.0
    uv_points: int = 1_000_000           # surface + near-surface samples with chart labels and uv
    uv_jitter: float = 0.005             # σ of the near-surface offsets (unit-ball frame)
    uv_lr: float = 5e-4
    uv_batch: int = 8192
    baselines: bool = True               # also fit OverfitColor and the single UV net
    # budget: seconds in all (sampling included). The SDF network takes ``share_sdf`` of what sampling
    # leaves; the rest is split equally between the texture methods, ours (classifier + UV net,
    # shared ``share_classifier : share_uv``) and, with ``baselines``, OverfitColor and the single UV
    # net, each of which trains for the seconds ours' two networks actually took (see texture_budgets).
    budget_s: float = 90.0
    share_sdf: float = 0.35
    share_classifier: float = 0.25
    share_uv: float = 0.2
    steps: Optional[int] = None          # fixed steps per network (reproducible) instead of the budget
    lr_final_ratio: float = 0.05
    # evaluation
    eval_points: int = 50_000
    mc_resolution: int = 96

    def to_dict(self) -> dict:
        return asdict(self)


def texture_budgets(cfg: ImplicitConfig, seconds: float) -> dict:
    """Seconds for each texture network out of ``seconds`` (what the SDF fit left).

    Every texture *method* gets the same time: ours (``classifier`` + ``uv``, split
    ``share_classifier : share_uv``), and with ``cfg.baselines`` each of OverfitColor
    (``color``) and the single UV net (``single_uv``) one equal part more. The fit gives
    each baseline the seconds ours actually trained, so the parts stay equal when a
    network stops early.
    """
    methods = 3 if cfg.baselines else 1
    ours = seconds / methods
    split = cfg.share_classifier / max(cfg.share_classifier + cfg.share_uv, 1e-9)
    out = {"classifier": ours * split, "uv": ours * (1 - split)}
    if cfg.baselines:
        out.update({"color": ours, "single_uv": ours})
    return out


def _paper() -> ImplicitConfig:
    return ImplicitConfig(name="paper", mc_resolution=128, budget_s=1800.0)


def _fast() -> ImplicitConfig:
    return ImplicitConfig(name="fast", sdf_points=150_000, sdf_oversample=8, sdf_lr=5e-3, sdf_batch=4096, omega0=10.0,
                          hidden=32, uv_points=150_000, uv_lr=3e-3, uv_batch=4096, frequencies=8,
                          eval_points=20_000)


PRESETS = {"fast": _fast, "paper": _paper}


def preset(name: str = "fast", **overrides) -> ImplicitConfig:
    """A named :class:`ImplicitConfig` with keyword overrides; unknown names or keys raise NeuralAtlasError."""
    return named_preset(PRESETS, name, overrides, what="implicit")
