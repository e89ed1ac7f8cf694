"""Where the ant's map distortion comes from: its limbs and the cut through them (issue 14).

    .venv/bin/python benchmarks/map_limbs.py split [--run-cell | --faces benchmarks/cache/faces_ant_fast.npz]
    .venv/bin/python benchmarks/map_limbs.py self-floor
    .venv/bin/python benchmarks/map_limbs.py cut-trial {tree,spread,guided} [--pair ant] [--method fast] [--order ...]

Every subcommand appends one record to ``benchmarks/results/map_trials.jsonl`` (commit, code tree, machine,
load before and after). The ant is the map table's pair ``ant`` (ant_1 → ant_2, cut through the nine
extremities in the ``auto`` order); a limb is a SHREC'07 tip row and its root row (``LIMBS``).

* ``split``: both shapes prepared with the table's cut (no fit). For every limb, the cut paths crossing its
  tube at 40 % of the tip-to-root geodesic length, and the fractions of the circumference between them: the
  chain enters an inner tip along one path and leaves along another, and the two split the limb's tube
  into two strips, whose widths each shape's shortest paths choose on their own. Beside them the *tube
  floor* of the limb: each limb as a tube with its measured circumference profile (area per band of
  geodesic distance from the tip), the best monotone axial map between the two tubes (tips and roots
  fixed) by dynamic programming, its area-weighted SD = σ₁² + σ₂² + σ₁⁻² + σ₂⁻² (σ₁ axial stretch, σ₂
  circumference ratio). With ``--run-cell`` (the table's ``fast`` cell, run again) or ``--faces`` (a cell's
  per-face energies), the mean SD of the map in each keypoint's geodesic Voronoi cell and its share of the
  excess over 4.
* ``self-floor``: the map from ant_1 to a second triangulation of itself (Loop subdivision, then quadric
  decimation to ant_2's vertex count, a rigid motion; keypoints snapped to the nearest new vertex), the
  table's ``proxy`` and ``fast`` cells: what the method reaches where the two shapes are the same surface.
* ``cut-trial``: the table's ``fast`` cell of the ant with another cut (in this process only; the package
  is untouched): ``tree`` (every path after the first starts from the interior of the previous one,
  leaving it on its left, so each inner tip is a leaf and its limb is slit along one line), ``spread``
  (the chain, each later path's edges weighted by 1 + 4ℓ/(d + ℓ/2), d the distance to the cut so far, so a
  path leaving a tip runs down the far side of the limb), ``guided`` (the source's chain as the package cuts it;
  the target's drawn along it, each source cut vertex sent to the target vertex of the nearest geodesic
  distances to all 21 keypoints). ``--order``: the cut rows in another order.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

LIMBS = [(0, 1), (2, 3), (4, 5), (6, 7), (8, 9), (10, 11), (12, 13), (14, 15), (20, 19)]
OUT = HERE / "results" / "map_trials.jsonl"


def edge_graph(V: np.ndarray, F: np.ndarray):
    """Symmetric (#V, #V) CSR matrix of edge lengths."""
    import scipy.sparse as sp

    from neuralatlas.geometry.topology import unique_edges

    E = unique_edges(np.asarray(F, dtype=np.int64))[0]
    L = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    return sp.coo_matrix((np.r_[L, L], (np.r_[E[:, 0], E[:, 1]], np.r_[E[:, 1], E[:, 0]])), shape=(len(V),) * 2).tocsr()


def geodesics(V: np.ndarray, F: np.ndarray, K: np.ndarray):
    """Edge-graph distances (len(K), #V) from the vertices K in units of √area, and vertex area shares (#V,)."""
    from scipy.sparse.csgraph import dijkstra

    from neuralatlas.geometry.clean import triangle_areas

    A = triangle_areas(V, F)
    a = np.zeros(len(V))
    for k in range(3):
        np.add.at(a, F[:, k], A / 3)
    return dijkstra(edge_graph(V, F), indices=K) / np.sqrt(A.sum()), a / a.sum()


def limb_split(V, F, cut_vertices, D, tip, L, at=0.4, width=0.05) -> list:
    """Fractions of the circumference between the cut paths crossing a limb's tube at ``at`` of its length L."""
    d = D[tip]
    band = np.flatnonzero((d > at * L) & (d < (at + width) * L))
    b1 = V[(d > (at - width) * L) & (d < at * L)].mean(0)
    b2 = V[(d > (at + width) * L) & (d < (at + 2 * width) * L)].mean(0)
    axis = (b2 - b1) / np.linalg.norm(b2 - b1)
    e1 = np.cross(axis, [0.3, 0.5, 0.8])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    P = V[band] - V[band].mean(0)
    ang = np.sort(np.arctan2(P @ e2, P @ e1)[np.isin(band, cut_vertices)])
    if len(ang) == 0:
        return []
    gaps = np.diff(np.r_[ang, ang[0] + 2 * np.pi])
    centres = ang[np.flatnonzero(gaps > 0.4)]  # one cluster per path crossing the band
    if len(centres) < 2:
        return [1.0] * len(centres)
    return np.round(np.diff(np.r_[centres, centres[0] + 2 * np.pi]) / (2 * np.pi), 3).tolist()


def _profile(D, a, tip, L, n):
    b = np.digitize(D[tip], np.linspace(0, L, n + 1)) - 1
    ok = (b >= 0) & (b < n)
    area = np.bincount(b[ok], weights=a[ok], minlength=n)
    return area / (L / n), area


def tube_floor(Ds, as_, tip_s, Ls, Dt, at, tip_t, Lt, n=24, m=120) -> float:
    """Least area-weighted SD of a monotone axial map between two tubes (circumference profiles measured)."""
    cs, As = _profile(Ds, as_, tip_s, Ls, n)
    ct, _ = _profile(Dt, at, tip_t, Lt, 4 * n)
    ok = cs > 0
    cs, As = cs[ok], As[ok]
    ct = np.maximum(np.interp((np.arange(m) + 0.5) / m, (np.arange(len(ct)) + 0.5) / len(ct), ct), 1e-12)
    dt = Lt / m
    cum = np.r_[0.0, np.cumsum(ct * dt)]
    C = np.full((len(cs) + 1, m + 1), np.inf)
    C[0, 0] = 0.0
    for i in range(len(cs)):
        width = As[i] / cs[i]
        for j in np.flatnonzero(np.isfinite(C[i])):
            jj = np.arange(j + 1, m + 1)
            s1 = (jj - j) * dt / width
            s2 = (cum[jj] - cum[j]) / ((jj - j) * dt) / cs[i]
            C[i + 1, jj] = np.minimum(C[i + 1, jj], C[i, j] + As[i] * (s1 ** 2 + s2 ** 2 + s1 ** -2 + s2 ** -2))
    return float(C[-1, -1] / As.sum())


def cell_means(V, F, sd, K) -> dict:
    """Per keypoint row: its geodesic Voronoi cell's area share, mean SD and share of the excess over 4."""
    from neuralatlas.geometry.clean import triangle_areas

    D, _ = geodesics(V, F, K)
    lab = D.argmin(0)[F].min(1)
    A = triangle_areas(V, F)
    d = np.minimum(np.where(np.isfinite(sd), sd, 1e6), 1e6)
    ex = A * np.maximum(d - 4.0, 0.0)
    return {int(k): {"area": round(float(A[lab == k].sum() / A.sum()), 4),
                     "mean": round(float((A * d)[lab == k].sum() / max(A[lab == k].sum(), 1e-300)), 3),
                     "excess": round(float(ex[lab == k].sum() / ex.sum()), 4)} for k in range(len(K))}


def uncut_mesh(surface):
    """The uncut mesh of a prepared surface: V (#V, 3) at each cleaned vertex, F (#F, 3) on them."""
    n = int(surface.J.max()) + 1
    U = np.zeros((n, 3))
    U[surface.J] = surface.V
    return U, surface.J[surface.F]


def _keypoint_rows(path: Path) -> np.ndarray:
    from neuralatlas.io.keypoints import read_keypoints

    return read_keypoints(path).indices


def split(args) -> dict:
    import benchmarks.map_benchmark as mb
    import neuralatlas as na

    cut, _, _ = mb.pair_rows("ant")
    tmp = Path(tempfile.mkdtemp())
    shapes = []
    for side in ("src", "tgt"):
        obj, vts = mb.PAIRS["ant"][side]
        s = na.prepare(obj, cut_through=mb._subset(vts, cut, tmp / f"{side}.vts"))
        U, F = uncut_mesh(s)
        K = s.vmap[_keypoint_rows(vts)]
        D, a = geodesics(U, F, K)
        shapes.append((U, F, K, D, a, np.unique(s.cut_edges)))
    limbs = {}
    for tip, root in LIMBS:
        (Us, Fs, Ks, Ds, as_, cs), (Ut, Ft, Kt, Dt, at, ct) = shapes
        Ls, Lt = Ds[tip, Ks[root]], Dt[tip, Kt[root]]
        limbs[tip] = {"root": root, "length_src": round(float(Ls), 4), "length_tgt": round(float(Lt), 4),
                      "split_src": limb_split(Us, Fs, cs, Ds, tip, Ls), "split_tgt": limb_split(Ut, Ft, ct, Dt, tip, Lt),
                      "tube_floor": round(tube_floor(Ds, as_, tip, 0.8 * Ls, Dt, at, tip, 0.8 * Lt), 3)}
    rec = {"cut_order": cut, "limbs": limbs}
    z = None
    if args.run_cell:
        r = _cell(mb, "ant", "fast", HERE / "cache" / "limbs")
        z = r.pop("faces")
        rec["cell"] = r
    elif args.faces is not None:
        z = np.load(args.faces)
        rec["faces"] = str(args.faces)
    if z is not None:
        rec["cells"] = cell_means(z["V"], z["F"], z["sd"], shapes[0][2])
    return rec


def _remesh(obj: Path, kp: Path, n_vertices: int, out: Path) -> tuple[Path, Path]:
    """A second triangulation of a mesh, rigidly moved, with its keypoints snapped to the nearest new vertex."""
    import pyvista as pv
    from scipy.spatial import cKDTree

    from neuralatlas.geometry.io import read_mesh

    m = read_mesh(obj)
    p = pv.PolyData(m.V, np.c_[np.full(len(m.F), 3), m.F].ravel()).subdivide(1, "loop")
    p = p.decimate(1 - n_vertices / p.n_points, volume_preservation=True).clean()
    V, F = np.asarray(p.points), p.faces.reshape(-1, 4)[:, 1:]
    Q, _ = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))
    Q *= np.sign(np.linalg.det(Q))
    X = V @ Q.T + np.array([0.3, -0.2, 0.1])
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in X] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F]
    (out / "ant_1_remeshed.obj").write_text("\n".join(lines) + "\n")
    _, j = cKDTree(V).query(m.V[_keypoint_rows(kp)])
    (out / "ant_1_remeshed.vts").write_text("".join(f"{k} {X[k, 0]:.6f} {X[k, 1]:.6f} {X[k, 2]:.6f}\n" for k in j))
    return out / "ant_1_remeshed.obj", out / "ant_1_remeshed.vts"


