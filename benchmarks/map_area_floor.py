"""How much of a map's distortion is area the two shapes do not share: a floor from keypoint regions (issue 14).

    .venv/bin/python benchmarks/map_area_floor.py [PAIR] [--run-cell | --images benchmarks/cache/area_floor/PAIR_fast.npz | --plot]

The symmetric Dirichlet of a face factors exactly into an area part and a conformal part: with J = σ₁σ₂ the
face's area ratio and K = (σ₁/σ₂ + σ₂/σ₁)/2 ≥ 1 its conformal distortion,

    SD = σ₁² + σ₂² + σ₁⁻² + σ₂⁻² = 2 K (J + 1/J),

so SD − 4 = [2(J + 1/J) − 4] + 2(K − 1)(J + 1/J): the *area excess* (what a conformal map with the same area
ratios pays) plus the *conformal excess*. Since x + 1/x is convex, a map that sends a region of source area a
(unit-area shapes) onto a region of target area b pays at least the region's share a · 2(b/a + a/b) of the
mean SD, whatever it does inside it. Summed over regions that correspond, that is a floor on the mean SD of
every map that keeps them (sends region i onto region i, without folds or overlaps, so that its image has
area share bᵢ): the *region floor*, a lower bound that no map need reach. The regions here are the geodesic Voronoi cells (edge-graph
distances) of every keypoint row of the pair's files, constraints and held-out points alike, on each shape at
unit area; they correspond only as far as the keypoints do, so the floor is an estimate of what the area
mismatch alone costs, not a bound on every map (the delivered cow → spot map does not keep the cells: the
tail end's cell takes 1.6 % of its image, where spot's cell there holds 10.2 % of spot).

For the limbs (``LIMB_TIPS``: the cow's hooves and tail end) a second estimate, the *tube floor*: the limb as a
tube from its tip to where its circumference first triples (:func:`tube_length`), mapped onto the target's
tube from the same tip by the best monotone axial map (``benchmarks.map_limbs.tube_floor``, the least over the
target tube's length), beside the map's own mean SD on the source tube.

With ``--run-cell`` the map table's ``fast`` cell of the pair is run again (300 s, fits cached; the package
untouched), its vertex images and metrics kept in ``benchmarks/cache/area_floor/`` (``--images`` reads them
back), and the delivered vertex map's mean SD split into its area and conformal excess, over the whole surface
and per region, with the share of the map's image area that each source region's image takes
(``image_share``: of the image, not of the target, so overlaps and uncovered parts do not show in it) beside the
target region's own share. With ``--run-cell`` or ``--images`` one record is appended to
``benchmarks/results/map_trials.jsonl`` (commit, code tree, machine, load before and after); ``--plot`` draws
the picture from the last cow → spot record and appends nothing.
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

from benchmarks.map_limbs import edge_graph, uncut_mesh  # noqa: E402
from neuralatlas.geometry.clean import triangle_areas as face_areas  # noqa: E402  (areas (#F,) of F on V)

OUT = HERE / "results" / "map_trials.jsonl"
CACHE = HERE / "cache" / "area_floor"


def region_labels(V: np.ndarray, F: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Per face (#F,): the keypoint (index into K) nearest to the face: the least mean edge-graph geodesic
    distance to its three vertices (the face's geodesic Voronoi cell, up to faces that a cell boundary crosses)."""
    from scipy.sparse.csgraph import dijkstra

    D = dijkstra(edge_graph(V, F), indices=np.asarray(K, dtype=np.int64))  # (len(K), #V)
    return D[:, F].mean(axis=2).argmin(axis=0)


