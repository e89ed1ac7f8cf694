"""Meshes of a neural surface map over a triangulated domain, and OBJ export with UVs."""
from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["domain_triangulation", "export_mesh", "write_obj"]


def domain_triangulation(boundary_uv: np.ndarray, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate the domain polygon with a regular grid of ``resolution`` points across.

    Parameters
    ----------
    boundary_uv : (B, 2) the domain boundary polygon, counter-clockwise.
    Returns UV (#V, 2) and F (#F, 3), counter-clockwise triangles covering the polygon.
    """
    from matplotlib.path import Path as MPath
    from scipy.spatial import Delaunay

    lo, hi = boundary_uv.min(0), boundary_uv.max(0)
    h = float((hi - lo).max()) / max(resolution - 1, 1)
    # boundary resampled at the grid spacing (keeping its vertices)
    pts = [boundary_uv]
    seg = np.roll(boundary_uv, -1, axis=0) - boundary_uv
    L = np.linalg.norm(seg, axis=1)
    for k in np.where(L > 1.5 * h)[0]:
        m = int(L[k] / h)
        t = (np.arange(1, m) / m)[:, None]
        pts.append(boundary_uv[k] + t * seg[k])
    xs = np.arange(lo[0] + h / 2, hi[0], h)
    ys = np.arange(lo[1] + h / 2, hi[1], h)
    G = np.stack(np.meshgrid(xs, ys, indexing="xy"), -1).reshape(-1, 2)
    poly = MPath(boundary_uv)
    inside = poly.contains_points(G, radius=-0.5 * h)  # keep a margin from the boundary
    B = np.concatenate(pts)
    # drop grid points too close to the boundary samples
    from scipy.spatial import cKDTree

    d, _ = cKDTree(B).query(G[inside])
    G = G[inside][d > 0.5 * h]
    UV = np.concatenate([B, G])
    tri = Delaunay(UV).simplices
    cen = UV[tri].mean(axis=1)
    tri = tri[poly.contains_points(cen)]
    a = UV[tri[:, 1]] - UV[tri[:, 0]]
    b = UV[tri[:, 2]] - UV[tri[:, 0]]
    flip = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0] < 0
    tri[flip] = tri[flip][:, [0, 2, 1]]
    return UV, tri.astype(np.int64)


def export_mesh(phi, *, resolution: int = 256, space: str = "input") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """φ evaluated on a triangulation of its domain: (V (#V, 3), F (#F, 3), UV (#V, 2))."""
    surf = phi.surface
    UV, F = domain_triangulation(surf.UV[surf.boundary], resolution)
    V = phi.points(UV, space=space)
    return V, F, UV


def write_obj(path: str | Path, V: np.ndarray, F: np.ndarray, UV: np.ndarray | None = None) -> Path:
    """Write an OBJ (with ``vt`` = UV scaled into [0, 1]², aspect kept, when UV is given), atomically.

    A thin wrapper of :func:`neuralatlas.export.write_textured_mesh` (trimesh's exporter).
    """
    from ..export import TexturedMesh, fit_unit_square, write_textured_mesh

    return write_textured_mesh(path, TexturedMesh(V, F, None if UV is None else fit_unit_square(UV)))[0]
