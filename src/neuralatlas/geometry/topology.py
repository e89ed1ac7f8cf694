"""Combinatorial topology of triangle meshes: edges, boundaries, Euler characteristic, genus.

All functions take ``F`` (#F by 3 int) and count only referenced vertices.
"""
from __future__ import annotations

from dataclasses import dataclass, asdict

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components as _cc

__all__ = [
    "unique_edges",
    "nonmanifold_edges",
    "nonmanifold_vertices",
    "boundary_edges",
    "boundary_loops",
    "euler_characteristic",
    "face_components",
    "TopologyReport",
    "topology_report",
]


def unique_edges(F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undirected edges of a triangle mesh.

    Returns
    -------
    E : (#E, 2) int64, sorted pairs (i < j)
    EMAP : (#F, 3) int64, ``EMAP[f, k]`` is the edge (F[f, k], F[f, (k+1) % 3])
    counts : (#E,) int64, number of faces incident to each edge
    """
    F = np.asarray(F, dtype=np.int64)
    directed = np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2)
    undirected = np.sort(directed, axis=1)
    E, inverse, counts = np.unique(undirected, axis=0, return_inverse=True, return_counts=True)
    return E, inverse.reshape(F.shape[0], 3), counts


def nonmanifold_edges(F: np.ndarray) -> np.ndarray:
    """Edges incident to more than two faces, (#N, 2) int64."""
    E, _, counts = unique_edges(F)
    return E[counts > 2]


def boundary_edges(F: np.ndarray) -> np.ndarray:
    """Directed boundary edges (each in its face's orientation), (#B, 2) int64."""
    F = np.asarray(F, dtype=np.int64)
    E, EMAP, counts = unique_edges(F)
    mask = counts[EMAP] == 1
    directed = np.stack([F, np.roll(F, -1, axis=1)], axis=2)
    return directed[mask]


def nonmanifold_vertices(F: np.ndarray) -> np.ndarray:
    """Indices of vertices whose incident faces do not form one fan (bow-ties)."""
    import igl

    F = np.ascontiguousarray(F, dtype=np.int64)
    ok = np.asarray(igl.is_vertex_manifold(F), dtype=bool)
    used = np.zeros(ok.shape[0], dtype=bool)
    used[F.ravel()] = True
    return np.where(~ok & used)[0]


def boundary_loops(F: np.ndarray) -> list[np.ndarray]:
    """Ordered boundary loops of an edge-manifold mesh, longest first.

    Each loop is an int64 array of vertex indices following the faces'
    orientation (so a disk's boundary runs counter-clockwise when its
    faces are counter-clockwise).
    """
    B = boundary_edges(F)
    if B.shape[0] == 0:
        return []
    nxt: dict[int, int] = {}
    for a, b in B.tolist():
        # a vertex with two outgoing boundary edges is a pinch; keep the first
        nxt.setdefault(a, b)
    loops = []
    seen: set[int] = set()
    for start in B[:, 0].tolist():
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        v = nxt[start]
        while v != start and v not in seen and v in nxt:
            loop.append(v)
            seen.add(v)
            v = nxt[v]
        loops.append(np.asarray(loop, dtype=np.int64))
    loops.sort(key=len, reverse=True)
    return loops


def euler_characteristic(F: np.ndarray) -> int:
    """χ = V − E + F, counting only vertices referenced by ``F``."""
    F = np.asarray(F, dtype=np.int64)
    if F.shape[0] == 0:
        return 0
    nv = np.unique(F).shape[0]
    ne = unique_edges(F)[0].shape[0]
    return int(nv - ne + F.shape[0])


def face_components(F: np.ndarray) -> np.ndarray:
    """Connected-component label of each face (faces sharing a vertex are connected), (#F,) int64."""
    F = np.asarray(F, dtype=np.int64)
    nf = F.shape[0]
    nv = int(F.max()) + 1 if nf else 0
    rows = np.repeat(np.arange(nf), 3)
    A = sp.csr_matrix((np.ones(3 * nf), (rows, F.ravel())), shape=(nf, nv))
    # bipartite face-vertex graph
    G = sp.bmat([[None, A], [A.T, None]]).tocsr()
    _, labels = _cc(G, directed=False)
    return labels[:nf].astype(np.int64)


@dataclass
class TopologyReport:
    """Summary of a connected, edge-manifold surface."""

    vertices: int
    faces: int
    euler_characteristic: int
    boundary_loops: int
    genus: int
    components: int

    def as_dict(self) -> dict:
        return asdict(self)


def topology_report(F: np.ndarray) -> TopologyReport:
    """Counts and genus; genus uses g = (2c − χ − b) / 2 over c components."""
    F = np.asarray(F, dtype=np.int64)
    chi = euler_characteristic(F)
    b = len(boundary_loops(F))
    c = int(face_components(F).max() + 1) if F.shape[0] else 0
    g = (2 * c - chi - b) // 2
    return TopologyReport(
        vertices=int(np.unique(F).shape[0]), faces=int(F.shape[0]), euler_characteristic=chi,
        boundary_loops=b, genus=int(g), components=c,
    )
