"""The cow → spot keypoints of the map benchmark sit where their names say, on both meshes.

Until 18 December 2026 ``benchmarks/data/spot.txt`` held indices into trimesh's UV-split vertex
list (3225 vertices) instead of the OBJ's own 2930 ``v`` lines that :func:`read_mesh` keeps, so on
spot every keypoint lay somewhere else (the "front-left hoof" on the chest, "between the horns" at
the rear) and the benchmark's cow → spot maps were measured against scrambled constraints. The
checks are in each mesh's own frame (both are y-up; the cow faces +x, spot faces −z, and both
have their left side on forward × up), with tolerances relative to the bounding-box diagonal.
"""
from pathlib import Path

import numpy as np
import pytest

from neuralatlas.geometry.io import read_mesh
from neuralatlas.io.keypoints import read_keypoints

ROOT = Path(__file__).resolve().parents[1]
MESHES = {"cow": ROOT / "tests" / "data" / "cow.obj", "spot": ROOT / "src" / "neuralatlas" / "data" / "spot.obj"}
FORWARD = {"cow": np.array([1.0, 0.0, 0.0]), "spot": np.array([0.0, 0.0, -1.0])}
UP = np.array([0.0, 1.0, 0.0])
ROWS = ["front-left", "front-right", "back-left", "back-right", "muzzle", "horns", "tail", "back", "belly"]


def _frame(name):
    V = read_mesh(MESHES[name]).V
    idx = read_keypoints(ROOT / "benchmarks" / "data" / f"{name}.txt").indices
    f = FORWARD[name]
    left = np.cross(f, UP)
    c = V.mean(0)
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    P = V[idx] - c
    return {r: (P[k] @ f, P[k] @ UP, P[k] @ left) for k, r in enumerate(ROWS)}, (V - c) @ UP, diag


@pytest.mark.parametrize("name", ["cow", "spot"])
def test_cow_spot_keypoints_sit_where_named(name):
    k, up, diag = _frame(name)
    tol = 0.05 * diag
    lowest = up.min()
    for leg in ROWS[:4]:
        assert k[leg][1] < lowest + tol, f"{leg} is not a leg tip (height {k[leg][1]:.3f}, lowest {lowest:.3f})"
    for side in ("front", "back"):
        l, r = k[f"{side}-left"], k[f"{side}-right"]
        assert l[2] > tol and r[2] < -tol, f"{side} legs on the wrong sides"
        assert abs(l[0] - r[0]) < tol and abs(l[2] + r[2]) < tol, f"{side} legs are not mirror images"
        assert (l[0] > k["back-left"][0] + tol) == (side == "front")
    assert k["muzzle"][0] > k["front-left"][0] and k["muzzle"][0] == max(v[0] for v in k.values())
    assert k["horns"][1] == max(v[1] for v in k.values()) and k["horns"][1] > k["muzzle"][1]
    assert k["tail"][0] == min(v[0] for v in k.values())
    mid = 0.5 * (k["front-left"][0] + k["back-left"][0])
    for p in ("back", "belly", "muzzle", "horns", "tail"):
        assert abs(k[p][2]) < tol, f"{p} is off the midline"
    for p in ("back", "belly"):
        assert abs(k[p][0] - mid) < tol, f"{p} is not halfway between the legs"
    assert k["back"][1] > k["belly"][1] + 0.1 * diag
