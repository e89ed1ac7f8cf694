"""Surface-to-surface maps through the common domain (Neural Surface Maps, Sec. 3.5, Eq. 4-8).

Two fixed surface maps φ (source S) and ψ (target T) over Ω, and a small
neural map h: Ω → Ω define f: S → T by f ∘ φ = ψ ∘ H with H(p) = h(R p),
R a rotation fitted to the keypoints. Only h is optimised:

    min_h  D(f) + C(h) + B(h) + G(h)                                   (Eq. 8)

* D: symmetric Dirichlet (``iso``) or conformal (``conf``) energy of f on
  the metric :func:`~neuralatlas.diffgeo.relative_metric` (J_ψ(H(p)) J_H, J_φ(p)),
  averaged over samples uniform by *source surface* area; samples whose
  image leaves Ω are masked from D and pushed back with λ_B (|H(p)| − 1)²₊.
  J_φ, J_ψ are the fitted maps' (``jacobians="fitted"``, the paper) or the exact
  per-face Jacobians of the prepared meshes (``"mesh"``, the fast preset): then D is
  the distortion of the map ``transfer`` delivers, ψ_mesh ∘ H ∘ φ_mesh⁻¹;
* C = λ_C Σᵢ |H(Pᵢ) − Qᵢ|² (Eq. 7), keypoint pre-images P in Ω_S and Q in Ω_T;
* B = λ_B E_{p∈∂Ω} σ(H(p)), σ the squared signed distance to the unit circle
  (Eq. 5): the boundary slides, the landmark keypoints on it stay put;
* G = λ_inv E max(−sign(det J_H) exp(−det J_H), 0) (Eq. 6);
* S = λ_S E |f_T(H(p_a)) − f_T(H(p_b))|² (not in the paper): p_a, p_b the two
  copies in Ω_S of a random point of the source's cut, f_T the target mesh map.
  The two sides of a cut slide along ∂Ω independently, so without S the map
  tears along the cut (``seam_error_rel`` measures the gap).

:func:`evaluate_pair` measures the figures of the paper and of the
literature on the same samples for the optimised map and for the *proxy*
map (H = R, no optimisation).
"""
from __future__ import annotations

import copy
import logging
import math
import time
from dataclasses import asdict, dataclass, field
from typing import Optional

import numpy as np
import torch

from ..diffgeo import fold_barrier, relative_metric, singular_values, symmetric_dirichlet, conformal_energy
from ..errors import NeuralAtlasError
from ..geometry.sampling import AreaSampler
from .planar import PlanarMapConfig, ResidualPlanarMap
from .presets import named_preset
from .schedule import StepBudget, StepGuard
from .parametrize import regular_points

__all__ = ["PairConfig", "PAIR_PRESETS", "pair_preset", "fit_rotation", "optimize_pair", "evaluate_pair",
           "CompositeMap", "proxy_map", "source_vertex_images", "vertex_map_figures"]

logger = logging.getLogger(__name__)


