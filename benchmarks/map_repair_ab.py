"""Two versions of the vertex stage's repair side by side on one pre-repair state (issue 14 trials).

    python benchmarks/map_repair_ab.py PAIR BUDGET --old-rev REV [--kw JSON] [--cap X] [--out FILE]

Runs the ``fast`` map of a map-benchmark pair (its cached 60 s fits) once, in one process on one
torch thread; at the repair it applies the repair of ``src/neuralatlas/maps/refine.py`` as
committed at ``REV`` ("old") and the working tree's ("new", with ``cap_factor`` ``--cap``) to
copies of the same vertex positions, and prints the vertex map (unit area) before ("none") and
after each: mean/median SD, flipped and collapsed area, faces above 10³, the excess over 4 of
the mean from faces above 50 and from 10–50, and how much of the flipped area and excess is on
faces with a frozen vertex (cut or keypoint face). The run continues with "new". One JSON line
per run is appended to ``--out``. A trial tool: the map table is ``map_benchmark.py``.
"""
import argparse, functools, importlib.util, inspect, json, os, subprocess, sys, tempfile, time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import benchmarks.map_benchmark as mb  # noqa: E402
import neuralatlas.maps.refine as refine  # noqa: E402
from neuralatlas.io.keypoints import read_keypoints  # noqa: E402
from neuralatlas.maps.pair import map_surfaces  # noqa: E402
from neuralatlas.maps.surface_to_surface import pair_preset  # noqa: E402
from neuralatlas.metrics.inter_surface import vertex_map_face_energy  # noqa: E402

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("pair", choices=sorted(mb.PAIRS))
ap.add_argument("budget", type=float)
ap.add_argument("--old-rev", required=True, help="git revision whose refine.py repair is 'old'")
ap.add_argument("--kw", default="{}", help="JSON PairConfig overrides")
ap.add_argument("--cap", type=float, default=25.0, help="cap_factor of the new repair")
ap.add_argument("--out", default=str(Path(tempfile.gettempdir()) / "map_repair_ab.jsonl"))
a = ap.parse_args()
torch.set_num_threads(1)
old_src = subprocess.run(["git", "-C", str(ROOT), "show", f"{a.old_rev}:src/neuralatlas/maps/refine.py"],
                         check=True, capture_output=True, text=True).stdout
old_file = Path(tempfile.mkdtemp()) / "refine_old.py"
old_file.write_text(old_src)
spec = importlib.util.spec_from_file_location("neuralatlas.maps._refine_old", old_file)
old = importlib.util.module_from_spec(spec)
spec.loader.exec_module(old)

(src, tgt), _ = mb._fitted(a.pair, 60.0)
ts = tgt.surface
At = 0.5 * np.linalg.norm(np.cross(ts.V[ts.F[:, 1]] - ts.V[ts.F[:, 0]], ts.V[ts.F[:, 2]] - ts.V[ts.F[:, 0]]), axis=1).sum()
rows, frozen = [], {}


def stats(tag, z, Q0, scale, image, Vs, Fu, first, w, info, secs):
    with torch.no_grad():
        X, N, _ = image(Q0 + z * scale)
        As = float(0.5 * torch.linalg.cross(Vs[Fu[:, 1]] - Vs[Fu[:, 0]], Vs[Fu[:, 2]] - Vs[Fu[:, 0]]).norm(dim=1).sum())
        D, ratio, _ = vertex_map_face_energy(Vs / As ** 0.5, Fu, X[first] / At ** 0.5, normals=N[first][Fu].sum(1))
    D, ratio, w_ = D.numpy(), ratio.numpy(), w.numpy()
    col = np.abs(ratio) < 1e-4
    ok = ~col & np.isfinite(D)
    d, wo = D[ok], w_[ok]
    o = np.argsort(d)
    c = np.cumsum(wo[o]) / wo.sum()
    fz = frozen["v"][Fu.numpy()].any(1)
    r = {"tag": tag, "mean": float((d * wo).sum() / wo.sum()), "median": float(d[o][np.searchsorted(c, 0.5)]),
         "flipped%": 100 * float(w_[ok & (ratio < 0)].sum()), "collapsed%": 100 * float(w_[col].sum()),
         "max": float(d.max()), "n>1e3": int((d > 1e3).sum()),
         "excess>50": float(((d - 4) * wo)[d > 50].sum() / wo.sum()),
         "excess10-50": float(((d - 4) * wo)[(d > 10) & (d <= 50)].sum() / wo.sum()),
         "flipped_frozen%": 100 * float(w_[ok & (ratio < 0) & fz].sum()),
         "excess_frozen": float(((d - 4) * wo)[fz[ok]].sum() / wo.sum()), "info": info, "s": round(secs, 1)}
    rows.append(r)
    print(json.dumps(r), flush=True)


NEW = functools.partial(refine._repair_worst_vertices, cap_factor=a.cap)


def both(z, Q0, scale, image, Vs, Fu, first, w, ss, bnd, **kw):
    J = np.asarray(ss.J)
    v = np.zeros(Vs.shape[0], bool)
    v[J[bnd.numpy()]] = True
    if kw.get("keypoint_vertices") is not None:
        v[J[kw["keypoint_vertices"].numpy()]] = True
    frozen["v"] = v
    args = (Q0, scale, image, Vs, Fu, first, w)
    stats("none", z.clone(), *args, {}, 0)
    zo = z.clone()
    kw_old = dict(kw)
    if "keypoint_faces" in inspect.signature(old._repair_worst_vertices).parameters:
        kw_old["keypoint_faces"] = kw_old.pop("keypoint_vertices", None)   # its name before session 9
    t = time.perf_counter()
    io = old._repair_worst_vertices(zo, *args, ss, bnd, **kw_old)
    stats("old", zo, *args, io, time.perf_counter() - t)
    t = time.perf_counter()
    inew = NEW(z, *args, ss, bnd, **kw)
    stats("new", z, *args, inew, time.perf_counter() - t)
    return inew


refine._repair_worst_vertices = both
cut, cons, held = mb.pair_rows(a.pair)
tmp = Path(tempfile.mkdtemp())
kps, hos = [], []
for side in ("src", "tgt"):
    vts = mb.PAIRS[a.pair][side][1]
    kps.append(read_keypoints(mb._subset(vts, cut + cons, tmp / f"{side}_kp.vts")))
    hos.append(read_keypoints(mb._subset(vts, held, tmp / f"{side}_held.vts")))
KW = json.loads(a.kw)
p = map_surfaces(src, tgt, kps[0], kps[1], pair_preset("fast", budget_s=a.budget, **KW), heldout=(hos[0], hos[1]))
m = p.meta["metrics"]
out = {"pair": a.pair, "budget": a.budget, "kw": KW, "old_rev": a.old_rev, "cap": a.cap, "rows": rows,
       "final": {k: v for k, v in m.items() if k.startswith("vm_")}, "held": m.get("heldout_keypoint_error_rel"),
       "load": os.getloadavg()}
print(json.dumps(out))
with open(a.out, "a") as f:
    f.write(json.dumps(out) + "\n")
