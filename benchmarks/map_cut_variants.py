"""Two other cuts through a chain of keypoints, for the trials of ``benchmarks/map_limbs.py`` (issue 14).

The package cuts a closed genus-0 shape along the chain of shortest paths k₁ → k₂ → … → k_K, each path
avoiding the vertices already cut (:func:`neuralatlas.geometry.cut.path_through_vertices`): a path enters an
inner keypoint (a leg tip) along one side of its limb and the next path leaves along another, so the two split
the limb's tube into two strips whose widths each shape chooses on its own. These variants are measured
against it; neither is in the package.

* :func:`tree_through_vertices`: every path after the first starts at an interior vertex of the previous one
  (the one nearest the next keypoint), with its first edge into the previous path's left side, so the cut is
  a tree whose leaves are the keypoints: a limb ending in a keypoint is slit along one line. The boundary
  of the cut disk then passes k₁, k_K, k_{K−1}, …, k₂ once each (:func:`landmark_boundary_tree`).
* :func:`guided_chain_through_vertices` with :func:`descriptor_guides`: the target's chain drawn along the
  source's, without a map: every source cut vertex is sent to the target vertex whose geodesic distances to all
  the pair's keypoints (in units of √area) are nearest to its own, and each target path's edge weights grow as
  1 + β (d/ℓ)², d the edge's distance to the images of the corresponding source path, so both shapes' cuts split
  each limb alike.
* :func:`spread_through_vertices`: the chain, each later path's edge weights multiplied by
  1 + 4ℓ/(d + ℓ/2) (ℓ the median edge length, d the edge's distance to the cut so far), so a path that
  leaves a tip runs down the far side of the limb: both shapes split the tube about in half.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from neuralatlas.errors import ParameterizationError, TopologyError
from neuralatlas.geometry.topology import boundary_loops, unique_edges

__all__ = ["tree_through_vertices", "spread_through_vertices", "landmark_boundary_tree", "chain_segments",
           "guided_chain_through_vertices", "descriptor_guides"]


def _graph(E, w, blocked, n):
    keep = ~(blocked[E[:, 0]] | blocked[E[:, 1]])
    Ek, wk = E[keep], w[keep]
    return sp.coo_matrix((np.r_[wk, wk], (np.r_[Ek[:, 0], Ek[:, 1]], np.r_[Ek[:, 1], Ek[:, 0]])), shape=(n, n)).tocsr()


def _path(pred, b) -> list:
    out = [int(b)]
    while pred[out[-1]] >= 0:
        out.append(int(pred[out[-1]]))
    return out[::-1]


def _ring_ccw(F, v) -> list:
    """The neighbours of vertex v in counter-clockwise order (F consistently oriented, v interior)."""
    nxt = {}
    for f in F[np.any(F == v, axis=1)]:
        k = int(np.flatnonzero(f == v)[0])
        nxt[int(f[(k + 1) % 3])] = int(f[(k + 2) % 3])
    ring = [next(iter(nxt))]
    while nxt.get(ring[-1], ring[0]) != ring[0]:
        ring.append(nxt[ring[-1]])
    return ring


def tree_through_vertices(V, F, vertices) -> np.ndarray:
    """Edges (#C, 2) of a tree through ``vertices`` (K,) whose leaves are the keypoints (see the module)."""
    F = np.asarray(F, dtype=np.int64)
    vertices = [int(v) for v in vertices]
    E = unique_edges(F)[0]
    w = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    n = len(V)
    kps = np.zeros(n, dtype=bool)
    kps[vertices] = True
    used = np.zeros(n, dtype=bool)
    blocked = kps.copy()
    blocked[vertices[:2]] = False
    dist, pred = dijkstra(_graph(E, w, blocked, n), indices=vertices[0], return_predecessors=True)
    if not np.isfinite(dist[vertices[1]]):
        raise TopologyError("no path between the first two keypoints")
    seg = _path(pred, vertices[1])
    used[seg] = True
    cut = list(zip(seg[:-1], seg[1:]))
    for i in range(1, len(vertices) - 1):
        target = vertices[i + 1]
        blocked = used | kps
        blocked[target] = False
        dist = dijkstra(_graph(E, w, blocked, n), indices=target, return_predecessors=True)
        best = None
        for j in range(1, len(seg) - 1):
            v, p, q = seg[j], seg[j - 1], seg[j + 1]
            ring = _ring_ccw(F, v)
            k0, k1 = ring.index(q), ring.index(p)
            for s in range(1, (k1 - k0) % len(ring)):  # the neighbours strictly left of p → v → q
                u = ring[(k0 + s) % len(ring)]
                if blocked[u] or not np.isfinite(dist[0][u]):
                    continue
                c = dist[0][u] + float(np.linalg.norm(V[u] - V[v]))
                if best is None or c < best[0]:
                    best = (c, v, u)
        if best is None:
            raise TopologyError(f"no path from the cut to keypoint {i + 1}")
        path = _path(dist[1], best[2])[::-1]
        seg = [best[1], *path]
        used[path] = True
        cut.extend(zip(seg[:-1], seg[1:]))
    return np.unique(np.sort(np.asarray(cut, dtype=np.int64), axis=1), axis=0)


def spread_through_vertices(V, F, vertices, *, spread: float = 4.0, previous_only: bool = False) -> np.ndarray:
    """The chain of :func:`~neuralatlas.geometry.cut.path_through_vertices`, later paths kept off the cut
    (``previous_only``: off the previous path only, d its distance to that path)."""
    n = len(V)
    full = []  # the unblocked edge graph, built on the first call
    before = [np.zeros(n, dtype=bool)]

    def weights(i, E, w, ell, used):
        src = used & ~before[0] if previous_only else used
        before[0] = used.copy()
        if not src.any():
            return w
        full[:] = full or [_graph(E, w, np.zeros(n, dtype=bool), n)]
        d = dijkstra(full[0], indices=np.flatnonzero(src), min_only=True)
        return w * (1 + spread * ell / (0.5 * (d[E[:, 0]] + d[E[:, 1]]) + 0.5 * ell))
    return _edges(_chain(V, F, vertices, weights))


def landmark_boundary_tree(cut, c: np.ndarray, V: np.ndarray):
    """:func:`neuralatlas.preparation._landmark_boundary` for a tree cut: k₁, k_K, …, k₂ once each, equally spaced."""
    from neuralatlas.geometry.parameterize import boundary_to_circle_with_landmarks

    bnd = boundary_loops(cut.F)[0]
    bnd = np.roll(bnd, -int(np.flatnonzero(cut.J[bnd] == c[0])[0]))
    labels = cut.J[bnd]
    pos = [i for i, lab in enumerate(labels.tolist()) if lab in set(c.tolist())]
    if [int(labels[i]) for i in pos] != [int(c[0]), *[int(x) for x in c[:0:-1]]]:
        raise ParameterizationError("the tree's keypoints do not appear on the boundary in the expected order")
    angles = 2 * np.pi * np.arange(len(pos)) / len(pos)
    return bnd, np.asarray(pos), angles, boundary_to_circle_with_landmarks(V, bnd, np.asarray(pos), angles)


def chain_segments(V, F, vertices) -> list:
    """The vertex lists of the package chain's paths (the same edges as ``path_through_vertices``)."""
    return _chain(V, F, vertices, lambda i, E, w, ell, used: w)


def guided_chain_through_vertices(V, F, vertices, guides, *, beta: float = 1.0) -> np.ndarray:
    """The chain, path i drawn along the points ``guides[i]`` (M_i, 3)."""
    from scipy.spatial import cKDTree

    def weights(i, E, w, ell, used):
        Y = np.asarray(guides[i], dtype=np.float64)
        t = np.linspace(0, 1, 8)[:, None, None]
        dense = ((1 - t) * Y[None, :-1] + t * Y[None, 1:]).reshape(-1, 3) if len(Y) > 1 else Y
        d = cKDTree(dense).query(0.5 * (V[E[:, 0]] + V[E[:, 1]]))[0]
        return w * (1 + beta * (d / ell) ** 2)
    return _edges(_chain(V, F, vertices, weights))


def _edges(segs) -> np.ndarray:
    return np.unique(np.sort(np.concatenate([np.c_[p[:-1], p[1:]] for p in segs]), axis=1), axis=0)


def _chain(V, F, vertices, weights) -> list:
    """The chain's paths (vertex lists), path i on the edge weights ``weights(i, E, w, ℓ, used)``."""
    F = np.asarray(F, dtype=np.int64)
    vertices = [int(v) for v in vertices]
    E = unique_edges(F)[0]
    w = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    ell, n = float(np.median(w)), len(V)
    used = np.zeros(n, dtype=bool)
    segs = []
    for i, (a, b) in enumerate(zip(vertices[:-1], vertices[1:])):
        blocked = used.copy()
        blocked[np.asarray(vertices)] = True
        blocked[[a, b]] = False
        dist, pred = dijkstra(_graph(E, weights(i, E, w, ell, used), blocked, n), indices=a, return_predecessors=True)
        if not np.isfinite(dist[b]):
            raise TopologyError(f"no path from keypoint vertex {a} to {b} that avoids the earlier cut")
        p = _path(pred, b)
        used[p] = True
        segs.append(p)
    return segs


def descriptor_guides(Vs, Fs, Ks, Vt, Ft, Kt, segments) -> list:
    """Per source path (vertex list), the target points of its vertices' nearest geodesic descriptors.

    ``Ks``, ``Kt``: the pair's corresponding keypoints (vertex ids, all of them, not only the cut's).
    """
    from scipy.spatial import cKDTree

    from benchmarks.map_limbs import geodesics

    Ds, _ = geodesics(Vs, Fs, np.asarray(Ks))
    Dt, _ = geodesics(Vt, Ft, np.asarray(Kt))
    tree = cKDTree(Dt.T)
    return [Vt[tree.query(Ds[:, p].T)[1]] for p in segments]
