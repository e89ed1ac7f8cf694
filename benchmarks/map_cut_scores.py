"""The free map of a cut, scored (issue 14): what ``choose_cut_spread`` sees, beside its plain mean and median.

    .venv/bin/python benchmarks/map_cut_scores.py [--pairs cow_spot ant teddy] [--spreads 0 0.5 1 4]

For each pair of the map table and each spread α, both shapes are prepared as ``map`` prepares them
(cut through the pair's cut keypoints in the table's order, ``prepare(cut_spread=α)``), and the map the two
disks give for free (every uncut source vertex sent to the target point at its own disk position) is
scored: the log-mean symmetric Dirichlet that :func:`neuralatlas.preparation.choose_cut_spread` ranks by,
and the area-weighted mean and median of the same per-face energies. One record per pair, appended to
``benchmarks/results/map_trials.jsonl`` with the commit, machine and load; no fit, no clock.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))


def free_map_scores(src, tgt) -> dict:
    """Log-mean, mean and median SD (area-weighted) of the free map src → tgt (two PreparedSurfaces)."""
    from neuralatlas.geometry.clean import triangle_areas
    from neuralatlas.metrics.inter_surface import face_symmetric_dirichlet
    from neuralatlas.preparation import _uncut

    V, F, first = _uncut(src)
    X = tgt.points_of_uv(src.UV[first] * (1 - 1e-9))
    d = face_symmetric_dirichlet(V, F, X)
    d = np.clip(np.where(np.isfinite(d), d, 1e6), 4.0, 1e6)   # as disk_map_log_distortion clips them
    a = triangle_areas(V, F)
    o = np.argsort(d)
    c = np.cumsum(a[o]) / a.sum()
    return {"log_mean": float(np.exp((a * np.log(d)).sum() / a.sum())), "mean": float((a * d).sum() / a.sum()),
            "median": float(d[o][min(np.searchsorted(c, 0.5), len(d) - 1)])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", nargs="+", default=["cow_spot", "ant", "teddy"])
    ap.add_argument("--spreads", nargs="+", type=float, default=[0.0, 0.5, 1.0, 4.0])
    ap.add_argument("--out", type=Path, default=HERE / "results" / "map_trials.jsonl")
    a = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    import benchmarks.map_benchmark as mb
    import neuralatlas as na
    from benchmarks.common import git_record, load_average, machine_record

    tmp = Path(tempfile.mkdtemp())
    for pair in a.pairs:
        rec = {"trial": "benchmarks/map_cut_scores.py (issue 14): the free map of each cut", "pair": pair,
               **git_record([*mb.CODE_PATHS, "benchmarks/map_cut_scores.py"]), "machine": machine_record(),
               "started_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
               "load_before": load_average(), "cut_order": mb.pair_rows(pair)[0], "scores": {}}
        cut = mb.pair_rows(pair)[0]
        for s in a.spreads:
            t = time.perf_counter()
            S = [na.prepare(mb.PAIRS[pair][side][0], cut_spread=s,
                            cut_through=mb._subset(mb.PAIRS[pair][side][1], cut, tmp / f"{side}.vts"))
                 for side in ("src", "tgt")]
            rec["scores"][f"{s:g}"] = {**{k: round(v, 4) for k, v in free_map_scores(*S).items()},
                                       "seconds": round(time.perf_counter() - t, 2)}
        rec["load_after"] = load_average()
        with open(a.out, "a") as f:
            f.write(json.dumps(rec) + "\n")
        print(pair, json.dumps(rec["scores"]), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
