"""Benchmark: neural parameterisation (`parametrize`, iso, free boundary) against libigl SLIM free boundary.

    python -m benchmarks run param      # = python benchmarks/param_benchmark.py [--fit-budget 30] [--budget 120]

On spot, cow, woody and homer (../shared/data/meshes): prepare, fit φ (fast, the
shared input of both methods), then ours optimises h for ``--budget`` training
seconds and SLIM free boundary (from the same prepared map) runs for the same
wall-clock, or until it converges (mean D_iso changes by less than 1e-9
relatively over 10 iterations), whichever is first; evaluation is outside both
clocks. SLIM at its library default of 100 iterations is recorded beside it.
One cell per mesh in results/param.cells.jsonl; writes param.json and param.md.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.common import DATA, Benchmark  # noqa: E402

CODE_PATHS = ["benchmarks/param_benchmark.py", "src/neuralatlas/maps/parametrize.py",
              "src/neuralatlas/maps/planar.py", "src/neuralatlas/maps/schedule.py",
              "src/neuralatlas/geometry/parameterize.py"]
CAPTION = ("Neural parameterisation (`parametrize`, iso energy, free boundary) against libigl SLIM (free boundary) "
           "from the same prepared map. One budget rule: ours trains for the budget; SLIM runs for the same "
           "wall-clock or until converged (mean D_iso changes < 1e-9 relatively over 10 iterations), whichever "
           "comes first (*SLIM s* is what it used). Both on a φ fitted for 30 s (fast preset, shared input). "
           "D_iso = |J|²_F + |J⁻¹|²_F per triangle, area-weighted over the mesh (4 at an isometry).")


def slim_for(V, F, UV0, seconds: float, *, tol: float = 1e-9, window: int = 10) -> tuple:
    """libigl SLIM free boundary for ``seconds`` of solving (flip-free iterates only) or until converged."""
    import igl
    import numpy as np

    from neuralatlas.geometry.parameterize import flipped_triangles
    from neuralatlas.maps.parametrize import mesh_uv_metrics

    data = igl.slim_precompute(np.asfortranarray(V, dtype=np.float64), np.asfortranarray(F, dtype=np.int32),
                               np.asfortranarray(UV0, dtype=np.float64), igl.SYMMETRIC_DIRICHLET,
                               np.zeros(0, dtype=np.int32), np.zeros((0, 2)), 1e10)
    best, its, solve_s, hist, reason = UV0.copy(), 0, 0.0, [], "budget"
    while solve_s < seconds:
        t = time.perf_counter()
        cand = np.asarray(igl.slim_solve(data, 1), dtype=np.float64)[:, :2].copy()
        solve_s += time.perf_counter() - t
        if not np.isfinite(cand).all() or flipped_triangles(F, cand).size:
            reason = "flip"
            break
        best, its = cand, its + 1
        hist.append(mesh_uv_metrics(V, F, best)["d_iso_mean"])        # off the clock
        if len(hist) > window and abs(hist[-1 - window] - hist[-1]) <= tol * abs(hist[-1]):
            reason = "converged"
            break
    return best, its, solve_s, reason


def one(name: str, fit_budget: float, budget: float) -> dict:
    import torch

    import neuralatlas as na
    from neuralatlas.maps import fit_surface_map, preset
    from neuralatlas.maps.parametrize import ParametrizeConfig, mesh_uv_metrics, parametrize

    torch.set_num_threads(1)
    surf = na.prepare(DATA / "meshes" / f"{name}.obj")
    phi = fit_surface_map(surf, preset("fast", budget_s=fit_budget))
    res = parametrize(phi, ParametrizeConfig(budget_s=budget))
    m = res.meta["metrics"]
    UV, its, secs, reason = slim_for(surf.V, surf.F, surf.UV, m["seconds"])
    equal = {**mesh_uv_metrics(surf.V, surf.F, UV), "seconds": round(secs, 3), "iterations": its, "stop": reason}
    return {"mesh": name, "faces": int(surf.F.shape[0]), "budget_s": budget, "fit_budget_s": fit_budget,
            **m, "train_seconds": m["seconds"], "slim_equal_time": equal}


def table(cells: list[dict]) -> str:
    head = ("| mesh | faces | ours D_iso median / mean | SLIM median / mean | input median / mean | ours / SLIM mean "
            "| flips ours / SLIM / input | ours train s (its) | SLIM s (its, stop) | SLIM 100 its: mean (s) |")
    lines = [head, "|" + "|".join(["---"] * (head.count("|") - 1)) + "|"]
    for c in cells:
        r = c["row"]
        s, i, s100 = r["slim_equal_time"], r["input"], r["slim_free"]
        lines.append(f"| {r['mesh']} | {r['faces']} | {r['d_iso_median']:.3f} / {r['d_iso_mean']:.3f} "
                     f"| {s['d_iso_median']:.3f} / {s['d_iso_mean']:.3f} | {i['d_iso_median']:.3f} / {i['d_iso_mean']:.3f} "
                     f"| {r['d_iso_mean'] / s['d_iso_mean']:.3f} | {r['flipped_triangles']} / {s['flipped_triangles']} / "
                     f"{i['flipped_triangles']} | {r['train_seconds']:.0f} ({r['iterations']}) "
                     f"| {s['seconds']:.1f} ({s['iterations']}, {s['stop']}) "
                     f"| {s100['d_iso_mean']:.3f} ({s100['seconds']:.1f}) |")
    return "\n".join(lines)


def run(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="param_benchmark")
    ap.add_argument("--meshes", nargs="+", default=["woody", "spot", "cow", "homer"])
    ap.add_argument("--fit-budget", type=float, default=30.0)
    ap.add_argument("--budget", type=float, default=120.0)
    ap.add_argument("--fresh", action="store_true")
    a = ap.parse_args(argv)
    bench = Benchmark("param", code_paths=CODE_PATHS, caption=CAPTION, fresh=a.fresh,
                      command="python benchmarks/param_benchmark.py " + " ".join(sys.argv[1:]))
    for name in a.meshes:
        bench.cell({"mesh": name, "budget_s": a.budget, "fit_budget_s": a.fit_budget},
                   lambda: one(name, a.fit_budget, a.budget))
    print(bench.render(table))


if __name__ == "__main__":
    run()
