"""Benchmark: cycle-consistent collections of the SHREC'07 teddy_1..4 and ant_1..4 (issue 5).

    python -m benchmarks run collection   # = python benchmarks/collection_benchmark.py [--budget 240] [--fit-budget 30]
                                          #   [--baseline-budget S] [--samples 50000] [--collections teddy ant]

Every shape is cut through the same ordered keypoints (closed shapes; the cut
keypoints land at equal angles on every disk), fit with the fast preset, and
the collection is optimised with the remaining constraint keypoints; every other
SHREC keypoint is held out and only measured, for all k(k−1) ordered pairs.

* teddy: cut through rows 22, 7, 12, 13, 9, 23 (ear, hand, foot, foot, hand, ear),
  constraints 0, 15, 16, 21 (as the pair benchmark).
* ant: cut through the nine extremities in order around the body, rows 0, 2, 4, 6,
  20, 8, 10, 12, 14 (right antenna, right front/middle/hind leg tips, abdomen tip,
  left hind/middle/front leg tips, left antenna), constraints 16, 18, 3, 9 (head,
  thorax, right front hip, left hind hip). With all extremities on the cut no limb
  can fall on different sides of it on two ants; ``inconsistent_keypoints`` warnings
  are recorded (none expected).

Baselines side by side: the k(k−1) independent pairwise maps (``map_surfaces``, each
given ``--baseline-budget`` seconds, default the collection budget split over the
pairs, i.e. the same total time) composed around every triangle i → j → l → i, and the
proxy maps (one rotation per pair). The cost table times optimisation steps for
k = 2, 3, 4 teddies with all pairs of ``shapes_per_step`` = 4 shapes and with 2.
One budget rule: the collection trains for ``--budget`` seconds and the 12 pairwise maps
for the same total (``--budget`` / 12 each); the proxy has no training. The per-shape fits
(``--fit-budget`` each) are the shared input of all three. Evaluation is outside every clock.
One cell per collection (teddy's includes the cost table) in results/collection.cells.jsonl;
writes collection.json, collection.md and collection_<name>.png.
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import sys

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from benchmarks.common import DATA as _DATA, Benchmark  # noqa: E402

DATA = _DATA / "shrec07"
CODE_PATHS = ["benchmarks/collection_benchmark.py", "src/neuralatlas/maps/collection.py",
              "src/neuralatlas/maps/collection_metrics.py", "src/neuralatlas/maps/domain_inverse.py",
              "src/neuralatlas/viz/collection_sections.py", "src/neuralatlas/maps/pair.py", "src/neuralatlas/maps/surface_to_surface.py",
              "src/neuralatlas/maps/schedule.py"]
SETS = {
    "teddy": {"cut": [22, 7, 12, 13, 9, 23], "constraints": [0, 15, 16, 21]},
    "ant": {"cut": [0, 2, 4, 6, 20, 8, 10, 12, 14], "constraints": [16, 18, 3, 9]},
}


def _subset(vts: Path, rows: list[int], out: Path) -> Path:
    lines = vts.read_text().splitlines()
    out.write_text("\n".join(lines[i] for i in rows) + "\n")
    return out


def run_set(name: str, a, tmp: Path) -> tuple[dict, list]:
    import neuralatlas as na
    from neuralatlas.io.keypoints import read_keypoints
    from neuralatlas.maps import fit_surface_map, preset
    from neuralatlas.maps.collection import collection_preset, map_collection
    from neuralatlas.viz.collection_sections import render_collection

    spec = SETS[name]
    shapes = [f"{name}_{i}" for i in range(1, 5)]
    n_kp = len((DATA / f"{shapes[0]}.vts").read_text().splitlines())
    held = [i for i in range(n_kp) if i not in spec["cut"] + spec["constraints"]]
    maps, kps, hos = [], [], []
    t0 = time.perf_counter()
    for s in shapes:
        vts = DATA / f"{s}.vts"
        surf = na.prepare(DATA / f"{s}.obj", cut_through=_subset(vts, spec["cut"], tmp / f"{s}_cut.vts"))
        maps.append(fit_surface_map(surf, preset("fast", budget_s=a.fit_budget)))
        kps.append(read_keypoints(_subset(vts, spec["cut"] + spec["constraints"], tmp / f"{s}_kp.vts")))
        hos.append(read_keypoints(_subset(vts, held, tmp / f"{s}_held.vts")))
    fit_s = time.perf_counter() - t0
    load_before = os.getloadavg()
    col = map_collection(maps, kps, collection_preset("fast", budget_s=a.budget), heldout=hos, baseline="pairwise",
                         baseline_budget_s=a.baseline_budget, names=shapes, samples=a.samples)
    load_after = os.getloadavg()
    png = render_collection(col, HERE / "results" / f"collection_{name}.png")
    m = col.meta["metrics"]
    return {"collection": name, "shapes": shapes, "cut": spec["cut"], "constraints": spec["constraints"],
            "heldout": held, "fit_budget_s": a.fit_budget, "fit_seconds": round(fit_s, 1), "budget_s": a.budget,
            "warnings": col.meta["warnings"], "metrics": m, "png": str(png.relative_to(HERE.parent)),
            "load_average": [list(load_before), list(load_after)]}, maps


def cost_table(maps, steps: int) -> list[dict]:
    """Seconds per step for k = 2, 3, 4 shapes (all pairs of ≤ 4 shapes per step, and 2 shapes per step)."""
    from neuralatlas.maps.collection import collection_preset, optimize_collection

    rows = []
    for k in (2, 3, 4):
        for sps in sorted({min(k, 4), 2}, reverse=True):
            P = [m.surface.UV[:0] for m in maps[:k]]  # no keypoints: the cost of D, B, G only
            la = os.getloadavg()
            _, _, info = optimize_collection(maps[:k], P, 0, collection_preset("fast", steps=steps,
                                                                               shapes_per_step=sps))
            rows.append({"k": k, "shapes_per_step": info["shapes_per_step"], "pairs_per_step": info["pairs_per_step"],
                         "seconds_per_step": round(info["seconds"] / steps, 4), "load_average": la[0]})
    return rows


def _f(v, fmt):
    return "–" if v is None else format(v, fmt)


def table(cells: list[dict]) -> str:
    results = [c["row"] for c in cells]
    lines = ["| collection | maps | train s | D_iso median | D_iso mean | flipped % | outside % | keypoint err "
             "| held-out err | cycle err max | cycle err mean | cycle err max, unclamped |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        m = r["metrics"]
        for label, x in (("ours (collection)", m), ("pairwise, composed", m["baselines"].get("pairwise")),
                         ("proxy (rotations)", m["baselines"]["proxy"])):
            if x is None:
                continue
            secs = x.get("seconds") if label != "proxy (rotations)" else None
            lines.append(f"| {r['collection']} | {label} | {_f(secs, '.0f')} | {_f(x.get('d_iso_median'), '.3f')} | "
                         f"{_f(x.get('d_iso_mean'), '.3f')} | "
                         f"{_f(100 * x['flipped_fraction'] if x.get('flipped_fraction') is not None else None, '.3f')} | "
                         f"{_f(100 * x['outside_fraction'] if x.get('outside_fraction') is not None else None, '.1f')} | "
                         f"{_f(x.get('keypoint_error_rel'), '.4f')} | {_f(x.get('heldout_keypoint_error_rel'), '.4f')} | "
                         f"{_f(x.get('cycle_error_rel_max'), '.2e')} | {_f(x.get('cycle_error_rel_mean'), '.2e')} | "
                         f"{_f(x.get('cycle_error_rel_max_unclamped'), '.2e')} |")
    lines.append("")
    for r in results:
        lines.append(f"{r['collection']}: {r['metrics']['iterations']} steps; pairwise maps "
                     f"{_f(r['metrics']['baselines']['pairwise'].get('budget_s_per_pair'), '.1f')} s each; "
                     f"samples per pair {r.get('samples', '?')}; warnings: {r['warnings'] or 'none'}")
    cost = next((r["cost"] for r in results if r.get("cost")), None)
    if cost:
        lines += ["", "Cost per step (teddies, no keypoints, batch 2048, fixed steps): shapes evaluated per step = "
                  "min(k, shapes_per_step), each φ_i ∘ g_i evaluated once and shared by all pairs that use it.", "",
                  "| k | shapes per step | pairs per step | seconds per step | load average |", "|---|---|---|---|---|"]
        for c in cost:
            lines.append(f"| {c['k']} | {c['shapes_per_step']} | {c['pairs_per_step']} | {c['seconds_per_step']:.3f} | "
                         f"{c['load_average']:.1f} |")
    return "\n".join(lines)


CAPTION = ("Collections of four SHREC'07 shapes (fast preset). One budget rule: the collection trains for the budget "
           "and the 12 independent pairwise maps for the same total (budget / 12 each); the proxy (one rotation per "
           "pair) has no training; every shape's φ is fitted for 30 s first (the shared input). *train s* is the "
           "measured training time. Figures are means over the 12 ordered pairs; cycle errors over the 4 triangles "
           "i → j → l → i, 2000 points each, relative to the bounding-box diagonal, with each image clamped into the "
           "disk as `transfer` does (the cost of clamping) and without clamping (the composition of the maps alone); "
           "outside % = source samples sent outside the target disk.")


def run(argv=None) -> None:
    import torch

    ap = argparse.ArgumentParser(prog="collection_benchmark")
    ap.add_argument("--budget", type=float, default=240.0)
    ap.add_argument("--fit-budget", type=float, default=30.0)
    ap.add_argument("--baseline-budget", type=float, default=None)
    ap.add_argument("--samples", type=int, default=20_000)
    ap.add_argument("--cost-steps", type=int, default=30)
    ap.add_argument("--collections", nargs="+", default=["teddy", "ant"], choices=list(SETS))
    ap.add_argument("--fresh", action="store_true")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    (HERE / "results").mkdir(exist_ok=True)
    tmp = Path(tempfile.mkdtemp())
    bench = Benchmark("collection", code_paths=CODE_PATHS, caption=CAPTION, fresh=a.fresh,
                      command="python benchmarks/collection_benchmark.py " + " ".join(sys.argv[1:]))
    for name in a.collections:
        def one():
            r, maps = run_set(name, a, tmp)
            r["samples"] = a.samples
            if name == "teddy" and a.cost_steps:
                r["cost"] = cost_table(maps, a.cost_steps)
            return r
        bench.cell({"collection": name, "budget_s": a.budget, "fit_budget_s": a.fit_budget, "samples": a.samples,
                    "baseline_budget_s": a.baseline_budget}, one)
    print(bench.render(table))


if __name__ == "__main__":
    run()
