"""Benchmark: what the SHREC'07 keypoints themselves say, the yardsticks of the atlas table.

    python -m benchmarks run keypoints     # = python benchmarks/keypoints_benchmark.py

No training, nothing timed that matters: per collection (teddy_1-4, ant_1-4, normalised as
``neuralatlas atlas`` normalises them) it records

* the mirror symmetry of each shape's keypoints (:func:`neuralatlas.atlas.evaluate.symmetry_plane`):
  the residual ‖reflect(p_k) − p_π(k)‖ / RMS radius that ``SYMMETRY_TOLERANCE`` is set against, the
  angle of the plane's normal to the x axis, and how many keypoints have a side (``keypoint_sides``);
* the *identity* correspondence: the atlas table's correspondence L2 (×10⁻², normalised
  coordinates of the target shape, mean over the 12 ordered pairs) when every keypoint of shape i
  is simply sent to its own normalised coordinates on shape j. The SHREC shapes are roughly
  aligned, so a map worse than this has learnt nothing about correspondence. Also its mean
  *squared* distance (the atlas table's ``corr.²`` reading of the paper's "L2 loss").

One cell per collection in results/keypoints.cells.jsonl; writes keypoints.json and keypoints.md.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.common import DATA, Benchmark, markdown_table  # noqa: E402

CODE_PATHS = ["benchmarks/keypoints_benchmark.py", "src/neuralatlas/atlas/evaluate.py", "src/neuralatlas/atlas/inputs.py"]
CAPTION = ("The SHREC'07 keypoints as yardsticks (no training, no budget): mirror-symmetry residual of each "
           "shape's keypoints (mean ‖reflect(p_k) − p_π(k)‖ over their RMS radius; `SYMMETRY_TOLERANCE` is 0.35), the "
           "angle of the mirror plane's normal to the x axis, the keypoints that have a side, and the correspondence "
           "L2 of the identity map of normalised coordinates (×10⁻², mean over the ordered pairs, as in the atlas "
           "table), as the mean distance and as the mean squared distance (`corr.²`).")


def one(name: str) -> dict:
    from neuralatlas.atlas.evaluate import UNITS, keypoint_sides, symmetry_plane
    from neuralatlas.atlas.inputs import read_shape
    from neuralatlas.io.keypoints import read_keypoints

    shapes, kps = [], []
    for k in range(1, 5):
        sh = read_shape(DATA / "shrec07" / f"{name}_{k}.obj")
        vts = DATA / "shrec07" / f"{name}_{k}.vts"
        shapes.append(sh.name)
        kps.append(sh.keypoint_positions(read_keypoints(vts), source=str(vts)))
    per = []
    for s, P in zip(shapes, kps):
        pl = symmetry_plane(P)
        angle = float(np.degrees(np.arccos(min(abs(float(pl["normal"][0])), 1.0))))
        per.append({"shape": s, "keypoints": len(P), "residual": round(pl["residual"], 4),
                    "symmetric": bool(pl["symmetric"]), "normal_to_x_deg": round(angle, 1),
                    "sided": int((keypoint_sides(P, pl) != 0).sum())})
    dists = [np.linalg.norm(kps[i] - kps[j], axis=1) for i in range(len(kps)) for j in range(len(kps)) if i != j]
    pairs = [UNITS * float(d.mean()) for d in dists]
    squared = [UNITS * float((d ** 2).mean()) for d in dists]
    return {"collection": name, "shapes": per, "identity_correspondence_l2": float(np.mean(pairs)),
            "identity_pairs_min_max": [min(pairs), max(pairs)],
            "identity_correspondence_l2_squared": float(np.mean(squared))}


def table(cells: list[dict]) -> str:
    rows = []
    for c in cells:
        r = c["row"]
        for s in r["shapes"]:
            rows.append([r["collection"], s["shape"], f"{s['residual']:.2f}", "yes" if s["symmetric"] else "no",
                         f"{s['normal_to_x_deg']:.1f}", f"{s['sided']} / {s['keypoints']}",
                         f"{r['identity_correspondence_l2']:.1f}",
                         f"{r['identity_correspondence_l2_squared']:.2f}"])
    return markdown_table(["collection", "shape", "symmetry residual", "symmetric", "normal ∠ x °", "keypoints with a side",
                           "identity correspondence (collection)", "identity corr.² (collection)"], rows)


def run(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="keypoints_benchmark")
    ap.add_argument("--fresh", action="store_true")
    a = ap.parse_args(argv)
    bench = Benchmark("keypoints", code_paths=CODE_PATHS, caption=CAPTION, fresh=a.fresh)
    for name in ("teddy", "ant"):
        bench.cell({"collection": name}, lambda: one(name))
    print(bench.render(table))


if __name__ == "__main__":
    run()
