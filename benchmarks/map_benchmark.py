"""Benchmark: surface-to-surface maps, pairs × methods, resumable cell by cell.

    .venv/bin/python benchmarks/map_benchmark.py [--budget 300] [--fit-budget 60] [--cells PAIR:METHOD,...]
    .venv/bin/python benchmarks/map_benchmark.py --render      # table and pictures from the finished cells

Pairs (both shapes cut through the ``cut`` keypoints, the ``constraints`` are interior
keypoint constraints, every other keypoint is held out and only measured):

* ``cow_spot``: cow → spot, keypoints picked once by geometry (benchmarks/data/cow.txt,
  spot.txt: vertex indices in the OBJ files' own ``v`` order, rows: front-left, front-right, back-left,
  back-right leg tip, muzzle, between the horns, and three held-out points: tail end, and the highest
  and lowest midline points halfway between the front and back leg tips (top of the back, belly));
  cut through the six constraint rows in the order ``map`` picks by default (``--cut-order auto``).
  Until 18 December 2026 spot.txt held indices into trimesh's UV-split vertex list (3225 vertices,
  not the file's 2930), so on spot every keypoint sat somewhere else and no map could be right;
  the cow's "belly" sat between the front legs;
* ``ant``: ant_1 → ant_2 (SHREC'07): cut through the nine extremities (antenna tips, leg tips,
  abdomen tip) in the ``auto`` order, head and thorax as interior constraints, the ten others
  (antenna bases, leg roots, thorax) held out. Until 18 December 2026 the ant was cut through six
  farthest-point keypoints with four more as interior constraints: three limbs then lay inside
  the disk, compressed to slivers, and carried the whole tail (proxy mean 457, median 4.95);
* ``teddy``: teddy_1 → teddy_2 (SHREC'07, the rows of the earlier benchmark, in their given order).

Both shapes of a pair are cut as ``neuralatlas map`` cuts them by default (``--cut-spread auto``:
:func:`neuralatlas.preparation.choose_cut_spread` keeps the spread of 0, 1, 4 whose disks
correspond best; its choice, scores and seconds are in every row and cached in benchmarks/cache/).
Methods: ``proxy`` (H = R, no optimisation), ``paper`` (the paper's formulation),
``fast-mlp`` (the previous fast map: the MLP h alone), ``fast`` (MLP then vertex stage), each
with the same map budget (``--budget``), ``fast-180`` (the new map at 180 s, so that both
fits and the map take ≤ 5 minutes) and ``fast-chain`` (``fast`` on the plain chain cut,
``--cut-spread 0``, the cut of every row before 20 December 2026). The fits (fast preset,
``--fit-budget`` s each) are done once per pair and cut, and cached in benchmarks/cache/ (not
committed); their seconds are recorded.

Every cell runs in its own process (so its peak memory is its own), torch on ``--threads``
threads (1), and is a cell of the shared store (:class:`benchmarks.common.Benchmark`:
benchmarks/results/map.cells.jsonl with commit, code tree, machine, threads and the load average
before and after; a cell already measured on the same code is skipped). Evaluation is outside
the clock. map.json and map.md are rendered from whatever cells exist. The cells measured before
the shared store (by commits up to 6a7df7f, threads 1-2, some from uncommitted trees) are kept in
map_cells.jsonl and map_cells_superseded.jsonl as history.
"""
from __future__ import annotations

import argparse
import functools
import hashlib
import json
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
from benchmarks.common import DATA, Benchmark, markdown_table  # noqa: E402

SHREC = DATA / "shrec07"
MESHES = DATA / "meshes"
RESULTS = HERE / "results"
CACHE = HERE / "cache"
PICTURES = RESULTS  # where table() draws the per-face pictures

CODE_PATHS = ["benchmarks/map_benchmark.py", "benchmarks/data/cow.txt", "benchmarks/data/spot.txt", "src/neuralatlas/maps",
              "src/neuralatlas/metrics", "src/neuralatlas/preparation.py", "src/neuralatlas/prepared",
              "src/neuralatlas/geometry/cut.py", "src/neuralatlas/viz/collection_sections.py"]
