"""Overfitting a :class:`NeuralSurfaceMap` to a prepared surface (Eq. 1 of Neural Surface Maps).

    L(φ) = E_p∈Ω |f(p) − φ(p)|² + λ_n E_p∈Ω |n_φ(p) − n_f(p)|²

Monte-Carlo over uniform samples of Ω (plus a fraction on its boundary),
f the piecewise-linear inverse parameterisation, n_f its face normals and
n_φ the normals of φ from its exact Jacobian.

Presets (:data:`PRESETS`, :func:`preset`):

* ``fast`` (default): multi-resolution feature grids + a small MLP plus a
  direct bilinear grid whose position term is first minimised exactly by
  one sparse least-squares solve (:func:`warm_start_direct_grid`), then
  Adam on the whole of Eq. 1 for the rest of the budget.
* ``paper``: ten residual blocks of 256 Softplus units, RMSProp (lr 1e-4,
  momentum 0.9), cosine schedule, stop when the gradient norm < 0.1.

With a budget in seconds the cosine learning-rate schedule follows the
elapsed fraction of the budget and the fit stops when it is spent
(:class:`~neuralatlas.maps.schedule.StepBudget`), so the step count depends
on the machine's speed; ``steps=`` fixes the step count and makes a run
exactly reproducible under a seed.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import torch

from ..diffgeo import normals
from ..errors import NeuralAtlasError
from ..io.npzfile import read_npz, write_npz
from ..prepared import PreparedSurface
from .presets import named_preset
from .schedule import StepBudget
from .networks import FeatureGridMLP, GridConfig, ResidualConfig, build_network
from .surface_map import NeuralSurfaceMap, default_device

__all__ = ["FitConfig", "PRESETS", "preset", "fit_surface_map", "warm_start_direct_grid", "SurfaceSampler",
           "auto_direct_resolution"]

logger = logging.getLogger(__name__)


@dataclass
class FitConfig:
    """Everything that defines a fit. Use :func:`preset` to get a named one."""

    name: str
    network: dict
    optimizer: str = "adam"            # "adam" | "rmsprop"
    lr: float = 1e-3                   # MLP / residual network
    lr_grid: float = 1e-2              # feature grids
    lr_direct: float = 1e-4            # direct grid (after the least-squares warm start)
    momentum: float = 0.9              # RMSProp only
    lr_final_ratio: float = 0.01       # cosine schedule from lr to lr·ratio
    batch_size: int = 8192
    normal_weight: float = 0.01        # λ_n of Eq. 1
    boundary_fraction: float = 0.05    # share of each batch on ∂Ω
    grad_norm_stop: Optional[float] = None
    warm_start: bool = True            # least squares for the direct grid (fast preset)
    warm_start_samples_per_cell: float = 4.0
    budget_s: float = 60.0
    steps: Optional[int] = None        # fixes the step count (reproducible); else from budget_s
    log_every: int = 25

    def to_dict(self) -> dict:
        return asdict(self)


def auto_direct_resolution(n_faces: int) -> int:
    """Direct-grid resolution for a mesh: the power of two ≥ 3·√#F, within [64, 256].

    A bilinear cell then spans about a third of a triangle's side, which on
    spot (5,856 faces, R = 256) gives a mean normal error of ≈2.5° before training;
    256 keeps the weights of a 100k-face mesh at ~0.8 MB (a quarter of its OBJ).
    """
    return int(min(256, max(64, 2 ** math.ceil(math.log2(3.0 * math.sqrt(max(n_faces, 1)))))))


def _fast() -> FitConfig:
    # A bilinear grid of positions (resolution from the mesh) with an affine decoder: the
    # least-squares warm start minimises the position term exactly in a second or two,
    # then Adam with a small step refines the whole of Eq. 1 (normals included).
    # Adam moves every weight by ~lr per step, so lr must sit below the target accuracy.
    net = GridConfig(resolutions=[], channels=0, hidden=8, layers=0, direct_resolution=-1)
    return FitConfig(name="fast", network=asdict(net), lr=1e-6, lr_grid=0.0, lr_direct=1e-6, normal_weight=0.002,
                     batch_size=8192, boundary_fraction=0.05, budget_s=60.0)


def _paper() -> FitConfig:
    return FitConfig(name="paper", network=asdict(ResidualConfig()), optimizer="rmsprop", lr=1e-4, momentum=0.9,
                     batch_size=4096, normal_weight=0.01, boundary_fraction=0.0, grad_norm_stop=0.1,
                     warm_start=False, lr_final_ratio=0.0)


PRESETS: dict[str, Callable[[], FitConfig]] = {"fast": _fast, "paper": _paper}


def preset(name: str, **overrides) -> FitConfig:
    """A named configuration, with keyword overrides (unknown names and keys are errors)."""
    return named_preset(PRESETS, name, overrides, what="fit")


class SurfaceSampler:
    """Batches of (uv, f(uv), n_f) drawn on the device with a seeded generator.

    uv: (N, 2), points: (N, 3), normals: (N, 3); a ``boundary_fraction`` of
    each batch lies on the boundary edges of the parameterisation.
    """

    def __init__(self, surface: PreparedSurface, *, device, dtype=torch.float32, seed: int = 0):
        self.device = device
        V = torch.as_tensor(surface.V, dtype=dtype, device=device)
        F = torch.as_tensor(surface.F, dtype=torch.long, device=device)
        UV = torch.as_tensor(surface.UV, dtype=dtype, device=device)
        self.triV, self.triUV = V[F], UV[F]  # (F, 3, 3), (F, 3, 2)
        a = self.triUV[:, 1] - self.triUV[:, 0]
        b = self.triUV[:, 2] - self.triUV[:, 0]
        self.uv_area = (0.5 * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])).abs()
        n = torch.cross(self.triV[:, 1] - self.triV[:, 0], self.triV[:, 2] - self.triV[:, 0], dim=1)
        self.face_normals = n / n.norm(dim=1, keepdim=True).clamp_min(1e-30)
        # boundary edges (consecutive loop vertices) and the face that owns each
        from ..geometry.topology import boundary_edges

        B = boundary_edges(surface.F)
        fe = {}
        for f, tri in enumerate(surface.F.tolist()):
            for k in range(3):
                fe[(tri[k], tri[(k + 1) % 3])] = f
        self.b_faces = torch.as_tensor([fe[tuple(e)] for e in B.tolist()], dtype=torch.long, device=device)
        self.b_uv = UV[torch.as_tensor(B, device=device)]  # (B, 2, 2)
        self.b_xyz = V[torch.as_tensor(B, device=device)]
        self.b_len = (self.b_uv[:, 1] - self.b_uv[:, 0]).norm(dim=1)
        self.generator = torch.Generator(device=device).manual_seed(int(seed))

    def sample(self, n: int, *, boundary_fraction: float = 0.0):
        g = self.generator
        nb = int(round(n * boundary_fraction))
        ni = n - nb
        f = torch.multinomial(self.uv_area, ni, replacement=True, generator=g)
        r1 = torch.rand(ni, generator=g, device=self.device).sqrt()
        r2 = torch.rand(ni, generator=g, device=self.device)
        bc = torch.stack([1 - r1, r1 * (1 - r2), r1 * r2], dim=1).to(self.triV.dtype)
        uv = torch.einsum("nk,nkd->nd", bc, self.triUV[f])
        x = torch.einsum("nk,nkd->nd", bc, self.triV[f])
        nrm = self.face_normals[f]
        if nb:
            e = torch.multinomial(self.b_len, nb, replacement=True, generator=g)
            t = torch.rand(nb, 1, generator=g, device=self.device).to(self.triV.dtype)
            uv = torch.cat([uv, (1 - t) * self.b_uv[e, 0] + t * self.b_uv[e, 1]])
            x = torch.cat([x, (1 - t) * self.b_xyz[e, 0] + t * self.b_xyz[e, 1]])
            nrm = torch.cat([nrm, self.face_normals[self.b_faces[e]]])
        return uv, x, nrm

    def get_state(self) -> np.ndarray:
        return self.generator.get_state().cpu().numpy()

    def set_state(self, state: np.ndarray) -> None:
        self.generator.set_state(torch.from_numpy(np.asarray(state, dtype=np.uint8)))


def _bilinear_matrix(uv: np.ndarray, res: int) -> sp.csr_matrix:
    s = 0.5 * (res - 1)
    x = np.clip((uv + 1.0) * s, 0, res - 1)
    i0 = np.clip(np.floor(x), 0, res - 2).astype(np.int64)
    a = x - i0
    base = i0[:, 1] * res + i0[:, 0]
    au, av = a[:, 0], a[:, 1]
    rows = np.repeat(np.arange(uv.shape[0]), 4)
    cols = np.stack([base, base + 1, base + res, base + res + 1], axis=1).ravel()
    vals = np.stack([(1 - au) * (1 - av), au * (1 - av), (1 - au) * av, au * av], axis=1).ravel()
    return sp.csr_matrix((vals, (rows, cols)), shape=(uv.shape[0], res * res))


def warm_start_direct_grid(net: FeatureGridMLP, surface: PreparedSurface, *, samples_per_cell: float = 4.0,
                           smoothness: float = 1e-6, seed: int = 0) -> dict:
    """Set the direct grid D to the least-squares fit of f on samples of Ω.

    Solves min_D Σᵢ |B(uvᵢ) D − f(uvᵢ)|² + μ |∇D|² (B the bilinear weights, ∇
    grid differences; μ tiny, it only fills cells with no sample) with one
    sparse Cholesky-like factorisation. The rest of the network is zero at
    this point, so this is the exact minimiser of Eq. 1's position term over D.
    Returns timing and residual figures.
    """
    t0 = time.perf_counter()
    r = net.cfg.direct_resolution
    n = int(samples_per_cell * r * r)
    s = surface.sample_domain(n, seed=seed)
    A = _bilinear_matrix(s.uv, r)
    idx = np.arange(r * r).reshape(r, r)
    e = np.r_[np.c_[idx[:, :-1].ravel(), idx[:, 1:].ravel()], np.c_[idx[:-1].ravel(), idx[1:].ravel()]]
    m = e.shape[0]
    D = sp.csr_matrix((np.r_[np.ones(m), -np.ones(m)], (np.r_[np.arange(m), np.arange(m)], np.r_[e[:, 0], e[:, 1]])),
                      shape=(m, r * r))
    H = (A.T @ A + smoothness * (n / (r * r)) * (D.T @ D)).tocsc()
    G = spla.splu(H).solve(np.asarray(A.T @ s.points))
    with torch.no_grad():
        net.direct.copy_(torch.as_tensor(G, dtype=net.direct.dtype))
    rms = float(np.sqrt(np.mean(np.sum((A @ G - s.points) ** 2, axis=1))))
    return {"seconds": round(time.perf_counter() - t0, 3), "samples": n, "resolution": r, "rms": rms}


def _build(config: FitConfig, surface: PreparedSurface) -> torch.nn.Module:
    cfg = dict(config.network)
    if cfg.get("kind") == "feature_grid_mlp" and cfg.get("direct_resolution", 0) < 0:
        cfg["direct_resolution"] = auto_direct_resolution(surface.F.shape[0])
    return build_network(cfg)


def _optimizer(config: FitConfig, net: torch.nn.Module):
    if isinstance(net, FeatureGridMLP):
        groups = [{"params": list(net.linears.parameters()), "lr": config.lr},
                  {"params": list(net.grids.parameters()), "lr": config.lr_grid}]
        if net.direct is not None:
            groups.append({"params": [net.direct], "lr": config.lr_direct})
    else:
        groups = [{"params": list(net.parameters()), "lr": config.lr}]
    for g in groups:
        g["initial_lr"] = g["lr"]
    if config.optimizer == "adam":
        return torch.optim.Adam(groups, eps=1e-15)
    if config.optimizer == "rmsprop":
        return torch.optim.RMSprop(groups, momentum=config.momentum)
    raise NeuralAtlasError(f"unknown optimizer {config.optimizer!r}; choose adam or rmsprop")


def _loss(net, uv, x, n_f, normal_weight: float):
    if normal_weight > 0:
        y, J = net.forward_with_jacobian(uv)
        pos = (y - x).square().sum(1).mean()
        nrm = (normals(J) - n_f).square().sum(1).mean()
        return pos + normal_weight * nrm, pos, nrm
    y = net(uv)
    pos = (y - x).square().sum(1).mean()
    return pos, pos, torch.zeros((), device=uv.device)


def _save_checkpoint(path: Path, net, opt, sampler, step: int, total: int, config: FitConfig, history: list,
                     elapsed: float) -> None:
    arrays, desc = {}, {}
    for k, v in net.state_dict().items():
        arrays[f"param/{k}"], desc[f"param/{k}"] = v.detach().cpu().numpy(), "weight"
    st = opt.state_dict()
    for pid, s in st["state"].items():
        for k, v in s.items():
            key = f"opt/{pid}/{k}"
            arrays[key] = torch.as_tensor(v).detach().cpu().numpy()
            desc[key] = "optimizer state"
    arrays["rng"], desc["rng"] = sampler.get_state(), "sampler generator state"
    meta = {"step": step, "total_steps": total, "config": config.to_dict(), "history": history, "elapsed": elapsed,
            "param_groups": [{k: v for k, v in g.items() if k != "params"} for g in st["param_groups"]]}
    write_npz(path, kind="fit_checkpoint", version=1, arrays=arrays, descriptions=desc, meta=meta)


def _load_checkpoint(path: Path, net, opt, sampler):
    arrays, meta = read_npz(path, kind="fit_checkpoint", max_version=1)
    net.load_state_dict({k[6:]: torch.from_numpy(np.array(v)) for k, v in arrays.items() if k.startswith("param/")})
    st = opt.state_dict()
    state: dict = {}
    for k, v in arrays.items():
        if k.startswith("opt/"):
            _, pid, name = k.split("/", 2)
            state.setdefault(int(pid), {})[name] = torch.from_numpy(np.array(v))
    for g, saved in zip(st["param_groups"], meta["param_groups"]):
        g.update({k: v for k, v in saved.items() if k != "params"})
    st["state"] = state
    opt.load_state_dict(st)
    sampler.set_state(arrays["rng"])
    return meta


def fit_surface_map(surface: PreparedSurface, config: Optional[FitConfig] = None, *, seed: int = 0,
                    device: str | torch.device | None = None, progress: bool = False,
                    checkpoint: str | Path | None = None, checkpoint_every_s: float = 30.0,
                    resume: str | Path | None = None,
                    callback: Optional[Callable[[int, torch.nn.Module], None]] = None) -> NeuralSurfaceMap:
    """Overfit φ to ``surface`` by minimising Eq. 1.

    Parameters
    ----------
    surface
        A prepared surface.
    config
        A :class:`FitConfig`; default ``preset("fast")``.
    seed
        Seeds the initialisation and the sampler.
    device
        ``"cuda"``, ``"cpu"``; default CUDA when available.
    progress
        Show a progress bar (loss, ETA) on stderr.
    checkpoint, checkpoint_every_s
        Write a resumable checkpoint this often (and at the end).
    resume
        Continue from a checkpoint written by an earlier call with the same config
        (the result is identical to an uninterrupted run on the same device).
    callback
        Called as ``callback(step, net)`` after every step (after checkpointing).

    Returns
    -------
    NeuralSurfaceMap whose ``meta`` has ``fit`` (config, steps, seconds, history).

    Raises
    ------
    NeuralAtlasError
        Unknown options, or the loss became NaN/inf.
    """
    config = config or preset("fast")
    dev = torch.device(device) if device is not None else default_device()
    torch.manual_seed(seed)
    t0 = time.perf_counter()
    net = _build(config, surface).to(dev)
    info: dict = {}
    if config.warm_start and isinstance(net, FeatureGridMLP) and net.direct is not None and resume is None:
        info["warm_start"] = warm_start_direct_grid(net, surface, samples_per_cell=config.warm_start_samples_per_cell,
                                                    seed=seed)
    opt = _optimizer(config, net)
    sampler = SurfaceSampler(surface, device=dev, seed=seed)
    history: list = []
    step, total = 0, config.steps
    elapsed0 = 0.0
    if resume is not None:
        meta = _load_checkpoint(Path(resume), net, opt, sampler)
        step, total, history, elapsed0 = meta["step"], meta["total_steps"], meta["history"], meta["elapsed"]
        if meta["config"] != config.to_dict():
            raise NeuralAtlasError(f"{resume}: the checkpoint was written with another configuration")
    bar = None
    last_ckpt = time.perf_counter()
    budget = StepBudget(steps=config.steps, budget_s=config.budget_s, final_ratio=config.lr_final_ratio,
                        elapsed_s=elapsed0 + time.perf_counter() - t0, total=total)
    stop_reason = None
    while not budget.done(step):
        if progress and bar is None and budget.total is not None:
            from tqdm.auto import tqdm

            bar = tqdm(total=budget.total, initial=step, desc=f"fit ({config.name})", unit="step", leave=False,
                       disable=None, mininterval=0.5)
        for g in opt.param_groups:
            g["lr"] = g["initial_lr"] * budget.scale(step)
        uv, x, n_f = sampler.sample(config.batch_size, boundary_fraction=config.boundary_fraction)
        loss, pos, nrm = _loss(net, uv, x, n_f, config.normal_weight)
        if not torch.isfinite(loss):
            raise NeuralAtlasError(f"training diverged at step {step} (loss {loss.item()}); "
                                   "try a lower learning rate or another seed")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        gnorm = None
        if config.grad_norm_stop is not None:
            gnorm = float(torch.sqrt(sum(p.grad.square().sum() for p in net.parameters() if p.grad is not None)))
        opt.step()
        step += 1
        if step % config.log_every == 0 or step == 1:
            history.append({"step": step, "seconds": round(elapsed0 + time.perf_counter() - t0, 3),
                            "loss": float(loss.detach()), "position": float(pos.detach()),
                            "normal": float(nrm.detach())})
        if bar is not None:
            bar.update(1)
            if step % 10 == 0:
                bar.set_postfix(loss=f"{float(loss.detach()):.2e}")
        if checkpoint is not None and time.perf_counter() - last_ckpt > checkpoint_every_s:
            _save_checkpoint(Path(checkpoint), net, opt, sampler, step, budget.total, config, history,
                             elapsed0 + time.perf_counter() - t0)
            last_ckpt = time.perf_counter()
        if callback is not None:
            callback(step, net)
        if gnorm is not None and gnorm < config.grad_norm_stop:
            stop_reason = f"gradient norm {gnorm:.3g} < {config.grad_norm_stop}"
            break
    if bar is not None:
        bar.close()
    if checkpoint is not None:
        _save_checkpoint(Path(checkpoint), net, opt, sampler, step, budget.total or step, config, history,
                         elapsed0 + time.perf_counter() - t0)
    seconds = elapsed0 + time.perf_counter() - t0
    stop_reason = stop_reason or budget.stop_reason
    meta = {"fit": {"config": config.to_dict(), "seed": seed, "device": str(dev), "iterations": step,
                    "seconds": round(seconds, 3), "stop_reason": stop_reason, "history": history, **info},
            "provenance": {"surface_input": surface.meta.get("provenance", {}).get("input"),
                           "surface_sha256": surface.meta.get("provenance", {}).get("input_sha256")}}
    return NeuralSurfaceMap(net, surface, meta)
