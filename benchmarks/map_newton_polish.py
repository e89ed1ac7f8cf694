"""Probe (issue 14, not in the package): how far the ``fast`` map's end is from a local minimum of its own energy.

    .venv/bin/python benchmarks/map_newton_polish.py PAIR [--seconds 60] [--free-cut | --both] [--budget 300] [--note TEXT]

The table's ``fast`` cell (:func:`benchmarks.map_benchmark.run_cell`: its cached fits, keypoints, budget and
evaluation outside the clock) runs unchanged; when its vertex stage has finished (Adam and the local repair),
the delivered vertex map is polished for ``--seconds`` more by projected Newton steps on its area-weighted
symmetric Dirichlet, and the cell is evaluated on the polished map. The polish is *after* the cell's budget:
it is a probe of the stage's end, not a method at the same budget.

The variables are the images Y_u ∈ Ω_T of the uncut source vertices (the first cut-mesh copy of each, as the
delivered map sends it), with X_u = f_T(Y_u) on the target (f_T affine on the target face under Y_u). Held
still: the vertices of the source's cut (they stay on ∂Ω_T, as the disk formulation requires), those of the
keypoints' faces, and those of every *fragile* face, whose image normal is more than 60° from the target's
(cos < 0.5: every flipped face, and those near perpendicular, where a tiny move can flip the face). Each step:

* the gradient of E(Y) = Σ_t w_t SD_t (w the source area shares, SD the face's symmetric Dirichlet of the
  3D image triangle, :func:`neuralatlas.metrics.inter_surface.vertex_map_face_energy`);
* per face the 6 × 6 Hessian of SD_t in its three vertices' Y, each X linearised on its target face
  (:func:`face_hessians`), projected onto the positive semi-definite cone (negative eigenvalues set to 0),
  assembled, damped by 10⁻⁶ of its mean diagonal, solved (SuperLU);
* the step is bounded by 0.8 × the first α at which an image triangle in Ω_T that is positively oriented and
  stands for its 3D image (2D area × the target's area factor within a factor 2 of the 3D area: not across
  a cut or a sharp crease) reaches zero area (:func:`flip_free_step`, Smith & Schaefer 2015), and halved
  until E falls (Armijo, 10⁻⁴) with no more folded area (the flip measure of
  :func:`~neuralatlas.metrics.vertex_map_distortion`).

With ``--free-cut`` the source's cut moves too (an image on ∂Ω_T whose step points out of the disk is held
for that step and the rest solved again; a trial point outside the disk is put back on its circle); only
the first copy of each cut vertex is set, the one the vertex map sends, so this probes the vertex map alone
(the dense map H opens along the cut). It stops at ``--seconds`` or when a line search fails. One record is appended to
``benchmarks/results/map_trials.jsonl`` (commit, machine, load before and after) with the cell's metrics on
the polished map and the polish's log: E and the delivered figures before and after, steps, seconds.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from benchmarks.map_limbs import uncut_mesh  # noqa: E402
from benchmarks.map_preset_trial import trial_cell, trial_parser  # noqa: E402

#: a face whose image normal has a cosine below this with the target's normal is held still
COS_MIN = 0.5


def face_sd(y, Jt, c, l1, x2, y2):
    """Symmetric Dirichlet of one source triangle onto the 3D triangle X_k = Jt_k y_k + c_k (torch).

    ``y``: (3, 2) images in Ω_T; ``Jt``: (3, 3, 2) target Jacobians; ``c``: (3, 3) offsets; ``l1``, ``x2``,
    ``y2``: the source triangle in its own frame (e1 = (l1, 0), e2 = (x2, y2)). Returns tr M + tr M / det M,
    M = JᵀJ, the energy of :func:`~neuralatlas.metrics.inter_surface.vertex_map_face_energy`.
    """
    X = (Jt @ y.unsqueeze(-1)).squeeze(-1) + c
    d1, d2 = X[1] - X[0], X[2] - X[0]
    j1 = d1 / l1
    j2 = (d2 - x2 * j1) / y2
    g11, g22, g12 = j1 @ j1, j2 @ j2, j1 @ j2
    tr = g11 + g22
    return tr + tr / (g11 * g22 - g12 ** 2)


def face_hessians(y, Jt, c, l1, x2, y2, *, project: bool = True):
    """(F, 6, 6) Hessians of :func:`face_sd` in each face's (y_0, y_1, y_2) flattened, batched over F faces
    (``y`` (F, 3, 2), ``Jt`` (F, 3, 3, 2), ``c`` (F, 3, 3), ``l1``/``x2``/``y2`` (F,)); with ``project`` each is
    projected onto the PSD cone (eigenvalues clamped at 0). Non-finite entries (degenerate faces) become 0."""
    import torch

    H = torch.func.vmap(torch.func.hessian(face_sd))(y, Jt, c, l1, x2, y2).reshape(-1, 6, 6)
    H = torch.nan_to_num(0.5 * (H + H.transpose(1, 2)), nan=0.0, posinf=0.0, neginf=0.0)
    if not project:
        return H
    ev, U = torch.linalg.eigh(H)
    return (U * ev.clamp_min(0.0)[:, None, :]) @ U.transpose(1, 2)


def flip_free_step(y, d, *, mask=None) -> float:
    """The least α > 0 at which a triangle of ``y`` (F, 3, 2), moved to y + α d, has zero signed area.

    Only triangles with positive signed area at α = 0 (and ``mask``, (F,) bool) count; inf if none ever
    degenerates. The signed area is the quadratic s₀ + s₁α + s₂α² in α; its least positive root per triangle.
    """
    import torch

    e1, e2 = y[:, 1] - y[:, 0], y[:, 2] - y[:, 0]
    f1, f2 = d[:, 1] - d[:, 0], d[:, 2] - d[:, 0]

    def cr(a, b):
        return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]

    s0, s1, s2 = cr(e1, e2), cr(e1, f2) + cr(f1, e2), cr(f1, f2)
    keep = s0 > 0
    if mask is not None:
        keep &= mask
    s0, s1, s2 = s0[keep], s1[keep], s2[keep]
    if len(s0) == 0:
        return float("inf")
    inf = torch.full_like(s0, float("inf"))
    disc = s1 ** 2 - 4 * s0 * s2
    sq = disc.clamp_min(0.0).sqrt()
    # numerically stable roots q/s2 and s0/q, q = −(s1 + sign(s1)·√disc)/2
    q = -0.5 * (s1 + torch.where(s1 >= 0, sq, -sq))
    tiny = 1e-300
    r1 = torch.where(s2.abs() > tiny, q / torch.where(s2.abs() > tiny, s2, torch.ones_like(s2)), inf)
    r2 = torch.where(q.abs() > tiny, s0 / torch.where(q.abs() > tiny, q, torch.ones_like(q)), inf)
    real = disc >= 0
    r1 = torch.where(real & (r1 > 0), r1, inf)
    r2 = torch.where(real & (r2 > 0), r2, inf)
    return float(torch.minimum(r1, r2).min())


class NewtonPolish:
    """Projected-Newton steps on the delivered vertex map of a pair (see the module's docstring).

    ``src``, ``tgt``: the pair's fitted maps with prepared surfaces; ``Q_cut``: (#V_cut, 2) images in Ω_T of
    the source's cut-mesh vertices (the vertex stage's end); ``P``: (K, 2) keypoint pre-images in Ω_S.
    """

    def __init__(self, src, tgt, Q_cut: np.ndarray, P: np.ndarray, *, hold_cut: bool = True):
        import torch

        from neuralatlas.maps.refine import target_vertex_normals

        ss, ts = src.surface, tgt.surface
        self.ss, self.ts = ss, ts
        Vu, self.Fu = uncut_mesh(ss)
        n_u = len(Vu)
        first = np.full(n_u, -1, dtype=np.int64)
        rev = np.arange(ss.J.shape[0])[::-1]
        first[ss.J[rev]] = rev                 # each uncut vertex's first cut copy, as the delivered map sends it
        self.first, self.Vu = first, Vu
        self.Vs, self.Ft = torch.as_tensor(Vu), torch.as_tensor(self.Fu, dtype=torch.long)
        e1, e2 = Vu[self.Fu[:, 1]] - Vu[self.Fu[:, 0]], Vu[self.Fu[:, 2]] - Vu[self.Fu[:, 0]]
        A2 = np.linalg.norm(np.cross(e1, e2), axis=1)
        l1 = np.linalg.norm(e1, axis=1)
        self.w = torch.as_tensor(A2 / A2.sum())
        self.frame = [torch.as_tensor(a) for a in (l1, (e1 * e2).sum(1) / l1, A2 / l1)]
        self.Nt = torch.as_tensor(target_vertex_normals(ts))
        self.FtT = torch.as_tensor(ts.F, dtype=torch.long)
        self.Jt = torch.as_tensor(ts.surface_jacobians)
        self.Vt0, self.Ut0 = torch.as_tensor(ts.V[ts.F[:, 0]]), torch.as_tensor(ts.UV[ts.F[:, 0]])
        self.Y0 = torch.as_tensor(np.asarray(Q_cut)[first], dtype=torch.float64)
        held = np.zeros(n_u, dtype=bool)
        held[ss.J[ss.boundary]] = hold_cut
        if len(P):
            fP, _ = ss.locate_uv(np.asarray(P, dtype=np.float64), snap=True)
            held[ss.J[ss.F[fP]].ravel()] = True
        self.held = held

    def locate(self, Y):
        """(target face (#V,), barycentrics (#V, 3)) of each image Y (#V, 2), clamped to the disk; not differentiable."""
        import torch

        q = Y.detach()
        r = q.norm(dim=1)
        ft, bt = self.ts.locate_uv(torch.where((r > 1.0)[:, None], q / r.clamp_min(1e-12)[:, None], q).numpy(), snap=True)
        return torch.as_tensor(ft), torch.as_tensor(bt)

    def _on_target(self, Y, loc=None):
        """(target face, Y clamped to the disk, X = f_T(Y), interpolated normals N) of each image; ``loc``: Y's
        :meth:`locate`, when the caller has it already."""
        import torch

        r = Y.norm(dim=1)
        Yc = torch.where((r > 1.0)[:, None], Y / r.clamp_min(1e-12)[:, None], Y)
        ft, bt = self.locate(Y) if loc is None else loc
        X = self.Vt0[ft] + (self.Jt[ft] @ (Yc - self.Ut0[ft]).unsqueeze(-1)).squeeze(-1)
        return ft, Yc, X, (bt[:, :, None] * self.Nt[self.FtT[ft]]).sum(1)

    def energy(self, Y, loc=None):
        """(E, folded area share, per-face signed area ratio) of the vertex map with images Y (#V, 2)."""
        from neuralatlas.metrics.inter_surface import vertex_map_face_energy

        _, _, X, N = self._on_target(Y, loc)
        D, ratio, _ = vertex_map_face_energy(self.Vs, self.Ft, X, normals=N[self.Ft].sum(1), eps=1e-10)
        return (self.w * D.clamp(max=1e6)).sum(), float((self.w * (ratio < 0)).sum()), ratio

    def free_dofs(self, Y, loc=None) -> np.ndarray:
        """Indices into Y.reshape(-1) of the coordinates that move this step (not held, not on a fragile face)."""
        import torch

        with torch.no_grad():
            _, _, X, N = self._on_target(Y, loc)
            F = self.Ft
            n = torch.linalg.cross(X[F[:, 1]] - X[F[:, 0]], X[F[:, 2]] - X[F[:, 0]])
            Nf = N[F].sum(1)
            cos = (n * Nf).sum(1) / (n.norm(dim=1) * Nf.norm(dim=1)).clamp_min(1e-300)
        free = ~self.held
        fragile = (cos < COS_MIN).numpy()
        free[self.Fu[fragile].ravel()] = False
        self.fragile_faces = int(fragile.sum())
        return np.flatnonzero(np.repeat(free, 2))

    def _linearised(self, Y, loc=None):
        """Per face: (y (F, 3, 2), Jt (F, 3, 3, 2), c (F, 3, 3), X (#V, 3)) of the images linearised on their faces."""
        ft, Yc, X, _ = self._on_target(Y, loc)
        J = self.Jt[ft]
        c = self.Vt0[ft] - (J @ self.Ut0[ft].unsqueeze(-1)).squeeze(-1)
        return Yc[self.Ft], J[self.Ft], c[self.Ft], X

    def step(self, Y):
        """One damped projected-Newton step from Y; returns (Y', E', α) (α = 0: the line search failed)."""
        import scipy.sparse as sp
        import scipy.sparse.linalg as spla
        import torch

        loc = self.locate(Y)                      # where Y lies on the target: once for the step's three uses
        dof = self.free_dofs(Y, loc)
        Yg = Y.clone().requires_grad_(True)
        E, folded, _ = self.energy(Yg, loc)
        g = torch.autograd.grad(E, Yg)[0].reshape(-1).numpy()[dof]
        y, J, c, X = self._linearised(Y.detach(), loc)
        Hf = face_hessians(y, J, c, *self.frame) * self.w[:, None, None]
        idx = (2 * self.Ft[:, :, None] + torch.arange(2)).reshape(-1, 6)
        rows = idx[:, :, None].expand(-1, 6, 6).reshape(-1).numpy()
        cols = idx[:, None, :].expand(-1, 6, 6).reshape(-1).numpy()
        n = 2 * Y.shape[0]
        H = sp.csr_matrix((Hf.reshape(-1).numpy(), (rows, cols)), shape=(n, n))[dof][:, dof]
        H = H + sp.identity(len(dof)) * (1e-6 * float(H.diagonal().mean()) + 1e-12)
        d = spla.spsolve(H.tocsc(), -g)
        # an image on ∂Ω_T whose step points out of the disk is held for this step (active set), and the rest re-solved
        r = Y.norm(dim=1).numpy()
        on = np.flatnonzero(r > 1 - 1e-7)
        if len(on):
            full = np.zeros(n)
            full[dof] = d
            out = on[(full.reshape(-1, 2)[on] * Y.numpy()[on]).sum(1) > 0]
            if len(out):
                keep = ~np.isin(dof // 2, out)
                H, g, dof = H[keep][:, keep], g[keep], dof[keep]
                d = spla.spsolve(H.tocsc(), -g)
        full = np.zeros(n)
        full[dof] = d
        D = torch.as_tensor(full.reshape(-1, 2))
        # which 2D triangles stand for their 3D images: 2D area × the target's area factor ≈ the 3D area
        a3 = torch.linalg.cross(X[self.Ft[:, 1]] - X[self.Ft[:, 0]], X[self.Ft[:, 2]] - X[self.Ft[:, 0]]).norm(dim=1)
        e1, e2 = y[:, 1] - y[:, 0], y[:, 2] - y[:, 0]
        a2 = (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).abs()
        k = torch.linalg.det(J[:, 0].transpose(1, 2) @ J[:, 0]).clamp_min(0.0).sqrt()
        q = a2 * k / a3.clamp_min(1e-300)
        alpha = min(1.0, 0.8 * flip_free_step(Y[self.Ft], D[self.Ft], mask=(q > 0.5) & (q < 2.0)))
        E0, slope = float(E.detach()), float(g @ d)
        for _ in range(30):
            Yn = Y + alpha * D
            rn = Yn.norm(dim=1)
            Yn = torch.where((rn > 1)[:, None], Yn / rn.clamp_min(1e-300)[:, None], Yn)
            with torch.no_grad():
                En, fn, _ = self.energy(Yn)
            if float(En) <= E0 + 1e-4 * alpha * slope and fn <= folded + 1e-12:
                return Yn, float(En), alpha
            alpha *= 0.5
        return Y, E0, 0.0

    def run(self, seconds: float, *, max_steps: int = 10000):
        """Steps for ``seconds`` (or until a line search fails); returns (Y, log)."""
        t0 = time.perf_counter()
        Y = self.Y0
        E0 = float(self.energy(Y)[0])
        steps, E, alpha = 0, E0, None
        while steps < max_steps and time.perf_counter() - t0 < seconds:
            Y, E, alpha = self.step(Y)
            steps += 1
            if alpha == 0.0:
                break
        stopped = "line search" if alpha == 0.0 else ("steps" if steps >= max_steps else "time")
        return Y, {"energy_before": E0, "energy_after": E, "steps": steps, "stopped": stopped,
                   "seconds": round(time.perf_counter() - t0, 2), "fragile_faces": getattr(self, "fragile_faces", None)}

    def figures(self, Y) -> dict:
        """The delivered vertex map's figures (:func:`~neuralatlas.metrics.vertex_map_distortion`) at images Y."""
        from neuralatlas.maps.refine import target_vertex_normals
        from neuralatlas.metrics import vertex_map_distortion

        ts = self.ts
        q = Y.detach().numpy()
        r = np.linalg.norm(q, axis=1)
        q = np.where((r > 1)[:, None], q / np.maximum(r, 1e-300)[:, None], q) * (1 - 1e-9)
        f, b = ts.locate_uv(q, snap=True)
        N = np.einsum("nk,nkd->nd", b, target_vertex_normals(ts)[ts.F[f]])
        m = vertex_map_distortion(self.Vu, self.Fu, ts.points_of_uv(q), V_tgt=ts.V, F_tgt=ts.F, N_img=N)
        return {k: m[k] for k in ("sd_mean", "sd_median", "sd_p99", "flipped_area", "collapsed_area")}


def patch_vertex_stage(seconds: float, log: dict, *, hold_cut: bool = True, both: bool = False) -> dict:
    """Polish the vertex stage's result for ``seconds`` (after the stage, outside its budget); fills ``log``.

    With ``hold_cut`` False the source's cut moves too; only the first copy of a cut vertex is set (the one the
    delivered vertex map sends), so the dense map H opens along the cut: a probe of the vertex map alone. With
    ``both``, the cut held and then free, each from the same stage end (``polish`` and ``polish_free`` in the
    log); the held one is written back, so the cell's metrics are of that one. ``after_delivered`` is the
    figures of the map as written back (H's float32 offsets), ``after`` those of the polish's float64 images.
    """
    import torch

    import neuralatlas.maps.refine as refine

    real = refine.refine_vertex_map

    def polished(src, tgt, Qc, P, hold):
        pol = NewtonPolish(src, tgt, Qc, P, hold_cut=hold)
        before = pol.figures(pol.Y0)
        Y, run = pol.run(seconds)
        return pol, Y, {**run, "before": before, "after": pol.figures(Y), "held_share": float(pol.held.mean())}

    def refine_vertex_map(base, src, tgt, P, Q, cfg, **kw):
        H, info = real(base, src, tgt, P, Q, cfg, **kw)
        ss = src.surface
        uv = torch.as_tensor(ss.UV, dtype=torch.float32)
        with torch.no_grad():
            B = H.base(uv).double()
            Qc = (B + H.dQ.double()).numpy()
        pol, Y, entry = polished(src, tgt, Qc, P, hold_cut or both)
        if both:
            log["polish_free"] = polished(src, tgt, Qc, P, False)[2]
        moved = ~pol.held                      # with the cut held, only single-copy vertices move
        Qc[pol.first[moved]] = Y.numpy()[moved]
        with torch.no_grad():
            H.dQ.copy_(torch.as_tensor(Qc) - B)
            written = (H.base(uv).double() + H.dQ.double())[torch.as_tensor(pol.first)]
        log["polish"] = {**entry, "after_delivered": pol.figures(written)}
        return H, info

    refine.refine_vertex_map = refine_vertex_map
    return log


def main(argv=None) -> int:
    ap = trial_parser(__doc__)
    ap.add_argument("--seconds", type=float, default=60.0, help="polish time after the cell's vertex stage")
    ap.add_argument("--free-cut", action="store_true",
                    help="move the source's cut too (its first copies only: a probe of the vertex map alone)")
    ap.add_argument("--both", action="store_true", help="the cut held, then free, from the same stage end")
    a = ap.parse_args(argv)
    rec = trial_cell(a.pair, "fast", a.budget, out=a.out,
                     fields={"polish_seconds": a.seconds, "free_cut": a.free_cut, "both": a.both},
                     patch=lambda src, tgt: patch_vertex_stage(a.seconds, {}, hold_cut=not a.free_cut, both=a.both),
                     code_paths=["benchmarks/map_newton_polish.py"],
                     trial=f"benchmarks/map_newton_polish.py (issue 14): the fast cell, then projected Newton on the "
                           f"vertex map for {a.seconds:g} s after its budget"
                           f"{', cut held, then free from the same end' if a.both else ', cut free' if a.free_cut else ''}; {a.note}")
    m, p = rec["metrics"], rec.get("polish", {})
    print(json.dumps({"pair": a.pair, "vm_sd_mean": m.get("vm_sd_mean"), "vm_sd_median": m.get("vm_sd_median"),
                      "flipped": m.get("vm_flipped_area"), "heldout": m.get("heldout_keypoint_error_rel"),
                      "polish": p, "polish_free": rec.get("polish_free")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
