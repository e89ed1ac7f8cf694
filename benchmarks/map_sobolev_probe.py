"""Probe (issue 14, not in the package): a vertex stage whose first seconds take smoothed (Sobolev) steps.

    .venv/bin/python benchmarks/map_sobolev_probe.py PAIR --alpha 20 --seconds 60 [--budget 300] [--note TEXT]

The vertex stage of the ``fast`` map moves every vertex of the source's cut mesh by Adam on its own gradient,
each vertex's step in units of its smallest image altitude. Such steps are local: on cow → spot the cow's tail
tube ends at a mean SD of 35 against a tube floor of 16 (``benchmarks/map_area_floor.py``), and the image of
the tail end's cell takes 1.6 % of the map's image area against the 3.3 % it has on the cow, a configuration that only a coordinated move of the
tail and the rump around it would leave. Here, for the first ``--seconds`` of the stage, the gradient of the
stage's variables is replaced by its Sobolev smoothing S g = (I + α L)⁻¹ g (L the combinatorial graph
Laplacian of the source's cut mesh, α in squared edge hops: the gradient is spread over about √α rings) before
Adam's step; after that the stage runs unchanged. What it is and is not: the stage's variables are each
vertex's displacement in units of its smallest image altitude, so the smoothing acts on the gradient in those
units, and Adam then rescales every coordinate on its own: the steps are correlated over the rings, not a
Sobolev gradient step of the energy in Ω_T. The factorisation of I + αL is made inside the smoothing window
and the stage's budget (about a second on the cow), as it was for the records. Everything else is
the table's ``fast`` cell (:func:`benchmarks.map_benchmark.run_cell`, its cached fits, keypoints and
evaluation outside the clock); the package is patched in this process only. One record is appended to
``benchmarks/results/map_trials.jsonl`` (commit, machine, load before and after).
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


def sobolev_smoother(F: np.ndarray, n: int, alpha: float):
    """g (n, k) ↦ (I + α L)⁻¹ g, L the combinatorial Laplacian of the edge graph of F (#F by 3), n vertices."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import splu

    from neuralatlas.geometry.topology import unique_edges

    E = unique_edges(np.asarray(F, dtype=np.int64))[0]
    W = sp.coo_matrix((np.ones(2 * len(E)), (np.r_[E[:, 0], E[:, 1]], np.r_[E[:, 1], E[:, 0]])), shape=(n, n)).tocsr()
    L = sp.diags(np.asarray(W.sum(1)).ravel()) - W
    lu = splu((sp.identity(n) + alpha * L).tocsc())
    return lambda g: lu.solve(np.asarray(g, dtype=np.float64))


def patch_vertex_stage(F: np.ndarray, alpha: float, seconds: float, log: dict) -> dict:
    """Make refine_vertex_map's guard smooth the stage's gradient for its first ``seconds``; returns ``log``,
    which the stage fills (smoothed steps, vertices)."""
    import torch

    import neuralatlas.maps.refine as refine

    Base = refine.StepGuard

    class SmoothingGuard(Base):
        def __init__(self, params, opt, **kw):
            super().__init__(params, opt, **kw)
            self._t0 = time.perf_counter()
            n = params[0].shape[0]
            self._S = sobolev_smoother(F, n, alpha)
            log.update(smoothed_steps=0, vertices=int(n))

        def after_backward(self, step: int) -> None:
            super().after_backward(step)
            if time.perf_counter() - self._t0 > seconds:
                return
            for p in self.params:
                if p.grad is not None:
                    p.grad.copy_(torch.as_tensor(self._S(p.grad.numpy()), dtype=p.grad.dtype))
            log["smoothed_steps"] += 1

    refine.StepGuard = SmoothingGuard
    return log


def main(argv=None) -> int:
    ap = trial_parser(__doc__)
    ap.add_argument("--alpha", type=float, default=20.0)
    ap.add_argument("--seconds", type=float, default=60.0, help="how long (from the vertex stage's start) to smooth")
    a = ap.parse_args(argv)
    rec = trial_cell(a.pair, "fast", a.budget, out=a.out, fields={"alpha": a.alpha, "smooth_seconds": a.seconds},
                     patch=lambda src, tgt: patch_vertex_stage(src.surface.F, a.alpha, a.seconds, {}),
                     log_key="smoothing", code_paths=["benchmarks/map_sobolev_probe.py"],
                     trial=f"benchmarks/map_sobolev_probe.py (issue 14): Sobolev-smoothed vertex-stage steps; {a.note}")
    print(json.dumps({k: rec.get(k) for k in ("pair", "alpha", "smooth_seconds", "iterations", "smoothing", "metrics")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
