"""Baked texture transfer against the per-vertex transfer on the demo pair (spot → deformed spot).

Usage: python benchmarks/texture_bake.py DEMO_DIR [--samples 20000] [--size 1024]

DEMO_DIR is the output of ``neuralatlas demo`` (it needs ``spot_to_deformed.pair.npz``). The deformed
copy has spot's faces, vertex order, UVs and texture, so the true corresponding point of a source
point (input face t, barycentrics b) is (t, b) on the target and its true colour is the texture at
b · FUV[t]. Colour errors are the mean absolute RGB difference in 0..255, per sample point:

* ``baked``: the baked texture at the point vs. the true colour;
* ``map_direct``: the target texture read at the map's own image of the point (no texture baked)
  vs. the true colour: what the map's position error allows;
* ``bake_vs_map``: the baked texture vs. ``map_direct`` (the error the baking itself adds);
* ``per_vertex``: the old per-vertex transfer (target uv interpolated over the source triangle).

Writes benchmarks/results/texture_bake.json.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import time
from pathlib import Path

import numpy as np
import torch


def stats(e: np.ndarray) -> dict:
    return {"mean": float(e.mean()), "median": float(np.median(e)), "p95": float(np.quantile(e, 0.95)),
            "max": float(e.max())}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("demo", type=Path)
    ap.add_argument("--samples", type=int, default=20_000)
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "texture_bake.json")
    a = ap.parse_args()
    torch.set_num_threads(1)
    load0 = [round(x, 2) for x in os.getloadavg()]
    import neuralatlas as na
    from neuralatlas.export import bake_texture_transfer, sample_image, source_layout
    from neuralatlas.export.bake import pair_lookup
    from neuralatlas.geometry.io import read_mesh
    from neuralatlas.maps.pair import SurfacePair

    pair = SurfacePair.load(a.demo / "spot_to_deformed.pair.npz")
    ss, ts = pair.src.surface, pair.tgt.surface
    spot = read_mesh(na.data_path("spot"))
    V2 = read_mesh(a.demo / "spot_deformed.obj").V
    tex = ts.texture_image()[..., :3]
    t0 = time.perf_counter()
    baked = bake_texture_transfer(pair, size=a.size)
    bake_s = time.perf_counter() - t0
    FUV, layout = source_layout(ss)
    s = ss.sample_surface(a.samples, seed=0)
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
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).parent).stdout.strip()
    res = {
        "what": "baked vs per-vertex texture transfer on the demo pair; colour errors: mean |ΔRGB| in 0..255 per point",
        "demo": str(a.demo), "pair_command": pair.meta.get("command"), "samples": a.samples, "texture_size": a.size,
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
        "commit": commit, "machine": f"{platform.machine()}, {os.cpu_count()} CPUs", "torch_threads": 1,
        "load_average": [load0, [round(x, 2) for x in os.getloadavg()]],
    }
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
