"""Benchmark: neural parameterisation (`parametrize`, iso, free boundary) against libigl SLIM free boundary.

    .venv/bin/python benchmarks/param_benchmark.py [--fit-budget 30] [--budget 120]

On spot, cow, woody and homer (../shared/data/meshes): prepare, fit (fast),
then parametrize; SLIM free boundary (100 iterations) and the prepared input map
(SLIM with the circle boundary) are measured on the same mesh in the same run.
Writes benchmarks/results/param.json and param.md.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

HERE = Path(__file__).resolve().parent
DATA = HERE.parent.parent / "shared" / "data" / "meshes"


def main() -> None:
    import neuralatlas as na
    from neuralatlas.maps import fit_surface_map, preset
    from neuralatlas.maps.parametrize import ParametrizeConfig, parametrize

    ap = argparse.ArgumentParser()
    ap.add_argument("--meshes", nargs="+", default=["spot", "cow", "woody", "homer"])
    ap.add_argument("--fit-budget", type=float, default=30.0)
    ap.add_argument("--budget", type=float, default=120.0)
    a = ap.parse_args()
    rows = []
    for name in a.meshes:
        surf = na.prepare(DATA / f"{name}.obj")
        phi = fit_surface_map(surf, preset("fast", budget_s=a.fit_budget))
        res = parametrize(phi, ParametrizeConfig(budget_s=a.budget))
        rows.append({"mesh": name, "faces": int(surf.F.shape[0]), **res.meta["metrics"]})
    head = ("| mesh | faces | ours D_iso median / mean | SLIM free median / mean | input median / mean | ours / SLIM mean "
            "| flips ours / SLIM / input | ours s (its) | SLIM s |")
    lines = [head, "|" + "|".join(["---"] * (head.count("|") - 1)) + "|"]
    for r in rows:
        s, i = r["slim_free"], r["input"]
        lines.append(f"| {r['mesh']} | {r['faces']} | {r['d_iso_median']:.3f} / {r['d_iso_mean']:.3f} "
                     f"| {s['d_iso_median']:.3f} / {s['d_iso_mean']:.3f} | {i['d_iso_median']:.3f} / {i['d_iso_mean']:.3f} "
                     f"| {r['d_iso_mean'] / s['d_iso_mean']:.3f} | {r['flipped_triangles']} / {s['flipped_triangles']} / "
                     f"{i['flipped_triangles']} | {r['seconds']:.0f} ({r['iterations']}) | {s['seconds']:.1f} |")
    table = "\n".join(lines)
    print(table)
    (HERE / "results").mkdir(exist_ok=True)
    (HERE / "results" / "param.json").write_text(json.dumps(rows, indent=1))
    (HERE / "results" / "param.md").write_text(table + "\n")


if __name__ == "__main__":
    main()
