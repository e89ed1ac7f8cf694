"""h refined on the source mesh's vertices: the delivered vertex map optimised directly.

The MLP h of :mod:`~neuralatlas.maps.surface_to_surface` is smooth in Ω, and the disk
parameterisation compresses thin parts (legs, ears, horns) and the neighbourhood of the
cut by orders of magnitude, so h has too little resolution exactly where the map needs
local corrections: the tail of the delivered distortion sits there. This stage adds a
displacement per source (cut-mesh) vertex, interpolated linearly on the source's uv
triangles,

    H(p) = H_mlp(p) + Σ_k b_k(p) δ_{t(p),k},

so the map has the mesh's own resolution everywhere, and optimises it on the objective the
result is judged by: the symmetric Dirichlet of the piecewise-linear *vertex map* (each
source triangle onto the triangle of its vertices' images f_T(H(uv_i)) on the target, f_T
the target mesh map), area-weighted, plus

* a fold barrier on the signed area ratio r_t of each image triangle (its area over the source
  face's, negative where its normal points against the target faces under its vertices, the
  measure of :func:`~neuralatlas.metrics.vertex_map_distortion`):
  λ_F Σ w_t (relu(τ_t − r_t) / τ_t)², τ_t 5 % of the face's starting |r_t|;
* the boundary (|H| = 1 on ∂Ω_S, and H inside Ω), keypoints λ_C Σ|H(P) − Q|² and the seam
  (both copies of a cut vertex land on one target point), as in the MLP stage.

Each vertex's displacement is parameterised in units of the smallest altitude of its image
triangles in Ω_T (δ_i = s_i z_i), so one Adam learning rate moves a vertex of a compressed
leg and one of the belly by the same fraction of their triangles: without it a step that
suits the belly flips the leg's triangles.
"""
from __future__ import annotations

import time
from typing import Optional

import numpy as np
import torch
from torch import nn

from ..metrics.inter_surface import vertex_map_face_energy
from .schedule import StepBudget, StepGuard

__all__ = ["VertexRefinedMap", "refine_vertex_map", "target_vertex_normals"]


def target_vertex_normals(surface) -> np.ndarray:
    """Unit area-weighted vertex normals (#Vc, 3) of a prepared surface's cut mesh (copies of a seam vertex share one)."""
    V, F, J = surface.V, surface.F, surface.J
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    acc = np.zeros((int(J.max()) + 1, 3))
    for k in range(3):
        np.add.at(acc, J[F[:, k]], fn)
    n = acc[J]
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def _face_uv_inverse(F: np.ndarray, UV: np.ndarray) -> np.ndarray:
    """(F, 2, 2): inverse of each uv triangle's edge matrix [u1 − u0, u2 − u0]."""
    E = np.stack([UV[F[:, 1]] - UV[F[:, 0]], UV[F[:, 2]] - UV[F[:, 0]]], axis=2)
    det = E[:, 0, 0] * E[:, 1, 1] - E[:, 0, 1] * E[:, 1, 0]
    det = np.where(np.abs(det) < 1e-300, 1e-300, det)
    inv = np.empty_like(E)
    inv[:, 0, 0], inv[:, 1, 1] = E[:, 1, 1] / det, E[:, 0, 0] / det
    inv[:, 0, 1], inv[:, 1, 0] = -E[:, 0, 1] / det, -E[:, 1, 0] / det
    return inv


