"""Sampling a parameterised mesh and looking points up in its parameterisation.

A parameterised mesh is ``(V, F, UV)``: #V by 3 positions, #F by 3
triangles and #V by 2 coordinates in the domain Ω. Samples carry their
domain point, 3D point, normal, face and barycentric coordinates, so the
inverse parameterisation f: Ω → S is evaluated exactly (it is
piecewise-linear).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .clean import triangle_areas
from .distortion import uv_signed_areas

__all__ = ["SurfaceSamples", "sample_domain", "sample_surface", "face_normals", "locate_uv", "UVLocator", "AreaSampler", "uv_of_points",
           "evaluate", "uniform_subsample"]


@dataclass
class SurfaceSamples:
    """N samples of a parameterised mesh.

    uv : (N, 2) domain points; points : (N, 3) surface points f(uv);
    normals : (N, 3) unit face normals; faces : (N,) int64; bary : (N, 3) barycentric coordinates.
    """

    uv: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    faces: np.ndarray
    bary: np.ndarray


def face_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Unit normals of the triangles, (#F, 3)."""
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def _uniform_bary(n: int, rng: np.random.Generator) -> np.ndarray:
    r1 = np.sqrt(rng.random(n))
    r2 = rng.random(n)
    return np.stack([1 - r1, r1 * (1 - r2), r1 * r2], axis=1)


def evaluate(V: np.ndarray, F: np.ndarray, UV: np.ndarray, faces: np.ndarray, bary: np.ndarray) -> SurfaceSamples:
    """Samples at given faces (N,) and barycentric coordinates (N, 3)."""
    tri = F[faces]
    uv = np.einsum("nk,nkd->nd", bary, UV[tri])
    pts = np.einsum("nk,nkd->nd", bary, V[tri])
    return SurfaceSamples(uv=uv, points=pts, normals=face_normals(V, F)[faces], faces=faces, bary=bary)


def _sample(V, F, UV, weights, n, seed):
    rng = np.random.default_rng(seed)
    p = weights / weights.sum()
    faces = rng.choice(F.shape[0], size=n, p=p)
    return evaluate(V, F, UV, faces, _uniform_bary(n, rng))


def sample_domain(V: np.ndarray, F: np.ndarray, UV: np.ndarray, n: int, *, seed: int | None = None) -> SurfaceSamples:
    """``n`` samples uniform on the domain (by UV area), with their images on the surface."""
    return _sample(V, F, UV, np.abs(uv_signed_areas(F, UV)), n, seed)


def sample_surface(V: np.ndarray, F: np.ndarray, UV: np.ndarray, n: int, *, seed: int | None = None) -> SurfaceSamples:
    """``n`` samples uniform on the surface (by 3D area), with their domain points."""
    return _sample(V, F, UV, triangle_areas(V, F), n, seed)


