"""Benchmark of textured neural implicit surfaces (issue 8): the poster's comparisons on three meshes.

For spot (its own 13-chart atlas and texture) and two meshes with generated
(xatlas) atlases and a checkerboard texture: geometry error, chart accuracy,
uv / colour errors of ours against OverfitColor and a single UV network,
PSNR of sphere-traced renders against renders of the textured input mesh
from the same cameras, model bytes against OBJ bytes, fit and frame times.
Then magnitude pruning of spot's networks with retraining, and normal
mapping on a decimated nefertiti with a normal map baked from the full mesh.

    python -m benchmarks run implicit          # = python benchmarks/implicit_benchmark.py [--budget 90] [--quick]

writes benchmarks/results/implicit.cells.jsonl, .json and .md (renders go to out/implicit_benchmark/);
cells (one per mesh, pruning, normal mapping) measured at the same code commit are skipped on a rerun.
One budget rule: the SDF network is shared by all methods; ours (chart classifier + UV net),
OverfitColor and the single UV net each train for the same seconds (``texture_budgets`` in
implicit/config.py; each row records them). Evaluation and renders run after training.
Timings depend on the machine's load: the load average is recorded with every cell.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.common import DATA as _DATA, RESULTS, ROOT, Benchmark  # noqa: E402

DATA = Path(os.environ.get("NEURALATLAS_MESHES", _DATA / "meshes"))
OUT = ROOT / "out" / "implicit_benchmark"
CODE_PATHS = ["benchmarks/implicit_benchmark.py", "src/neuralatlas/implicit"]

MESHES = [("spot", "spot.obj"), ("cow", "cow.obj"), ("homer", "homer.obj")]
VIEWS = [(30.0, 15.0), (150.0, 15.0), (270.0, 30.0)]


def loadavg():
    return [round(x, 2) for x in os.getloadavg()]


def _train_s(training, *names):
    return round(sum(training[n]["seconds"] for n in names), 2)


def save_png(img, path):
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img).save(path)


def mesh_renders(surf, V, F, FUV, tex, name, size):
    """PSNR of ours / single UV / OverfitColor renders against the input mesh's render, per view."""
    from neuralatlas.implicit.trace import frame_camera, psnr, render, render_mesh

    Vu = (V - surf.center) / surf.scale
    rows = {"ours": [], "single_uv": [], "overfit_color": []}
    for k, (az, el) in enumerate(VIEWS):
        cam = frame_camera(azimuth=az, elevation=el, size=size)
        ref = render_mesh(Vu, F, FUV, tex, cam)
        save_png(ref.image, OUT / f"{name}_view{k}_input.png")
        for mode in rows:
            r = render(surf, camera=cam, texture=tex, mode=mode)
            save_png(r.image, OUT / f"{name}_view{k}_{mode}.png")
            rows[mode].append(psnr(r.image, ref.image))
    return {m: float(np.mean(v)) for m, v in rows.items()}


