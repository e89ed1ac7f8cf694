"""Probe (issue 14, not in the package): the vertex stage started from an area-balanced map of the two disks.

    .venv/bin/python benchmarks/map_authalic_start.py PAIR --gamma 1.0 [--budget 300] [--auto] [--note TEXT]
    .venv/bin/python benchmarks/map_authalic_start.py PAIR --baseline        # the table's cell, same fits

On cow → spot the delivered map leaves the cow's tail end in 1.6 % of the map's image area where it holds
3.3 % of the cow (``benchmarks/map_area_floor.py``), and neither a global solver (SLIM) nor smoothed steps
moved it: the vertex stage ends where its start leads it. This probe gives it another start. Each disk is
made *area-balanced* first (:func:`balanced_uv`): the disk's interior vertices move, its boundary fixed
and no face flipped, until each face's share of the disk's area is near its target share t_f ∝ a_f^γ b_f^(1−γ)
(a_f its share of the surface's area, b_f of the disk's at the start; γ = 1 is an authalic disk), by L-BFGS
on Σ t_f log²(share_f / t_f) plus a small symmetric Dirichlet of the disk's own change. The start is then (:class:`BalancedStart`)

    H₀(p) = B_T⁻¹( R · B_S(p) ),

B_S, B_T the piecewise-linear maps of the two disks onto their balanced versions and R the rotation of
the MLP stage: at γ = 1 a map whose area ratio is about 1 everywhere, so the tail starts with as much of
spot as it has of the cow. With ``--auto`` the stage picks the start with the least objective among
the MLP map, the proxy and this one (as ``refine_start="auto"`` does with the first two); by default
the stage is given this start alone. Everything else is the table's ``fast`` cell
(:func:`benchmarks.map_benchmark.run_cell`, its cached fits, keypoints, budget and evaluation outside
the clock), the package patched in this process only. One record is appended to
``benchmarks/results/map_trials.jsonl`` (commit, code tree, machine, load before and after, how
balanced each disk got).
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from benchmarks.map_preset_trial import trial_cell, trial_parser  # noqa: E402


def signed_areas(UV: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(#F,) signed areas of the uv triangles UV[F] (positive counter-clockwise)."""
    e1, e2 = UV[F[:, 1]] - UV[F[:, 0]], UV[F[:, 2]] - UV[F[:, 0]]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def balanced_uv(V: np.ndarray, F: np.ndarray, UV: np.ndarray, boundary: np.ndarray, *, gamma: float = 1.0,
                mu: float = 0.01, rounds: int = 25) -> tuple[np.ndarray, dict]:
    """UV moved (boundary fixed, no face flipped) towards face area shares t_f ∝ a_f^γ b_f^(1−γ).

    ``V`` (#V, 3), ``F`` (#F, 3), ``UV`` (#V, 2) a bijective disk parameterisation (counter-clockwise faces),
    ``boundary`` the vertex ids that stay. The interior vertices minimise, by L-BFGS (``rounds`` steps of at
    most 20 iterations each, strong-Wolfe line search; a point the search evaluates with a flipped face
    counts as an infinite energy, so no flipped state is accepted where the search looked),

        E(X) = Σ_f t_f log²(s_f / t_f) + μ Σ_f t_f SD(UV_f → X_f),

    s_f the face's share of the disk's area at X, SD the symmetric Dirichlet of the affine map from the face
    in ``UV`` to the face in X (it keeps the triangles from degenerating while their areas move). Returns
    (X (#V, 2), info) with the median and the 99th percentile of |log(s_f / t_f)| before and after.
    """
    import torch

    F = np.asarray(F, dtype=np.int64)
    e1, e2 = V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
    a = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    a = np.maximum(a / a.sum(), 1e-12)    # a degenerate surface face still asks for some area (log t finite)
    X0 = np.asarray(UV, dtype=np.float64)
    b0 = signed_areas(X0, F)
    if (b0 <= 0).any():
        raise ValueError("balanced_uv wants a parameterisation without flipped faces")
    b0 = b0 / b0.sum()
    t = a ** gamma * b0 ** (1.0 - gamma)
    t = t / t.sum()
    fixed = np.zeros(len(X0), dtype=bool)
    fixed[np.asarray(boundary, dtype=np.int64)] = True
    inner = torch.as_tensor(np.flatnonzero(~fixed))
    Xt, Ft, tt = torch.as_tensor(X0), torch.as_tensor(F), torch.as_tensor(t)
    T0 = Xt[Ft]
    E0inv = torch.linalg.inv(torch.stack([T0[:, 1] - T0[:, 0], T0[:, 2] - T0[:, 0]], 2))
    z = torch.zeros(len(inner), 2, dtype=torch.float64, requires_grad=True)

    def positions():
        X = Xt.clone()
        X[inner] = Xt[inner] + z
        return X

    def energy():
        T = positions()[Ft]
        E = torch.stack([T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]], 2)
        det = E[:, 0, 0] * E[:, 1, 1] - E[:, 0, 1] * E[:, 1, 0]
        if bool((det <= 0).any()):
            return None
        share = det / det.sum()
        J = E @ E0inv
        fro = (J ** 2).sum((1, 2))
        sd = fro + fro / torch.linalg.det(J) ** 2
        return (tt * torch.log(share / tt) ** 2).sum() + mu * (tt * sd).sum()

    opt = torch.optim.LBFGS([z], lr=1.0, max_iter=20, history_size=20, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        en = energy()
        if en is None:
            return torch.tensor(1e30, dtype=torch.float64)
        en.backward()
        return en

    def err(X):
        s_ = signed_areas(X, F)
        return np.abs(np.log(np.maximum(s_, 1e-300) / s_.sum() / t))

    e = err(X0)
    info = {"gamma": gamma, "mu": mu, "median_before": round(float(np.median(e)), 4),
            "p99_before": round(float(np.percentile(e, 99)), 4)}
    for _ in range(rounds):
        opt.step(closure)
    X = positions().detach().numpy()
    if not np.isfinite(X).all() or (signed_areas(X, F) <= 0).any():  # a face flipped between the points searched
        raise RuntimeError("balanced_uv flipped a face or diverged")
    e = err(X)
    info.update({"median_after": round(float(np.median(e)), 4), "p99_after": round(float(np.percentile(e, 99)), 4)})
    return X, info


class _Chart:
    """Point location in a planar triangulation (X (#V, 2), F): face and barycentric coordinates of points."""

    def __init__(self, X: np.ndarray, F: np.ndarray):
        import matplotlib.tri as mtri
        from scipy.spatial import cKDTree

        self.X, self.F = X, np.asarray(F, dtype=np.int64)
        self.find = mtri.TrapezoidMapTriFinder(mtri.Triangulation(X[:, 0], X[:, 1], self.F))
        self.tree = cKDTree(X[self.F].mean(axis=1))

    def locate(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f = np.asarray(self.find(p[:, 0], p[:, 1]), dtype=np.int64)
        out = f < 0
        if out.any():                                    # outside (the boundary's chords): the face of the nearest centroid
            f[out] = self.tree.query(p[out], k=1)[1]
        T = self.X[self.F[f]]                            # (N, 3, 2)
        E = np.stack([T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]], axis=2)
        lam = np.linalg.solve(E, (p - T[:, 0])[..., None])[..., 0]
        b = np.c_[1.0 - lam.sum(1), lam]
        if out.any():
            b[out] = np.clip(b[out], 0.0, None)
            b[out] /= b[out].sum(1, keepdims=True)
        return f, b


class BalancedStart:
    """H₀(p) = B_T⁻¹(R B_S(p)) (see the module docstring) on numpy points (N, 2); :func:`as_module` wraps it
    as the torch module the vertex stage takes. ``Xs``, ``Xt``: the balanced uv of the source's and the
    target's cut-mesh vertices (#Vs, 2), (#Vt, 2); ``R`` (2, 2) applied as ``y @ R.T``, as the MLP stage does."""

    def __init__(self, ss, ts, R: np.ndarray, Xs: np.ndarray, Xt: np.ndarray):
        self.ss, self.ts, self.R, self.Xs = ss, ts, np.asarray(R, dtype=np.float64), Xs
        self.chart_t = _Chart(Xt, ts.F)

    def __call__(self, p: np.ndarray) -> np.ndarray:
        f, b = self.ss.locate_uv(np.asarray(p, dtype=np.float64), snap=True)
        y = (b[:, :, None] * self.Xs[self.ss.F[f]]).sum(1) @ self.R.T
        g, c = self.chart_t.locate(y)
        return (c[:, :, None] * self.ts.UV[self.ts.F[g]]).sum(1)


def as_module(start: BalancedStart, base):
    """A torch module with the interface the vertex stage and the evaluation use (``forward``,
    ``forward_with_jacobian`` by central differences, ``h`` and ``R`` of ``base``)."""
    import torch

    class Start(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.base = base

        @property
        def h(self):
            return self.base.h

        @property
        def R(self):
            return self.base.R

        def forward(self, p):
            return torch.as_tensor(start(p.detach().double().cpu().numpy()), dtype=p.dtype)

        def forward_with_jacobian(self, p):
            q = p.detach().double().cpu().numpy()
            d = 1e-6
            cols = [(start(q + d * e) - start(q - d * e)) / (2 * d) for e in (np.array([1.0, 0]), np.array([0, 1.0]))]
            J = np.stack(cols, axis=2)
            return torch.as_tensor(start(q), dtype=p.dtype), torch.as_tensor(J, dtype=p.dtype)

    return Start()


def patch_vertex_stage(gamma: float, auto: bool, log: dict) -> dict:
    """Make the vertex stage start from the balanced map (or add it to the candidates with ``auto``); returns
    ``log``, which the stage fills (how balanced each disk got, the seconds it took)."""
    import neuralatlas.maps.refine as refine

    real = refine.refine_vertex_map

    def refine_vertex_map(base, src, tgt, P, Q, cfg, *, alternatives=(), name="mlp", **kw):
        t0 = time.perf_counter()
        ss, ts = src.surface, tgt.surface
        Xs, li_s = balanced_uv(ss.V, ss.F, ss.UV, ss.boundary, gamma=gamma)
        Xt, li_t = balanced_uv(ts.V, ts.F, ts.UV, ts.boundary, gamma=gamma)
        R = base.R.detach().double().numpy()
        m = as_module(BalancedStart(ss, ts, R, Xs, Xt), base)
        spent = time.perf_counter() - t0          # the balancing is paid out of the stage's budget
        kw["budget_s"] = max(kw["budget_s"] - spent, 0.0)
        kw["elapsed_s"] = kw.get("elapsed_s", 0.0) + spent
        log.update(balance_src=li_s, balance_tgt=li_t, balance_seconds=round(spent, 2))
        if auto:
            return real(base, src, tgt, P, Q, cfg, alternatives=[*alternatives, ("balanced", m)], name=name, **kw)
        return real(m, src, tgt, P, Q, cfg, alternatives=(), name="balanced", **kw)

    refine.refine_vertex_map = refine_vertex_map
    return log


def main(argv=None) -> int:
    ap = trial_parser(__doc__)
    ap.add_argument("--gamma", type=float, default=1.0)
    ap.add_argument("--auto", action="store_true", help="add the balanced start to the stage's candidates")
    ap.add_argument("--baseline", action="store_true", help="the unchanged cell on the same fits")
    a = ap.parse_args(argv)
    what = "the unchanged cell (baseline)" if a.baseline else f"gamma {a.gamma:g}{', auto' if a.auto else ''}"
    rec = trial_cell(a.pair, "fast", a.budget, out=a.out,
                     fields={} if a.baseline else {"gamma": a.gamma, "auto": a.auto},
                     patch=None if a.baseline else (lambda src, tgt: patch_vertex_stage(a.gamma, a.auto, {})),
                     code_paths=["benchmarks/map_authalic_start.py"],
                     trial=f"benchmarks/map_authalic_start.py (issue 14): vertex stage from an area-balanced start; "
                           f"{what}; {a.note}")
    m = rec["metrics"]
    print(json.dumps({"pair": a.pair, "what": what, "vm_sd_mean": m.get("vm_sd_mean"),
                      "vm_sd_median": m.get("vm_sd_median"), "vm_sd_p99": m.get("vm_sd_p99"),
                      "flipped": m.get("vm_flipped_area"), "heldout": m.get("heldout_keypoint_error_rel"),
                      "start": (m.get("vertex_start") or {}).get("map"),
                      **{k: rec[k] for k in ("balance_src", "balance_tgt", "balance_seconds") if k in rec}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
