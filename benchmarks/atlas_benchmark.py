"""Table 1 of "Learning Joint Surface Atlases" on the SHREC'07 teddy and ant collections.

For every method (the paper's ablation rows and the AtlasNet / AtlasNet-v2
baselines, all the same code path with switches) and seed:

* single-shape rows: one atlas per shape (``--single-shapes`` first shapes of
  each collection), spatial and normal metrics;
* collection rows: one joint atlas of the collection's shapes, plus the
  correspondence L2 over the ``.vts`` keypoints (all ordered pairs).

Each run is a separate process (its time and peak RSS are its own). Metrics
follow neuralatlas.atlas.evaluate (2000 points per shape, ×10⁻²); the paper's
SHREC numbers (Table 1) are printed next to ours. Writes
benchmarks/results/atlas.md and atlas.json.

    .venv/bin/python benchmarks/atlas_benchmark.py                      # full: 4 seeds, 600 s / 1800 s
    .venv/bin/python benchmarks/atlas_benchmark.py --seeds 0 --budget-single 20 --budget-collection 30 \\
        --methods full atlasnet-1 --collections teddy      # a quick check
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "shrec07"   # default of --data: the shared data beside the checkout

#: Table 1, SHREC columns: Chamfer, EMD, normal Chamfer, normal EMD, correspondence L2 (×10⁻²)
PAPER = {
    "atlasnet-1": ("(1) ANv1-1", 2.2, 5.4, 1.1, 1.1, 2.6),
    "atlasnet2-1": ("(2) ANv2-1", 2.0, 7.1, 1.3, 1.3, 1.3),
    "atlasnet-10": ("(3) ANv1-10", 2.3, 11.1, 1.1, 1.1, 3.5),
    "atlasnet2-10": ("(4) ANv2-10", 2.1, 13.4, 1.0, 1.1, 2.8),
    "phi": ("(6) φ", 2.0, 6.8, 1.1, 1.1, 2.0),
    "phi-n": ("(7) φ,n", 2.1, 13.1, 0.2, 0.5, 1.4),
    "phi-n-r": ("(8) φ,n,r", 2.0, 9.6, 0.2, 0.4, 2.8),
    "phi-n-r-p": ("(9) φ,n,r,p", 2.0, 8.2, 0.2, 0.4, 1.5),
    "phi-psi-n-r-p": ("(10) φ,ψ,n,r,p", 2.2, 5.4, 0.2, 0.4, 1.0),
    "full": ("(11) φ,ψ,n,r,p,i", 2.3, 5.9, 0.2, 0.4, 0.8),
}
KEYS = ("chamfer", "emd", "normal_chamfer", "normal_emd", "correspondence_l2")


def run_one(spec: dict) -> dict:
    """One training + evaluation (called in a child process)."""
    import resource

    import torch

    torch.set_num_threads(spec.get("threads", 1))
    from neuralatlas.atlas import atlas_config, evaluate_atlas, fit_atlas, read_shape

    shapes = [read_shape(p) for p in spec["shapes"]]
    over = dict(spec.get("overrides", {}))
    over["budget_s"] = spec["budget"]
    cfg = atlas_config(spec["preset"], spec["method"], **over)
    t0 = time.perf_counter()
    atlas = fit_atlas(shapes, cfg, seed=spec["seed"])
    train_s = time.perf_counter() - t0
    ev = evaluate_atlas(atlas, keypoints=spec.get("keypoints"), seed=spec["seed"])
    out = {k: ev.get(k) for k in KEYS}
    out.update({"chamfer_squared": ev["chamfer_squared"], "chamfer_sqrt": ev["chamfer_sqrt"],
                "emd_squared": ev["emd_squared"], "floor": ev["floor"], "train_seconds": round(train_s, 1),
                "steps": atlas.train["steps"], "seconds_per_step": atlas.train["seconds_per_step"],
                "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)})
    if spec.get("save"):
        atlas.save(spec["save"])
    return out


def _child(spec: dict) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS=str(spec.get("threads", 1)), MKL_NUM_THREADS=str(spec.get("threads", 1)))
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, __file__, "--one", json.dumps(spec)], capture_output=True, text=True,
                       env=env, cwd=ROOT)
    if p.returncode != 0:
        return {"error": (p.stderr.strip().splitlines() or ["?"])[-1], "wall_seconds": time.perf_counter() - t0}
    res = json.loads(p.stdout.strip().splitlines()[-1])
    res["wall_seconds"] = round(time.perf_counter() - t0, 1)
    return res


def _agg(runs: list[dict], key: str):
    import numpy as np

    vals = [r[key] for r in runs if r.get(key) is not None]
    if not vals:
        return None
    return {"mean": float(np.mean(vals)), "std": float(np.std(vals)), "n": len(vals)}


def _fmt(a, digits: int = 2) -> str:
    return "–" if a is None else f"{a['mean']:.{digits}f} ± {a['std']:.{digits}f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--one", help=argparse.SUPPRESS)
    ap.add_argument("--data", type=Path, default=DATA, help="folder with the SHREC'07 {name}_{k}.obj/.vts files")
    ap.add_argument("--collections", nargs="+", default=["teddy", "ant"])
    ap.add_argument("--shapes-per-collection", type=int, default=4)
    ap.add_argument("--single-shapes", type=int, default=1, help="shapes per collection fitted alone (default 1)")
    ap.add_argument("--methods", nargs="+", default=list(PAPER), choices=list(PAPER))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3])
    ap.add_argument("--preset", default="fast", choices=["fast", "paper"])
    ap.add_argument("--budget-single", type=float, default=600.0, help="seconds per single-shape run")
    ap.add_argument("--budget-collection", type=float, default=1800.0, help="seconds per collection run")
    ap.add_argument("--override", default="{}", help="JSON dict of AtlasConfig overrides for every run")
    ap.add_argument("--no-single", action="store_true")
    ap.add_argument("--no-collection", action="store_true")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "atlas"))
    ap.add_argument("--merge", nargs="+", default=[], metavar="JSON",
                    help="earlier result files whose rows are kept (before this run's rows) in the output")
    args = ap.parse_args(argv)
    if args.one:
        print(json.dumps(run_one(json.loads(args.one))))
        return 0
    overrides = json.loads(args.override)
    load0 = os.getloadavg()
    rows = []
    t_all = time.perf_counter()
    for coll in args.collections:
        files = [args.data / f"{coll}_{k}.obj" for k in range(1, args.shapes_per_collection + 1)]
        kps = [str(f.with_suffix(".vts")) for f in files]
        for method in args.methods:
            settings = []
            if not args.no_single:
                settings.append(("single", [[str(f)] for f in files[: args.single_shapes]], None,
                                 args.budget_single))
            if not args.no_collection:
                settings.append(("collection", [[str(f) for f in files]], kps, args.budget_collection))
            for kind, groups, kp, budget in settings:
                runs = []
                for seed in args.seeds:
                    for g in groups:
                        spec = {"shapes": g, "method": method, "preset": args.preset, "seed": seed,
                                "budget": budget, "keypoints": kp, "overrides": overrides, "threads": args.threads}
                        r = _child(spec)
                        r["seed"] = seed
                        runs.append(r)
                        print(f"{coll} {kind} {method} seed {seed}: "
                              + (r.get("error") or f"chamfer {r['chamfer']:.2f} emd {r['emd']:.2f} "
                                 f"nCh {r['normal_chamfer']:.2f} nEMD {r['normal_emd']:.2f} corr "
                                 f"{r['correspondence_l2'] if r['correspondence_l2'] is None else round(r['correspondence_l2'], 2)}"
                                 f" ({r['train_seconds']} s, {r['steps']} steps)"), flush=True)
                ok = [r for r in runs if "error" not in r]
                row = {"collection": coll, "kind": kind, "method": method, "budget_s": budget,
                       "preset": args.preset, "overrides": overrides, "runs": runs,
                       **{k: _agg(ok, k) for k in KEYS + ("chamfer_squared", "train_seconds", "peak_rss_mb",
                                                          "steps")}}
                rows.append(row)
    merged = []
    for f in args.merge:
        old = json.loads(Path(f).read_text())
        for r in old["rows"]:
            r.setdefault("budget_s", old["budget_single_s"] if r["kind"] == "single" else old["budget_collection_s"])
            r.setdefault("preset", old.get("preset")), r.setdefault("overrides", old.get("overrides"))
            r.setdefault("load_average", [old.get("load_average_start"), old.get("load_average_end")])
            merged.append(r)
    for r in rows:
        r["load_average"] = [load0, os.getloadavg()]
    rows = merged + rows
    load1 = os.getloadavg()
    doc = {"preset": args.preset, "seeds": args.seeds, "budget_single_s": args.budget_single,
           "budget_collection_s": args.budget_collection, "overrides": overrides,
           "load_average_start": load0, "load_average_end": load1, "total_seconds": round(time.perf_counter() - t_all),
           "paper_shrec": {m: dict(zip(("row",) + KEYS, v)) for m, v in PAPER.items()}, "rows": rows}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(doc, indent=1))
    lines = ["# Joint surface atlases: Table 1 on SHREC'07 teddy / ant", "",
             f"Each table says its preset, budget and seeds. Collections of {args.shapes_per_collection} shapes. "
             f"Load average (1 min) at start {load0[0]:.2f}, at end {load1[0]:.2f} of the last invocation (2 shared "
             "cores; times are inflated when others run). Values ×10⁻², mean ± std over seeds; in brackets the "
             "paper's SHREC number for "
             "the same row (its collections of ant, teddy, cups, armadillo; 4 shapes each). Chamfer = mean of the "
             "two directions of nearest-neighbour distances, EMD = mean matched distance (see "
             "neuralatlas/atlas/evaluate.py for why these variants match the paper's table).", ""]
    colls = list(dict.fromkeys([r["collection"] for r in rows]))
    for coll in colls:
        for kind in ("single", "collection"):
            sel = [r for r in rows if r["collection"] == coll and r["kind"] == kind]
            if not sel:
                continue
            budgets = sorted({f"{r['budget_s']:g} s" for r in sel})
            presets = sorted({str(r.get("preset")) for r in sel})
            seeds = sorted({run.get("seed") for r in sel for run in r["runs"]})
            loads = [r.get("load_average") for r in sel if r.get("load_average")]
            load_txt = (f", load average {min(l[0][0] for l in loads if l[0]):.1f}-"
                        f"{max(l[1][0] for l in loads if l[1]):.1f}") if loads and all(l[0] and l[1] for l in loads) else ""
            lines += [f"## {coll}: {kind}", "",
                      f"preset {', '.join(presets)}, budget {', '.join(budgets)} per run, seeds {seeds}, "
                      f"overrides {sel[0].get('overrides')}{load_txt}", "",
                      "| row | Chamfer | EMD | normal Ch. | normal EMD | corresp. L2 | Eq. 6 Chamfer | steps | "
                      "train s | peak MB |", "|---|---|---|---|---|---|---|---|---|---|"]
            for r in sel:
                p = PAPER[r["method"]]
                cells = [f"{_fmt(r[k])} [{p[1 + i]}]" if not (k == "correspondence_l2" and r[k] is None)
                         else "–" for i, k in enumerate(KEYS)]
                lines.append(f"| {p[0]} `{r['method']}` | " + " | ".join(cells)
                             + f" | {_fmt(r['chamfer_squared'])} | {_fmt(r['steps'], 0)} | {_fmt(r['train_seconds'], 0)}"
                             f" | {_fmt(r['peak_rss_mb'], 0)} |")
            lines.append("")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out.with_suffix('.md')} and {out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