def bench_mesh(name, file, budget, size):
    from neuralatlas.implicit import fit_implicit, preset, render
    from neuralatlas.implicit.model import load_mesh_for_implicit
    from neuralatlas.implicit.uv import default_texture

    path = DATA / file
    la0 = loadavg()
    t0 = time.perf_counter()
    surf = fit_implicit(path, preset("fast", budget_s=budget), threads=1)
    fit_s = time.perf_counter() - t0
    la1 = loadavg()
    surf.save(OUT / f"{name}.implicit.npz")
    mesh, FUV, atlas = load_mesh_for_implicit(path)
    tex = mesh.texture if mesh.texture is not None else default_texture()
    ps = mesh_renders(surf, mesh.V, mesh.F, FUV, tex, name, size)
    t = time.perf_counter()
    frame = render(surf, view=VIEWS[0], size=(512, 512), threads=1)
    frame_1 = time.perf_counter() - t
    frame2 = render(surf, view=VIEWS[0], size=(512, 512), threads=2)
    save_png(frame.image, OUT / f"{name}_512.png")
    m = surf.metrics
    tr = surf.meta["training"]
    return {
        "mesh": name, "atlas": atlas, "charts": m["charts"], "faces": int(mesh.F.shape[0]),
        "texture": "file" if mesh.texture is not None else "checkerboard (generated)",
        "sdf_surface_error_rel": m["sdf_surface_error_rel"], "sdf_surface_error_max_rel": m["sdf_surface_error_max_rel"],
        "chamfer_rel": m["chamfer_rel"],
        "ours": {"chart_accuracy": m["chart_accuracy"], "uv_mae": m["uv_mae"], "color_mae": m["color_mae"],
                 "psnr": ps["ours"], "bytes": m["bytes"], "train_seconds": _train_s(tr, "classifier", "uv")},
        "single_uv": {**m["baselines"]["single_uv"], "psnr": ps["single_uv"],
                      "bytes": m["sdf_bytes"] + m["baselines"]["single_uv"]["bytes"],
                      "train_seconds": _train_s(tr, "single_uv")},
        "overfit_color": {**m["baselines"]["overfit_color"], "psnr": ps["overfit_color"],
                          "bytes": m["sdf_bytes"] + m["baselines"]["overfit_color"]["bytes"],
                          "train_seconds": _train_s(tr, "color")},
        "training": tr, "budget_s": budget,
        "input_bytes": m["input_bytes"], "texture_bytes": m["texture_bytes"], "bytes": m["bytes"],
        "compression_ratio": m["compression_ratio"],
        "fit_seconds": round(fit_s, 1), "sdf_seconds": surf.meta["training"]["sdf"]["seconds"],
        "sampling_seconds": surf.meta["seconds"]["prepare"],
        "frame_512_seconds_1_thread": round(frame_1, 2), "frame_512_seconds_2_threads": round(frame2.seconds, 2),
        "load_average_fit": [la0, la1], "load_average_frame": loadavg(),
    }


def bench_prune(budget_per_round, amount=0.7, rounds=3):
    from neuralatlas.implicit import ImplicitSurface, PruneConfig, prune_implicit

    if not (OUT / "spot.implicit.npz").exists():
        raise SystemExit(f"{OUT / 'spot.implicit.npz'} is missing (the spot cell writes it): rerun with --fresh")
    surf = ImplicitSurface.load(OUT / "spot.implicit.npz")
    pruned, rows = prune_implicit(surf, PruneConfig(amount=amount, rounds=rounds, retrain_s=budget_per_round),
                                  mesh=str(DATA / "spot.obj"))
    pruned.save(OUT / "spot.pruned.npz")
    return {"amount": amount, "retrain_s_per_round": budget_per_round, "rounds": rows, "bytes_dense": pruned.bytes(), "bytes_sparse": pruned.bytes(sparse=True),
            "file_bytes_before": (OUT / "spot.implicit.npz").stat().st_size,
            "file_bytes_after": (OUT / "spot.pruned.npz").stat().st_size, "load_average": loadavg()}


