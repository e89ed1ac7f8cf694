"""The paper's evaluation protocol (Sec. 4, Table 1), in the paper's units (×10⁻²).

Per shape: M' = 2000 reconstructed points drawn through the learned
distribution P and mapped with φ̃ (points and normals from the Jacobian), and
2000 random points with normals on the input surface. Then

* spatial Chamfer, both variants: ``chamfer_squared`` (Eq. 6: mean squared
  nearest-neighbour distance, both directions summed) and ``chamfer_sqrt``
  (the released code's loss: mean distance, both directions summed);
* EMD: a one-to-one assignment by scipy's ``linear_sum_assignment`` (Hungarian
  method); ``emd_squared`` (Eq. 13, assignment minimising squared distances)
  and ``emd_sqrt`` (mean distance of the assignment minimising distances);
* normal distances under both associations (spatial nearest neighbours, and
  the EMD assignment): mean ‖α n_x − α n_y‖ of oriented normals scaled by
  the paper's α = 0.01 (:data:`PAPER_ALPHA`), as they enter its 6D loss (unit-normal distances are in
  ``per_shape`` too);
* correspondence L2 over keypoints (SHREC'07 ``.vts``): for every ordered pair
  (i, j), ``q = φ̃_j(ψ_i(p))`` against j's keypoint, mean ‖q − q_gt‖ over
  keypoints, then the mean over pairs (normalised coordinates of j).

``floor`` holds the same metrics between two independent 2000-point samples
of the input surface: no reconstruction can beat it on average. The headline
keys use the variant whose floor is consistent with the paper's table: on the
SHREC teddy, the floor of ``chamfer_sqrt`` (both directions summed) is 4.4
and that of ``chamfer_squared`` 0.12, while the table reports 2.0-2.6 for
every method; the mean of the two directions of plain distances (floor 2.2)
fits, and so does a plain-distance EMD (floor 4.9 against the table's
5.1-5.9; squared: 0.34). Hence ``chamfer`` = ``chamfer_sqrt`` / 2 (mean over
both directions of the nearest-neighbour distance), ``emd`` = ``emd_sqrt``,
and the normal metrics use α-scaled normals (floor 0.13 / 0.24 against the
table's 0.2 / 0.4).
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from ..io.keypoints import KeypointError, read_keypoints

__all__ = ["PAPER_SHREC", "HEADLINE", "point_set_metrics", "emd_assignment", "evaluate_atlas",
           "read_atlas_keypoints", "UNITS"]

UNITS = 100.0  # values are reported ×10⁻², i.e. multiplied by 100
#: normals are reported scaled by the paper's α, whatever α an atlas was trained with
PAPER_ALPHA = 0.01
#: Table 1, row 11 (full method), SHREC columns, ×10⁻²
PAPER_SHREC = {"chamfer": 2.3, "emd": 5.9, "normal_chamfer": 0.2, "normal_emd": 0.4, "correspondence_l2": 0.8}
#: which variant the headline keys report (see the module docstring for the reasoning)
HEADLINE = "sqrt, mean of both directions"


def emd_assignment(X: np.ndarray, Y: np.ndarray, *, squared: bool) -> np.ndarray:
    """Optimal one-to-one assignment of equal-size sets ``X, Y: (n, d)`` → ``col (n,)``, X[k] ↔ Y[col[k]]."""
    from scipy.optimize import linear_sum_assignment
    from scipy.spatial.distance import cdist

    if len(X) != len(Y):
        raise ValueError("EMD needs sets of the same size")
    C = cdist(X, Y, "sqeuclidean" if squared else "euclidean")
    row, col = linear_sum_assignment(C)
    out = np.empty(len(X), dtype=np.int64)
    out[row] = col
    return out


def point_set_metrics(X: np.ndarray, NX: np.ndarray, Y: np.ndarray, NY: np.ndarray, *, alpha: float = 0.01,
                      emd: bool = True) -> dict:
    """All point-set metrics between (X, NX) and (Y, NY), raw units (not ×10⁻²). Unit normals in."""
    from scipy.spatial import cKDTree

    dxy, ixy = cKDTree(Y).query(X)
    dyx, iyx = cKDTree(X).query(Y)
    nxy = np.linalg.norm(NX - NY[ixy], axis=1)
    nyx = np.linalg.norm(NY - NX[iyx], axis=1)
    out = {"chamfer_squared": float((dxy ** 2).mean() + (dyx ** 2).mean()),
           "chamfer_sqrt": float(dxy.mean() + dyx.mean()),
           "chamfer": float(0.5 * (dxy.mean() + dyx.mean())),
           "normal_chamfer_unit": float(0.5 * (nxy.mean() + nyx.mean()))}
    out["normal_chamfer"] = alpha * out["normal_chamfer_unit"]
    if emd:
        for variant, sq in (("squared", True), ("sqrt", False)):
            col = emd_assignment(X, Y, squared=sq)
            d = np.linalg.norm(X - Y[col], axis=1)
            out[f"emd_{variant}"] = float((d ** 2).mean() if sq else d.mean())
            out[f"normal_emd_unit_{variant}"] = float(np.linalg.norm(NX - NY[col], axis=1).mean())
        out["emd"] = out["emd_sqrt"]
        out["normal_emd_unit"] = out["normal_emd_unit_sqrt"]
        out["normal_emd"] = alpha * out["normal_emd_unit"]
    return out


def read_atlas_keypoints(atlas, files: Sequence[str | Path]) -> list[np.ndarray]:
    """Keypoints of every shape of ``atlas`` (one file per shape, in order) → normalised (K, 3) each.

    Raises KeypointError when the number of files differs from the number of shapes, the
    files have different numbers of keypoints, or indices are out of range.
    """
    if len(files) != atlas.n_shapes:
        raise KeypointError(f"got {len(files)} keypoint files for {atlas.n_shapes} shapes "
                            f"({', '.join(s.name for s in atlas.shapes)}); give one file per shape, in order")
    out, counts = [], []
    for f, sh in zip(files, atlas.shapes):
        P = sh.keypoint_positions(read_keypoints(f), source=str(f))
        out.append(P)
        counts.append(len(P))
    if len(set(counts)) != 1:
        raise KeypointError("keypoint files have different numbers of keypoints: "
                            + ", ".join(f"{Path(f).name}: {c}" for f, c in zip(files, counts)))
    return out


def evaluate_atlas(atlas, *, points: int = 2000, keypoints: Optional[Sequence[str | Path]] = None,
                   seed: int = 0, emd: bool = True) -> dict:
    """Table 1 metrics of an atlas (means over shapes / ordered pairs, ×10⁻²) and ``per_shape`` rows."""
    rng = np.random.default_rng(seed)
    per_shape = []
    for i, sh in enumerate(atlas.shapes):
        _, _, X, NX = atlas.sample(i, points, seed=seed + 1000 * i)
        Y, NY = sh.sample(points, rng)
        m = point_set_metrics(X, NX, Y, NY, alpha=PAPER_ALPHA, emd=emd)
        Y2, NY2 = sh.sample(points, rng)
        fl = point_set_metrics(Y2, NY2, Y, NY, alpha=PAPER_ALPHA, emd=emd)
        row = {"shape": sh.name, **{k: v if "unit" in k else UNITS * v for k, v in m.items()}}
        row["floor"] = {k: UNITS * v for k, v in fl.items() if "unit" not in k}
        per_shape.append(row)
    doc = {"units": "x1e-2 (values multiplied by 100)", "points": points, "headline_variant": HEADLINE,
           "per_shape": per_shape}
    keys = ["chamfer", "chamfer_squared", "chamfer_sqrt", "normal_chamfer"]
    if emd:
        keys += ["emd", "emd_squared", "emd_sqrt", "normal_emd"]
    for k in keys:
        doc[k] = float(np.mean([r[k] for r in per_shape]))
    doc.setdefault("emd", None)
    doc.setdefault("normal_emd", None)
    doc["floor"] = {k: float(np.mean([r["floor"][k] for r in per_shape])) for k in per_shape[0]["floor"]}
    doc["correspondence_l2"] = None
    if keypoints:
        kps = read_atlas_keypoints(atlas, keypoints)
        pairs = []
        for i in range(atlas.n_shapes):
            for j in range(atlas.n_shapes):
                if i == j:
                    continue
                q = atlas.correspond(i, j, kps[i], seed=seed)
                pairs.append({"from": atlas.shapes[i].name, "to": atlas.shapes[j].name,
                              "l2": UNITS * float(np.linalg.norm(q - kps[j], axis=1).mean())})
        doc["pairs"] = pairs
        if pairs:
            doc["correspondence_l2"] = float(np.mean([p["l2"] for p in pairs]))
    doc["paper_shrec"] = dict(PAPER_SHREC)
    return doc
