"""Tangent-space normal maps baked from a detailed mesh onto a coarse one with a UV atlas.

For every texel covered by a coarse triangle in UV space, the coarse
surface point and its frame (∂p/∂u, ∂p/∂v of the triangle, the
interpolated vertex normal N) are found; the normal of the detailed mesh
at its closest point is written in that frame as rgb = (n_ts + 1)/2 with
the Gram–Schmidt convention of :func:`neuralatlas.implicit.trace.perturb_normals`.
Uncovered texels take the value of the nearest covered one (so bilinear
lookups at chart borders do not bleed).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["decimate", "bake_normal_map", "write_textured_obj"]


def decimate(V: np.ndarray, F: np.ndarray, faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Edge-collapse decimation (libigl) to about ``faces`` triangles: (V (#V, 3), F (#F, 3))."""
    import igl

    out = igl.decimate(np.asfortranarray(V, dtype=np.float64), np.asfortranarray(F, dtype=np.int32), int(faces))
    U, G = out[-4], out[-3]
    U, G = np.asarray(U, dtype=np.float64), np.asarray(G, dtype=np.int64)
    used = np.unique(G)
    remap = -np.ones(U.shape[0], dtype=np.int64)
    remap[used] = np.arange(used.size)
    return np.ascontiguousarray(U[used]), np.ascontiguousarray(remap[G])


def write_textured_obj(path: str | Path, V: np.ndarray, F: np.ndarray, FUV: np.ndarray) -> Path:
    """OBJ with per-corner UVs (#F, 3, 2) (seam vertices duplicated, the first #V in order), trimesh's exporter."""
    from ..export import TexturedMesh, split_corners, write_textured_mesh

    V2, F2, UV2 = split_corners(V, F, FUV)
    return write_textured_mesh(path, TexturedMesh(V2, F2, UV2))[0]


def _rasterize(FUV: np.ndarray, size: int):
    """Texels covered by each UV triangle: (rows, cols, faces, bary (M, 3))."""
    rows, cols, faces, barys = [], [], [], []
    pix = FUV * size - 0.5                          # texel centres at integer coordinates; v up → row = size-1-y
    for f in range(FUV.shape[0]):
        a, b, c = pix[f]
        lo = np.floor(np.minimum(np.minimum(a, b), c)).astype(int)
        hi = np.ceil(np.maximum(np.maximum(a, b), c)).astype(int)
        lo = np.clip(lo, 0, size - 1)
        hi = np.clip(hi, 0, size - 1)
        xs, ys = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1), indexing="xy")
        P = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float64)
        e1, e2 = b - a, c - a
        det = e1[0] * e2[1] - e1[1] * e2[0]
        if abs(det) < 1e-14:
            continue
        d = P - a
        l1 = (d[:, 0] * e2[1] - d[:, 1] * e2[0]) / det
        l2 = (e1[0] * d[:, 1] - e1[1] * d[:, 0]) / det
        l0 = 1 - l1 - l2
        ok = (l0 >= -1e-9) & (l1 >= -1e-9) & (l2 >= -1e-9)
        if not ok.any():
            continue
        rows.append(size - 1 - P[ok, 1].astype(int))
        cols.append(P[ok, 0].astype(int))
        faces.append(np.full(int(ok.sum()), f))
        barys.append(np.stack([l0[ok], l1[ok], l2[ok]], 1))
    if not rows:
        return (np.zeros(0, int),) * 3 + (np.zeros((0, 3)),)
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(faces), np.concatenate(barys)


def bake_normal_map(V_detail: np.ndarray, F_detail: np.ndarray, V: np.ndarray, F: np.ndarray, FUV: np.ndarray, *,
                    size: int = 512) -> np.ndarray:
    """A (size, size, 3) uint8 tangent-space normal map of the detailed mesh in the coarse mesh's atlas."""
    import igl
    from scipy import ndimage

    from .uv import closest_surface

    r, c, f, bary = _rasterize(FUV, size)
    Vd, Fd = np.ascontiguousarray(V_detail, dtype=np.float64), np.ascontiguousarray(F_detail, dtype=np.int64)
    VN = igl.per_vertex_normals(np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64))
    N = np.einsum("nk,nkd->nd", bary, VN[F[f]])
    N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-12)
    P = np.einsum("nk,nkd->nd", bary, V[F[f]])
    # per-face ∂p/∂u, ∂p/∂v from the UV triangle
    e1, e2 = V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
    t1, t2 = FUV[:, 1] - FUV[:, 0], FUV[:, 2] - FUV[:, 0]
    det = t1[:, 0] * t2[:, 1] - t1[:, 1] * t2[:, 0]
    det = np.where(np.abs(det) < 1e-20, 1e-20, det)
    Pu = (e1 * t2[:, 1:2] - e2 * t1[:, 1:2]) / det[:, None]
    Pv = (e2 * t1[:, 0:1] - e1 * t2[:, 0:1]) / det[:, None]
    Pu, Pv = Pu[f], Pv[f]
    T = Pu - (Pu * N).sum(1, keepdims=True) * N
    T /= np.maximum(np.linalg.norm(T, axis=1, keepdims=True), 1e-12)
    B = np.cross(N, T)
    B *= np.sign((B * Pv).sum(1, keepdims=True) + 1e-30)
    fd, bd = closest_surface(P, Vd, Fd)
    VNd = igl.per_vertex_normals(Vd, Fd)
    n = np.einsum("nk,nkd->nd", bd, VNd[Fd[fd]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    ts = np.stack([(n * T).sum(1), (n * B).sum(1), (n * N).sum(1)], 1)
    ts[ts[:, 2] < 0, 2] = 0.0                               # never point into the surface
    ts /= np.maximum(np.linalg.norm(ts, axis=1, keepdims=True), 1e-12)
    img = np.zeros((size, size, 3))
    covered = np.zeros((size, size), dtype=bool)
    img[r, c] = ts
    covered[r, c] = True
    if covered.any() and not covered.all():
        _, (ii, jj) = ndimage.distance_transform_edt(~covered, return_indices=True)
        img = img[ii, jj]
    elif not covered.any():
        img[..., 2] = 1.0
    return np.clip(np.round((img + 1) * 127.5), 0, 255).astype(np.uint8)