def bench_normal_mapping(budget, size, faces=3000):
    from neuralatlas.geometry.io import read_mesh
    from neuralatlas.implicit import fit_implicit, preset
    from neuralatlas.implicit.bake import bake_normal_map, decimate, write_textured_obj
    from neuralatlas.implicit.trace import frame_camera, psnr, render, render_mesh
    from neuralatlas.implicit.uv import generate_atlas

    full = read_mesh(DATA / "nefertiti.obj")
    full.V = full.V[:, [0, 2, 1]] * np.array([1.0, 1.0, -1.0])     # z-up bust → y-up, facing +z (az 0)
    V, F = decimate(full.V, full.F, faces)
    FUV = generate_atlas(V, F)
    coarse = write_textured_obj(OUT / "nefertiti_coarse.obj", V, F, FUV)
    t = time.perf_counter()
    nmap = bake_normal_map(full.V, full.F, V, F, FUV, size=1024)
    bake_s = time.perf_counter() - t
    save_png(nmap, OUT / "nefertiti_coarse_normals.png")
    surf = fit_implicit(coarse, preset("fast", budget_s=budget, baselines=False), threads=1)
    grey = np.full((4, 4, 3), 204, np.uint8)                  # the albedo render_mesh uses without a texture
    Vu = (full.V - surf.center) / surf.scale
    rows = []
    for k, (az, el) in enumerate([(0.0, 5.0), (50.0, 10.0)]):
        cam = frame_camera(azimuth=az, elevation=el, size=size)
        ref = render_mesh(Vu, full.F, None, None, cam)
        plain = render(surf, camera=cam, texture=grey)
        mapped = render(surf, camera=cam, texture=grey, normal_map=nmap)
        for tag, img in (("input", ref.image), ("plain", plain.image), ("normal_mapped", mapped.image)):
            save_png(img, OUT / f"nefertiti_view{k}_{tag}.png")
        both = ref.hit & plain.hit

        def angle(a):
            c = np.clip((a.normal[both] * ref.normal[both]).sum(-1), -1, 1)
            return float(np.degrees(np.arccos(c)).mean())

        rows.append({"view": [az, el], "psnr_without": psnr(plain.image, ref.image),
                     "psnr_with": psnr(mapped.image, ref.image),
                     "normal_error_deg_without": angle(plain), "normal_error_deg_with": angle(mapped)})
    return {"coarse_faces": int(F.shape[0]), "full_faces": int(full.F.shape[0]), "charts": surf.charts,
            "bake_seconds": round(bake_s, 2), "views": rows,
            "psnr_without": float(np.mean([r["psnr_without"] for r in rows])),
            "psnr_with": float(np.mean([r["psnr_with"] for r in rows])),
            "normal_error_deg_without": float(np.mean([r["normal_error_deg_without"] for r in rows])),
            "normal_error_deg_with": float(np.mean([r["normal_error_deg_with"] for r in rows])),
            "load_average": loadavg(), "budget_s": budget, "training": surf.meta["training"],
            "chart_accuracy": surf.metrics["chart_accuracy"], "uv_mae": surf.metrics["uv_mae"]}


def fmt(x, nd=4):
    if x is None:
        return "–"
    if isinstance(x, float):
        return f"{x:.2e}" if (abs(x) < 1e-2 and x != 0) else f"{x:.{nd}g}"
    return str(x)


CAPTION = ("Textured neural implicit surfaces (issue 8), fast preset, one torch thread. One budget rule: the budget "
           "per mesh covers sampling and every network; the SDF network (shared by every method) takes 35 % of what "
           "sampling leaves, and ours (chart classifier + UV net), OverfitColor and the single UV net then train for "
           "the same seconds each (the *train s* column, measured). Evaluation and renders run after training. "
           "spot has its own 13-chart atlas and texture; cow and homer have generated xatlas atlases and a generated "
           "checkerboard texture. PSNR: sphere-traced renders against the textured input mesh rendered by the same "
           "tracer and shading, mean over the views.")