class AreaSampler:
    """Domain points uniform on the surface by area, drawn often: the face CDF is built once.

    ``sampler(n, rng) -> (uv (n, 2), faces (n,))``; :func:`sample_surface` without the 3D
    points and normals, for optimisation loops.
    """

    def __init__(self, V: np.ndarray, F: np.ndarray, UV: np.ndarray):
        self.UV, self.F = UV, F
        self.cdf = np.cumsum(triangle_areas(V, F))
        self.cdf /= self.cdf[-1]

    def __call__(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        faces = np.minimum(np.searchsorted(self.cdf, rng.random(n)), len(self.cdf) - 1)
        return np.einsum("nk,nkd->nd", _uniform_bary(n, rng), self.UV[self.F[faces]]), faces


class UVLocator:
    """Point location in a flip-free parameterisation (F: #F by 3, UV: #V by 2), built once, queried often.

    Inside the UV triangles it uses matplotlib's trapezoid map; points outside
    (with ``snap``) go to their closest triangle through an AABB tree (libigl),
    built on the first such query.
    """

    def __init__(self, F: np.ndarray, UV: np.ndarray):
        from matplotlib.tri import Triangulation

        self.F = np.ascontiguousarray(F, dtype=np.int64)
        self.UV = np.asarray(UV, dtype=np.float64)
        self._finder = Triangulation(self.UV[:, 0], self.UV[:, 1], triangles=self.F).get_trifinder()
        self._tree = None

    def _closest(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import igl

        V3 = np.ascontiguousarray(np.c_[self.UV, np.zeros(len(self.UV))])
        if self._tree is None:
            self._tree = igl.AABB()
            self._tree.init(V3, self.F)
        _, f, closest = self._tree.squared_distance(V3, self.F, np.ascontiguousarray(np.c_[uv, np.zeros(len(uv))]))
        return np.asarray(f, dtype=np.int64), np.asarray(closest)[:, :2]

    def __call__(self, uv: np.ndarray, *, snap: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Faces (N,) and barycentrics (N, 3) of query points uv (N, 2); see :func:`locate_uv`."""
        F, UV = self.F, self.UV
        uv = np.asarray(uv, dtype=np.float64)
        faces = np.asarray(self._finder(uv[:, 0], uv[:, 1]), dtype=np.int64)
        if snap and (faces < 0).any():
            miss = faces < 0
            uv = uv.copy()
            faces[miss], uv[miss] = self._closest(uv[miss])   # barycentrics of the closest point: on the triangle
        bary = np.zeros((uv.shape[0], 3))
        ok = faces >= 0
        if ok.any():
            t = UV[F[faces[ok]]]
            a, b, c = t[:, 0], t[:, 1], t[:, 2]
            v0, v1, v2 = b - a, c - a, uv[ok] - a
            den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
            l1 = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
            l2 = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
            bary[ok] = np.stack([1 - l1 - l2, l1, l2], axis=1)
        if snap:
            bary = np.clip(bary, 0.0, 1.0)   # rounding at the closest point's edge
            bary /= bary.sum(axis=1, keepdims=True)
        return faces, bary


def uniform_subsample(X: np.ndarray, n: int, *, k: int = 16, seed: int | None = None) -> np.ndarray:
    """Indices (n,) of ``n`` distinct points of ``X`` (#X by 3) that are uniform in area on the surface they sample.

    ``X`` are samples of a surface drawn with any smooth density ρ (points pushed through a
    learned map, say). Its density at x_i is estimated from the distance r_k(x_i) to the k-th
    nearest other sample, ρ̂(x_i) = k / (#X π r_k²) (a surface is locally a plane), and the
    subsample draws without replacement with probability ∝ 1 / ρ̂(x_i) ∝ r_k(x_i)²: the
    sampling-importance-resampling of a uniform density. It needs no parameterisation, so it
    holds where a map folds onto itself (there ρ counts every layer). Draw #X ≥ 10 n: the
    closer #X is to n, the more the draw without replacement flattens the weights back
    towards ρ. Samples that coincide (r_k = 0) are never drawn unless nothing else is left.
    """
    from scipy.spatial import cKDTree

    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"X must be #X by 3 (got {X.shape})")
    if not 1 <= n <= len(X):
        raise ValueError(f"need 1 ≤ n ≤ #X = {len(X)} (got n={n})")
    if not 1 <= k < len(X):
        raise ValueError(f"need 1 ≤ k < #X = {len(X)} (got k={k})")
    rk = cKDTree(X).query(X, k=k + 1)[0][:, -1]
    w = rk ** 2
    positive = int((w > 0).sum())
    if positive < n:  # too many coincident samples: the rest uniformly among them
        w = w + (w.max() if positive else 1.0) * 1e-12
    return np.random.default_rng(seed).choice(len(X), n, replace=False, p=w / w.sum())


def locate_uv(F: np.ndarray, UV: np.ndarray, uv: np.ndarray, *, snap: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Find the UV triangle containing each query point.

    Parameters
    ----------
    F : (#F, 3), UV : (#V, 2) a flip-free parameterisation, uv : (N, 2) queries.
    snap : give points outside the parameterisation the closest triangle and the
        barycentrics of their closest point on it (e.g. points in the sliver between a
        boundary polygon and its circle), so every result lies on the mesh.

    Returns
    -------
    faces : (N,) int64, −1 for points outside the parameterisation (unless ``snap``)
    bary : (N, 3) barycentric coordinates (undefined where faces == −1)

    For many queries on one mesh build a :class:`UVLocator` once.
    """
    return UVLocator(F, UV)(uv, snap=snap)


def uv_of_points(V: np.ndarray, F: np.ndarray, UV: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse look-up: domain coordinates of 3D points, snapped to the surface.

    Parameters
    ----------
    points : (N, 3)

    Returns
    -------
    uv : (N, 2); faces : (N,) int64; distances : (N,) distance from each point to the surface.
    """
    import igl

    points = np.ascontiguousarray(points, dtype=np.float64)
    d2, faces, closest = igl.point_mesh_squared_distance(points, V, np.ascontiguousarray(F, dtype=np.int64))
    faces = np.asarray(faces, dtype=np.int64)
    tri = V[F[faces]]
    bary = np.asarray(igl.barycentric_coordinates(np.ascontiguousarray(closest), np.ascontiguousarray(tri[:, 0]),
                                                  np.ascontiguousarray(tri[:, 1]), np.ascontiguousarray(tri[:, 2])))
    bary = np.clip(bary, 0.0, 1.0)
    bary /= bary.sum(axis=1, keepdims=True)
    uv = np.einsum("nk,nkd->nd", bary, UV[F[faces]])
    return uv, faces, np.sqrt(np.maximum(np.asarray(d2), 0.0))