def _cell(mb, pair: str, method: str, cache: Path) -> dict:
    cache.mkdir(parents=True, exist_ok=True)
    mb.CACHE = cache
    row = mb.run_cell(pair, method, 300.0, 60.0)
    keep = ("vm_sd_mean", "vm_sd_median", "vm_sd_p99", "vm_flipped_area", "vm_collapsed_area", "vm_coverage",
            "heldout_keypoint_error_rel")
    return {"method": method, "train_seconds": row["train_seconds"], "iterations": row["iterations"],
            "metrics": {k: row["metrics"].get(k) for k in keep}, "faces": np.load(cache / f"faces_{pair}_{method}.npz")}


def self_floor(args) -> dict:
    import benchmarks.map_benchmark as mb
    from neuralatlas.geometry.io import read_mesh

    tmp = HERE / "cache" / "self_floor"
    tmp.mkdir(parents=True, exist_ok=True)
    src = mb.PAIRS["ant"]["src"]
    n_tgt = len(read_mesh(mb.PAIRS["ant"]["tgt"][0]).V)
    tgt = _remesh(src[0], src[1], n_tgt, tmp)
    mb.PAIRS["ant_self"] = {**mb.PAIRS["ant"], "tgt": tgt}
    out = {"target": "ant_1 remeshed (Loop subdivision, quadric decimation to ant_2's vertex count, rigid motion)",
           "target_vertices": len(read_mesh(tgt[0]).V), "cells": {}}
    for method in ("proxy", "fast"):
        r = _cell(mb, "ant_self", method, tmp)
        r.pop("faces")
        out["cells"][method] = r
    return out


