"""Where a map-table cell's distortion sits: its excess over 4 by distance to the source's cut and by region.

    .venv/bin/python benchmarks/map_excess_where.py PAIR [--method fast] [--out benchmarks/results/map_trials.jsonl]

Reads the per-face energies the table's cell left in ``benchmarks/cache/faces_{PAIR}_{METHOD}.npz`` (the
vertex map, both shapes at unit area) and the cell's cached source fit (its cut), and appends one record:
for bands of edge-graph distance to the cut (in units of √(source area)) and for the cells of a 4 × 3 × 3
grid over the source's bounding box (x, y, z; the cow faces +x, y up), each band's or cell's share of the
area, share of the area-weighted excess Σ A_t (D_t − 4)₊ and mean D. No training: an analysis of a cell.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

BANDS = [(0.0, 0.02), (0.02, 0.05), (0.05, 0.1), (0.1, 0.2), (0.2, np.inf)]
GRID = np.array([4, 3, 3])


def excess_shares(V: np.ndarray, F: np.ndarray, sd: np.ndarray, cut_vertices: np.ndarray) -> dict:
    """The shares of a per-face energy ``sd`` (#F,) on the mesh (V #V by 3, F #F by 3) by cut distance and grid cell."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra

    from neuralatlas.geometry.clean import triangle_areas
    from neuralatlas.geometry.topology import unique_edges

    E = unique_edges(F)[0]
    L = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    G = sp.coo_matrix((L, (E[:, 0], E[:, 1])), shape=(len(V),) * 2).tocsr()
    dist = dijkstra(G, directed=False, indices=cut_vertices, min_only=True)
    A = triangle_areas(V, F)
    d = np.minimum(sd, 1e6)
    ex = A * np.maximum(d - 4.0, 0.0)
    fd = dist[F].mean(1) / np.sqrt(A.sum())

    def share(k):
        return {"area": float(A[k].sum() / A.sum()), "excess": float(ex[k].sum() / ex.sum()),
                "mean": float((A[k] * d[k]).sum() / max(A[k].sum(), 1e-300))}

    c = V[F].mean(1)
    cell = np.minimum(((c - V.min(0)) / (V.max(0) - V.min(0)) * GRID).astype(int), GRID - 1)
    cells = {f"{x}{y}{z}": share((cell == [x, y, z]).all(1)) for x, y, z in {tuple(r) for r in cell}}
    return {"mean": float((A * d).sum() / A.sum()),
            "cut_distance": {f"[{lo:g}, {hi:g})": share((fd >= lo) & (fd < hi)) for lo, hi in BANDS},
            "grid_cells": dict(sorted(cells.items(), key=lambda kv: -kv[1]["excess"]))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("pair")
    ap.add_argument("--method", default="fast")
    ap.add_argument("--out", type=Path, default=HERE / "results" / "map_trials.jsonl")
    a = ap.parse_args(argv)
    import benchmarks.map_benchmark as mb
    from benchmarks.common import git_record, load_average, machine_record

    faces = mb.CACHE / f"faces_{a.pair}_{a.method}.npz"
    if not faces.exists():
        ap.error(f"no {faces}: run the table's cell first (benchmarks/map_benchmark.py)")
    z = np.load(faces)
    (src, _), _ = mb._fitted(a.pair, 60.0)
    cut = np.unique(src.surface.cut_edges)
    rec = {"analysis": f"where the excess of the {a.method} cell sits, benchmarks/map_excess_where.py",
           "pair": a.pair, "method": a.method, "faces_file": faces.name,
           "faces_sha1": hashlib.sha1(faces.read_bytes()).hexdigest()[:12], **git_record(mb.CODE_PATHS),
           "machine": machine_record(), "load": load_average(),
           "utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
           **excess_shares(z["V"], z["F"], z["sd"], cut)}
    with open(a.out, "a") as f:
        f.write(json.dumps(rec) + "\n")
    print(json.dumps({k: rec[k] for k in ("pair", "method", "mean", "cut_distance")}, indent=1))
    print("top cells:", json.dumps(dict(list(rec["grid_cells"].items())[:4])))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
