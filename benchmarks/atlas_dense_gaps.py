"""The dense gaps (:func:`benchmarks.atlas_config_probe.dense_gaps`) of the table's kept atlases.

    .venv/bin/python benchmarks/atlas_dense_gaps.py [--collections teddy ant] [--threads 1]
        [--out benchmarks/results/atlas_dense_gaps.jsonl]

No training: for every cell of ``atlas_cells.jsonl`` whose atlas is kept under
``benchmarks/cache/atlas_cells/``, one record (the cell's key and atlas file, commit, machine,
load, the three gap figures) is appended to ``--out``; atlases already measured there are skipped.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
from benchmarks.atlas_benchmark import RESULTS, git_commit, machine, read_cells  # noqa: E402
from benchmarks.atlas_config_probe import dense_gaps  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=Path, default=RESULTS / "atlas_cells.jsonl")
    ap.add_argument("--collections", nargs="+", default=["teddy", "ant"])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=RESULTS / "atlas_dense_gaps.jsonl")
    a = ap.parse_args(argv)
    import torch

    torch.set_num_threads(a.threads)
    from neuralatlas.atlas.result import SurfaceAtlas

    done = set()
    if a.out.is_file():
        done = {json.loads(line)["atlas_file"] for line in a.out.read_text().splitlines() if line.strip()}
    files = {}
    for r in read_cells(a.cells):
        f = r.get("atlas_file")
        if f and r.get("target") in a.collections and (ROOT / f).is_file() and f not in done:
            files[f] = r
    for f, r in files.items():
        rec = {"key": r["key"], "method": r["method"], "preset": r["preset"], "target": r["target"],
               "seed": r["seed"], "atlas_file": f, "commit": git_commit(), "machine": {**machine(), "threads": a.threads},
               "started_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
               "load_before": list(os.getloadavg())}
        rec.update(dense_gaps(SurfaceAtlas.load(ROOT / f), seed=r["seed"]))
        rec["load_after"] = list(os.getloadavg())
        with open(a.out, "a") as fh:
            fh.write(json.dumps(rec) + "\n")
        print(json.dumps({k: rec[k] for k in ("key", "gap_in_to_rec", "gap_rec_to_in", "gap_floor")}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
