"""Benchmark: `fast` vs `paper` presets of `neuralatlas fit`, same training wall-clock, same data.

    python -m benchmarks run fit                       # spot 60 s, nefertiti 180 s (both presets)
    python benchmarks/fit_benchmark.py --quick          # spot only, 20 s (written to out/benchmarks/fit_quick.*)

Each cell (mesh × preset) is a separate process (so peak RSS is its own) and is
appended to results/fit.cells.jsonl when it finishes; a rerun skips the cells
measured at the same code commit. Both presets train for the same wall-clock
budget; the 20k-point probe that gives "t(≤1e-4)" runs every ~2 training seconds
with the training clock paused (benchmarks.common.TrainingClock), and the final
evaluation (100k fresh samples) runs after training, so neither counts against
the budget. Errors are relative to the bounding-box diagonal.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.common import DATA, RESULTS, ROOT, Benchmark, TrainingClock  # noqa: E402

CODE_PATHS = ["benchmarks/fit_benchmark.py", "src/neuralatlas/maps/fit.py", "src/neuralatlas/maps/schedule.py",
              "src/neuralatlas/maps/networks.py", "src/neuralatlas/maps/evaluate.py", "src/neuralatlas/prepared"]
CAPTION = ("`fast` vs `paper` presets of `neuralatlas fit`: both presets of a mesh train for the same wall-clock "
           "budget (the *budget s* column; *train s* is the measured training time, probes and evaluation excluded), "
           "one process per row, torch on 1 thread. Errors relative to the bounding-box diagonal over 100k fresh "
           "surface samples; t(≤1e-4): training seconds until the mean error on a fixed 20k-point probe first "
           "reached 1e-4 (probed every ~2 training seconds with the clock paused).")


def single(mesh: str, preset_name: str, budget: float, seed: int) -> dict:
    import numpy as np
    import torch

    import neuralatlas as na
    import importlib

    from neuralatlas.maps import evaluate_map, fit_surface_map, peak_rss_mb, preset

    fit_module = importlib.import_module("neuralatlas.maps.fit")
    schedule = importlib.import_module("neuralatlas.maps.schedule")

    torch.set_num_threads(1)
    surf = na.prepare(mesh)
    probe = surf.sample_domain(20000, seed=999)
    diag = float(np.linalg.norm(surf.V.max(0) - surf.V.min(0)))
    uvp = torch.as_tensor(probe.uv, dtype=torch.float32)
    clock = TrainingClock()
    state = {"last": -1e9, "reached": None, "trace": []}

    def callback(step, net):
        if step != 1 and clock.training_s - state["last"] < 2.0:
            return
        with clock.paused():
            t = clock.training_s
            with torch.no_grad():
                e = float(np.linalg.norm(net(uvp).double().numpy() - probe.points, axis=1).mean() / diag)
            state["trace"].append((round(t, 2), e))
            if state["reached"] is None and e <= 1e-4:
                state["reached"] = round(t, 2)
            state["last"] = t

    cfg = preset(preset_name, budget_s=budget)
    with clock.patch(schedule, fit_module):
        clock.start()
        phi = fit_surface_map(surf, cfg, seed=seed, callback=callback)
        train_s = clock.training_s
    t = time.perf_counter()
    m = evaluate_map(phi)
    input_bytes = os.path.getsize(mesh)
    return {"mesh": Path(mesh).stem, "faces": int(surf.F.shape[0]), "preset": preset_name, "budget_s": budget,
            **m, "train_seconds": round(train_s, 2), "probe_seconds": round(clock.paused_s, 2),
            "eval_seconds": round(time.perf_counter() - t, 2), "iterations": phi.meta["fit"]["iterations"],
            "time_to_1e-4_s": state["reached"], "peak_rss_mb": peak_rss_mb(), "input_obj_bytes": input_bytes,
            "model_to_obj_ratio": round(m["bytes"] / input_bytes, 3), "trace": state["trace"]}


def table(cells: list[dict]) -> str:
    head = ("| mesh | preset | budget s | train s | iterations | mean err | p95 err | max err | normal° mean "
            "| normal° p95 | chamfer | t(≤1e-4) s | peak RSS MB | params | model bytes / OBJ |")
    lines = [head, "|" + "|".join(["---"] * (head.count("|") - 1)) + "|"]
    rows = [c["row"] for c in cells]
    for r in rows:
        t = "never" if r["time_to_1e-4_s"] is None else f"{r['time_to_1e-4_s']:.1f}"
        lines.append(f"| {r['mesh']} | {r['preset']} | {r['budget_s']:.0f} | {r['train_seconds']:.1f} | {r['iterations']} "
                     f"| {r['mean_error_rel']:.1e} | {r['p95_error_rel']:.1e} | {r['max_error_rel']:.1e} "
                     f"| {r['normal_error_deg_mean']:.2f} | {r['normal_error_deg_p95']:.2f} | {r['chamfer_rel']:.1e} "
                     f"| {t} | {r['peak_rss_mb']:.0f} | {r['parameters']} | {r['model_to_obj_ratio']:.2f} |")
    for name in dict.fromkeys(r["mesh"] for r in rows):
        f = next((r for r in rows if r["mesh"] == name and r["preset"] == "fast"), None)
        p = next((r for r in rows if r["mesh"] == name and r["preset"] == "paper"), None)
        if f and p:
            lines.append(f"\n{name}: paper / fast mean error at the same training time = "
                         f"{p['mean_error_rel'] / f['mean_error_rel']:.0f}×")
    return "\n".join(lines)


def run(args: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="fit_benchmark")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--fresh", action="store_true", help="measure every cell again")
    ap.add_argument("--single", nargs=3, metavar=("MESH", "PRESET", "BUDGET"))
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(args)
    if a.single:
        print(json.dumps(single(a.single[0], a.single[1], float(a.single[2]), a.seed)))
        return
    runs = [("spot", 20.0)] if a.quick else [("spot", 60.0), ("nefertiti", 180.0)]
    bench = Benchmark("fit_quick" if a.quick else "fit", code_paths=CODE_PATHS, caption=CAPTION,
                      results=ROOT / "out" / "benchmarks" if a.quick else RESULTS, fresh=a.fresh)
    for name, budget in runs:
        mesh = str(DATA / "meshes" / f"{name}.obj")
        for p in ("fast", "paper"):
            def one():
                r = subprocess.run([sys.executable, "-m", "benchmarks.fit_benchmark", "--single", mesh, p, str(budget),
                                    "--seed", str(a.seed)], capture_output=True, text=True, cwd=ROOT,
                                   env={**os.environ, "OMP_NUM_THREADS": "1"})
                if r.returncode != 0:
                    print(r.stderr, file=sys.stderr)
                    raise SystemExit(f"run {name}/{p} failed")
                return json.loads(r.stdout.strip().splitlines()[-1])
            bench.cell({"mesh": name, "preset": p, "budget_s": budget, "seed": a.seed}, one)
    print(bench.render(table))


if __name__ == "__main__":
    run()
