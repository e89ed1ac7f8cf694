"""Cutting a surface into a topological disk.

The cut is a graph of mesh edges; :func:`cut_graph` chooses it and
:func:`cut_to_disk` applies it. Edge costs favour short cuts in hidden
places: an edge costs its length times ``(hidden_weight + visibility)``,
where visibility is one minus libigl's ambient occlusion, so seams run
through creases, armpits and the underside of a shape.

* Genus ≥ 1 and/or several boundary loops: a greedy *tree-cotree*
  system (Erickson & Whittlesey 2005). A shortest-path tree T grows from
  a hidden root (or from all boundary vertices at once), a maximum spanning
  tree of the dual graph takes the edges whose loops through T are
  longest, and each of the 2g + b − 1 remaining edges closes a short loop
  (or a boundary-to-boundary path) that is cut.
* Closed genus 0: there is no loop to cut, so the seam is the least
  visible path between the two geodesically farthest vertices. It becomes
  the disk's whole boundary, and a seam much shorter than the shape would
  pile the area distortion at its ends.
* A disk is left as it is.

The result is verified: one boundary loop and Euler characteristic 1.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra, minimum_spanning_tree

from ..errors import TopologyError
from .topology import boundary_loops, euler_characteristic, topology_report, unique_edges

__all__ = ["CutResult", "edge_visibility_cost", "cut_graph", "cut_to_disk", "seam_edges", "seam_twins", "path_through_vertices",
           "shortest_common_chain"]

logger = logging.getLogger(__name__)


@dataclass
class CutResult:
    """A mesh cut open to a disk.

    Attributes
    ----------
    V : (#Vc, 3) float64, cut-mesh vertices (seam vertices duplicated)
    F : (#F, 3) int64, same faces and face order as the input
    J : (#Vc,) int64, ``J[i]`` = input vertex that cut vertex ``i`` is a copy of
    cut_edges : (#C, 2) int64, input-mesh edges that were cut
    method : str, which strategy made the cut
    """

    V: np.ndarray
    F: np.ndarray
    J: np.ndarray
    cut_edges: np.ndarray
    method: str


def _vertex_visibility(V: np.ndarray, F: np.ndarray, samples: int = 32) -> np.ndarray:
    import igl

    N = igl.per_vertex_normals(V, F)
    N = np.nan_to_num(N)
    ao = np.asarray(igl.ambient_occlusion(V, F, V, N, samples), dtype=np.float64).reshape(-1)
    return 1.0 - np.clip(ao, 0.0, 1.0)


def edge_visibility_cost(V: np.ndarray, F: np.ndarray, E: np.ndarray, *, hidden_weight: float = 0.1,
                         samples: int = 32) -> np.ndarray:
    """Cost of cutting each edge: length × (hidden_weight + mean endpoint visibility).

    Parameters
    ----------
    V : (#V, 3), F : (#F, 3), E : (#E, 2) edges
    Returns (#E,) positive float64.
    """
    vis = _vertex_visibility(V, F, samples)
    length = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    return length * (hidden_weight + 0.5 * (vis[E[:, 0]] + vis[E[:, 1]])) + 1e-12


def _path_to_root(pred: np.ndarray, v: int) -> list[int]:
    path = [v]
    while pred[v] >= 0:
        v = int(pred[v])
        path.append(v)
    return path


def _shortcut_path(path: list[int], E: np.ndarray) -> list[int]:
    """Replace a → b → c by a → c where (a, c) is an edge: such a b would become an "ear"
    (a boundary triangle with two seam edges) that the square boundary flattens."""
    edges = set(map(tuple, E.tolist()))
    out = list(path)
    changed = True
    while changed and len(out) > 2:
        changed = False
        k = 0
        while k + 2 < len(out):
            a, c = out[k], out[k + 2]
            if (min(a, c), max(a, c)) in edges:
                del out[k + 1]
                changed = True
            else:
                k += 1
    return out


def cut_graph(V: np.ndarray, F: np.ndarray, *, hidden_weight: float = 0.1) -> tuple[np.ndarray, str]:
    """Choose the edges to cut so that the surface becomes a disk.

    Parameters
    ----------
    V : (#V, 3) float, F : (#F, 3) int, a connected edge-manifold surface.

    Returns
    -------
    cut_edges : (#C, 2) int64, sorted vertex pairs
    method : str
    """
    F = np.asarray(F, dtype=np.int64)
    E, EMAP, counts = unique_edges(F)
    nv = V.shape[0]
    top = topology_report(F)
    if top.components != 1:
        raise TopologyError(f"cannot cut {top.components} connected components into one disk")
    if top.boundary_loops == 1 and top.genus == 0:
        return np.zeros((0, 2), dtype=np.int64), "none (already a disk)"
    cost = edge_visibility_cost(V, F, E, hidden_weight=hidden_weight)
    G = sp.coo_matrix((np.r_[cost, cost], (np.r_[E[:, 0], E[:, 1]], np.r_[E[:, 1], E[:, 0]])), shape=(nv, nv)).tocsr()

    if top.boundary_loops == 0 and top.genus == 0:
        start = int(np.argmin(V[:, 0]))  # any vertex
        length = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
        L = sp.coo_matrix((np.r_[length, length], (np.r_[E[:, 0], E[:, 1]], np.r_[E[:, 1], E[:, 0]])),
                          shape=(nv, nv)).tocsr()
        d0 = dijkstra(L, indices=start)
        a = int(np.argmax(d0))
        da = dijkstra(L, indices=a)
        b = int(np.argmax(da))
        _, pred = dijkstra(G, indices=a, return_predecessors=True)
        path = _shortcut_path(_path_to_root(pred, b), E)
        cut = np.sort(np.stack([path[:-1], path[1:]], axis=1), axis=1)
        return np.unique(cut, axis=0), "least-visible path between the two farthest points (genus 0)"

    boundary = np.unique(np.concatenate(boundary_loops(F))) if top.boundary_loops else None
    if boundary is not None:
        dist, pred, _ = dijkstra(G, indices=boundary, min_only=True, return_predecessors=True)
        method = f"tree-cotree from the boundary (genus {top.genus}, {top.boundary_loops} boundary loops)"
    else:
        vis = _vertex_visibility(V, F)
        root = int(np.argmin(vis))
        dist, pred = dijkstra(G, indices=root, return_predecessors=True)
        method = f"tree-cotree greedy loops (genus {top.genus})"
    pred = np.asarray(pred, dtype=np.int64)
    # tree edges
    has_parent = pred >= 0
    tree = np.sort(np.stack([np.where(has_parent)[0], pred[has_parent]], axis=1), axis=1)
    eid = {tuple(e): i for i, e in enumerate(E.tolist())}
    in_tree = np.zeros(E.shape[0], dtype=bool)
    in_tree[[eid[tuple(e)] for e in tree.tolist()]] = True
    interior = counts == 2
    cand = np.where(interior & ~in_tree)[0]
    # faces on both sides of each candidate edge
    fe = np.repeat(np.arange(F.shape[0]), 3)
    order = np.argsort(EMAP.ravel(), kind="stable")
    sorted_edges = EMAP.ravel()[order]
    first = np.searchsorted(sorted_edges, cand)
    f1 = fe[order[first]]
    f2 = fe[order[first + 1]]
    loop_len = dist[E[cand, 0]] + dist[E[cand, 1]] + cost[cand]
    w = (loop_len.max() + 1.0) - loop_len  # maximum spanning tree on loop length
    D = sp.coo_matrix((w, (f1, f2)), shape=(F.shape[0], F.shape[0])).tocsr()
    T = minimum_spanning_tree(D).tocoo()
    dual_pairs = set(zip(np.minimum(T.row, T.col).tolist(), np.maximum(T.row, T.col).tolist()))
    left = [i for i, (a, b) in enumerate(zip(np.minimum(f1, f2).tolist(), np.maximum(f1, f2).tolist()))
            if (a, b) not in dual_pairs]
    expected = 2 * top.genus + max(top.boundary_loops - 1, 0)
    if len(left) != expected:
        raise TopologyError(f"cut graph construction found {len(left)} generators, expected {expected}")
    cut = []
    for i in left:
        u, v = E[cand[i]]
        pu = _path_to_root(pred, int(u))
        pv = _path_to_root(pred, int(v))
        cut.append((int(u), int(v)))
        cut.extend(zip(pu[:-1], pu[1:]))
        cut.extend(zip(pv[:-1], pv[1:]))
    cut = np.sort(np.asarray(cut, dtype=np.int64).reshape(-1, 2), axis=1)
    return np.unique(cut, axis=0), method


def path_through_vertices(V: np.ndarray, F: np.ndarray, vertices: np.ndarray, *, spread: float = 0.0) -> np.ndarray:
    """Edges of a simple path through ``vertices`` (K,) in order: shortest edge paths between
    consecutive ones, each avoiding the vertices already used. Returns (#C, 2) sorted pairs.

    Cutting a closed genus-0 surface along it puts the K vertices on the
    disk boundary in order (the inner ones twice, once per side of the cut).

    ``spread`` = α ≥ 0 keeps each path after the first off the cut so far: its edges weigh

        w_e · (1 + α ℓ / (d_e + ℓ/2)),

    w_e the edge's length, ℓ the median edge length and d_e the mean of its endpoints' edge-graph
    distances to the vertices already cut (edges next to the cut cost 1 + 2α times their length, edges
    far from it about their length). A path that leaves an inner keypoint at the tip of a limb then
    runs down the far side of the limb from the path that came in, so the two split the limb's
    circumference about in half on every shape, where plain shortest paths (α = 0) split it into
    strips whose widths each shape picks on its own, and two shapes' disks stop corresponding there.
    """
    F = np.asarray(F, dtype=np.int64)
    vertices = [int(v) for v in vertices]
    if len(vertices) < 2:
        raise TopologyError("a cut through keypoints needs at least 2 keypoints")
    if len(set(vertices)) != len(vertices):
        raise TopologyError("the cut keypoints must be distinct vertices")
    if not (np.isfinite(spread) and spread >= 0):
        raise ValueError(f"spread must be a finite number ≥ 0, got {spread!r}")
    E, _, _ = unique_edges(F)
    w = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    ell = float(np.median(w))
    nv = V.shape[0]
    used = np.zeros(nv, dtype=bool)
    full = None  # the whole edge graph (distances to the cut so far), built when first needed
    cut = []
    for a, b in zip(vertices[:-1], vertices[1:]):
        blocked = used.copy()
        blocked[[a, b]] = False
        for v in vertices:  # later keypoints are not to be crossed either
            if v not in (a, b):
                blocked[v] = True
        wk = w
        if spread > 0 and used.any():
            full = _edge_graph(E, w, nv) if full is None else full
            d = dijkstra(full, indices=np.flatnonzero(used), min_only=True)
            wk = w * (1.0 + spread * ell / (0.5 * (d[E[:, 0]] + d[E[:, 1]]) + 0.5 * ell))
        keep = ~(blocked[E[:, 0]] | blocked[E[:, 1]])
        G = _edge_graph(E[keep], wk[keep], nv)
        dist, pred = dijkstra(G, indices=a, return_predecessors=True)
        if not np.isfinite(dist[b]):
            raise TopologyError(f"no path from keypoint vertex {a} to {b} that avoids the earlier cut")
        path = _path_to_root(np.asarray(pred, dtype=np.int64), b)[::-1]
        used[path] = True
        cut.extend(zip(path[:-1], path[1:]))
    return np.unique(np.sort(np.asarray(cut, dtype=np.int64), axis=1), axis=0)


def _edge_graph(E: np.ndarray, w: np.ndarray, n: int) -> sp.csr_matrix:
    """The symmetric (n, n) sparse graph of edges E (#E, 2) with weights w (#E,)."""
    return sp.coo_matrix((np.r_[w, w], (np.r_[E[:, 0], E[:, 1]], np.r_[E[:, 1], E[:, 0]])), shape=(n, n)).tocsr()


def cut_to_disk(V: np.ndarray, F: np.ndarray, *, cut_edges: np.ndarray | None = None,
                hidden_weight: float = 0.1) -> CutResult:
    """Cut a connected manifold surface into a topological disk.

    Parameters
    ----------
    V : (#V, 3) float, F : (#F, 3) int
    cut_edges : (#C, 2) int, optional
        Edges to cut; chosen by :func:`cut_graph` when omitted.

    Raises
    ------
    TopologyError
        If the result is not a disk (one boundary loop, χ = 1).
    """
    import igl

    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if cut_edges is None:
        cut_edges, method = cut_graph(V, F, hidden_weight=hidden_weight)
    else:
        method = "given"
        cut_edges = np.unique(np.sort(np.asarray(cut_edges, dtype=np.int64).reshape(-1, 2), axis=1), axis=0)
    if cut_edges.shape[0] == 0:
        Vc, Fc, J = V.copy(), F.copy(), np.arange(V.shape[0], dtype=np.int64)
    else:
        E, EMAP, _ = unique_edges(F)
        is_cut = np.zeros(E.shape[0], dtype=bool)
        idx = np.searchsorted(E[:, 0] * V.shape[0] + E[:, 1], cut_edges[:, 0] * V.shape[0] + cut_edges[:, 1])
        is_cut[idx] = True
        C = np.ascontiguousarray(is_cut[EMAP])
        Vc, Fc, J = igl.cut_mesh(V, np.ascontiguousarray(F), C)
        Vc = np.asarray(Vc, dtype=np.float64)
        Fc = np.asarray(Fc, dtype=np.int64)
        J = np.asarray(J, dtype=np.int64)
    loops = boundary_loops(Fc)
    chi = euler_characteristic(Fc)
    if len(loops) != 1 or chi != 1:
        raise TopologyError(f"cutting failed: {len(loops)} boundary loops and Euler characteristic {chi} "
                            "after the cut (expected 1 and 1)")
    logger.info("cut: %s, %d edges", method, cut_edges.shape[0])
    return CutResult(V=Vc, F=Fc, J=J, cut_edges=cut_edges, method=method)


def seam_edges(F_cut: np.ndarray, J: np.ndarray, cut_edges: np.ndarray) -> np.ndarray:
    """Boundary edges of the cut mesh that lie on the seam (not on an original boundary).

    Returns (#S, 2) int64 cut-mesh vertex pairs.
    """
    from .topology import boundary_edges

    B = boundary_edges(F_cut)
    if B.shape[0] == 0 or cut_edges.shape[0] == 0:
        return np.zeros((0, 2), dtype=np.int64)
    orig = np.sort(J[B], axis=1)
    key_cut = set(map(tuple, cut_edges.tolist()))
    mask = np.array([tuple(e) in key_cut for e in orig.tolist()], dtype=bool)
    return B[mask]


def seam_twins(seam: np.ndarray, J: np.ndarray) -> np.ndarray:
    """The two sides of each cut edge: (#T, 2, 2) int64, ``T[k, 0] = (a0, a1)``, ``T[k, 1] = (b0, b1)``.

    ``seam``: (#S, 2) cut-mesh seam edges (:func:`seam_edges`), ``J``: cut-mesh → uncut vertex.
    Both edges of a twin are copies of one uncut edge, ordered so that ``J[a0] == J[b0]`` and
    ``J[a1] == J[b1]``: the point at parameter t on (a0, a1) is the point at t on (b0, b1).
    A seam edge without a twin (a cut that is not closed up) is left out.
    """
    seam = np.asarray(seam, dtype=np.int64).reshape(-1, 2)
    first: dict = {}
    out = []
    for a0, a1 in seam.tolist():
        key = (min(J[a0], J[a1]), max(J[a0], J[a1]))
        if key in first:
            b0, b1 = first.pop(key)
            if J[b0] != J[a0]:
                b0, b1 = b1, b0
            out.append(((a0, a1), (b0, b1)))
        else:
            first[key] = (a0, a1)
    return np.asarray(out, dtype=np.int64).reshape(-1, 2, 2)


def shortest_common_chain(points, *, scales=None, exact_up_to: int = 12) -> np.ndarray:
    """The order of K corresponding keypoints that makes the shortest open chain on every shape at once.

    ``points``: a sequence of (K, 3) arrays, one per shape, row i of each the same keypoint;
    ``scales``: one length per shape (default: its keypoints' bounding-box diagonal) that divides its
    distances, so every shape counts the same. Returns ``order`` (K,), a permutation minimising

        Σ_s Σ_i |P_s[order[i+1]] − P_s[order[i]]| / scale_s,

    the open Hamiltonian path of least total length (Held-Karp, exact for K ≤ ``exact_up_to``;
    beyond, nearest neighbour from every start followed by 2-opt). Cutting two shapes along chains
    through their keypoints in this order joins neighbouring keypoints (leg to leg, around the body)
    on both, where an arbitrary order sends the cut across the shape, on sides that differ between
    shapes. Of a chain's two directions, the one that starts at the lower index is returned.
    """
    P = [np.asarray(p, dtype=np.float64) for p in points]
    if not P or any(p.ndim != 2 or p.shape != P[0].shape for p in P):
        raise ValueError("points: one (K, d) array per shape, all of the same shape")
    K = P[0].shape[0]
    if K <= 2:
        return np.arange(K)
    if scales is None:
        scales = [max(float(np.linalg.norm(p.max(0) - p.min(0))), 1e-300) for p in P]
    D = sum(np.linalg.norm(p[:, None] - p[None], axis=2) / s for p, s in zip(P, scales))
    if K <= exact_up_to:
        return _held_karp_path(D)
    return _two_opt_path(D)


def _held_karp_path(D: np.ndarray) -> np.ndarray:
    K = len(D)
    n = 1 << K
    dp = np.full((n, K), np.inf)
    par = np.full((n, K), -1, dtype=np.int64)
    dp[1 << np.arange(K), np.arange(K)] = 0.0
    for S in range(1, n):
        row = dp[S]
        ends = np.flatnonzero(np.isfinite(row))
        if len(ends) == 0:
            continue
        for k in range(K):
            if (S >> k) & 1:
                continue
            c = row[ends] + D[ends, k]
            i = int(np.argmin(c))
            T = S | (1 << k)
            if c[i] < dp[T, k] - 1e-12:
                dp[T, k], par[T, k] = c[i], ends[i]
    full = n - 1
    j = int(np.argmin(dp[full]))
    out, S = [], full
    while j >= 0:
        out.append(j)
        pj = int(par[S, j])
        S ^= 1 << j
        j = pj
    out = np.asarray(out[::-1])
    return out if out[0] <= out[-1] else out[::-1]


def _two_opt_path(D: np.ndarray) -> np.ndarray:
    K = len(D)

    def length(o):
        return float(D[o[:-1], o[1:]].sum())

    best = None
    for start in range(K):
        o, left = [start], set(range(K)) - {start}
        while left:
            nxt = min(left, key=lambda k: D[o[-1], k])
            o.append(nxt)
            left.remove(nxt)
        o = np.asarray(o)
        improved = True
        while improved:
            improved = False
            for i in range(0, K - 1):
                for j in range(i + 1, K):
                    cand = np.r_[o[:i], o[i:j + 1][::-1], o[j + 1:]]
                    if length(cand) < length(o) - 1e-12:
                        o, improved = cand, True
        if best is None or length(o) < length(best) - 1e-12:
            best = o
    return best if best[0] <= best[-1] else best[::-1]