@dataclass
class PairConfig:
    """Options of :func:`optimize_pair` (weights as in Eq. 5-8)."""

    name: str = "fast"
    energy: str = "iso"
    budget_s: float = 120.0
    steps: Optional[int] = None
    batch_size: int = 2048
    boundary_samples: int = 256
    lr: float = 3e-3
    lr_final_ratio: float = 0.05
    # Measured on teddy_1 → teddy_2 (600 steps, consistent cut): lr 3e-3 with λ_C 1e3 gave
    # D_iso mean 9.7 and held-out error 0.0554 (proxy 14.7 / 0.0566); lr 1e-3 or 3e-4 left
    # D_iso at 10.2 / 15.0, lr 1e-2 at 13.6 (means through the fitted maps). λ_inv 1e5 (not the
    # paper's 1e2) because λ_inv 1e2 at this learning rate folded 5 % of the samples. The
    # paper preset keeps the paper's weights.
    # Softplus β = 30 in h: with β = 1 the 4 × 128 MLP stays almost affine (it cannot even fit
    # the 14 keypoints alone: Σ|H(P) − Q|² stalls at 0.038, the best affine fit is 0.036), so the
    # interior constraints stayed 0.07–0.13 off in the disk. 40 s runs (delivered D_iso mean /
    # median, largest constraint residual in Ω, held-out error): β 1: 7.65 / 5.24, 0.13, 0.0555;
    # β 10: 7.30 / 5.22, 0.13, 0.0554; β 10 with λ_C 1e4: 10.4 / 4.94, 0.002, 0.0574;
    # β 30: 9.82 / 4.79, 0.005, 0.0555; β 100: 11.3 / 4.85, 0.007, 0.0561 (proxy 10.39 / 5.30, 0.0566).
    keypoint_weight: float = 1e3     # λ_C
    boundary_weight: float = 1e4     # λ_B
    fold_weight: float = 1e5         # λ_inv
    eps: float = 0.01
    network: dict = field(default_factory=lambda: asdict(PlanarMapConfig(beta=30.0)))
    # J_φ and J_ψ in D: "mesh" takes the exact per-face Jacobians of the two prepared meshes, so D
    # is the distortion of the map ``transfer`` delivers, f = ψ_mesh ∘ H ∘ φ_mesh⁻¹ (J_ψ is located
    # at H(p) every step; it is piecewise constant, so the gradient flows through J_H); "fitted"
    # differentiates the fitted maps (the paper). teddy_1 → teddy_2, 180 s, delivered D_iso mean /
    # median: fitted 13.2 / 4.81 (8.73 after 20 min), mesh 5.15 / 4.59. A fitted φ smooths the
    # mesh map's z² behaviour at cut endpoints, and the delivered map's mean is decided there.
    jacobians: str = "mesh"
    # λ_S: continuity across the source's cut. The two sides of a cut are separate arcs of ∂Ω that
    # slide independently, so nothing else makes both copies of a cut point land on one target
    # point; the term is λ_S E |f_T(H(p_a)) − f_T(H(p_b))|² over random cut points (copies p_a,
    # p_b), f_T the target mesh map. teddy pair, 90 s: mean gap 0.019 of the target diagonal for
    # the proxy and 0.027 for the map without it, 0.0010 with λ_S = 1e3, 0.0009 with 1e4
    # (held-out error 0.0593 / 0.0561, proxy 0.0566).
    seam_weight: float = 1e4
    seam_samples: int = 256
    # The vertex stage (:mod:`~neuralatlas.maps.refine`): after the MLP stage, a displacement per
    # source vertex optimised on the delivered vertex map's own distortion with a fold barrier, for
    # ``refine_fraction`` of the budget (0: the MLP alone, the previous fast map ``fast-mlp``).
    refine_fraction: float = 0.5
    refine_steps: Optional[int] = None
    refine_lr: float = 0.05  # in units of each vertex's smallest incident altitude
    refine_fold_weight: float = 10.0
    # the local repair of the worst vertices at the end of the vertex stage (ours): its share of the
    # stage's time and its most sweeps (the only limit when the steps are fixed)
    refine_repair_fraction: float = 0.15
    refine_repair_rounds: int = 20
    # where the vertex stage starts (ours): "mlp" (the MLP stage's map), "proxy", or "auto": the one of the MLP
    # stage's map and the proxy (h = identity, the keypoints' rotation R) with the lower objective of
    # the stage at zero displacement. The MLP stage can end folding more than the proxy does, and the
    # vertex stage does not always clear what it starts from: ant_1 → ant_2 (α = 4), fast at 300 s,
    # the MLP map folds 1.8 % of the area (proxy 0.43 %) and three runs from it ended at means 4.99,
    # 7.09 and 15.7 (benchmarks/results/map_trials.jsonl).
    refine_start: str = "auto"

    def __post_init__(self):
        if self.energy not in ("iso", "conf"):
            raise NeuralAtlasError(f"unknown energy {self.energy!r}; choose iso or conf")
        if not 0.0 <= self.refine_fraction < 1.0:
            raise NeuralAtlasError(f"refine_fraction must lie in [0, 1), got {self.refine_fraction}")
        if not 0.0 <= self.refine_repair_fraction < 1.0:
            raise NeuralAtlasError(f"refine_repair_fraction must lie in [0, 1), got {self.refine_repair_fraction}")
        if self.refine_repair_rounds < 0:
            raise NeuralAtlasError(f"refine_repair_rounds must be >= 0, got {self.refine_repair_rounds}")
        if self.refine_start not in ("mlp", "proxy", "auto"):
            raise NeuralAtlasError(f"unknown refine_start {self.refine_start!r}; choose mlp, proxy or auto")
        if self.jacobians not in ("fitted", "mesh"):
            raise NeuralAtlasError(f"unknown jacobians {self.jacobians!r}; choose fitted or mesh")


