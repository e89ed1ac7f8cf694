"""Benchmark: surface-to-surface map teddy_1 → teddy_2 (SHREC'07), default vs paper settings.

    .venv/bin/python benchmarks/map_benchmark.py [--budget 180] [--long 1200]

Both teddies are cut through the same six keypoints (ear, hand, foot, foot,
hand, ear: SHREC rows 22, 7, 12, 13, 9, 23), fit with the fast preset (30 s
each), and mapped with four more keypoints as interior constraints (rows 0,
15, 16, 21: head, belly, back, chest); the other 14 SHREC keypoints are held
out and only measured. Distortion is that of the delivered map (exact Jacobians of the
two meshes' parameterisations, what ``transfer`` returns); the column "fitted" is the same
mean through the fitted maps φ, ψ that the optimiser sees. (A cut through ears and feet only passed the right hand
on different sides on the two teddies: that constraint then sat 0.8 apart in
the two disks and no continuous map can meet it; ``map`` now warns about such
cuts.) A probe of 20k source
samples records D_iso (mean, ε = 0, area-weighted) every ~10 s of
optimisation (evaluation time excluded). With --long S, the default
settings also run for S seconds, to compare its value at --budget with it.
Writes benchmarks/results/map.json and map.md.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


HERE = Path(__file__).resolve().parent
DATA = HERE.parent.parent / "shared" / "data" / "shrec07"
CUT = [22, 7, 12, 13, 9, 23]
CONSTRAINTS = [0, 15, 16, 21]


def _subset(vts: Path, rows: list[int], out: Path) -> Path:
    lines = vts.read_text().splitlines()
    out.write_text("\n".join(lines[i] for i in rows) + "\n")
    return out


def main() -> None:
    import neuralatlas as na
    from neuralatlas.io.keypoints import read_keypoints
    from neuralatlas.maps import fit_surface_map, preset
    from neuralatlas.maps.pair import map_surfaces
    from neuralatlas.maps.surface_to_surface import evaluate_pair, pair_preset

    ap = argparse.ArgumentParser()
    ap.add_argument("--src", default="teddy_1")
    ap.add_argument("--tgt", default="teddy_2")
    ap.add_argument("--budget", type=float, default=180.0)
    ap.add_argument("--long", type=float, default=0.0)
    ap.add_argument("--fit-budget", type=float, default=30.0)
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    n_kp = len((DATA / f"{a.src}.vts").read_text().splitlines())
    held = [i for i in range(n_kp) if i not in CUT + CONSTRAINTS]
    maps, kps, hos = [], [], []
    for name in (a.src, a.tgt):
        vts = DATA / f"{name}.vts"
        cut = _subset(vts, CUT, tmp / f"{name}_cut.vts")
        surf = na.prepare(DATA / f"{name}.obj", cut_through=cut)
        maps.append(fit_surface_map(surf, preset("fast", budget_s=a.fit_budget)))
        kps.append(read_keypoints(_subset(vts, CUT + CONSTRAINTS, tmp / f"{name}_kp.vts")))
        hos.append(read_keypoints(_subset(vts, held, tmp / f"{name}_held.vts")))
    runs = [("fast", a.budget), ("paper", a.budget)] + ([("fast", a.long)] if a.long else [])
    rows = []
    for name, budget in runs:
        trace, state = [], {"eval": 0.0, "t0": time.perf_counter(), "last": -1e9}

        def callback(step, H):
            now = time.perf_counter()
            t = now - state["t0"] - state["eval"]
            if t - state["last"] >= 10.0:
                m = evaluate_pair(H, maps[0], maps[1], None, None, samples=20000, seed=3)
                trace.append((round(t, 1), m["d_iso_mean"], m["flipped_fraction"]))
                state["last"] = t
                state["eval"] += time.perf_counter() - now

        cfg = pair_preset(name, budget_s=budget)
        state["t0"] = time.perf_counter()
        pair = map_surfaces(maps[0], maps[1], kps[0], kps[1], cfg, heldout=(hos[0], hos[1]), callback=callback)
        m = pair.meta["metrics"]
        rows.append({"preset": name, "budget_s": budget, **{k: v for k, v in m.items() if k != "proxy"},
                     "proxy": m["proxy"], "trace": trace, "warnings": pair.meta["warnings"]})
        print(f"done {name} {budget}", flush=True)
    head = ("| settings | budget s | its | D_iso mean | D_iso median | D_iso p99 | D_iso mean, fitted maps | D_conf median "
            "| flipped % | keypoint err | held-out err | seam gap | coverage | boundary err |")
    lines = [head, "|" + "|".join(["---"] * (head.count("|") - 1)) + "|"]

    def row(label, r, budget="", its=""):
        return (f"| {label} | {budget} | {its} | {r['d_iso_mean']:.3f} | {r['d_iso_median']:.3f} | {r['d_iso_p99']:.1f} "
                f"| {r['fitted']['d_iso_mean']:.2f} | {r['d_conf_median']:.3f} "
                f"| {100 * r['flipped_fraction']:.3f} | {r['keypoint_error_rel']:.4f} | "
                f"{r.get('heldout_keypoint_error_rel', float('nan')):.4f} | {r.get('seam_error_rel') or float('nan'):.4f} "
                f"| {r['coverage']:.3f} | {r['boundary_error']:.4f} |")

    lines.append(row("proxy (h = R)", rows[0]["proxy"]))
    for r in rows:
        lines.append(row(r["preset"], r, f"{r['budget_s']:.0f}", r["iterations"]))
    if a.long:
        short, long_ = rows[0]["d_iso_mean"], rows[-1]["d_iso_mean"]
        lines.append(f"\nfast at {a.budget:.0f} s vs {a.long:.0f} s: D_iso mean {short:.3f} vs {long_:.3f} "
                     f"({100 * (short / long_ - 1):+.1f} %)")
    lines.append("\nD_iso mean over time (s: value): " + "; ".join(
        f"{r['preset']}@{r['budget_s']:.0f}: " + ", ".join(f"{t:.0f}: {d:.2f}" for t, d, _ in r["trace"]) for r in rows))
    table = "\n".join(lines)
    print(table)
    (HERE / "results").mkdir(exist_ok=True)
    (HERE / "results" / "map.json").write_text(json.dumps(rows, indent=1))
    (HERE / "results" / "map.md").write_text(table + "\n")
    _plot(rows, rows[0]["proxy"]["d_iso_mean"], HERE / "results" / "map.png")


def _plot(rows, proxy: float, path: Path) -> None:
    """Distortion-versus-time curves (probe of 20k samples every ~10 s) of every run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for r in rows:
        t = [x[0] for x in r["trace"]]
        d = [x[1] for x in r["trace"]]
        ax.plot(t, d, marker=".", label=f"{r['preset']} ({r['budget_s']:.0f} s budget)")
    ax.axhline(proxy, color="gray", ls="--", label="proxy (h = R)")
    ax.set_xscale("symlog", linthresh=10)
    ax.set_xlabel("optimisation time, s (2-core CPU)")
    ax.set_ylabel("D_iso mean of the delivered map (area-weighted)")
    ax.set_title("teddy_1 → teddy_2")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