CAPTION = ("Surface-to-surface maps, the delivered vertex map: every source vertex sent through the map, each source "
           "triangle mapped linearly onto the triangle of its vertices' images, both shapes at unit area "
           "(`neuralatlas.metrics.vertex_map_distortion`). Same map training budget for every method of a pair (the "
           "*budget* in the method column; `fast-180` is the new map at 180 s so that both fits and the map fit in 5 "
           "minutes); *train s* is the measured training time, evaluation outside the clock; both fits (fast preset) "
           "are shared by every method of a pair, their seconds in *fits s*; every row but `fast-chain` is on the cut "
           "`map --cut-spread auto` picks (*cut*: the spread α, chosen in *choice s*), `fast-chain` on the plain "
           "chain (α = 0); peak memory is the cell's own process; "
           "torch on 1 thread. Held-out error: mean distance of the held-out keypoints relative to the target's "
           "bounding-box diagonal.")

PAIRS = {
    "cow_spot": dict(src=(MESHES / "cow.obj", HERE / "data" / "cow.txt"), tgt=(MESHES / "spot.obj", HERE / "data" / "spot.txt"),
                     cut=[0, 1, 2, 3, 4, 5], constraints=[], order="auto"),
    # the nine extremities (antenna tips, six leg tips, abdomen tip) cut through, head and thorax as constraints
    "ant": dict(src=(SHREC / "ant_1.obj", SHREC / "ant_1.vts"), tgt=(SHREC / "ant_2.obj", SHREC / "ant_2.vts"),
                cut=[0, 2, 4, 6, 8, 10, 12, 14, 20], constraints=[16, 18], order="auto"),
    "teddy": dict(src=(SHREC / "teddy_1.obj", SHREC / "teddy_1.vts"), tgt=(SHREC / "teddy_2.obj", SHREC / "teddy_2.vts"),
                  cut=[22, 7, 12, 13, 9, 23], constraints=[0, 15, 16, 21], order="given"),
}
METHODS = ["proxy", "paper", "fast-mlp", "fast", "fast-180", "fast-chain"]


def _rows(vts: Path) -> list[str]:
    return [l for l in vts.read_text().splitlines() if l.strip()]


@functools.lru_cache(maxsize=None)
def pair_rows(name: str) -> tuple[list[int], list[int], list[int]]:
    """The keypoint rows of a pair: cut (in the order the shapes are cut through), constraints, held out.

    ``order="auto"``: the cut rows in the order ``neuralatlas map`` uses by default
    (:func:`neuralatlas.preparation.common_cut_order`, the shortest chain on both shapes);
    ``"given"``: the order written above.
    """
    p = PAIRS[name]
    n = len(_rows(p["src"][1]))
    cut, cons = list(p["cut"]), list(p["constraints"])
    if p.get("order") == "auto":
        from neuralatlas.geometry.io import read_mesh
        from neuralatlas.io.keypoints import read_keypoints
        from neuralatlas.preparation import common_cut_order

        kps = [read_keypoints(p[side][1]).take(cut) for side in ("src", "tgt")]
        order = common_cut_order([read_mesh(p[side][0]).V for side in ("src", "tgt")], kps)
        cut = [cut[i] for i in order]
    held = [i for i in range(n) if i not in cut + cons]
    return cut, cons, held


def _subset(vts: Path, rows: list[int], out: Path) -> Path:
    """The given rows of a keypoint file, written to ``out`` with the input's suffix (``.vts`` or ``.txt``)."""
    lines = _rows(vts)
    out = out.with_suffix(vts.suffix)
    out.write_text("\n".join(lines[i] for i in rows) + "\n")
    return out


