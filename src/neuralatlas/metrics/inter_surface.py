"""The inter-surface-map literature's measure of a vertex map (Schmidt et al. 2020, Sec. 7).

A vertex map sends every source vertex i to a point ``V_img[i]`` (on the target).
It defines the piecewise-linear map that takes each source triangle linearly onto
the triangle of its vertices' images. Its distortion per triangle is the symmetric
Dirichlet energy of that linear map, σ₁² + σ₂² + σ₁⁻² + σ₂⁻² (4 for a rotation),
after both shapes are scaled to unit area (the source by its area, the image by the
target's area, or by its own area without a target).
"""
from __future__ import annotations

from typing import Optional

import numpy as np
import torch

__all__ = ["face_symmetric_dirichlet", "vertex_map_face_energy", "vertex_map_distortion"]


def vertex_map_face_energy(Vs, F, Vi, *, normals=None, eps: float = 0.0):
    """Per-face symmetric Dirichlet of the PL map Vs[F] → Vi[F] (torch, differentiable in ``Vi``).

    ``Vs``: (N, 3) source, ``Vi``: (N, 3) images, ``F``: (F, 3) long tensor, already at the scale
    wanted. ``normals``: optional (F, 3) reference normals of the target at the images; then the
    returned signed area ratio is negative where the image triangle is flipped.
    Returns ``(D (F,), area_ratio (F,) signed, source_area (F,))``. With ``eps`` > 0 the energy is
    evaluated as tr(M)(1 + 1/(det M + eps)) (finite at collapse, for optimisation).
    """
    a, b, c = Vs[F[:, 0]], Vs[F[:, 1]], Vs[F[:, 2]]
    e1, e2 = b - a, c - a
    n_s = torch.linalg.cross(e1, e2)
    A2 = n_s.norm(dim=1)  # 2 × source area
    # source triangle in its frame: e1 = (|e1|, 0), e2 = (e2·t, e2·s), t = e1/|e1|, s = n × t
    l1 = e1.norm(dim=1)
    x2 = (e1 * e2).sum(1) / l1
    y2 = A2 / l1
    ia, ib, ic = Vi[F[:, 0]], Vi[F[:, 1]], Vi[F[:, 2]]
    d1, d2 = ib - ia, ic - ia
    # J S = D, S = [[l1, x2], [0, y2]]: J = D S⁻¹, columns j1 = d1 / l1, j2 = (d2 − x2 j1) / y2
    j1 = d1 / l1[:, None]
    j2 = (d2 - x2[:, None] * j1) / y2[:, None]
    g11, g22, g12 = (j1 * j1).sum(1), (j2 * j2).sum(1), (j1 * j2).sum(1)
    tr = g11 + g22
    n_i = torch.linalg.cross(d1, d2)
    ratio = n_i.norm(dim=1) / A2  # = sqrt(det M)
    if normals is not None:
        ratio = torch.where((n_i * normals).sum(1) < 0, -ratio, ratio)
    det = g11 * g22 - g12 ** 2
    D = tr * (1.0 + 1.0 / (det.clamp_min(0.0) + eps)) if eps > 0 else tr + tr / det
    return D, ratio, 0.5 * A2