PAIR_PRESETS = {
    "fast": lambda: PairConfig(),
    "fast-mlp": lambda: PairConfig(name="fast-mlp", refine_fraction=0.0),
    "paper": lambda: PairConfig(name="paper", boundary_weight=1e6, keypoint_weight=1e3, fold_weight=1e2, lr=1e-4,
                                lr_final_ratio=0.0, batch_size=4096, network=asdict(PlanarMapConfig()),
                                jacobians="fitted", seam_weight=0.0, refine_fraction=0.0),
}


def pair_preset(name: str, **overrides) -> PairConfig:
    """A named map configuration with keyword overrides (unknown names and keys are errors)."""
    return named_preset(PAIR_PRESETS, name, overrides, what="map")


def fit_rotation(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """The 2×2 rotation R minimising Σ |R Pᵢ − Qᵢ|² (2D Procrustes, no reflection)."""
    a = float(np.sum(P[:, 0] * Q[:, 0] + P[:, 1] * Q[:, 1]))
    b = float(np.sum(P[:, 0] * Q[:, 1] - P[:, 1] * Q[:, 0]))
    t = math.atan2(b, a)
    return np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])


class CompositeMap(torch.nn.Module):
    """H(p) = h(R p): Ω → Ω, with ``forward_with_jacobian`` (J_H = J_h(Rp) R)."""

    def __init__(self, h: ResidualPlanarMap, R: np.ndarray):
        super().__init__()
        self.h = h
        self.register_buffer("R", torch.as_tensor(R, dtype=torch.float32))

    def forward(self, p):
        return self.h(p @ self.R.T.to(p.dtype))

    def forward_with_jacobian(self, p):
        R = self.R.to(p.dtype)
        y, J = self.h.forward_with_jacobian(p @ R.T)
        return y, J @ R


def proxy_map(H: CompositeMap) -> CompositeMap:
    """The proxy of a composite map: its rotation R alone (h the identity), a copy; ``H`` is untouched."""
    P = copy.deepcopy(H)
    with torch.no_grad():
        P.h.mlp.linears[-1].weight.zero_()
        P.h.mlp.linears[-1].bias.zero_()
    return P


def _sample_source(src, n: int, rng: np.random.Generator):
    s = src.surface.sample_surface(n, seed=int(rng.integers(2**31)))
    return s.uv


def _boundary_points(surface, n: int, rng: np.random.Generator) -> np.ndarray:
    B = surface.UV[surface.boundary]
    k = rng.integers(0, B.shape[0], n)
    t = rng.random((n, 1))
    return (1 - t) * B[k] + t * B[(k + 1) % B.shape[0]]


def _mesh_target_jacobians(tgt, q: torch.Tensor) -> torch.Tensor:
    """J of the target's mesh map uv ↦ x (N, 3, 2) at domain points q (N, 2) inside Ω (no gradient)."""
    ft, _ = tgt.surface.locate_uv(q.detach().double().numpy(), snap=True)
    return torch.as_tensor(tgt.surface.surface_jacobians[ft], dtype=q.dtype)


