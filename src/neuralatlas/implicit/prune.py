"""Compression by iterative magnitude pruning with retraining (lottery-ticket style, Frankle & Carbin).

Each round removes the smallest-magnitude weights of every pruned network
(weight matrices only; biases stay) so that after round r of R a fraction
1 − (1 − amount)^{r/R} is zero, then retrains the survivors on freshly drawn
samples of the input mesh with the pruned weights held at zero. Unlike the
original lottery ticket we fine-tune from the trained weights instead of
rewinding them to their initial values (a much shorter retraining, the
usual choice for compression). The accuracy after every round is recorded.
"""
from __future__ import annotations

import copy
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Optional

import torch

from ..errors import MeshError, NeuralAtlasError

__all__ = ["PruneConfig", "prune_masks", "apply_masks", "prune_implicit"]

logger = logging.getLogger(__name__)


@dataclass
class PruneConfig:
    """``amount``: final fraction of zero weights per network; ``rounds``; ``retrain_s``: seconds per round."""

    amount: float = 0.7
    rounds: int = 3
    retrain_s: float = 20.0
    steps: Optional[int] = None          # fixed retraining steps per network and round
    networks: tuple = ("sdf", "classifier", "uv")
    lr_factor: float = 0.3               # retraining learning rate = the fit's · lr_factor

    def __post_init__(self):
        if not 0.0 <= self.amount < 1.0:
            raise NeuralAtlasError(f"--amount must be in [0, 1), got {self.amount}")
        if self.rounds < 1:
            raise NeuralAtlasError(f"rounds must be >= 1, got {self.rounds}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["networks"] = list(self.networks)
        return d


def prune_masks(module: torch.nn.Module, amount: float) -> dict:
    """0/1 masks (parameter name → tensor) zeroing the ``amount`` smallest-|w| entries of the weight matrices.

    Global over the module's matrices (dim ≥ 2); already-zero weights count among the smallest.
    Ties at the threshold are broken by position so exactly round(amount · #weights) are removed.
    """
    mats = {k: p for k, p in module.named_parameters() if p.dim() >= 2}
    flat = torch.cat([p.detach().abs().flatten() for p in mats.values()])
    k = int(round(amount * flat.numel()))
    keep = torch.ones(flat.numel(), dtype=torch.bool)
    if k > 0:
        order = torch.argsort(flat, stable=True)
        keep[order[:k]] = False
    masks, i = {}, 0
    for name, p in mats.items():
        masks[name] = keep[i:i + p.numel()].reshape(p.shape).to(p.dtype)
        i += p.numel()
    return masks


def apply_masks(module: torch.nn.Module, masks: dict) -> None:
    """Zero the masked weights in place."""
    params = dict(module.named_parameters())
    with torch.no_grad():
        for k, m in masks.items():
            params[k].mul_(m)


def prune_implicit(surface, config: Optional[PruneConfig] = None, *, mesh: Optional[str] = None, seed: int = 0,
                   threads: Optional[int] = 1, progress=None):
    """Prune an :class:`~neuralatlas.implicit.model.ImplicitSurface`; returns (pruned copy, per-round table).

    mesh : the input mesh to retrain against. Default: the path recorded in the surface's provenance, used
        only when the file there has the recorded SHA-256 (:func:`neuralatlas.io.provenance.resolve_input`).

    Raises
    ------
    ProvenanceError
        No ``mesh`` given and the recorded path is missing, relative, or holds another file.
    """
    from .config import ImplicitConfig
    from .model import ImplicitSurface, load_mesh_for_implicit, torch_threads
    from .sdf import evaluate_sdf, importance_samples, train_network
    from .uv import chart_samples, default_texture, evaluate_texture_nets, uv_charts

    cfg = config or PruneConfig()
    say = progress or (lambda s: logger.info(s))
    from ..io.provenance import resolve_input

    prov = surface.meta.get("provenance", {})
    prov = prov if isinstance(prov, dict) else {}
    if mesh is not None:
        path = Path(mesh)
    else:
        # a path read from the file is used only if the file there is the one the surface was fitted to
        path = resolve_input(surface.meta, what="input mesh the surface was fitted to", option="--mesh",
                             source=getattr(surface, "source", ""))
    known = ImplicitConfig.__dataclass_fields__          # files written before share_color/share_single_uv went
    try:
        icfg = ImplicitConfig(**{k: v for k, v in surface.meta["config"].items() if k in known})
    except (KeyError, TypeError, AttributeError) as exc:
        raise NeuralAtlasError(f"the implicit surface's config is unreadable ({exc.__class__.__name__}); "
                               "refit it with this neuralatlas") from None
    # the surface carries its own texture; a texture path recorded in the file is not followed
    md, FUV, _ = load_mesh_for_implicit(path, atlas=prov.get("atlas") if prov.get("atlas") in ("xatlas", "disk") else "auto")
    V = (md.V - surface.center) / surface.scale
    F = md.F
    face_chart, K = uv_charts(F, FUV)
    if K != surface.charts:
        raise MeshError(f"{path}: its atlas has {K} charts but the surface was fitted with {surface.charts}")
    tex = surface.texture if surface.texture is not None else default_texture()
    nets = {k: copy.deepcopy(v) for k, v in surface.networks.items()}
    for name in cfg.networks:
        if name not in nets:
            raise NeuralAtlasError(f"no network {name!r} to prune")
    rows = []
    t0 = time.perf_counter()
    with torch_threads(threads):
        eval_s = chart_samples(V, F, FUV, face_chart, tex, icfg.eval_points, jitter=0.0, surface_share=1.0,
                               seed=seed + 1000)

        def measure(r, amount):
            geo = evaluate_sdf(nets["sdf"], V, F, points=icfg.eval_points, mc_resolution=icfg.mc_resolution,
                               seed=seed + 1)
            tx = evaluate_texture_nets(eval_s, tex, classifier=nets["classifier"], uv_net=nets["uv"])["ours"]
            tmp = ImplicitSurface(nets, surface.archs, surface.center, surface.scale, surface.texture, K, {})
            row = {"round": r, "target_sparsity": amount, "sparsity": tmp.sparsity(cfg.networks),
                   "sdf_surface_error_rel": geo["sdf_surface_error_rel"], "chamfer_rel": geo["chamfer_rel"],
                   "chart_accuracy": tx["chart_accuracy"], "uv_mae": tx["uv_mae"], "color_mae": tx["color_mae"],
                   "bytes_sparse": tmp.bytes(sparse=True), "seconds": round(time.perf_counter() - t0, 3)}
            rows.append(row)
            say(f"round {r}: sparsity {row['sparsity']:.2f}, chart accuracy {row['chart_accuracy']:.3f}, "
                f"uv MAE {row['uv_mae']:.4f}, SDF surface error {row['sdf_surface_error_rel']:.2e}")

        measure(0, 0.0)
        for r in range(1, cfg.rounds + 1):
            amount = 1 - (1 - cfg.amount) ** (r / cfg.rounds)
            sdf_s = importance_samples(V, F, icfg.sdf_points, beta=icfg.beta, oversample=icfg.sdf_oversample,
                                       surface_fraction=icfg.sdf_surface_fraction, seed=seed + 17 * r)
            tr = chart_samples(V, F, FUV, face_chart, tex, icfg.uv_points, jitter=icfg.uv_jitter, seed=seed + 17 * r)
            P, D = torch.from_numpy(sdf_s.points), torch.from_numpy(sdf_s.sdf)
            Q, C, UV = torch.from_numpy(tr.points), torch.from_numpy(tr.chart), torch.from_numpy(tr.uv)
            losses = {
                "sdf": (lambda i: (nets["sdf"](P[i]) - D[i]).abs().mean(), P.shape[0], icfg.sdf_lr, icfg.sdf_batch),
                "classifier": (lambda i: torch.nn.functional.cross_entropy(nets["classifier"](Q[i]), C[i]),
                               Q.shape[0], icfg.uv_lr, icfg.uv_batch),
                "uv": (lambda i: (nets["uv"](Q[i], C[i]) - UV[i]).abs().mean(), Q.shape[0], icfg.uv_lr, icfg.uv_batch),
            }
            for name in cfg.networks:
                masks = prune_masks(nets[name], amount)
                apply_masks(nets[name], masks)
                if name not in losses:
                    continue
                fn, n, lr, batch = losses[name]
                train_network(nets[name], fn, n, lr=lr * cfg.lr_factor, batch=batch,
                              budget_s=cfg.retrain_s / len(cfg.networks), steps=cfg.steps,
                              final_ratio=icfg.lr_final_ratio, seed=seed + r, masks=masks, name=f"{name} retrain")
            measure(r, amount)
    meta = copy.deepcopy(surface.meta)
    meta["pruning"] = {"config": cfg.to_dict(), "rounds": rows, "from": str(Path(path).resolve()),
                       "mesh_sha256": md.sha256, "seed": seed}
    last = rows[-1]
    meta["metrics"] = {**meta.get("metrics", {}), **{k: last[k] for k in ("sdf_surface_error_rel", "chamfer_rel",
                                                                          "chart_accuracy", "uv_mae", "color_mae")}}
    pruned = ImplicitSurface(nets, surface.archs, surface.center, surface.scale, surface.texture, K, meta)
    meta["metrics"]["sparsity"] = pruned.sparsity()
    meta["metrics"]["bytes_sparse"] = pruned.bytes(sparse=True)
    return pruned, rows