def markdown(cells):
    meshes = [c["row"] for c in cells if c["params"]["part"] == "mesh"]
    prune = next((c["row"] for c in cells if c["params"]["part"] == "prune"), None)
    normals = next((c["row"] for c in cells if c["params"]["part"] == "normals"), None)
    L = ["## Ours against the baselines", "",
         "| mesh | atlas (charts) | texture | method | budget s | train s | chart acc. | uv MAE | colour MAE | PSNR dB "
         "| bytes |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in meshes:
        for meth in ("ours", "single_uv", "overfit_color"):
            x = r[meth]
            L.append(f"| {r['mesh']} | {r['atlas']} ({r['charts']}) | {r['texture']} | {meth} | {r['budget_s']:.0f} "
                     f"| {x['train_seconds']:.1f} | {fmt(x.get('chart_accuracy'))} | "
                     f"{fmt(x.get('uv_mae'))} | {fmt(x.get('color_mae'))} | {x['psnr']:.2f} | {x['bytes']} |")
    L += ["", "Bytes include the SDF network (float32). uv MAE: mean |Δu|,|Δv| on exact surface samples; colour MAE: "
          "rgb in [0, 1] of the texture at the predicted uv (OverfitColor: its colour).", "",
          "## Geometry, size and time", "",
          "| mesh | faces | SDF surface error / diag (max) | Chamfer / diag | OBJ bytes | network bytes | ratio | "
          "fit s (SDF train s) | 512² frame s (1 / 2 threads) | load avg (fit end) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in meshes:
        L.append(f"| {r['mesh']} | {r['faces']} | {fmt(r['sdf_surface_error_rel'])} ({fmt(r['sdf_surface_error_max_rel'])}) "
                 f"| {fmt(r['chamfer_rel'])} | {r['input_bytes']} | {r['bytes']} | 1:{r['compression_ratio']:.1f} | "
                 f"{r['fit_seconds']} ({r['sdf_seconds']:.1f}) | {r['frame_512_seconds_1_thread']} / "
                 f"{r['frame_512_seconds_2_threads']} | {r['load_average_fit'][1][0]} |")
    if prune:
        p = prune
        L += ["", f"## Pruning spot (magnitude, {len(p['rounds']) - 1} rounds with {p.get('retrain_s_per_round', '?')} s "
              f"retraining each, target {p['amount']})", "",
              "| round | sparsity | SDF surface error / diag | Chamfer / diag | chart acc. | uv MAE | colour MAE | sparse bytes |",
              "|---|---|---|---|---|---|---|---|"]
        for r in p["rounds"]:
            L.append(f"| {r['round']} | {r['sparsity']:.3f} | {fmt(r['sdf_surface_error_rel'])} | {fmt(r['chamfer_rel'])} | "
                     f"{fmt(r['chart_accuracy'])} | {fmt(r['uv_mae'])} | {fmt(r['color_mae'])} | {r['bytes_sparse']} |")
        L += ["", f"Sparse bytes: 4 per non-zero weight plus a one-bit mask. .npz file {p['file_bytes_before']} → "
              f"{p['file_bytes_after']} bytes (compressed zip, texture included). The cost is in the Chamfer and "
              "SDF columns: compare round 0 with the last round."]
    if normals:
        n = normals
        L += ["", "## Normal mapping (nefertiti)", "",
              f"Decimated to {n['coarse_faces']} faces (from {n['full_faces']}), xatlas atlas ({n['charts']} charts), "
              f"1024² tangent-space normal map baked from the full mesh in {n['bake_seconds']} s; fit budget "
              f"{n.get('budget_s', '?')} s, no baselines. Grey albedo; against the full mesh:", "",
              "| | PSNR dB | mean normal error ° (pixels both hit) |", "|---|---|---|",
              f"| without normal map | {n['psnr_without']:.2f} | {fmt(n.get('normal_error_deg_without'))} |",
              f"| with normal map | {n['psnr_with']:.2f} | {fmt(n.get('normal_error_deg_with'))} |", "",
              "Renders in out/implicit_benchmark/nefertiti_view*_{input,plain,normal_mapped}.png."]
    return "\n".join(L)


def run(argv=None):
    ap = argparse.ArgumentParser(prog="implicit_benchmark")
    ap.add_argument("--budget", type=float, default=90.0)
    ap.add_argument("--size", type=int, nargs=2, default=[256, 256])
    ap.add_argument("--prune-budget", type=float, default=15.0, help="retraining seconds per pruning round")
    ap.add_argument("--quick", action="store_true", help="spot only, no pruning/normal mapping (out/benchmarks/implicit_quick.*)")
    ap.add_argument("--skip", nargs="*", default=[], choices=["prune", "normals"])
    ap.add_argument("--fresh", action="store_true", help="measure every cell again")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    OUT.mkdir(parents=True, exist_ok=True)
    bench = Benchmark("implicit_quick" if args.quick else "implicit", code_paths=CODE_PATHS, caption=CAPTION,
                      results=ROOT / "out" / "benchmarks" if args.quick else RESULTS,
                      fresh=args.fresh, command="python benchmarks/implicit_benchmark.py " + " ".join(sys.argv[1:]))
    size = tuple(args.size)
    for name, file in (MESHES[:1] if args.quick else MESHES):
        bench.cell({"part": "mesh", "mesh": name, "budget_s": args.budget, "size": list(size)},
                   lambda: bench_mesh(name, file, args.budget, size))
    if not args.quick and "prune" not in args.skip:
        bench.cell({"part": "prune", "retrain_s": args.prune_budget}, lambda: bench_prune(args.prune_budget))
    if not args.quick and "normals" not in args.skip:
        bench.cell({"part": "normals", "budget_s": args.budget, "size": list(size)},
                   lambda: bench_normal_mapping(args.budget, size))
    print(bench.render(markdown))


if __name__ == "__main__":
    run()
