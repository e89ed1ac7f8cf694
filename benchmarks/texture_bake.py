"""Baked texture transfer against the per-vertex transfer on the demo pair (spot → deformed spot).

Usage: python benchmarks/texture_bake.py [--demo DEMO_DIR] [--samples 20000] [--size 1024] [--fresh]
(or ``python -m benchmarks run texture_bake``)

The pair is the one ``neuralatlas demo --quick --seed 0`` makes (run into benchmarks/cache/demo_quick
when ``--demo`` is not given; it needs ``spot_to_deformed.pair.npz``). The deformed
copy has spot's faces, vertex order, UVs and texture, so the true corresponding point of a source
point (input face t, barycentrics b) is (t, b) on the target and its true colour is the texture at
b · FUV[t]. Colour errors are the mean absolute RGB difference in 0..255, per sample point:

* ``baked``: the baked texture at the point vs. the true colour;
* ``map_direct``: the target texture read at the map's own image of the point (no texture baked)
  vs. the true colour: what the map's position error allows;
* ``bake_vs_map``: the baked texture vs. ``map_direct`` (the error the baking itself adds);
* ``per_vertex``: the old per-vertex transfer (target uv interpolated over the source triangle).

A cell of the shared harness (benchmarks/common.py): benchmarks/results/texture_bake.cells.jsonl,
rendered to texture_bake.json / .md with commit, machine, threads and load.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.common import ROOT, Benchmark  # noqa: E402

CODE_PATHS = ["benchmarks/texture_bake.py", "src/neuralatlas/export", "src/neuralatlas/maps", "src/neuralatlas/demo.py",
              "src/neuralatlas/viz/collection_sections.py"]
CAPTION = ("Baked texture transfer against the old per-vertex transfer on the demo pair (spot → a smoothly "
           "deformed spot, `neuralatlas demo --quick --seed 0`, whose map is the same input for every row). "
           "Colour errors: mean |ΔRGB| in 0..255 per random source surface point against the target texture at the "
           "true corresponding point; `map direct` reads the target texture at the map's own image of the point "
           "(what the map's position error allows), `bake − map` is the error the baking itself adds. No method "
           "trains here: the bake's seconds are its whole cost, one torch thread.")
CACHE = ROOT / "benchmarks" / "cache" / "demo_quick"


def stats(e: np.ndarray) -> dict:
    return {"mean": float(e.mean()), "median": float(np.median(e)), "p95": float(np.quantile(e, 0.95)),
            "max": float(e.max())}


def _demo_pair(demo: Path | None) -> Path:
    """The demo folder: ``demo`` as given, else a fresh ``demo --quick`` run (the cell runs only when the
    code it measures changed, and the pair depends on that code too, so it is never reused)."""
    if demo is not None:
        return demo
    import shutil

    shutil.rmtree(CACHE, ignore_errors=True)
    subprocess.run([sys.executable, "-m", "neuralatlas", "demo", "--quick", "--seed", "0", "-o", str(CACHE),
                    "--quiet"], check=True)
    return CACHE


def one(demo: Path, samples: int, size: int) -> dict:
    """The figures of one bake of the demo pair (see the module docstring)."""
    torch.set_num_threads(1)
    import neuralatlas as na
    from neuralatlas.export import bake_texture_transfer, sample_image, source_layout
    from neuralatlas.export.bake import pair_lookup
    from neuralatlas.geometry.io import read_mesh
    from neuralatlas.maps.pair import SurfacePair

    pair = SurfacePair.load(demo / "spot_to_deformed.pair.npz")
    ss, ts = pair.src.surface, pair.tgt.surface
    spot = read_mesh(na.data_path("spot"))
    V2 = read_mesh(demo / "spot_deformed.obj").V
    tex = ts.texture_image()[..., :3]
    t0 = time.perf_counter()
    baked = bake_texture_transfer(pair, size=size)
    bake_s = time.perf_counter() - t0
    FUV, layout = source_layout(ss)
    s = ss.sample_surface(samples, seed=0)
    f_in = ss.fmap[s.faces]
    true_col = sample_image(tex, np.einsum("nk,nkd->nd", s.bary, spot.FUV[f_in]))
    true_xyz = np.einsum("nk,nkd->nd", s.bary, V2[spot.F[f_in]])
    got = sample_image(baked.texture, np.einsum("nk,nkd->nd", s.bary, FUV[s.faces]))[:, :3]
    direct = pair_lookup(pair)(s.faces, s.bary)
    # the map's image of the points, for its position error
    q = pair.transfer_uv(s.uv)
    r = np.linalg.norm(q, axis=1)
    q = np.where((r > 1)[:, None], q / np.maximum(r, 1e-12)[:, None] * (1 - 1e-9), q)
    tf, tb = ts.locate_uv(q, snap=True)
    map_xyz = ts.to_input_coordinates(np.einsum("nk,nkd->nd", tb, ts.V[ts.F[tf]]))
    diag = float(np.linalg.norm(V2.max(0) - V2.min(0)))
    # the old per-vertex transfer: each cut-mesh vertex's target uv, interpolated over the source triangle
    vf, vb, _ = pair.target_uv_of_source_vertices()
    vuv = np.einsum("nk,nkd->nd", vb, ts.FUV[vf])
    old = sample_image(tex, np.einsum("nk,nkd->nd", s.bary, vuv[ss.F[s.faces]]))
    tri = vuv[ss.F]
    edge = np.max([np.linalg.norm(tri[:, i] - tri[:, (i + 1) % 3], axis=1) for i in range(3)], axis=0)
    own = spot.FUV
    own_edge = np.max([np.linalg.norm(own[:, i] - own[:, (i + 1) % 3], axis=1) for i in range(3)], axis=0)
    bt = baked.UV[baked.F]
    baked_edge = np.max([np.linalg.norm(bt[:, i] - bt[:, (i + 1) % 3], axis=1) for i in range(3)], axis=0)
    c = lambda x, y: 255 * np.abs(x - y).mean(axis=1)  # noqa: E731
    res = {
        "what": "baked vs per-vertex texture transfer on the demo pair; colour errors: mean |ΔRGB| in 0..255 per point",
        "pair_command": pair.meta.get("command"), "map_train_seconds": (pair.meta.get("metrics") or {}).get("seconds"),
        "samples": samples, "texture_size": size,
        "source_layout": layout, "bake_seconds": round(bake_s, 2),
        "position_error_rel": stats(np.linalg.norm(map_xyz - true_xyz, axis=1) / diag),
        "colour_error": {"baked": stats(c(got, true_col)), "map_direct": stats(c(direct, true_col)),
                         "bake_vs_map": stats(c(got, direct)), "per_vertex": stats(c(old, true_col))},
        "colour_error_on_streak_faces": {"faces": int((edge > 0.3).sum()),
                                         "samples": int((edge[s.faces] > 0.3).sum()),
                                         "baked": stats(c(got, true_col)[edge[s.faces] > 0.3]),
                                         "map_direct": stats(c(direct, true_col)[edge[s.faces] > 0.3]),
                                         "per_vertex": stats(c(old, true_col)[edge[s.faces] > 0.3])},
        "faces": int(ss.F.shape[0]),
        "faces_uv_edge_over_0.3": {"input": int((own_edge > 0.3).sum()), "per_vertex": int((edge > 0.3).sum()),
                                   "baked": int((baked_edge > 0.3).sum())},
    }
    return res


def table(cells: list[dict]) -> str:
    lines = ["| source points | colour error | mean | median | p95 | max |", "|---|---|---|---|---|---|"]
    for c in cells:
        r = c["row"]
        for where, d in (("all", r["colour_error"]), ("on the old streak faces", r["colour_error_on_streak_faces"])):
            for k, label in (("baked", "baked (new)"), ("map_direct", "map direct"), ("bake_vs_map", "bake − map"),
                             ("per_vertex", "per-vertex (old)")):
                if k in d:
                    v = d[k]
                    lines.append(f"| {where} | {label} | {v['mean']:.2f} | {v['median']:.2f} | {v['p95']:.1f} | {v['max']:.1f} |")
        f = r["faces_uv_edge_over_0.3"]
        lines += ["", f"Faces with a UV edge over 0.3 of the sheet (streaks), of {r['faces']}: input {f['input']}, "
                      f"per-vertex {f['per_vertex']}, baked {f['baked']}. Bake: {r['bake_seconds']:.1f} s at "
                      f"{r['texture_size']}², layout `{r['source_layout']}`; the map's position error: mean "
                      f"{r['position_error_rel']['mean']:.4f} of the diagonal."]
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="texture_bake")
    ap.add_argument("--demo", type=Path, default=None, help="a demo output folder (default: run demo --quick once)")
    ap.add_argument("--samples", type=int, default=20_000)
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--fresh", action="store_true")
    a = ap.parse_args(argv)
    bench = Benchmark("texture_bake", code_paths=CODE_PATHS, caption=CAPTION, fresh=a.fresh)
    params = {"pair": "demo --quick --seed 0" if a.demo is None else str(a.demo), "samples": a.samples, "size": a.size}
    bench.cell(params, lambda: one(_demo_pair(a.demo), a.samples, a.size))
    print(bench.render(table))


if __name__ == "__main__":
    main()