def cut_choice(name: str) -> dict:
    """What ``map``'s ``--cut-spread auto`` picks for the pair (cached): ``{"spread", "scores", "seconds"}``."""
    import time

    from neuralatlas.preparation import CUT_SPREAD_CANDIDATES, choose_cut_spread

    cut, _, _ = pair_rows(name)
    key = _cut_key(name, cut) + "_" + "-".join(f"{a:g}" for a in CUT_SPREAD_CANDIDATES)
    path = CACHE / f"{name}_cutchoice_{key}.json"
    if path.exists():
        return json.loads(path.read_text())
    tmp = Path(tempfile.mkdtemp())
    t = time.perf_counter()
    c = choose_cut_spread([PAIRS[name][s][0] for s in ("src", "tgt")],
                          [_subset(PAIRS[name][s][1], cut, tmp / f"{s}_cut.vts") for s in ("src", "tgt")])
    doc = {**c.as_dict(), "seconds": round(time.perf_counter() - t, 2)}
    CACHE.mkdir(exist_ok=True)
    path.write_text(json.dumps(doc))
    return doc


def _cut_key(name: str, cut: list[int]) -> str:
    # the key names the cut keypoints' content, not only their rows: a corrected keypoint file
    # must not reuse a fit cut through the old points
    rows = "\n".join(_rows(PAIRS[name][s][1])[i] for s in ("src", "tgt") for i in cut)
    return hashlib.sha1(rows.encode()).hexdigest()[:8]


def _fitted(name: str, fit_budget: float, spread: float | None = None):
    """The two fitted maps of a pair (cached) and their fit seconds, cut with ``spread`` (default: the choice of
    :func:`cut_choice`, as ``map`` makes it)."""
    import neuralatlas as na
    from neuralatlas.maps import fit_surface_map, preset
    from neuralatlas.maps.surface_map import NeuralSurfaceMap

    cut, _, _ = pair_rows(name)
    spread = cut_choice(name)["spread"] if spread is None else spread
    CACHE.mkdir(exist_ok=True)
    out, secs = [], []
    tmp = Path(tempfile.mkdtemp())
    for side in ("src", "tgt"):
        obj, vts = PAIRS[name][side]
        rows = "\n".join(_rows(vts)[i] for i in cut)
        key = hashlib.sha1(rows.encode()).hexdigest()[:8]
        tag = f"_spread{spread:g}" if spread else ""   # the chain's fits keep their earlier names
        path = CACHE / f"{name}_{side}_{fit_budget:.0f}_cut{'-'.join(map(str, cut))}_{key}{tag}.npz"
        if path.exists():
            m = NeuralSurfaceMap.load(path)
        else:
            surf = na.prepare(obj, cut_through=_subset(vts, cut, tmp / f"{side}_cut.vts"), cut_spread=spread)
            m = fit_surface_map(surf, preset("fast", budget_s=fit_budget))
            m.save(path)
        out.append(m)
        secs.append((m.meta.get("fit") or {}).get("seconds") or m.meta.get("seconds"))
    return out, secs