class VertexRefinedMap(nn.Module):
    """H(p) = base(p) + linear interpolation of ``dQ`` (#V, 2) on the source's uv triangles.

    ``base``: a :class:`~neuralatlas.maps.surface_to_surface.CompositeMap`; ``surface``: the
    source's prepared surface (its cut mesh carries dQ). ``h`` and ``R`` are the base's.
    """

    def __init__(self, base: nn.Module, surface, dQ: Optional[torch.Tensor] = None):
        super().__init__()
        self.base = base
        self.surface = surface
        n = surface.UV.shape[0]
        self.dQ = nn.Parameter(torch.zeros(n, 2) if dQ is None else torch.as_tensor(dQ, dtype=torch.float32))
        self._F = torch.as_tensor(surface.F, dtype=torch.long)
        self._inv = torch.as_tensor(_face_uv_inverse(surface.F, surface.UV), dtype=torch.float32)

    @property
    def h(self):
        return self.base.h

    @property
    def R(self):
        return self.base.R

    def _locate(self, p: torch.Tensor):
        f, b = self.surface.locate_uv(p.detach().double().cpu().numpy(), snap=True)
        return torch.as_tensor(f), torch.as_tensor(b, dtype=p.dtype)

    def offsets(self, p: torch.Tensor) -> torch.Tensor:
        f, b = self._locate(p)
        return (b[:, :, None] * self.dQ.to(p.dtype)[self._F[f]]).sum(1)

    def forward(self, p):
        return self.base(p) + self.offsets(p)

    def forward_with_jacobian(self, p):
        y, J = self.base.forward_with_jacobian(p)
        f, b = self._locate(p)
        d = self.dQ.to(p.dtype)[self._F[f]]  # (N, 3, 2)
        E = torch.stack([d[:, 1] - d[:, 0], d[:, 2] - d[:, 0]], dim=2)  # (N, 2, 2): columns are edge offsets
        return y + (b[:, :, None] * d).sum(1), J + E @ self._inv[f].to(p.dtype)