def _guided_target_cut(mb):
    """path_through_vertices that draws the target's chain along the source's (``descriptor_guides``)."""
    from benchmarks.map_cut_variants import chain_segments, descriptor_guides, guided_chain_through_vertices
    from neuralatlas.geometry.clean import clean_mesh
    from neuralatlas.geometry.cut import path_through_vertices
    from neuralatlas.geometry.io import read_mesh

    cut = mb.pair_rows("ant")[0]
    (s_obj, s_kp), (t_obj, t_kp) = mb.PAIRS["ant"]["src"], mb.PAIRS["ant"]["tgt"]
    S, T = (clean_mesh(m.V, m.F) for m in (read_mesh(s_obj), read_mesh(t_obj)))
    Ks, Kt = S.vmap[_keypoint_rows(s_kp)], T.vmap[_keypoint_rows(t_kp)]
    guides = descriptor_guides(S.V, S.F, Ks, T.V, T.F, Kt, chain_segments(S.V, S.F, Ks[cut]))

    def path(V, F, c, spread=0.0):
        if len(V) == len(T.V) and np.array_equal(np.asarray(c), Kt[cut]):
            return guided_chain_through_vertices(V, F, c, guides)
        return path_through_vertices(V, F, c)
    return path


def cut_trial(args) -> dict:
    import benchmarks.map_benchmark as mb
    import neuralatlas.geometry.cut as gc
    import neuralatlas.preparation as prep

    from benchmarks.map_cut_variants import landmark_boundary_tree, spread_through_vertices, tree_through_vertices

    # each variant replaces the package's cut for both shapes (whatever spread prepare asks for)
    if args.variant == "tree":
        gc.path_through_vertices = lambda V, F, c, spread=0.0: tree_through_vertices(V, F, c)
        prep._landmark_boundary = landmark_boundary_tree
    elif args.variant == "spread":
        gc.path_through_vertices = lambda V, F, c, spread=0.0: spread_through_vertices(
            V, F, c, spread=args.spread, previous_only=args.previous_only)
    else:
        gc.path_through_vertices = _guided_target_cut(mb)
    if args.order:
        order = [int(x) for x in args.order.split(",")]
        real = mb.pair_rows
        mb.pair_rows = lambda name: (order, *real(name)[1:])
    pair = args.pair
    if pair != "ant" and args.variant == "guided":
        raise SystemExit("cut-trial guided: the ant only")
    tag = f"{args.variant}{args.spread:g}" if args.variant == "spread" and args.spread != 4.0 else args.variant
    tag += "prev" if args.variant == "spread" and args.previous_only else ""
    cache = HERE / "cache" / f"cut_{tag}_{pair}{'_' + args.order.replace(',', '-') if args.order else ''}"
    r = _cell(mb, pair, args.method, cache)
    z = r.pop("faces")
    s = mb._fitted(pair, 60.0)[0][0].surface
    r["cells"] = cell_means(z["V"], z["F"], z["sd"], s.vmap[_keypoint_rows(mb.PAIRS[pair]["src"][1])])
    r.update(pair=pair, variant=args.variant, cut_order=mb.pair_rows(pair)[0],
             **({"spread": args.spread, "previous_only": args.previous_only} if args.variant == "spread" else {}))
    return r


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("split")
    a.add_argument("--faces", type=Path, help="a cell's per-face energies (V, F, sd) to split by keypoint cell")
    a.add_argument("--run-cell", action="store_true", help="run the table's ant fast cell for them (300 s)")
    sub.add_parser("self-floor")
    c = sub.add_parser("cut-trial")
    c.add_argument("variant", choices=["tree", "spread", "guided"])
    c.add_argument("--order", default="")
    c.add_argument("--pair", default="ant", choices=["ant", "cow_spot", "teddy"])
    c.add_argument("--method", default="fast", choices=["proxy", "fast", "fast-180"])
    c.add_argument("--spread", type=float, default=4.0, help="spread: the weight α of 1 + α ℓ / (d + ℓ/2)")
    c.add_argument("--previous-only", action="store_true",
                   help="spread: d is the distance to the previous path only, not to the whole cut so far")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--note", default="")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    import benchmarks.map_benchmark as mb
    from benchmarks.common import git_record, load_average, machine_record

    rec = {"trial": f"benchmarks/map_limbs.py {args.cmd} (issue 14); {args.note}",
           **git_record([*mb.CODE_PATHS, "benchmarks/map_limbs.py", "benchmarks/map_cut_variants.py"]),
           "machine": machine_record(),
           "started_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"), "load_before": load_average()}
    rec.update({"split": split, "self-floor": self_floor, "cut-trial": cut_trial}[args.cmd](args))
    rec["load_after"] = load_average()
    with open(args.out, "a") as f:
        f.write(json.dumps(rec, default=lambda x: x.tolist() if hasattr(x, "tolist") else str(x)) + "\n")
    print(json.dumps({k: v for k, v in rec.items() if k not in ("machine",)}, default=str)[:4000])
    return 0


if __name__ == "__main__":
    sys.exit(main())