def run_cell(pair: str, method: str, budget: float, fit_budget: float) -> dict:
    import numpy as np

    from neuralatlas.io.keypoints import read_keypoints
    from neuralatlas.maps.pair import map_surfaces
    from neuralatlas.maps.planar import PlanarMapConfig, ResidualPlanarMap
    from neuralatlas.maps.surface_to_surface import (CompositeMap, pair_preset, source_vertex_images)
    from neuralatlas.metrics import face_symmetric_dirichlet

    spread = 0.0 if method == "fast-chain" else cut_choice(pair)["spread"]
    (src, tgt), fit_secs = _fitted(pair, fit_budget, spread)
    cut, cons, held = pair_rows(pair)
    tmp = Path(tempfile.mkdtemp())
    kps, hos = [], []
    for side in ("src", "tgt"):
        vts = PAIRS[pair][side][1]
        kps.append(read_keypoints(_subset(vts, cut + cons, tmp / f"{side}_kp.vts")))
        hos.append(read_keypoints(_subset(vts, held, tmp / f"{side}_held.vts")))
    preset_name = {"proxy": "fast-mlp", "fast-180": "fast", "fast-chain": "fast"}.get(method, method)
    b = 180.0 if method == "fast-180" else budget
    cfg = pair_preset(preset_name, budget_s=b, **({"steps": 0} if method == "proxy" else {}))
    pair_ = map_surfaces(src, tgt, kps[0], kps[1], cfg, heldout=(hos[0], hos[1]))
    m = pair_.meta["metrics"]
    r = dict(m["proxy"] if method == "proxy" else {k: v for k, v in m.items() if k != "proxy"})
    r.pop("fitted", None)
    V, F, X = source_vertex_images(pair_.H if method != "proxy" else
                                   CompositeMap(ResidualPlanarMap(PlanarMapConfig(**cfg.network)),
                                                np.asarray(pair_.meta["rotation"])), src, tgt)
    d = face_symmetric_dirichlet(V / np.sqrt(np.pi), F, X / np.sqrt(np.pi))  # both shapes have area π
    RESULTS.mkdir(exist_ok=True)
    np.savez_compressed(CACHE / f"faces_{pair}_{method}.npz", V=V, F=F, sd=d)
    return {"pair": pair, "method": method, "preset": preset_name, "budget_s": b if method != "proxy" else 0.0,
            "train_seconds": m["seconds"] if method != "proxy" else 0.0, "iterations": m["iterations"],
            "fit_seconds": fit_secs, "fit_budget_s": fit_budget, "peak_rss_mb": round(
                resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
            "cut_spread": spread, "cut_choice": cut_choice(pair),
            "metrics": r, "lr_reductions": m.get("lr_reductions"), "warnings": pair_.meta["warnings"],
            "keypoints": {"cut": cut, "constraints": cons, "held_out": held}}


def table(cells: list[dict]) -> str:
    """The map table from the cells (pairs in PAIRS order, methods in METHODS order), and the pictures."""
    by = {(c["params"]["pair"], c["params"]["method"]): c for c in cells}
    rows = []
    fmt = lambda v, f: "n/a" if v is None else format(v, f)  # noqa: E731
    for pair in PAIRS:
        proxy_ho = ((by.get((pair, "proxy")) or {}).get("row") or {}).get("metrics", {}).get("heldout_keypoint_error_rel")
        for method in METHODS:
            c = by.get((pair, method))
            if c is None:
                continue
            row, r = c["row"], c["row"]["metrics"]
            rows.append([pair, f"{method} ({row['budget_s']:.0f} s)", f"{r['vm_sd_mean']:.2f}", f"{r['vm_sd_median']:.2f}",
                         f"{r['vm_sd_p99']:.1f}", f"{r['vm_sd_mean'] / r['vm_sd_median']:.2f}",
                         f"{100 * r['vm_flipped_area']:.3f}", f"{100 * r['vm_collapsed_area']:.3f}", f"{r['vm_coverage']:.3f}",
                         fmt(r.get("heldout_keypoint_error_rel"), ".4f"), fmt(proxy_ho, ".4f"), f"{row['train_seconds']:.0f}",
                         "+".join(f"{x:.0f}" for x in row["fit_seconds"] if x is not None),
                         fmt(row.get("cut_spread", 0.0), "g"), fmt((row.get("cut_choice") or {}).get("seconds"), ".0f"),
                         f"{row['peak_rss_mb']:.0f}",
                         f"{c['load_before'][0]:.1f} → {c['load_after'][0]:.1f}"])
    out = [markdown_table(["pair", "method", "SD mean", "SD median", "SD p99", "mean / median", "flipped %", "collapsed %",
                           "coverage", "held-out err", "proxy held-out", "train s", "fits s", "cut α", "choice s", "peak MB",
                           "load before → after"], rows)]
    missing = [f"{p}:{m}" for p in PAIRS for m in METHODS if (p, m) not in by]
    if missing:
        out += ["", "Not measured (yet): " + ", ".join(missing)]
    for (pair, method) in by:
        f = CACHE / f"faces_{pair}_{method}.npz"
        if f.exists() and method in ("fast", "fast-mlp", "fast-chain"):
            _picture(f, PICTURES / f"map_faces_{pair}_{method}.png", f"{pair}, {method}")
    return "\n".join(out)


def _picture(npz: Path, png: Path, title: str) -> None:
    """Per-face SD of the vertex map on the source mesh, two views, log colour scale."""
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    z = np.load(npz)
    V, F, d = z["V"], z["F"], np.where(np.isfinite(z["sd"]), z["sd"], 1e6)
    fig = plt.figure(figsize=(12, 5.5))
    norm = LogNorm(vmin=4.0, vmax=max(40.0, float(np.quantile(d, 0.999))))
    cmap = plt.get_cmap("magma_r")
    ax0 = None
    for k, (elev, azim) in enumerate([(15, -60), (15, 120)]):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        ax0 = ax0 or ax
        pc = ax.plot_trisurf(V[:, 0], V[:, 1], V[:, 2], triangles=F, linewidth=0, antialiased=False, shade=False)
        pc.set_facecolor(cmap(norm(d)))
        ax.view_init(elev=elev, azim=azim)
        lo, hi = V.min(0), V.max(0)
        ax.set_xlim(lo[0], hi[0]); ax.set_ylim(lo[1], hi[1]); ax.set_zlim(lo[2], hi[2])
        ax.set_box_aspect(hi - lo)
        ax.set_axis_off()
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=fig.axes, shrink=0.7, label="symmetric Dirichlet per source face (4 = isometry)")
    fig.suptitle(f"{title}: where the remaining distortion sits")
    fig.savefig(png, dpi=90)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--budget", type=float, default=300.0)
    ap.add_argument("--fit-budget", type=float, default=60.0)
    ap.add_argument("--threads", type=int, default=1, help="torch threads per cell (default 1)")
    ap.add_argument("--cells", default="", help="comma-separated PAIR:METHOD (default: all, in table order)")
    ap.add_argument("--one", default="", help=argparse.SUPPRESS)   # PAIR:METHOD:OUT.json, run by the driver
    ap.add_argument("--render", action="store_true", help="only render map.json / map.md from the cells")
    ap.add_argument("--fresh", action="store_true", help="measure every cell again (the stored ones are kept)")
    ap.add_argument("--results", type=Path, default=RESULTS, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        import torch

        torch.set_num_threads(a.threads)
        pair, method, out = a.one.split(":", 2)
        Path(out).write_text(json.dumps(run_cell(pair, method, a.budget, a.fit_budget)))
        return
    bench = Benchmark("map", code_paths=CODE_PATHS, caption=CAPTION, fresh=a.fresh, results=a.results,
                      command="python -m benchmarks run map")
    todo = ([tuple(c.split(":")) for c in a.cells.split(",")] if a.cells else
            [(p, m) for m in ("proxy", "fast-mlp", "paper", "fast", "fast-180", "fast-chain") for p in PAIRS])
    bad = [f"{p}:{m}" for p, m in todo if p not in PAIRS or m not in METHODS]
    if bad:
        ap.error(f"unknown cell {bad[0]}: PAIR in {', '.join(PAIRS)}, METHOD in {', '.join(METHODS)}")
    global PICTURES
    PICTURES = a.results
    if not a.render:
        for pair, method in todo:
            def one(pair=pair, method=method):
                out = Path(tempfile.mkdtemp()) / "row.json"
                subprocess.run([sys.executable, __file__, "--one", f"{pair}:{method}:{out}", "--budget", str(a.budget),
                                "--fit-budget", str(a.fit_budget), "--threads", str(a.threads)], check=True)
                return json.loads(out.read_text())
            budget = 180.0 if method == "fast-180" else (0.0 if method == "proxy" else a.budget)
            try:
                bench.cell({"pair": pair, "method": method, "budget_s": budget, "fit_budget_s": a.fit_budget}, one)
            except subprocess.CalledProcessError as e:
                print(f"cell {pair}:{method} failed ({e.returncode})", flush=True)
    print(bench.render(table))


if __name__ == "__main__":
    main()
