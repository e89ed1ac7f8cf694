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

* ``correspondence_l2_surface`` (ours, what a user gets from ``transfer``): the
  same mean, with each ``q`` snapped to shape j's surface (closest point on
  its mesh, or nearest cloud point);
* ``lr_swap_fraction`` (ours) on bilaterally symmetric keypoint sets (SHREC's
  teddy and ant): the fraction of keypoints sent to the wrong side of shape
  j's symmetry plane, see :func:`symmetry_plane` and :func:`side_swaps`
  (``None`` when the keypoints are not mirror-symmetric).
* ``correspondence_l2_squared`` and ``correspondence_l2_surface_squared``
  (ours): the mean *squared* distance ‖q − q_gt‖² of the same points. Sec. 4
  prints the plain distance and calls it "the L2 loss", a name also used for the
  squared error (PyTorch's ``MSELoss`` would further average over the three
  coordinates: a third of this figure); the paper's printed Eq. 6 / Eq. 13 are
  squared while its table fits plain distances, so its printed formulas do not
  settle which one its correspondence column holds. Both are reported; the
  headline ``correspondence_l2`` stays the printed one.

* ``*_uniform`` (ours: ``chamfer_uniform``, ``emd_uniform``, their ``_squared``
  variants and the normal metrics): the same metrics on M' reconstructed points
  that are uniform in area on the reconstructed surface (:func:`sample_uniform`:
  20 M' points drawn through P, resampled by their estimated surface density).
  Through P, the points' density on the surface is P's density over φ̃'s area
  element, and EMD pairs every input point with one reconstructed point, so a
  non-uniform density raises EMD however well the surface fits; these keys
  tell the fit of the surface from the density of its samples.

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

__all__ = ["PAPER_SHREC", "HEADLINE", "point_set_metrics", "emd_assignment", "evaluate_atlas", "sample_uniform",
           "read_atlas_keypoints", "UNITS", "symmetry_plane", "keypoint_sides", "side_swaps", "snap_to_surface"]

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


#: a keypoint set is called mirror-symmetric when its reflection matches it to within this
#: fraction of its RMS radius (measured: SHREC teddies 0.11-0.29, ants 0.07-0.14; see docs/atlas.md)
SYMMETRY_TOLERANCE = 0.35
#: keypoints closer to the plane than this fraction of the RMS radius have no side
SIDE_MARGIN = 0.05


def _reflect(P: np.ndarray, n: np.ndarray, c: np.ndarray) -> np.ndarray:
    return P - 2.0 * ((P - c) @ n)[:, None] * n[None]


def symmetry_plane(P: np.ndarray, *, iterations: int = 5) -> dict:
    """The mirror plane of a keypoint set ``P: (K, 3)``, from its mirror pairs.

    Candidates: the three principal axes of ``P`` as plane normals through its centroid.
    For each, the reflected set is matched one-to-one to ``P`` (Hungarian, squared
    distances), giving mirror pairs ``k ↔ π(k)``; the best candidate is refined by
    alternating (normal = mean of the sign-aligned pair differences ``p_k − p_π(k)``,
    centre = mean of ``(p_k + p_π(k)) / 2``; re-match). Returns ``normal (3,)`` (unit),
    ``center (3,)``, ``pairs (K,)`` (π), ``residual`` (mean ‖reflect(p_k) − p_π(k)‖ over
    the RMS radius) and ``symmetric`` (residual ≤ :data:`SYMMETRY_TOLERANCE`).
    """
    P = np.asarray(P, dtype=np.float64)
    c0 = P.mean(0)
    rms = float(np.sqrt(((P - c0) ** 2).sum(1).mean())) or 1.0
    _, _, Vt = np.linalg.svd(P - c0, full_matrices=False)
    best = None
    for n in Vt:
        c = c0.copy()
        for _ in range(iterations):
            pi = emd_assignment(_reflect(P, n, c), P, squared=True)
            d = P - P[pi]
            moved = np.linalg.norm(d, axis=1) > 1e-9 * rms
            if moved.any():
                sgn = np.sign(d[moved] @ n)
                sgn[sgn == 0] = 1.0
                m = (d[moved] * sgn[:, None]).sum(0)
                if np.linalg.norm(m) > 0:
                    n = m / np.linalg.norm(m)
            c = 0.5 * (P + P[pi]).mean(0)
        pi = emd_assignment(_reflect(P, n, c), P, squared=True)
        res = float(np.linalg.norm(_reflect(P, n, c) - P[pi], axis=1).mean()) / rms
        if best is None or res < best["residual"]:
            best = {"normal": n, "center": c, "pairs": pi, "residual": res, "rms": rms}
    best["symmetric"] = best["residual"] <= SYMMETRY_TOLERANCE
    return best


def keypoint_sides(P: np.ndarray, plane: dict, *, margin: float = SIDE_MARGIN) -> np.ndarray:
    """Side of each point ``P: (K, 3)`` of ``plane``: +1 / −1, or 0 within ``margin`` × RMS radius of it."""
    d = (np.asarray(P, dtype=np.float64) - plane["center"]) @ plane["normal"]
    s = np.sign(d)
    s[np.abs(d) <= margin * plane["rms"]] = 0
    return s.astype(np.int64)


def side_swaps(Q: np.ndarray, P_gt: np.ndarray, plane: dict) -> tuple[int, int]:
    """``(wrong, counted)``: of the keypoints whose true position ``P_gt`` has a side, how many of the
    transferred points ``Q`` lie strictly on the other side of ``plane`` (the plane of P_gt's shape)."""
    s_gt = keypoint_sides(P_gt, plane)
    d = (np.asarray(Q, dtype=np.float64) - plane["center"]) @ plane["normal"]
    has = (s_gt != 0) & (plane["pairs"] != np.arange(len(P_gt)))
    return int(((np.sign(d) * s_gt < 0) & has).sum()), int(has.sum())


def snap_to_surface(shape, Q: np.ndarray) -> np.ndarray:
    """Closest points on ``shape`` (normalised coordinates) to ``Q: (N, 3)``: on its mesh, or its nearest cloud point."""
    Q = np.ascontiguousarray(Q, dtype=np.float64)
    if shape.kind == "mesh":
        import igl

        _, _, C = igl.point_mesh_squared_distance(Q, np.ascontiguousarray(shape.V), np.ascontiguousarray(shape.F))
        return np.asarray(C)
    from scipy.spatial import cKDTree

    return shape.points[cKDTree(shape.points).query(Q)[1]]


def sample_uniform(atlas, i: int, n: int, *, seed: int = 0, oversample: int = 20, k: int = 16
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``n`` reconstructed points of shape i, uniform in area on the reconstructed surface.

    Draws ``oversample · n`` points through the learned distribution P (as
    :meth:`SurfaceAtlas.sample`) and keeps ``n`` of them with probability inverse to their
    estimated surface density (:func:`neuralatlas.geometry.sampling.uniform_subsample`, k-th
    neighbour distances). Returns ``(points (n, 3), unit normals (n, 3))``, normalised coordinates.
    """
    from ..geometry.sampling import uniform_subsample

    if oversample < 2:
        raise ValueError(f"oversample must be ≥ 2 (10 or more keeps the draw close to uniform; got {oversample})")
    _, _, X, N = atlas.sample(i, oversample * n, seed=seed)
    keep = uniform_subsample(X, n, k=k, seed=seed)
    return X[keep], N[keep]


#: the metrics also computed on area-uniform reconstructed samples (keys ``{name}_uniform``)
UNIFORM_KEYS = ("chamfer", "chamfer_squared", "normal_chamfer", "emd", "emd_squared", "normal_emd")


def evaluate_atlas(atlas, *, points: int = 2000, keypoints: Optional[Sequence[str | Path]] = None,
                   seed: int = 0, emd: bool = True, uniform: bool = True, device: Optional[str] = None) -> dict:
    """Table 1 metrics of an atlas (means over shapes / ordered pairs, ×10⁻²) and ``per_shape`` rows.

    ``uniform``: also the ``*_uniform`` metrics, on area-uniform reconstructed points
    (:func:`sample_uniform`; about twice the evaluation time). ``device``: where the networks
    run (``"cpu"``, ``"cuda"``, ``"auto"``; the atlas is moved there).
    """
    if device is not None:
        atlas.to(device)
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
        if uniform:
            XU, NXU = sample_uniform(atlas, i, points, seed=seed + 1000 * i + 500)
            mu = point_set_metrics(XU, NXU, Y, NY, alpha=PAPER_ALPHA, emd=emd)
            row.update({f"{k}_uniform": UNITS * mu[k] for k in UNIFORM_KEYS if k in mu})
        per_shape.append(row)
    doc = {"units": "x1e-2 (values multiplied by 100)", "points": points, "headline_variant": HEADLINE,
           "per_shape": per_shape}
    keys = ["chamfer", "chamfer_squared", "chamfer_sqrt", "normal_chamfer"]
    if emd:
        keys += ["emd", "emd_squared", "emd_sqrt", "normal_emd"]
    if uniform:
        keys += [f"{k}_uniform" for k in UNIFORM_KEYS if f"{k}_uniform" in per_shape[0]]
    for k in keys:
        doc[k] = float(np.mean([r[k] for r in per_shape]))
    doc.setdefault("emd", None)
    doc.setdefault("normal_emd", None)
    if uniform:
        for k in ("emd_uniform", "emd_squared_uniform", "normal_emd_uniform"):
            doc.setdefault(k, None)
    doc["floor"] = {k: float(np.mean([r["floor"][k] for r in per_shape])) for k in per_shape[0]["floor"]}
    doc["correspondence_l2"] = None
    doc["correspondence_l2_surface"] = None
    doc["correspondence_l2_squared"] = None
    doc["correspondence_l2_surface_squared"] = None
    doc["lr_swap_fraction"] = None
    if keypoints:
        kps = read_atlas_keypoints(atlas, keypoints)
        planes = [symmetry_plane(P) for P in kps]
        doc["symmetry"] = [{"shape": sh.name, "residual": round(pl["residual"], 4), "symmetric": bool(pl["symmetric"]),
                            "normal": pl["normal"].round(4).tolist(),
                            "sided_keypoints": int((keypoint_sides(kp, pl) != 0).sum())}
                           for sh, pl, kp in zip(atlas.shapes, planes, kps)]
        symmetric = all(pl["symmetric"] for pl in planes)
        pairs = []
        for i in range(atlas.n_shapes):
            for j in range(atlas.n_shapes):
                if i == j:
                    continue
                q = atlas.correspond(i, j, kps[i], seed=seed)
                qs = snap_to_surface(atlas.shapes[j], q)
                d, ds = np.linalg.norm(q - kps[j], axis=1), np.linalg.norm(qs - kps[j], axis=1)
                rec = {"from": atlas.shapes[i].name, "to": atlas.shapes[j].name,
                       "l2": UNITS * float(d.mean()), "l2_surface": UNITS * float(ds.mean()),
                       "l2_squared": UNITS * float((d ** 2).mean()),
                       "l2_surface_squared": UNITS * float((ds ** 2).mean())}
                if symmetric:
                    wrong, counted = side_swaps(qs, kps[j], planes[j])
                    rec["swapped"], rec["sided"] = wrong, counted
                pairs.append(rec)
        doc["pairs"] = pairs
        if pairs:
            for pk in ("l2", "l2_surface", "l2_squared", "l2_surface_squared"):
                doc["correspondence_" + pk] = float(np.mean([p[pk] for p in pairs]))
            if symmetric:
                doc["lr_swap_fraction"] = float(sum(p["swapped"] for p in pairs)
                                                / max(sum(p["sided"] for p in pairs), 1))
    doc["paper_shrec"] = dict(PAPER_SHREC)
    return doc