def region_floor_terms(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per region (R,): aᵢ · 2(bᵢ/aᵢ + aᵢ/bᵢ) = 2(bᵢ + aᵢ²/bᵢ), region i's share of :func:`region_floor`.

    0 where both shares are 0; inf where exactly one is (no map sends an empty region onto a region of
    positive area, or a region of positive area onto an empty one).
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = 2.0 * (b + a * a / b)
    t = np.where((a > 0) & (b > 0), t, np.where((a > 0) | (b > 0), np.inf, 0.0))
    return t


def region_floor(a: np.ndarray, b: np.ndarray) -> float:
    """Σᵢ aᵢ · 2(bᵢ/aᵢ + aᵢ/bᵢ): a lower bound on the mean SD of a map sending region i (area share aᵢ) onto
    region i (bᵢ) without folds or overlaps (a bound, not always reached).

    ``a``, ``b``: (R,) area shares of the regions on the source and the target, each summing to 1. Equals 4
    when the shares agree; a region empty on one side only makes it infinite. Why it is a floor: per face
    SD ≥ 2(J + 1/J) (J the face's area ratio; equality for a conformal face), and x + 1/x is convex, so over
    the faces of a region of source area a and image area b, Σₜ aₜ 2(Jₜ + 1/Jₜ) ≥ a · 2(b/a + a/b).
    """
    return float(region_floor_terms(a, b).sum())


def split_distortion(Vs: np.ndarray, F: np.ndarray, Vi: np.ndarray) -> dict:
    """Per face of the PL map Vs[F] → Vi[F] (both at unit area): ``sd``, ``J`` (area ratio), ``K`` (conformal).

    J is the ratio of unsigned areas (a flipped face counts as its mirror image, as the symmetric Dirichlet
    does); K = sd / (2(J + 1/J)). Faces whose image collapsed (J = 0, or sd not finite) get inf in all three.
    """
    from neuralatlas.metrics import face_symmetric_dirichlet

    sd = face_symmetric_dirichlet(Vs, F, Vi)
    J = face_areas(Vi, F) / np.maximum(face_areas(Vs, F), 1e-300)
    bad = ~np.isfinite(sd) | (J <= 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        K = np.where(bad, np.inf, sd / (2.0 * (J + 1.0 / J)))
    return {"sd": np.where(bad, np.inf, sd), "J": np.where(bad, np.inf, J), "K": K}


LIMB_TIPS = {"cow_spot": [0, 1, 2, 3, 6]}  # keypoint rows at the tip of a limb: four hooves, the tail end


def tube_length(D: np.ndarray, a: np.ndarray, *, bands: int = 60, width: float = 0.02, jump: float = 3.0) -> float:
    """Length of the tube that ends at a tip: where the circumference first exceeds ``jump`` × the tip's.

    ``D``: (#V,) geodesic distance from the tip (units of √area), ``a``: (#V,) vertex area shares. The
    circumference profile is the area per band of ``width`` divided by the width; the tip's circumference is
    the median over the first 5 bands.
    """
    b = np.floor(D / width).astype(np.int64)
    ok = (b >= 0) & (b < bands)
    c = np.bincount(b[ok], weights=a[ok], minlength=bands) / width
    ref = float(np.median(c[:5]))
    over = np.flatnonzero(c[5:] > jump * ref)
    return float(width * (5 + over[0])) if len(over) else float(width * bands)


def tube_floors(pair: str, Vs, Fs, Ks, Vt, Ft, Kt, sd: np.ndarray | None = None) -> dict:
    """Per limb tip of ``pair``: the least SD of a monotone axial map of the source's tube onto the target.

    The source's tube runs from the tip to :func:`tube_length`; its image on the target is the tube from the same
    tip of any length (the least over 30 lengths): ``benchmarks.map_limbs.tube_floor`` on the measured
    circumference profiles. With ``sd`` (the map's per-face SD on the source), the map's own mean over the faces
    of the source's tube beside it.
    """
    from benchmarks.map_limbs import geodesics, tube_floor

    Ds, as_ = geodesics(Vs, Fs, Ks)
    Dt, at = geodesics(Vt, Ft, Kt)
    A = face_areas(Vs, Fs)
    out = {}
    for tip in LIMB_TIPS.get(pair, []):
        Ls = tube_length(Ds[tip], as_)
        floors = {round(Lt, 3): tube_floor(Ds, as_, tip, Ls, Dt, at, tip, Lt) for Lt in np.linspace(0.04, 0.8, 30)}
        Lt = min(floors, key=floors.get)
        inside = Ds[tip][Fs].max(axis=1) <= Ls
        r = {"length_src": round(Ls, 3), "length_tgt_best": Lt, "floor": round(float(floors[Lt]), 3),
             "area_share": round(float(A[inside].sum() / A.sum()), 4)}
        if sd is not None:
            ok = inside & np.isfinite(sd)
            r["map_sd_mean"] = round(float((A * sd)[ok].sum() / A[ok].sum()), 3)
        out[int(tip)] = r
    return out


def _unit(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    return V / np.sqrt(face_areas(V, F).sum())


def analyse(pair: str, images: Path | None) -> dict:
    import benchmarks.map_benchmark as mb
    from neuralatlas.io.keypoints import read_keypoints

    (src, tgt), _ = mb._fitted(pair, 60.0)
    Vs, Fs = uncut_mesh(src.surface)
    Vt, Ft = uncut_mesh(tgt.surface)
    area_t = float(face_areas(Vt, Ft).sum())  # π: the normalised coordinates the cell's images are in
    Vs, Vt = _unit(Vs, Fs), _unit(Vt, Ft)
    Ks = src.surface.vmap[read_keypoints(mb.PAIRS[pair]["src"][1]).indices]
    Kt = tgt.surface.vmap[read_keypoints(mb.PAIRS[pair]["tgt"][1]).indices]
    ls, lt = region_labels(Vs, Fs, Ks), region_labels(Vt, Ft, Kt)
    As, At = face_areas(Vs, Fs), face_areas(Vt, Ft)
    R = len(Ks)
    a = np.bincount(ls, As, R) / As.sum()
    b = np.bincount(lt, At, R) / At.sum()
    out = {"pair": pair, "regions": R, "source_share": a.round(4).tolist(), "target_share": b.round(4).tolist(),
           "region_floor": round(region_floor(a, b), 4),
           "region_floor_terms": [round(float(x), 4) for x in region_floor_terms(a, b)]}
    if images is None:
        out["tubes"] = tube_floors(pair, Vs, Fs, Ks, Vt, Ft, Kt)
        return out
    z = np.load(images)
    if (z["V"].shape != Vs.shape or z["F"].shape != Fs.shape or not np.array_equal(z["F"], Fs)
            or not np.allclose(z["V"] / np.sqrt(face_areas(z["V"], Fs).sum()), Vs)):
        raise SystemExit(f"{images}: the images are of another source mesh than the cached fits'")
    Vi = z["X"] / np.sqrt(area_t)
    d = split_distortion(Vs, Fs, Vi)
    ok = np.isfinite(d["sd"])
    w = As * ok
    sd, J, K = (np.where(ok, d[k], 0.0) for k in ("sd", "J", "K"))
    area_part = 2.0 * (J + np.where(ok, 1.0 / np.where(ok, J, 1.0), 0.0))
    conf_part = sd - area_part
    mean = lambda x, m=slice(None): float((w[m] * x[m]).sum() / max(w[m].sum(), 1e-300))  # noqa: E731
    img = np.bincount(ls, face_areas(Vi, Fs) * ok, R)
    out["tubes"] = tube_floors(pair, Vs, Fs, Ks, Vt, Ft, Kt, np.where(ok, d["sd"], np.nan))
    out.update({
        "map": {"sd_mean": round(mean(sd), 4), "area_part_mean": round(mean(area_part), 4),
                "area_excess": round(mean(area_part) - 4.0, 4), "conformal_excess": round(mean(conf_part), 4),
                "collapsed_area": round(float(As[~ok].sum() / As.sum()), 6), "faces": int(len(Fs))},
        "per_region": {int(k): {"source_share": round(float(a[k]), 4), "target_share": round(float(b[k]), 4),
                                "image_share": round(float(img[k] / img.sum()), 4),
                                "sd_mean": round(mean(sd, ls == k), 3),
                                "area_excess": round(mean(area_part, ls == k) - 4.0, 3),
                                "conformal_excess": round(mean(conf_part, ls == k), 3)} for k in range(R)},
    })
    return out


def run_cell(pair: str) -> tuple[Path, dict]:
    """The map table's ``fast`` cell of ``pair`` (300 s, fits 60 s cached), its vertex images saved."""
    import benchmarks.map_benchmark as mb
    from neuralatlas.io.keypoints import read_keypoints
    from neuralatlas.maps.pair import map_surfaces
    from neuralatlas.maps.surface_to_surface import pair_preset, source_vertex_images

    from benchmarks.common import git_record, load_average

    (src, tgt), fit_secs = mb._fitted(pair, 60.0)
    started, load0 = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"), load_average()
    cut, cons, held = mb.pair_rows(pair)
    tmp = Path(tempfile.mkdtemp())
    kps, hos = [], []
    for side in ("src", "tgt"):
        vts = mb.PAIRS[pair][side][1]
        kps.append(read_keypoints(mb._subset(vts, cut + cons, tmp / f"{side}_kp.vts")))
        hos.append(read_keypoints(mb._subset(vts, held, tmp / f"{side}_held.vts")))
    p = map_surfaces(src, tgt, kps[0], kps[1], pair_preset("fast", budget_s=300.0), heldout=(hos[0], hos[1]))
    V, F, X = source_vertex_images(p.H, src, tgt)
    CACHE.mkdir(parents=True, exist_ok=True)
    path = CACHE / f"{pair}_fast.npz"
    np.savez_compressed(path, V=V, F=F, X=X)
    m = p.meta["metrics"]
    keep = ("vm_sd_mean", "vm_sd_median", "vm_sd_p99", "vm_flipped_area", "vm_collapsed_area", "vm_coverage",
            "heldout_keypoint_error_rel", "seconds", "iterations")
    cell = {"cell": {k: m.get(k) for k in keep}, "fit_seconds": fit_secs, "cell_utc": started + " (start)",
            "cell_load_before": load0, "cell_load_after": load_average(),
            "cell_commit": git_record(mb.CODE_PATHS).get("commit")}
    path.with_suffix(".json").write_text(json.dumps(cell))  # read back by --images
    return path, cell


REGION_NAMES = {"cow_spot": ["front-left leg", "front-right leg", "back-left leg", "back-right leg", "muzzle",
                             "between the horns", "tail end", "top of the back", "belly"]}


def plot(rec: dict, path: Path) -> Path:
    """Bar chart of a record's per-region contributions to the mean SD's excess over 4 (area / conformal)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    regs = rec["per_region"]
    keys = sorted(regs, key=int)
    names = REGION_NAMES.get(rec["pair"]) or [f"keypoint {k}" for k in keys]
    a = np.array([regs[k]["source_share"] for k in keys])
    area = a * np.array([regs[k]["area_excess"] for k in keys])
    conf = a * np.array([regs[k]["conformal_excess"] for k in keys])
    fig, ax = plt.subplots(figsize=(9, 4.2))
    y = np.arange(len(keys))
    ax.barh(y, area, color="#4c72b0", label="area excess: 2(J + 1/J) − 4")
    ax.barh(y, conf, left=area, color="#dd8452", label="conformal excess: 2(K − 1)(J + 1/J)")
    ax.set_yticks(y, [f"{n} ({100 * s:.1f} % of the area)" for n, s in zip(names, a)])
    ax.invert_yaxis()
    m = rec["map"]
    ax.set_xlabel("contribution to the mean SD's excess over 4: area share × the region's mean excess")
    ax.set_title(f"{rec['pair']}, fast at 300 s: mean SD {m['sd_mean']:.2f} = 4 + {m['area_excess']:.2f} (area) "
                 f"+ {m['conformal_excess']:.2f} (conformal); region floor {rec['region_floor']:.2f}", fontsize=9)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("pair", nargs="?", default="cow_spot", choices=["cow_spot", "ant", "teddy"])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--run-cell", action="store_true", help="run the table's fast cell (300 s) and split its map")
    g.add_argument("--images", type=Path, help="a kept cell's vertex images (V, F, X) to split")
    g.add_argument("--plot", action="store_true",
                   help="only draw benchmarks/results/map_excess_regions_PAIR.png from the pair's last record in --out")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--note", default="")
    args = ap.parse_args(argv)
    if args.plot:
        recs = [json.loads(line) for line in open(args.out) if "map_area_floor" in line]
        recs = [r for r in recs if r.get("pair") == args.pair and "per_region" in r]
        if not recs:
            raise SystemExit(f"no map_area_floor record of {args.pair} with a map in {args.out}")
        print(plot(recs[-1], HERE / "results" / f"map_excess_regions_{args.pair}.png"))
        return 0
    import torch

    torch.set_num_threads(1)
    import benchmarks.map_benchmark as mb
    from benchmarks.common import git_record, load_average, machine_record

    rec = {"trial": f"benchmarks/map_area_floor.py (issue 14); {args.note}",
           **git_record([*mb.CODE_PATHS, "benchmarks/map_area_floor.py"]), "machine": machine_record(),
           "started_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
           "load_before": load_average()}
    images = args.images
    if args.run_cell:
        images, cell = run_cell(args.pair)
        rec.update(cell)
    elif images is not None and images.with_suffix(".json").exists():
        rec.update(json.loads(images.with_suffix(".json").read_text()), images=str(images))
    rec.update(analyse(args.pair, images))
    rec["load_after"] = load_average()
    with open(args.out, "a") as f:
        f.write(json.dumps(rec) + "\n")
    print(json.dumps({k: v for k, v in rec.items() if k not in ("machine", "code_tree")})[:6000])
    return 0


if __name__ == "__main__":
    sys.exit(main())