def _seam_points(surface, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n random points on the source's cut, each as its two domain copies (n, 2), (n, 2)."""
    T = surface.seam_twins
    k = rng.integers(0, T.shape[0], n)
    t = rng.random((n, 1))
    UV = surface.UV
    a = (1 - t) * UV[T[k, 0, 0]] + t * UV[T[k, 0, 1]]
    b = (1 - t) * UV[T[k, 1, 0]] + t * UV[T[k, 1, 1]]
    return a, b


def _clamped(q: torch.Tensor) -> torch.Tensor:
    r = q.norm(dim=1, keepdim=True)
    return torch.where(r > 1.0, q / r.clamp_min(1e-12), q)


def _seam_gap(H, tgt, ua: torch.Tensor, ub: torch.Tensor) -> torch.Tensor:
    """|f(x_a) − f(x_b)| (N,) for the two copies ua, ub (N, 2) of points on the source's cut.

    The delivered map sends the two sides of a cut through H separately; it is continuous
    across the cut exactly when both copies land on the same target point. The target point is
    the target mesh's f_T(H(p)) (piecewise linear, differentiable in H(p)).
    """
    xa = tgt.surface.points_of_uv(_clamped(H(ua)))
    xb = tgt.surface.points_of_uv(_clamped(H(ub)))
    return (xa - xb).norm(dim=1)


def _terms(H, src, tgt, p, cfg: PairConfig, faces=None):
    q, JH = H.forward_with_jacobian(p)
    mesh = cfg.jacobians == "mesh" and faces is not None
    if mesh:
        Js = torch.as_tensor(src.surface.surface_jacobians[faces], dtype=p.dtype)
        regular = torch.ones(p.shape[0], dtype=torch.bool)
    else:
        with torch.no_grad():
            Js = src.jacobian(p)
            regular = regular_points(Js)
    r = q.norm(dim=1)
    inside = r <= 1.0
    qc = torch.where(inside[:, None], q, q / r.clamp_min(1e-12)[:, None])  # evaluate ψ inside Ω only
    if mesh and getattr(tgt, "surface", None) is not None:
        Jt = _mesh_target_jacobians(tgt, qc)
    else:
        _, Jt = tgt.forward_with_jacobian(qc)
        with torch.no_grad():
            regular = regular & regular_points(Jt)
    M = relative_metric(Jt @ JH, Js)
    D = symmetric_dirichlet(M, eps=cfg.eps) if cfg.energy == "iso" else conformal_energy(M)
    ok = inside & regular
    D = torch.where(ok, D.clamp(max=1e6), torch.zeros_like(D))
    out = (r - 1.0).clamp_min(0.0) ** 2
    return D, fold_barrier(JH), out, M, JH, inside


def optimize_pair(src, tgt, P: np.ndarray, Q: np.ndarray, config: Optional[PairConfig] = None, *,
                  seed: int = 0, callback=None) -> tuple[CompositeMap, dict]:
    """Optimise h for the pair (Eq. 8). ``P``, ``Q``: (K, 2) keypoint pre-images in Ω_S and Ω_T.

    ``src`` must carry its prepared surface (samples by area); ``tgt`` is a
    :class:`NeuralSurfaceMap` or an :class:`~neuralatlas.maps.analytic.AnalyticSurface`.
    Returns (H, info) with the loss history.
    """
    cfg = config or PairConfig()
    if P.shape != Q.shape or P.ndim != 2 or P.shape[1] != 2:
        raise NeuralAtlasError(f"keypoint counts differ: {P.shape[0]} on the source, {Q.shape[0]} on the target")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    R = fit_rotation(P, Q) if P.shape[0] else np.eye(2)
    H = CompositeMap(ResidualPlanarMap(PlanarMapConfig(**cfg.network)), R)
    for m in (src, tgt):
        for q in m.parameters():
            q.requires_grad_(False)
    opt = torch.optim.Adam(H.h.parameters(), lr=cfg.lr)
    Pt = torch.as_tensor(P, dtype=torch.float32)
    Qt = torch.as_tensor(Q, dtype=torch.float32)
    t0 = time.perf_counter()
    refine = cfg.refine_fraction > 0 and getattr(tgt, "surface", None) is not None
    mlp_budget = cfg.budget_s * (1.0 - cfg.refine_fraction) if refine else cfg.budget_s
    budget = StepBudget(steps=cfg.steps, budget_s=mlp_budget, final_ratio=cfg.lr_final_ratio)
    guard = StepGuard(list(H.h.parameters()), opt)
    sample = AreaSampler(src.surface.V, src.surface.F, src.surface.UV)
    seam = (cfg.seam_weight > 0 and src.surface.seam_twins.shape[0] > 0
            and getattr(tgt, "surface", None) is not None)
    step, history = 0, []
    while not budget.done(step):
        for g in opt.param_groups:
            g["lr"] = cfg.lr * budget.scale(step) * guard.lr_scale
        uv, faces = sample(cfg.batch_size, rng)
        p = torch.as_tensor(uv, dtype=torch.float32)
        D, G, out, _, _, _ = _terms(H, src, tgt, p, cfg, faces)
        pb = torch.as_tensor(_boundary_points(src.surface, cfg.boundary_samples, rng), dtype=torch.float32)
        B = ((H(pb).norm(dim=1) - 1.0) ** 2).mean()
        C = ((H(Pt) - Qt) ** 2).sum(1).sum() if P.shape[0] else torch.zeros(())
        loss = D.mean() + cfg.fold_weight * G.mean() + cfg.boundary_weight * (B + out.mean()) + cfg.keypoint_weight * C
        if seam:
            ua, ub = (torch.as_tensor(x, dtype=torch.float32) for x in _seam_points(src.surface, cfg.seam_samples, rng))
            Sg = (_seam_gap(H, tgt, ua, ub) ** 2).mean()
            loss = loss + cfg.seam_weight * Sg
        if not guard.accept(loss, step):
            if guard.stopped:
                break
            step += 1
            continue
        opt.zero_grad(set_to_none=True)
        loss.backward()
        guard.after_backward(step)
        opt.step()
        step += 1
        if step % 25 == 0 or step == 1:
            history.append({"step": step, "seconds": round(time.perf_counter() - t0, 3), "loss": float(loss.detach()),
                            "distortion": float(D.mean().detach()), "keypoints": float(C.detach()),
                            "boundary": float(B.detach()), **({"seam": float(Sg.detach())} if seam else {})})
        if callback is not None:
            callback(step, H, loss=float(loss.detach()))
    events, reductions, iterations = list(guard.events), guard.reductions, step
    if refine:
        from .refine import refine_vertex_map

        steps_b = cfg.refine_steps if cfg.refine_steps is not None else cfg.steps
        alternatives = [("proxy", proxy_map(H))] if cfg.refine_start == "auto" else []
        first = ("proxy", proxy_map(H)) if cfg.refine_start == "proxy" else ("mlp", H)
        H, rinfo = refine_vertex_map(first[1], src, tgt, P, Q, cfg, budget_s=max(cfg.budget_s - (time.perf_counter() - t0), 0.0),
                                     steps=steps_b, elapsed_s=time.perf_counter() - t0, alternatives=alternatives, name=first[0],
                                     callback=None if callback is None else (lambda k, m, **kw: callback(iterations + k, m, **kw)))
        history += [{**h, "step": iterations + h["step"]} for h in rinfo["history"]]
        events += [{**e, "stage": "vertices"} for e in rinfo["events"]]
        reductions += rinfo["lr_reductions"]
        repair, vstart = rinfo["repair"], rinfo["start"]
        iterations += rinfo["iterations"]
    return H, {"iterations": iterations, "seconds": round(time.perf_counter() - t0, 3), "history": history,
               "rotation": R.tolist(), "config": asdict(cfg), "events": events, "lr_reductions": reductions,
               **({"repair": repair, "vertex_start": vstart} if refine else {})}


def _distortion_figures(M: torch.Tensor, valid: torch.Tensor) -> dict:
    """Median / mean / 99th percentile of D_iso (ε = 0) and median σ₁/σ₂ of the metrics M (N, 2, 2) where ``valid``."""
    d_iso = symmetric_dirichlet(M, eps=0.0)[valid].double().numpy()
    s = singular_values(M)[valid].double().numpy()
    d_conf = s[:, 0] / np.maximum(s[:, 1], 1e-12)
    if d_iso.size == 0:
        return {"d_iso_median": float("nan"), "d_iso_mean": float("nan"), "d_conf_median": float("nan"),
                "d_iso_p99": float("nan")}
    return {"d_iso_median": float(np.median(d_iso)), "d_iso_mean": float(d_iso.mean()),
            "d_conf_median": float(np.median(d_conf)), "d_iso_p99": float(np.quantile(d_iso, 0.99))}


@torch.no_grad()
def evaluate_pair(H, src, tgt, P: np.ndarray, Q_xyz: np.ndarray, *, samples: int = 50_000, seed: int = 7,
                  heldout: Optional[tuple[np.ndarray, np.ndarray]] = None, vertex_map: bool = True) -> dict:
    """Figures of f measured over the source surface (samples uniform by area, so means are area-weighted).

    ``P``: (K, 2) source keypoints in Ω; ``Q_xyz``: (K, 3) target keypoints in the
    target's normalised coordinates. ``heldout``: optional (P_h, Q_h_xyz) not
    used as constraints.

    Distortion (ε = 0: the true symmetric Dirichlet, 4 at an isometry) is that of the
    map the pair *delivers*: ``transfer`` and the dense correspondence send a source
    point x on face t with uv p to the target face containing H(p), so
    f = ψ_mesh ∘ H ∘ φ_mesh⁻¹ and J_f uses the exact Jacobians of the two meshes'
    own parameterisations (:func:`~neuralatlas.geometry.distortion.pl_surface_jacobians`;
    an analytic target's own Jacobian). It is averaged over the samples that land
    inside Ω without a fold (folds are ``flipped_fraction``, the rest
    ``outside_fraction``). ``fitted`` holds the same figures through the fitted maps
    φ and ψ (what ``jacobians="fitted"`` optimises); there samples where a fitted map is nearly
    singular are left out (``singular_fraction``): a fitted φ cannot follow the
    mesh map's z² behaviour at cut endpoints, and those samples reach 10³–10⁴.
    """
    rng = np.random.default_rng(seed)
    s = src.surface.sample_surface(samples, seed=seed)
    p = torch.as_tensor(s.uv, dtype=torch.float32)
    q, JH = H.forward_with_jacobian(p)
    r = q.norm(dim=1)
    inside = r <= 1.0 + 1e-6
    qc = torch.where(inside[:, None], q, q / r.clamp_min(1e-12)[:, None])
    _, Jt = tgt.forward_with_jacobian(qc)
    Js = src.jacobian(p)
    det = torch.linalg.det(JH)
    regular = regular_points(Js) & regular_points(Jt)
    fitted = _distortion_figures(relative_metric(Jt @ JH, Js), inside & (det > 0) & regular)
    fitted["singular_fraction"] = float((~regular).double().mean())
    Js_mesh = torch.as_tensor(src.surface.surface_jacobians[s.faces])
    if getattr(tgt, "surface", None) is not None:
        ft, _ = tgt.surface.locate_uv(qc.double().numpy(), snap=True)
        Jt_mesh = torch.as_tensor(tgt.surface.surface_jacobians[ft])
    else:
        Jt_mesh = Jt.double()
    delivered = _distortion_figures(relative_metric(Jt_mesh @ JH.double(), Js_mesh), inside & (det > 0))
    diag_t = _diag(tgt)

    def kp_err(Pk, Qk):
        if Pk is None or len(Pk) == 0:
            return None
        x = tgt(H(torch.as_tensor(Pk, dtype=torch.float32))).double().numpy()
        return float(np.linalg.norm(x - Qk, axis=1).mean() / diag_t)

    # coverage of the target disk: cells of a 64×64 grid over Ω hit by H of 100k points uniform on Ω
    g = 64
    pd = torch.as_tensor(src.surface.sample_domain(100_000, seed=seed + 1).uv, dtype=torch.float32)
    qq = H(pd).double().numpy()
    qq = qq[np.linalg.norm(qq, axis=1) <= 1.0]
    ij = np.clip(((qq + 1) / 2 * g).astype(int), 0, g - 1)
    occ = np.zeros((g, g), dtype=bool)
    occ[ij[:, 1], ij[:, 0]] = True
    c = (np.arange(g) + 0.5) / g * 2 - 1
    X, Y = np.meshgrid(c, c)
    disk = X ** 2 + Y ** 2 <= (1 - 1.0 / g) ** 2
    pb = torch.as_tensor(_boundary_points(src.surface, 4096, rng), dtype=torch.float32)
    bnd_err = float((H(pb).norm(dim=1) - 1).abs().mean())
    seam = None
    if src.surface.seam_twins.shape[0] and getattr(tgt, "surface", None) is not None:
        ua, ub = (torch.as_tensor(x, dtype=torch.float32) for x in _seam_points(src.surface, 4096, rng))
        seam = float(_seam_gap(H, tgt, ua, ub).double().mean()) / diag_t
    out = {**delivered, "flipped_fraction": float((det < 0).double().mean()),
           "seam_error_rel": seam,
           "keypoint_error_rel": kp_err(P, Q_xyz), "coverage": float(occ[disk].mean()),
           "outside_fraction": float((~inside).double().mean()), "boundary_error": bnd_err, "fitted": fitted}
    if heldout is not None:
        out["heldout_keypoint_error_rel"] = kp_err(*heldout)
    if vertex_map:
        out.update(vertex_map_figures(H, src, tgt))
    return out


@torch.no_grad()
def source_vertex_images(H, src, tgt) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The vertex map a user gets: the source's *uncut* mesh and the image of every vertex through H.

    Returns ``(V (N, 3), F (F, 3), V_img (N, 3))`` in normalised coordinates, N the cleaned
    (uncut) source's vertices; a seam vertex is sent through its first copy in Ω, as
    ``transfer`` does for an input vertex id. The image is the target mesh map at H(uv)
    (points of H outside Ω are pulled onto its boundary), or the analytic target's point.
    """
    ss = src.surface
    n = int(ss.J.max()) + 1
    first = np.full(n, -1, dtype=np.int64)
    order = np.arange(ss.J.shape[0])[::-1]
    first[ss.J[order]] = order
    V = np.zeros((n, 3))
    V[ss.J] = ss.V
    q = H(torch.as_tensor(ss.UV[first], dtype=torch.float32)).double()
    q = _clamped(q) * (1 - 1e-9)
    if getattr(tgt, "surface", None) is not None:
        X = tgt.surface.points_of_uv(q.numpy())
    else:
        X = tgt(q.float()).double().numpy()
    return V, ss.J[ss.F], X


def _target_normals(tgt, H, src) -> np.ndarray:
    """Target normal (N, 3) at each uncut source vertex's image: the target's vertex normals interpolated.

    Continuous over the target (a face normal would decide a flip at a crease by which side of an
    edge an image vertex lies on).
    """
    ss, ts = src.surface, tgt.surface
    n = int(ss.J.max()) + 1
    first = np.full(n, -1, dtype=np.int64)
    order = np.arange(ss.J.shape[0])[::-1]
    first[ss.J[order]] = order
    with torch.no_grad():
        q = _clamped(H(torch.as_tensor(ss.UV[first], dtype=torch.float32)).double()) * (1 - 1e-9)
    from .refine import target_vertex_normals

    f, b = ts.locate_uv(q.numpy(), snap=True)
    return np.einsum("nk,nkd->nd", b, target_vertex_normals(ts)[ts.F[f]])


def vertex_map_figures(H, src, tgt) -> dict:
    """:func:`~neuralatlas.metrics.vertex_map_distortion` of the delivered vertex map, keys prefixed ``vm_``.

    ``vm_sd_mean``, ``vm_sd_median``, ``vm_sd_p99`` (area-weighted symmetric Dirichlet, both shapes
    at unit area), ``vm_flipped_area``, ``vm_collapsed_area`` (source-area fractions), ``vm_coverage``
    (fraction of the target's area reached).
    """
    from ..metrics import vertex_map_distortion

    V, F, X = source_vertex_images(H, src, tgt)
    ts = getattr(tgt, "surface", None)
    N = None if ts is None else _target_normals(tgt, H, src)
    m = vertex_map_distortion(V, F, X, V_tgt=None if ts is None else ts.V, F_tgt=None if ts is None else ts.F, N_img=N)
    return {f"vm_{k}": v for k, v in m.items() if k != "faces"}


def _diag(m) -> float:
    if getattr(m, "surface", None) is not None:
        V = m.surface.V
        return float(np.linalg.norm(V.max(0) - V.min(0)))
    t = np.linspace(-1, 1, 101)
    X, Y = np.meshgrid(t, t)
    pts = np.c_[X.ravel(), Y.ravel()]
    pts = pts[(pts ** 2).sum(1) <= 1]
    x = m(torch.as_tensor(pts, dtype=torch.float32)).double().numpy()
    return float(np.linalg.norm(x.max(0) - x.min(0)))