def face_symmetric_dirichlet(Vs: np.ndarray, F: np.ndarray, Vi: np.ndarray) -> np.ndarray:
    """Per-face symmetric Dirichlet (F,) of the PL map Vs[F] → Vi[F] (numpy, no normalisation; inf at collapse)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        D, _, _ = vertex_map_face_energy(torch.as_tensor(Vs, dtype=torch.float64), torch.as_tensor(F, dtype=torch.long),
                                         torch.as_tensor(Vi, dtype=torch.float64))
    d = D.numpy()
    return np.where(np.isfinite(d), d, np.inf)


def _area(V, F) -> float:
    return float(0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum())


def _weighted_quantile(x: np.ndarray, w: np.ndarray, q: float) -> float:
    o = np.argsort(x)
    c = np.cumsum(w[o])
    return float(x[o][min(np.searchsorted(c, q * c[-1]), len(x) - 1)])


def vertex_map_distortion(V_src: np.ndarray, F_src: np.ndarray, V_img: np.ndarray, *,
                          V_tgt: Optional[np.ndarray] = None, F_tgt: Optional[np.ndarray] = None,
                          N_img: Optional[np.ndarray] = None, collapse_ratio: float = 1e-4,
                          coverage_samples: Optional[int] = None, seed: int = 0) -> dict:
    """Distortion, flips, collapse and coverage of a vertex map, as the inter-surface literature reports them.

    ``V_src``: (N, 3), ``F_src``: (F, 3) the source mesh (not cut: a vertex on a seam has one
    image); ``V_img``: (N, 3) the image of every source vertex. ``V_tgt``, ``F_tgt``: the target
    mesh (for unit-area scaling, flips against its normals and coverage). ``N_img``: optional
    (N, 3) target normal at each image point (e.g. of the target face it lies on); the reference
    normal of an image triangle is then the sum of its three vertices' (otherwise the normal of
    the target face closest to the image triangle's centroid, which can be the far side of a
    limb thinner than the triangle).

    Both shapes are scaled to unit area (the images by the target's area, or by their own
    without a target). Returns

    * ``sd_mean``, ``sd_median``, ``sd_p99``: area-weighted (by source area) mean, median, 99th
      percentile of the per-face symmetric Dirichlet over the faces that did not collapse;
    * ``collapsed_area``: source-area fraction of faces whose image area is below
      ``collapse_ratio`` × their source area (both normalised); these have SD ≥ 2/collapse_ratio;
    * ``flipped_area``: source-area fraction of faces whose image normal points against the target
      normal at the image (see ``N_img``); null without a target or ``N_img``;
    * ``coverage``: fraction of the target's area reached: target faces closest to points sampled
      uniformly on the image triangles (``coverage_samples``, default 20 per target face, at least
      10⁵), weighted by their area; null without a target;
    * ``faces``: the number of faces, and ``sd_per_face`` is *not* returned (use
      :func:`face_symmetric_dirichlet`).
    """
    V_src = np.asarray(V_src, dtype=np.float64)
    V_img = np.asarray(V_img, dtype=np.float64)
    F_src = np.asarray(F_src, dtype=np.int64)
    if V_img.shape != V_src.shape:
        raise ValueError(f"V_img has shape {V_img.shape}, V_src {V_src.shape}")
    s_src = 1.0 / np.sqrt(_area(V_src, F_src))
    has_t = V_tgt is not None and F_tgt is not None
    if has_t:
        V_tgt = np.asarray(V_tgt, dtype=np.float64)
        F_tgt = np.asarray(F_tgt, dtype=np.int64)
        s_img = 1.0 / np.sqrt(_area(V_tgt, F_tgt))
    else:
        s_img = 1.0 / np.sqrt(max(_area(V_img, F_src), 1e-300))
    normals = None
    if N_img is not None:
        N_img = np.asarray(N_img, dtype=np.float64)
        normals = torch.as_tensor(N_img[F_src].sum(1))
    elif has_t:
        import igl

        cen = V_img[F_src].mean(1)
        _, fi, _ = igl.point_mesh_squared_distance(cen, V_tgt, F_tgt)
        nt = np.cross(V_tgt[F_tgt[:, 1]] - V_tgt[F_tgt[:, 0]], V_tgt[F_tgt[:, 2]] - V_tgt[F_tgt[:, 0]])
        normals = torch.as_tensor(nt[np.asarray(fi, dtype=np.int64)])
    with np.errstate(divide="ignore", invalid="ignore"):
        D, ratio, A = vertex_map_face_energy(torch.as_tensor(V_src * s_src), torch.as_tensor(F_src),
                                             torch.as_tensor(V_img * s_img), normals=normals)
    D, ratio, A = D.numpy(), ratio.numpy(), A.numpy()
    w = A / A.sum()
    collapsed = np.abs(ratio) < collapse_ratio
    ok = ~collapsed & np.isfinite(D)
    out = {"faces": int(len(F_src)), "collapsed_area": float(w[collapsed].sum())}
    if ok.any():
        d, wo = D[ok], w[ok]
        out.update(sd_mean=float((d * wo).sum() / wo.sum()), sd_median=_weighted_quantile(d, wo, 0.5),
                   sd_p99=_weighted_quantile(d, wo, 0.99))
    else:
        out.update(sd_mean=float("nan"), sd_median=float("nan"), sd_p99=float("nan"))
    out["flipped_area"] = float(w[ok & (ratio < 0)].sum()) if normals is not None else None
    if has_t:
        out["coverage"] = _coverage(V_img, F_src, V_tgt, F_tgt, coverage_samples, seed)
    else:
        out["coverage"] = None
    return out


def _coverage(V_img, F_src, V_tgt, F_tgt, n: Optional[int], seed: int) -> float:
    import igl

    n = n or max(100_000, 20 * len(F_tgt))
    rng = np.random.default_rng(seed)
    a = 0.5 * np.linalg.norm(np.cross(V_img[F_src[:, 1]] - V_img[F_src[:, 0]], V_img[F_src[:, 2]] - V_img[F_src[:, 0]]),
                             axis=1)
    if a.sum() <= 0:
        return 0.0
    f = rng.choice(len(F_src), size=n, p=a / a.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    b = np.c_[1 - s, s * (1 - r2), s * r2]
    P = np.einsum("nk,nkd->nd", b, V_img[F_src[f]])
    _, fi, _ = igl.point_mesh_squared_distance(P, V_tgt, F_tgt)
    hit = np.zeros(len(F_tgt), dtype=bool)
    hit[np.asarray(fi, dtype=np.int64)] = True
    at = 0.5 * np.linalg.norm(np.cross(V_tgt[F_tgt[:, 1]] - V_tgt[F_tgt[:, 0]], V_tgt[F_tgt[:, 2]] - V_tgt[F_tgt[:, 0]]),
                              axis=1)
    return float(at[hit].sum() / at.sum())
