"""Exact signed distances of a mesh, the importance sampler of the poster, and the OverfitSDF fit.

All geometry here lives in the *unit-ball frame*: the mesh translated to
its bounding-box centre and scaled so that its farthest vertex is at
distance 1 (:func:`unit_ball_frame`); β = 60 refers to that frame, as in
OverfitSDF.

Sign: the generalised winding number (fast, robust to small holes and
self-intersections); an open mesh whose winding number does not separate
inside from outside is refused (:func:`check_sign`).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np
import torch

from ..errors import MeshError
from ..maps.schedule import StepBudget, finite_gradients

__all__ = ["unit_ball_frame", "signed_distance", "check_sign", "importance_weights", "importance_samples",
           "SDFSamples", "surface_points", "train_network", "fit_sdf", "evaluate_sdf", "marching_cubes_mesh",
           "chamfer"]

logger = logging.getLogger(__name__)


def unit_ball_frame(V: np.ndarray) -> tuple[np.ndarray, float]:
    """(center (3,), scale): ``(V - center) / scale`` has its farthest vertex at distance 1."""
    center = 0.5 * (V.max(axis=0) + V.min(axis=0))
    scale = float(np.linalg.norm(V - center, axis=1).max())
    if not scale > 0:
        raise MeshError("the mesh is a single point")
    return center, scale


def signed_distance(points: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Signed distance (N,) of points (N, 3) to the mesh (V, F): negative inside (winding number > 1/2)."""
    import igl

    P = np.ascontiguousarray(points, dtype=np.float64)
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    d2, _, _ = igl.point_mesh_squared_distance(P, V, F)
    inside = np.abs(igl.fast_winding_number(V, F, P)) > 0.5
    return np.where(inside, -1.0, 1.0) * np.sqrt(d2)


