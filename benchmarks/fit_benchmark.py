"""Benchmark: `fast` vs `paper` presets of `neuralatlas fit`, same wall-clock budget, same data.

    .venv/bin/python benchmarks/fit_benchmark.py            # spot 60 s, nefertiti 180 s (both presets)
    .venv/bin/python benchmarks/fit_benchmark.py --quick    # spot only, 20 s

Each run is a separate process (so peak RSS is its own). Prints a Markdown
table and writes benchmarks/results/fit.json and fit.md. Errors are relative
to the bounding-box diagonal, over 100k fresh samples; "t(≤1e-4)" is the
training time (evaluation excluded) until the mean error on a fixed 20k-point
probe first dropped to 1e-4 of the diagonal (probed every ~2 s).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
DATA = HERE.parent.parent / "shared" / "data" / "meshes"


def single(mesh: str, preset_name: str, budget: float, seed: int) -> dict:
    import numpy as np
    import torch

    import neuralatlas as na
    from neuralatlas.maps import evaluate_map, fit_surface_map, peak_rss_mb, preset

    surf = na.prepare(mesh)
    probe = surf.sample_domain(20000, seed=999)
    diag = float(np.linalg.norm(surf.V.max(0) - surf.V.min(0)))
    uvp = torch.as_tensor(probe.uv, dtype=torch.float32)
    state = {"eval": 0.0, "last": 0.0, "t0": None, "reached": None, "trace": []}

    def probe_error(net) -> float:
        with torch.no_grad():
            return float(np.linalg.norm(net(uvp).double().numpy() - probe.points, axis=1).mean() / diag)

    def callback(step, net):
        now = time.perf_counter()
        train_t = now - state["t0"] - state["eval"]
        if step == 1 or train_t - state["last"] >= 2.0:
            e = probe_error(net)
            state["trace"].append((round(train_t, 2), e))
            if state["reached"] is None and e <= 1e-4:
                state["reached"] = round(train_t, 2)
            state["last"] = train_t
            state["eval"] += time.perf_counter() - now

    cfg = preset(preset_name, budget_s=budget)
    state["t0"] = time.perf_counter()
    phi = fit_surface_map(surf, cfg, seed=seed, callback=callback)
    fit_seconds = time.perf_counter() - state["t0"] - state["eval"]
    m = evaluate_map(phi)
    input_bytes = os.path.getsize(mesh)
    return {"mesh": Path(mesh).stem, "faces": int(surf.F.shape[0]), "preset": preset_name, "budget_s": budget,
            **m, "fit_seconds": round(fit_seconds, 2), "iterations": phi.meta["fit"]["iterations"],
            "time_to_1e-4_s": state["reached"], "peak_rss_mb": peak_rss_mb(), "input_obj_bytes": input_bytes,
            "model_to_obj_ratio": round(m["bytes"] / input_bytes, 3), "trace": state["trace"]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--single", nargs=3, metavar=("MESH", "PRESET", "BUDGET"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(HERE / "results"))
    a = ap.parse_args()
    if a.single:
        print(json.dumps(single(a.single[0], a.single[1], float(a.single[2]), a.seed)))
        return
    runs = [("spot", 20.0)] if a.quick else [("spot", 60.0), ("nefertiti", 180.0)]
    rows = []
    for name, budget in runs:
        mesh = str(DATA / f"{name}.obj")
        for p in ("fast", "paper"):
            r = subprocess.run([sys.executable, __file__, "--single", mesh, p, str(budget), "--seed", str(a.seed)],
                               capture_output=True, text=True)
            if r.returncode != 0:
                print(r.stderr, file=sys.stderr)
                raise SystemExit(f"run {name}/{p} failed")
            rows.append(json.loads(r.stdout.strip().splitlines()[-1]))
            print(f"done {name} {p}", file=sys.stderr)
    head = ("| mesh | preset | budget s | iterations | mean err | p95 err | max err | normal° mean | normal° p95 "
            "| chamfer | t(≤1e-4) s | peak RSS MB | params | model bytes / OBJ |")
    lines = [head, "|" + "---|" * head.count("|")[:-1] if False else "|" + "|".join(["---"] * (head.count("|") - 1)) + "|"]
    for r in rows:
        t = "never" if r["time_to_1e-4_s"] is None else f"{r['time_to_1e-4_s']:.1f}"
        lines.append(f"| {r['mesh']} | {r['preset']} | {r['budget_s']:.0f} | {r['iterations']} | {r['mean_error_rel']:.1e} "
                     f"| {r['p95_error_rel']:.1e} | {r['max_error_rel']:.1e} | {r['normal_error_deg_mean']:.2f} "
                     f"| {r['normal_error_deg_p95']:.2f} | {r['chamfer_rel']:.1e} | {t} | {r['peak_rss_mb']:.0f} "
                     f"| {r['parameters']} | {r['model_to_obj_ratio']:.2f} |")
    for name, _ in runs:
        f = next(r for r in rows if r["mesh"] == name and r["preset"] == "fast")
        p = next(r for r in rows if r["mesh"] == name and r["preset"] == "paper")
        lines.append(f"\n{name}: paper / fast mean error at the same budget = {p['mean_error_rel'] / f['mean_error_rel']:.0f}×")
    table = "\n".join(lines)
    print(table)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "fit.json").write_text(json.dumps(rows, indent=1))
    (out / "fit.md").write_text(table + "\n")


if __name__ == "__main__":
    main()
