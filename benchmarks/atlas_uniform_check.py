"""How much the area-uniform EMD of a kept atlas moves with the oversampling and the resampling seed.

    .venv/bin/python benchmarks/atlas_uniform_check.py ATLAS.npz [--out benchmarks/results/atlas_uniform_check.jsonl]

For oversample 10, 20, 40 and two resampling seeds: the mean over shapes of the released-code EMD
(×10⁻²) between ``evaluate.sample_uniform`` and one fixed 2000-point sample of each input surface.
Appends one record (commit, machine, load) to ``--out``.
"""
import argparse
import datetime as _dt
import json
import os
import sys
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from benchmarks.atlas_provenance import git_commit, machine  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("atlas", type=Path)
    ap.add_argument("--out", type=Path, default=HERE / "results" / "atlas_uniform_check.jsonl")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    from neuralatlas.atlas import evaluate as ev
    from neuralatlas.atlas.result import SurfaceAtlas

    A = SurfaceAtlas.load(a.atlas)
    rec = {"atlas": a.atlas.name, "commit": git_commit(), "machine": {**machine(), "threads": 1},
           "started_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
           "load_before": list(os.getloadavg()), "emd_uniform": {}}
    for over in (10, 20, 40):
        for seed in (0, 1):
            vals = []
            for i, sh in enumerate(A.shapes):
                Y, NY = sh.sample(2000, np.random.default_rng(0))
                X, N = ev.sample_uniform(A, i, 2000, seed=seed * 7 + 1000 * i + 500, oversample=over)
                vals.append(ev.UNITS * ev.point_set_metrics(X, N, Y, NY, emd=True)["emd"])
            rec["emd_uniform"][f"oversample {over}, seed {seed}"] = round(float(np.mean(vals)), 3)
            print(over, seed, rec["emd_uniform"][f"oversample {over}, seed {seed}"], flush=True)
    rec["load_after"] = list(os.getloadavg())
    with open(a.out, "a") as f:
        f.write(json.dumps(rec) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