def surface_points(V: np.ndarray, F: np.ndarray, n: int, rng: np.random.Generator
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Area-uniform samples: points (n, 3), faces (n,), barycentric coordinates (n, 3)."""
    a = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    faces = rng.choice(F.shape[0], size=n, p=a / a.sum())
    r1 = np.sqrt(rng.random(n))
    r2 = rng.random(n)
    bary = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], axis=1)
    pts = np.einsum("nk,nkd->nd", bary, V[F[faces]])
    return pts, faces, bary


def check_sign(V: np.ndarray, F: np.ndarray, *, probes: int = 4000, offset: float = 0.01, tolerance: float = 0.05,
               seed: int = 0, name: str = "mesh") -> float:
    """Refuse a mesh whose winding number does not tell inside from outside.

    Points at ±``offset`` (unit-ball frame) along the normals of random
    surface samples should have winding numbers near 1 on one side and 0
    on the other. Returns the fraction of ambiguous probes (winding number
    in (0.25, 0.75)); raises :class:`MeshError` above ``tolerance``.
    """
    import igl

    rng = np.random.default_rng(seed)
    pts, faces, _ = surface_points(V, F, probes, rng)
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])[faces]
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    Q = np.concatenate([pts + offset * n, pts - offset * n])
    w = np.abs(igl.fast_winding_number(np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F), Q))
    ambiguous = float(((w > 0.25) & (w < 0.75)).mean())
    if ambiguous > tolerance:
        raise MeshError(f"{name}: no usable inside/outside: the winding number is ambiguous at "
                        f"{100 * ambiguous:.0f}% of near-surface probes (an open surface?); close its holes first")
    return ambiguous


def importance_weights(sdf: np.ndarray, beta: float) -> np.ndarray:
    """w(p) = exp(−β |SDF(p)|), (N,)."""
    return np.exp(-beta * np.abs(sdf))


@dataclass
class SDFSamples:
    """Training points (N, 3) float32 and their exact signed distances (N,) float32 (unit-ball frame)."""

    points: np.ndarray
    sdf: np.ndarray
    uniform_points: int
    surface_points: int


def importance_samples(V: np.ndarray, F: np.ndarray, n: int, *, beta: float = 60.0, oversample: int = 10,
                       surface_fraction: float = 0.0, seed: int = 0) -> SDFSamples:
    """The poster's Monte-Carlo down-sampling: n points drawn from m = oversample·n uniform ones ∝ w.

    m points U are uniform in the cube [−1, 1]³; n of them are drawn with
    replacement with probability w(p)/Σw, so that (1/n) Σ_S g ≈ Σ_U g w / Σ_U w:
    the kept points have density ∝ w(p) = exp(−β|SDF(p)|). ``surface_fraction``·n
    exact surface points (SDF = 0) are appended.
    """
    rng = np.random.default_rng(seed)
    m = int(oversample * n)
    U = rng.uniform(-1.0, 1.0, size=(m, 3))
    S = signed_distance(U, V, F)
    w = importance_weights(S, beta)
    idx = rng.choice(m, size=n, replace=True, p=w / w.sum())
    P, D = U[idx], S[idx]
    k = int(round(surface_fraction * n))
    if k:
        sp, _, _ = surface_points(V, F, k, rng)
        P = np.concatenate([P, sp])
        D = np.concatenate([D, np.zeros(k)])
    return SDFSamples(points=P.astype(np.float32), sdf=D.astype(np.float32), uniform_points=m, surface_points=k)


def train_network(model: torch.nn.Module, loss_fn: Callable[[torch.Tensor], torch.Tensor], n: int, *, lr: float,
                  batch: int, budget_s: float, steps: Optional[int], final_ratio: float, seed: int = 0,
                  masks: Optional[dict] = None, name: str = "network") -> dict:
    """Adam on ``loss_fn(indices)`` over random batches of ``range(n)`` under a time or step budget.

    ``masks`` (parameter name → 0/1 tensor) keeps pruned weights at zero.
    Returns ``{"steps", "seconds", "final_loss", "stop_reason"}``.
    """
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = StepBudget(steps=steps, budget_s=budget_s, final_ratio=final_ratio)
    params = dict(model.named_parameters())
    dev = next(iter(params.values())).device if params else torch.device("cpu")
    step, ema = 0, None
    model.train()
    while not sched.done(step):
        for g in opt.param_groups:
            g["lr"] = lr * sched.scale(step)
        idx = torch.randint(0, n, (min(batch, n),), generator=gen)   # drawn on the CPU: the same on every device
        if dev.type != "cpu":
            idx = idx.to(dev)
        loss = loss_fn(idx)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if finite_gradients(model):
            opt.step()
        if masks:
            with torch.no_grad():
                for k, m in masks.items():
                    params[k].mul_(m)
        v = float(loss.detach())
        ema = v if ema is None else 0.95 * ema + 0.05 * v
        step += 1
        if step % 500 == 0:
            logger.info("%s step %d loss %.3g", name, step, ema)
    model.eval()
    return {"steps": step, "seconds": round(sched.elapsed(), 3), "final_loss": ema, "stop_reason": sched.stop_reason}


def fit_sdf(samples: SDFSamples, *, hidden: int = 32, layers: int = 8, activation: str = "relu", lr: float = 5e-4,
            batch: int = 8192, budget_s: float = 60.0, steps: Optional[int] = None, final_ratio: float = 0.05,
            seed: int = 0, device=None):
    """Fit an :class:`SDFNet` to samples with the L1 loss |SDF(p) − f_θ(p)|. Returns (net, training info).

    device : where to train (default the CPU); the network is initialised on the CPU first, so a seed gives
        the same initial weights on every device. The returned network stays on ``device``.
    """
    from .networks import SDFNet

    dev = torch.device("cpu") if device is None else torch.device(device)
    torch.manual_seed(seed)
    net = SDFNet(hidden=hidden, layers=layers, activation=activation).to(dev)
    P = torch.from_numpy(samples.points).to(dev)
    D = torch.from_numpy(samples.sdf).to(dev)

    def loss(idx):
        return (net(P[idx]) - D[idx]).abs().mean()

    info = train_network(net, loss, P.shape[0], lr=lr, batch=batch, budget_s=budget_s, steps=steps,
                         final_ratio=final_ratio, seed=seed, name="sdf")
    return net, info


def _batched(fn, P: np.ndarray, chunk: int = 65536) -> np.ndarray:
    out = []
    with torch.no_grad():
        for i in range(0, P.shape[0], chunk):
            out.append(fn(torch.from_numpy(np.ascontiguousarray(P[i:i + chunk], dtype=np.float32))).numpy())
    return np.concatenate(out) if out else np.zeros(0, np.float32)


def marching_cubes_mesh(net: torch.nn.Module, *, resolution: int = 96, bound: float = 1.05
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Zero level set of the network on a resolution³ grid over [−bound, bound]³: (V (#V, 3), F (#F, 3))."""
    import igl

    g = np.linspace(-bound, bound, resolution)
    # igl's ordering: S(x + y·nx + z·nx·ny)
    z, y, x = np.meshgrid(g, g, g, indexing="ij")
    GV = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    S = _batched(net, GV).astype(np.float64)
    if not (S.min() < 0 < S.max()):
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    Vm, Fm, _ = igl.marching_cubes(S, GV, resolution, resolution, resolution, 0.0)
    return Vm, Fm


def chamfer(VA: np.ndarray, FA: np.ndarray, VB: np.ndarray, FB: np.ndarray, *, samples: int = 20000,
            seed: int = 0) -> float:
    """Symmetric Chamfer distance: mean over both directions of the mean point-to-mesh distance of area samples."""
    import igl

    if FA.shape[0] == 0 or FB.shape[0] == 0:
        return float("inf")
    rng = np.random.default_rng(seed)
    pa, _, _ = surface_points(VA, FA, samples, rng)
    pb, _, _ = surface_points(VB, FB, samples, rng)
    da = np.sqrt(igl.point_mesh_squared_distance(pa, VB, FB)[0])
    db = np.sqrt(igl.point_mesh_squared_distance(pb, VA, FA)[0])
    return 0.5 * (float(da.mean()) + float(db.mean()))


def evaluate_sdf(net: torch.nn.Module, V: np.ndarray, F: np.ndarray, *, points: int = 20000,
                 mc_resolution: int = 96, seed: int = 1) -> dict:
    """Surface error of f_θ on the mesh (V, F) in the unit-ball frame, relative to the bounding-box diagonal.

    ``sdf_surface_error_rel``: mean |f_θ| on area-uniform surface samples / diagonal;
    ``sdf_surface_error_max_rel``: the maximum; ``chamfer_rel``: Chamfer distance of the
    marching-cubes mesh of f_θ to the mesh / diagonal; plus the signed-distance
    mean absolute error on uniform points of the cube (``sdf_mae_uniform_rel``).
    """
    rng = np.random.default_rng(seed)
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    sp, _, _ = surface_points(V, F, points, rng)
    f = np.abs(_batched(net, sp))
    U = rng.uniform(-1, 1, size=(points, 3))
    err_u = np.abs(_batched(net, U) - signed_distance(U, V, F))
    Vm, Fm = marching_cubes_mesh(net, resolution=mc_resolution)
    ch = chamfer(Vm, Fm, V, F, samples=points, seed=seed)
    return {"sdf_surface_error_rel": float(f.mean()) / diag, "sdf_surface_error_max_rel": float(f.max()) / diag,
            "chamfer_rel": ch / diag, "sdf_mae_uniform_rel": float(err_u.mean()) / diag,
            "mc_faces": int(Fm.shape[0]), "mc_resolution": mc_resolution}