def refine_vertex_map(base, src, tgt, P: np.ndarray, Q: np.ndarray, cfg, *, budget_s: float,
                      steps: Optional[int] = None, callback=None, elapsed_s: float = 0.0) -> tuple[VertexRefinedMap, dict]:
    """Optimise the per-vertex displacement of :class:`VertexRefinedMap` over ``base`` (kept fixed).

    ``src``, ``tgt``: the two fitted maps with prepared surfaces; ``P``, ``Q``: (K, 2) keypoint
    pre-images; ``cfg``: a :class:`~neuralatlas.maps.surface_to_surface.PairConfig` (weights,
    ``refine_lr``, ``refine_fold_weight``). Returns (H, info) with ``history`` and ``events``.
    """
    ss, ts = src.surface, tgt.surface
    H = VertexRefinedMap(base, ss)
    for q in base.parameters():
        q.requires_grad_(False)
    F = torch.as_tensor(ss.F, dtype=torch.long)
    UV = ss.UV
    with torch.no_grad():
        Q0 = base(torch.as_tensor(UV, dtype=torch.float32)).double()
    # the energy is that of the delivered vertex map on the *uncut* mesh: a seam vertex is sent
    # through its first copy (as ``transfer`` sends an input vertex id); the other copies follow it
    # through the seam term
    n_u = int(ss.J.max()) + 1
    first = np.full(n_u, -1, dtype=np.int64)
    rev = np.arange(ss.J.shape[0])[::-1]
    first[ss.J[rev]] = rev
    first = torch.as_tensor(first)
    Vu = np.zeros((n_u, 3))
    Vu[ss.J] = ss.V
    Vs = torch.as_tensor(Vu)
    Fu = torch.as_tensor(ss.J[ss.F], dtype=torch.long)
    # per-vertex scale: the smallest altitude of the image triangles (in Ω_T) around the vertex
    Qn = Q0.numpy()
    t = Qn[ss.F]
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    area2 = np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    longest = np.max(np.linalg.norm(t[:, [1, 2, 0]] - t, axis=2), axis=1)
    alt = area2 / np.maximum(longest, 1e-300)
    alt = np.maximum(alt, 1e-3 * np.median(alt))
    sv = np.full(len(UV), np.inf)
    for k in range(3):
        np.minimum.at(sv, ss.F[:, k], alt)
    scale = torch.as_tensor(np.where(np.isfinite(sv), sv, np.median(alt)))[:, None]
    z = torch.zeros(len(UV), 2, dtype=torch.float64, requires_grad=True)
    A = torch.as_tensor(0.5 * np.linalg.norm(np.cross(ss.V[ss.F[:, 1]] - ss.V[ss.F[:, 0]],
                                                       ss.V[ss.F[:, 2]] - ss.V[ss.F[:, 0]]), axis=1))
    w = A / A.sum()
    bnd = torch.as_tensor(ss.boundary, dtype=torch.long)
    # seam: cut-mesh vertices that are copies of one uncut vertex (pairs i, j)
    order = np.argsort(ss.J, kind="stable")
    Js = ss.J[order]
    same = np.flatnonzero(Js[1:] == Js[:-1])
    twins = torch.as_tensor(np.c_[order[same], order[same + 1]], dtype=torch.long)
    if len(P):
        fP, bP = ss.locate_uv(np.asarray(P, dtype=np.float64), snap=True)
        with torch.no_grad():
            QP0 = base(torch.as_tensor(P, dtype=torch.float32)).double()
        bP = torch.as_tensor(bP)
        FP = F[torch.as_tensor(fP)]
    Qt = torch.as_tensor(Q, dtype=torch.float64)
    # the target's vertex normals, interpolated: a reference normal that is continuous in Q (a face's
    # normal jumps when an image vertex crosses an edge, and with it the sign of a flip at a crease)
    Nt = torch.as_tensor(target_vertex_normals(ts))
    FtT = torch.as_tensor(ts.F, dtype=torch.long)
    Jt_all = torch.as_tensor(ts.surface_jacobians)
    Vt0 = torch.as_tensor(ts.V[ts.F[:, 0]])
    Ut0 = torch.as_tensor(ts.UV[ts.F[:, 0]])

    def image(Qv):
        """Target points f_T(Q) (N, 3), differentiable, and the normals of their target faces."""
        r = Qv.norm(dim=1)
        Qc = torch.where((r > 1.0)[:, None], Qv / r.clamp_min(1e-12)[:, None], Qv)
        ft, bt = ts.locate_uv(Qc.detach().numpy(), snap=True)
        ft, bt = torch.as_tensor(ft), torch.as_tensor(bt)
        X = Vt0[ft] + (Jt_all[ft] @ (Qc - Ut0[ft]).unsqueeze(-1)).squeeze(-1)
        return X, (bt[:, :, None] * Nt[FtT[ft]]).sum(1), r

    with torch.no_grad():
        X0, N0, _ = image(Q0)
        _, r0, _ = vertex_map_face_energy(Vs, Fu, X0[first], normals=N0[first][Fu].sum(1))
    # the fold barrier's threshold: 5 % of the face's starting area ratio (of its size where it starts flipped)
    tau = 0.05 * r0.abs().clamp_min(1e-3 * float(r0.abs().median()) + 1e-300)
    opt = torch.optim.Adam([z], lr=cfg.refine_lr)
    budget = StepBudget(steps=steps, budget_s=budget_s, final_ratio=cfg.lr_final_ratio)
    guard = StepGuard([z], opt)
    t0 = time.perf_counter()
    step, history = 0, []
    while not budget.done(step):
        for g in opt.param_groups:
            g["lr"] = cfg.refine_lr * budget.scale(step) * guard.lr_scale
        dQ = z * scale
        Qv = Q0 + dQ
        X, N, r = image(Qv)
        D, ratio, _ = vertex_map_face_energy(Vs, Fu, X[first], normals=N[first][Fu].sum(1), eps=1e-10)
        fold = (torch.relu(tau - ratio) / tau) ** 2
        Dm = (w * D.clamp(max=1e6)).sum()
        loss = Dm + cfg.refine_fold_weight * (w * fold).sum()
        B = ((r[bnd] - 1.0) ** 2).mean() + (torch.relu(r - 1.0) ** 2).mean()
        loss = loss + cfg.boundary_weight * B
        if len(P):
            HP = QP0 + (bP[:, :, None] * dQ[FP]).sum(1)
            C = ((HP - Qt) ** 2).sum()
            loss = loss + cfg.keypoint_weight * C
        if len(twins) and cfg.seam_weight > 0:
            Sg = ((X[twins[:, 0]] - X[twins[:, 1]]) ** 2).sum(1).mean()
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
            history.append({"step": step, "seconds": round(elapsed_s + time.perf_counter() - t0, 3),
                            "loss": float(loss.detach()), "distortion": float(Dm.detach()),
                            "folded": float((w * (ratio < 0)).sum().detach()), "stage": "vertices"})
        if callback is not None:
            with torch.no_grad():
                H.dQ.copy_((z * scale).float())
            callback(step, H, loss=float(loss.detach()))
    with torch.no_grad():
        H.dQ.copy_((z * scale).float())
    return H, {"iterations": step, "seconds": round(time.perf_counter() - t0, 3), "history": history,
               "events": guard.events, "lr_reductions": guard.reductions}
