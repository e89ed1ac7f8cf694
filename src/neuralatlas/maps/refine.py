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

After the steps, a local repair (the last ``refine_repair_fraction`` of the stage's time, at most
``refine_repair_rounds`` sweeps) moves the vertices of the folded and the worst faces one at a
time to the best of a few candidate positions of its ring, when that folds less of the ring or
folds no more and lowers its energy: the first-order steps leave a handful of near-degenerate
image triangles that decide the mean (on teddy_1 → teddy_2, 7 of 25 658 faces above 10³).

Each vertex's displacement is parameterised in units of the smallest altitude of its image
triangles in Ω_T (δ_i = s_i z_i), so one Adam learning rate moves a vertex of a compressed
leg and one of the belly by the same fraction of their triangles: without it a step that
suits the belly flips the leg's triangles.
"""
from __future__ import annotations

import time
from typing import Optional, Sequence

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


@torch.no_grad()
def _incidence(index: torch.Tensor, n: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """CSR incidence of ``index`` (#I) over ``n`` ids: ``order[starts[i]:starts[i] + counts[i]]`` are the
    positions p with ``index[p] == i`` (ascending). Returns (order (#I,), starts (n,), counts (n,))."""
    order = torch.argsort(index, stable=True)
    counts = torch.bincount(index, minlength=n)
    return order, torch.cumsum(counts, 0) - counts, counts


def _repair_worst_vertices(z, Q0, scale, image, Vs, Fu, first, w, ss, bnd, *, keypoint_vertices=None,
                           seconds: Optional[float] = None, rounds: int = 20, top: int = 100,
                           max_faces: int = 2000, cap_factor: float = 25.0,
                           move_boundary: bool = True, collapse_ratio: float = 1e-4) -> dict:
    """Local search on the vertices of the worst faces of the vertex map (in place on ``z``).

    The vertex map's mean is decided by a handful of near-degenerate image triangles that the global
    first-order steps leave behind. Each sweep takes every folded face and then the ``top`` faces
    with the largest area-weighted energy (at most ``max_faces`` in all); for each uncut source
    vertex u of those, candidate positions of u in Ω_T are tried: towards the mean of its
    neighbours, and on rings in 8 directions of 0.05–1 × its altitude scale (the smallest altitude
    of its starting image triangles) and of 0.1–0.6 × the mean distance to its neighbours in Ω_T
    (the ring's size, measured in the cut mesh around u's first copy: around a sliver the altitude
    alone gives steps too small to leave it). A candidate is judged by its ring's (folded area,
    area-weighted energy), compared in that order: the best one replaces u when it folds less area
    than u's position and leaves no unfolded face of the ring above ``cap_factor`` × the median face
    energy (or the ring's worst before, if higher: an unfold into a sliver costs the mean more than
    the fold did), or when it folds no more and has a lower energy; in both cases the flipped and
    the collapsed area as :func:`~neuralatlas.metrics.vertex_map_distortion` counts them
    (``collapse_ratio``) must not grow. Every copy of u in the cut mesh at u's position moves with
    it. A vertex on ∂Ω_S (the source's cut) slides instead along the circle through it (∂Ω_T, the
    target's cut) by fractions of its ring's size, and its copies elsewhere in Ω_T (across the
    target's cut) follow along theirs to the point whose image is nearest its new one; the move is
    dropped if that opens the seam by more than 2 % of the step beyond its present gap. With
    ``move_boundary`` False those vertices stay. Vertices in ``keypoint_vertices`` (cut-mesh ids) are
    left alone. ``rounds`` sweeps, fewer when one moves nothing or when ``seconds`` (None: no time
    limit, so a fixed-steps run stays reproducible) runs out.

    An accepted move never increases the folded area of the faces it changes and lowers their energy
    unless it unfolds some of them, so the folded area of the map never grows.
    Returns ``moved`` (accepted moves), ``unfolded`` (of them, moves that reduced a ring's folded
    area), ``slid`` (of them, moves along ∂Ω_T), ``tried`` (vertices tried) and ``sweeps``.
    """
    from ..metrics.inter_surface import vertex_map_face_energy

    t_end = time.perf_counter() + (float("inf") if seconds is None else seconds)
    n_u = Vs.shape[0]
    J = torch.as_tensor(ss.J, dtype=torch.long)
    order, starts, counts = _incidence(J, n_u)            # cut-mesh copies of each uncut vertex
    fl = Fu.reshape(-1)
    forder, fstarts, fcounts = _incidence(fl, n_u)        # corners of the uncut faces at each vertex
    # faces of the cut mesh around each cut vertex: a ring's size is measured on the copy's own side of
    # the cut (the first copies of an uncut vertex's neighbours can lie across Ω_T)
    Fcut = torch.as_tensor(ss.F, dtype=torch.long)
    cfl = Fcut.reshape(-1)
    cforder, cfstarts, cfcounts = _incidence(cfl, len(J))
    frozen = torch.zeros(n_u, dtype=torch.bool)
    on_bnd = torch.zeros(n_u, dtype=torch.bool)
    on_bnd[J[bnd]] = True
    frozen |= on_bnd & (not move_boundary)
    if keypoint_vertices is not None:
        frozen[J[keypoint_vertices]] = True
    ang = torch.arange(8, dtype=torch.float64) * (2 * np.pi / 8)
    dirs = torch.stack([torch.cos(ang), torch.sin(ang)], 1)
    toward = torch.tensor([0.25, 0.5, 0.75, 1.0], dtype=torch.float64)[:, None]
    by_alt = torch.tensor([0.05, 0.15, 0.4, 1.0], dtype=torch.float64)[:, None, None]
    by_ring = torch.tensor([0.1, 0.3, 0.6], dtype=torch.float64)[:, None, None]
    by_slide = torch.tensor([0.02, 0.05, 0.1, 0.2, 0.4], dtype=torch.float64)
    moved, unfolded, slid, tried, sweeps, moved_before = 0, 0, 0, 0, 0, -1
    for _ in range(rounds):
        if time.perf_counter() > t_end or moved == moved_before:
            break                      # out of time, or the last sweep moved nothing: it would not again
        sweeps += 1
        moved_before = moved
        Qv = Q0 + z * scale
        X, N, _ = image(Qv)
        Xf, Nf = X[first].clone(), N[first].clone()
        D, ratio, _ = vertex_map_face_energy(Vs, Fu, Xf, normals=Nf[Fu].sum(1), eps=1e-12)
        D = torch.where(torch.isfinite(D), D, torch.full_like(D, 1e12)).clamp(max=1e12)
        folded = ratio <= 0
        score = torch.where(folded, torch.full_like(D, float("inf")), w * D)     # every folded face first
        cap = cap_factor * float(D[~folded].median()) if bool((~folded).any()) else float("inf")
        n_pick = min(max_faces, int(folded.sum()) + top)
        worst = torch.argsort(score, descending=True)[:n_pick]
        verts = []
        seen = set()
        for f in worst.tolist():
            for u in Fu[f].tolist():
                if not frozen[u] and u not in seen:
                    seen.add(u)
                    verts.append(u)
        for u in verts:
            if time.perf_counter() > t_end:
                break
            i0 = int(first[u])
            q0 = Qv[i0]
            cs_all = order[starts[u]:starts[u] + counts[u]]
            here = (Qv[cs_all] - q0).abs().max(1).values <= 1e-6
            cs, others = cs_all[here], cs_all[~here]                  # the copies at u's position, the rest
            R = forder[fstarts[u]:fstarts[u] + fcounts[u]] // 3
            fr = Fu[R]
            nbc = torch.unique(Fcut[cforder[cfstarts[i0]:cfstarts[i0] + cfcounts[i0]] // 3].reshape(-1))
            Qn = Qv[nbc[nbc != i0]]
            h = float(scale[first[u], 0])
            ring = float((Qn - q0).norm(dim=1).mean())
            if on_bnd[u]:
                # on ∂Ω_S: slide along the circle through it (∂Ω_T, the target's cut, where |q0| = 1),
                # both ways, by fractions of the ring
                rad = min(float(q0.norm()), 1.0)
                th = torch.atan2(q0[1], q0[0]) + torch.cat([by_slide, -by_slide]) * ring / max(rad, 1e-12)
                cand = rad * torch.stack([torch.cos(th), torch.sin(th)], 1)
            else:
                cand = torch.cat([q0 + toward * (Qn.mean(0) - q0),
                                  (q0 + by_alt * h * dirs[None]).reshape(-1, 2),
                                  (q0 + by_ring * ring * dirs[None]).reshape(-1, 2)])
                cand = cand[cand.norm(dim=1) < 1.0 - 1e-9]
            if len(cand) == 0:
                continue
            tried += 1
            Xc, Nc, _ = image(cand)
            C, r = len(cand), len(R)
            Xi = Xf[fr].unsqueeze(0).repeat(C, 1, 1, 1)        # (C, r, 3, 3)
            Ni = Nf[fr].unsqueeze(0).repeat(C, 1, 1, 1)
            m = (fr == u)
            Xi[:, m] = Xc[:, None].expand(C, int(m.sum()), 3)
            Ni[:, m] = Nc[:, None].expand(C, int(m.sum()), 3)
            Vsr = Vs[fr].unsqueeze(0).expand(C, r, 3, 3).reshape(-1, 3)
            Ff = torch.arange(C * r * 3).reshape(-1, 3)
            Dc, rc, _ = vertex_map_face_energy(Vsr, Ff, Xi.reshape(-1, 3), normals=Ni.sum(2).reshape(-1, 3), eps=1e-12)
            Dc = torch.where(torch.isfinite(Dc), Dc, torch.full_like(Dc, 1e12)).clamp(max=1e12).reshape(C, r)
            rc = rc.reshape(C, r)
            Fc = ((rc <= 0).double() * w[R][None]).sum(1)       # folded area of the ring per candidate
            Ec = (w[R][None] * Dc).sum(1)
            F0 = float((folded[R].double() * w[R]).sum())
            E0 = float((w[R] * D[R]).sum())
            # as the reported measure counts them (vertex_map_distortion): flipped faces that did not
            # collapse, and collapsed ones; neither may grow (un-collapsing a folded face keeps Fc and
            # lowers Ec, but adds to the reported flipped area)
            flip_c = (((rc < 0) & (rc.abs() >= collapse_ratio)).double() * w[R][None]).sum(1)
            col_c = ((rc.abs() < collapse_ratio).double() * w[R][None]).sum(1)
            r0 = ratio[R]
            flip_0 = float((((r0 < 0) & (r0.abs() >= collapse_ratio)).double() * w[R]).sum())
            col_0 = float(((r0.abs() < collapse_ratio).double() * w[R]).sum())
            # admissible: folds less and leaves no unfolded face above the cap (an unfolded sliver
            # costs the mean more than the fold did), or folds no more and lowers the energy;
            # of those the least folded area first, then the least energy
            worst_c = Dc.masked_fill(rc <= 0, 0.0).max(1).values
            nf = ~folded[R]
            lim = max(cap, float(D[R][nf].max()) if bool(nf.any()) else 0.0)
            ok = ((Fc < F0) & (worst_c <= lim)) | ((Fc <= F0) & (Ec < E0))
            ok &= (flip_c <= flip_0 + 1e-15) & (col_c <= col_0 + 1e-15)
            if not bool(ok.any()):
                continue
            Fm = Fc.masked_fill(~ok, float("inf"))
            k = int(torch.argmin(Ec.masked_fill(~ok | (Fm > Fm.min()), float("inf"))))
            fk = float(Fc[k])
            moves = []
            if len(others):
                # the copies on the other side of the target's cut follow along their circle: each to
                # the point of a short arc around it whose image is nearest to u's new image (a coarse
                # then a fine grid); the move is dropped if that opens the seam by more than 2 % of
                # the step beyond the copy's present gap
                step = float((Xc[k] - Xf[u]).norm())
                dq = float((cand[k] - q0).norm())
                for c in others.tolist():
                    qc = Qv[c]
                    rc_ = min(float(qc.norm()), 1.0)
                    th0 = float(torch.atan2(qc[1], qc[0]))
                    g0 = float((image(qc[None])[0][0] - Xf[u]).norm())
                    best, width = th0, 3.0 * dq / max(rc_, 1e-12)
                    for _ in range(3):
                        th = best + torch.linspace(-width, width, 31, dtype=torch.float64)
                        arc = rc_ * torch.stack([torch.cos(th), torch.sin(th)], 1)
                        Xa, _, _ = image(arc)
                        dist = (Xa - Xc[k]).norm(dim=1)
                        j = int(torch.argmin(dist))
                        best, width = float(th[j]), 2.0 * width / 30
                    if float(dist[j]) > g0 + 0.02 * step + 1e-12:
                        break
                    moves.append((c, arc[j]))
                if len(moves) < len(others):
                    continue                   # the seam could not stay closed: leave u
            q = cand[k]
            for c, qc in moves:
                z[c] = (qc - Q0[c]) / scale[c]
                Qv[c] = qc
            z[cs] = (q[None] - Q0[cs]) / scale[cs]
            Qv[cs] = q
            Xf[u], Nf[u] = Xc[k], Nc[k]
            D[R], ratio[R] = Dc[k], rc[k]
            folded[R] = rc[k] <= 0
            moved += 1
            unfolded += int(fk < F0)
            slid += int(on_bnd[u])
    return {"moved": moved, "unfolded": unfolded, "slid": slid, "tried": tried, "sweeps": sweeps}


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
                      steps: Optional[int] = None, callback=None, elapsed_s: float = 0.0,
                      alternatives: Sequence[tuple[str, nn.Module]] = (), name: str = "mlp") -> tuple[VertexRefinedMap, dict]:
    """Optimise the per-vertex displacement of :class:`VertexRefinedMap` over ``base`` (kept fixed).

    ``src``, ``tgt``: the two fitted maps with prepared surfaces; ``P``, ``Q``: (K, 2) keypoint
    pre-images; ``cfg``: a :class:`~neuralatlas.maps.surface_to_surface.PairConfig` (weights,
    ``refine_lr``, ``refine_fold_weight``). ``alternatives``: other (name, map) starts; the stage
    starts from whichever of ``(name, base)`` and them has the least objective at zero displacement
    (each with its own fold thresholds τ_t). Returns (H, info) with ``history``, ``events`` and
    ``start`` (the start taken and every candidate's starting objective).
    """
    ss, ts = src.surface, tgt.surface
    for m in (base, *(b for _, b in alternatives)):
        for q in m.parameters():
            q.requires_grad_(False)
    F = torch.as_tensor(ss.F, dtype=torch.long)
    UV = ss.UV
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

    def start(m):
        """What the stage needs of a start map m: its images Q0 of the uv vertices, the per-vertex
        scale, the keypoints' images and the fold thresholds τ."""
        with torch.no_grad():
            Q0 = m(torch.as_tensor(UV, dtype=torch.float32)).double()
            QP0 = m(torch.as_tensor(P, dtype=torch.float32)).double() if len(P) else None
        # per-vertex scale: the smallest altitude of the image triangles (in Ω_T) around the vertex
        t = Q0.numpy()[ss.F]
        e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
        area2 = np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
        longest = np.max(np.linalg.norm(t[:, [1, 2, 0]] - t, axis=2), axis=1)
        alt = area2 / np.maximum(longest, 1e-300)
        alt = np.maximum(alt, 1e-3 * np.median(alt))
        sv = np.full(len(UV), np.inf)
        for k in range(3):
            np.minimum.at(sv, ss.F[:, k], alt)
        scale = torch.as_tensor(np.where(np.isfinite(sv), sv, np.median(alt)))[:, None]
        with torch.no_grad():
            X0, N0, _ = image(Q0)
            _, r0, _ = vertex_map_face_energy(Vs, Fu, X0[first], normals=N0[first][Fu].sum(1))
        # the fold barrier's threshold: 5 % of the face's starting area ratio (of its size where it starts flipped)
        tau = 0.05 * r0.abs().clamp_min(1e-3 * float(r0.abs().median()) + 1e-300)
        return {"Q0": Q0, "QP0": QP0, "scale": scale, "tau": tau}

    def objective(st, dQ):
        """The stage's loss at displacement dQ (#V, 2) from start st, its distortion term and the area ratios."""
        Qv = st["Q0"] + dQ
        X, N, r = image(Qv)
        D, ratio, _ = vertex_map_face_energy(Vs, Fu, X[first], normals=N[first][Fu].sum(1), eps=1e-10)
        tau = st["tau"]
        fold = (torch.relu(tau - ratio) / tau) ** 2
        Dm = (w * D.clamp(max=1e6)).sum()
        loss = Dm + cfg.refine_fold_weight * (w * fold).sum()
        B = ((r[bnd] - 1.0) ** 2).mean() + (torch.relu(r - 1.0) ** 2).mean()
        loss = loss + cfg.boundary_weight * B
        if len(P):
            HP = st["QP0"] + (bP[:, :, None] * dQ[FP]).sum(1)
            loss = loss + cfg.keypoint_weight * ((HP - Qt) ** 2).sum()
        if len(twins) and cfg.seam_weight > 0:
            loss = loss + cfg.seam_weight * ((X[twins[:, 0]] - X[twins[:, 1]]) ** 2).sum(1).mean()
        return loss, Dm, ratio

    candidates = [(name, base), *alternatives]
    starts, scores = [], {}
    for name, m in candidates:
        st = start(m)
        with torch.no_grad():
            loss0, _, ratio0 = objective(st, torch.zeros(len(UV), 2, dtype=torch.float64))
        scores[name] = {"objective": float(loss0), "folded": float((w * (ratio0 < 0)).sum())}
        starts.append(st)
    pick = min(range(len(candidates)), key=lambda i: scores[candidates[i][0]]["objective"])
    base, st = candidates[pick][1], starts[pick]
    Q0, scale = st["Q0"], st["scale"]
    H = VertexRefinedMap(base, ss)
    z = torch.zeros(len(UV), 2, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.Adam([z], lr=cfg.refine_lr)
    # the last ``refine_repair_fraction`` of the stage's time goes to the local repair of the worst vertices
    repair_s = None if steps is not None else cfg.refine_repair_fraction * budget_s
    budget = StepBudget(steps=steps, budget_s=budget_s - (repair_s or 0.0), final_ratio=cfg.lr_final_ratio)
    guard = StepGuard([z], opt)
    t0 = time.perf_counter()
    step, history = 0, []
    while not budget.done(step):
        for g in opt.param_groups:
            g["lr"] = cfg.refine_lr * budget.scale(step) * guard.lr_scale
        loss, Dm, ratio = objective(st, z * scale)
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
    repair = {"moved": 0, "unfolded": 0, "slid": 0, "tried": 0, "sweeps": 0}
    # the repair keeps every vertex that carries a keypoint's weight (a keypoint given as a vertex
    # id has weight 1 on that vertex alone: the other two vertices of its face are free to move)
    if cfg.refine_repair_rounds > 0 and (repair_s is None or repair_s > 0):
        repair = _repair_worst_vertices(z.detach(), Q0, scale, image, Vs, Fu, first, w, ss, bnd,
                                        keypoint_vertices=FP[bP > 1e-9] if len(P) else None,
                                        seconds=repair_s, rounds=cfg.refine_repair_rounds)
    with torch.no_grad():
        H.dQ.copy_((z * scale).float())
    return H, {"start": {"map": candidates[pick][0], "candidates": scores}, "repair": repair, "iterations": step,
               "seconds": round(time.perf_counter() - t0, 3), "history": history, "events": guard.events,
               "lr_reductions": guard.reductions}
