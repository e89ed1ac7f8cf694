"""Mesh cleaning: from a file's triangles to one connected, oriented, manifold surface.

:func:`clean_mesh` applies, in order: merging duplicate vertices, dropping
degenerate and duplicate faces, splitting non-manifold edges and vertices,
keeping the largest connected component, dropping unreferenced vertices,
and orienting faces consistently (outward for closed surfaces). Every step
that changes something is recorded in the returned log, and the map
``vmap`` from input vertices to cleaned vertices (−1 when dropped) is kept
so that user keypoints can follow the mesh.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from ..errors import MeshError
from .topology import face_components, nonmanifold_edges, nonmanifold_vertices, unique_edges

__all__ = ["CleanResult", "clean_mesh", "merge_duplicate_vertices", "triangle_areas"]

logger = logging.getLogger(__name__)


@dataclass
class CleanResult:
    """Output of :func:`clean_mesh`.

    Attributes
    ----------
    V : (#V, 3) float64
    F : (#F, 3) int64
    vmap : (#V_in,) int64
        ``vmap[i]`` is the cleaned vertex of input vertex ``i``, or −1 if it was removed.
    fmap : (#F,) int64
        Input face each cleaned face comes from.
    log : list of dict
        One entry per step that changed the mesh: ``{"step": ..., "count": ..., "message": ...}``.
    """

    V: np.ndarray
    F: np.ndarray
    vmap: np.ndarray
    fmap: np.ndarray
    log: list = field(default_factory=list)


def triangle_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area of each triangle, (#F,) float64."""
    e1 = V[F[:, 1]] - V[F[:, 0]]
    e2 = V[F[:, 2]] - V[F[:, 0]]
    return 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)


def merge_duplicate_vertices(V: np.ndarray, F: np.ndarray, *, tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge vertices closer than ``tol`` (by snapping to a grid of that size).

    Returns ``(V_merged, F_merged, vmap)`` with ``vmap`` (#V,) mapping old to new indices.
    """
    if tol <= 0:
        key = V
    else:
        key = np.round(V / tol).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    # keep the order of first occurrence, so a mesh without duplicates is unchanged
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    inverse = rank[inverse]
    return V[first[order]], inverse[F], inverse


def _compose(vmap: np.ndarray, step_map: np.ndarray) -> np.ndarray:
    out = np.full_like(vmap, -1)
    ok = vmap >= 0
    out[ok] = step_map[vmap[ok]]
    return out


def clean_mesh(V: np.ndarray, F: np.ndarray, *, merge_tol: float = 1e-10, area_tol: float = 1e-14,
               keep_largest_component: bool = True, repair_nonmanifold: bool = True) -> CleanResult:
    """Clean a triangle mesh into one connected, consistently oriented manifold.

    Parameters
    ----------
    V : (#V, 3) float
    F : (#F, 3) int
    merge_tol
        Vertices closer than ``merge_tol`` × bounding-box diagonal are merged.
    area_tol
        Faces with area below ``area_tol`` × diagonal² are degenerate and dropped.
    keep_largest_component
        Keep only the component with the largest area (others are reported).
    repair_nonmanifold
        Split non-manifold edges and vertices into manifold fans (libigl
        ``split_nonmanifold``); when False such meshes are rejected.

    Raises
    ------
    MeshError
        When nothing is left, or non-manifold input with ``repair_nonmanifold=False``.
    """
    import igl

    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    log: list[dict] = []

    def record(step: str, count: int, message: str) -> None:
        log.append({"step": step, "count": int(count), "message": message})
        logger.info("clean: %s", message)

    diag = float(np.linalg.norm(V.max(0) - V.min(0))) if V.shape[0] else 0.0
    if not diag > 0:
        raise MeshError("the mesh has zero extent (all vertices coincide)")
    vmap = np.arange(V.shape[0], dtype=np.int64)
    fmap = np.arange(F.shape[0], dtype=np.int64)

    # 1. duplicate vertices
    V2, F2, step = merge_duplicate_vertices(V, F, tol=merge_tol * diag)
    if V2.shape[0] < V.shape[0]:
        record("merge_duplicate_vertices", V.shape[0] - V2.shape[0],
               f"merged {V.shape[0] - V2.shape[0]} duplicate vertices")
    V, F, vmap = V2, F2, _compose(vmap, step)

    # 2. degenerate faces: repeated indices or (near) zero area
    rep = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    tiny = triangle_areas(V, F) <= area_tol * diag * diag
    bad = rep | tiny
    if bad.any():
        record("drop_degenerate_faces", bad.sum(), f"dropped {int(bad.sum())} degenerate faces")
        F, fmap = F[~bad], fmap[~bad]

    # 3. duplicate faces (same vertex set, either orientation)
    _, keep = np.unique(np.sort(F, axis=1), axis=0, return_index=True)
    if keep.shape[0] < F.shape[0]:
        keep = np.sort(keep)
        record("drop_duplicate_faces", F.shape[0] - keep.shape[0],
               f"dropped {F.shape[0] - keep.shape[0]} duplicate faces")
        F, fmap = F[keep], fmap[keep]
    if F.shape[0] == 0:
        raise MeshError("no valid triangles left after removing degenerate faces")

    # 4. non-manifold edges and vertices
    nm_e = nonmanifold_edges(F)
    if nm_e.shape[0]:
        if not repair_nonmanifold:
            raise MeshError(f"{nm_e.shape[0]} non-manifold edges (shared by more than two faces)")
        F = _drop_extra_faces_on_nonmanifold_edges(V, F, record, fmap_holder := [fmap])
        fmap = fmap_holder[0]
    nm_v = nonmanifold_vertices(F)
    if nm_v.shape[0]:
        if not repair_nonmanifold:
            raise MeshError(f"{nm_v.shape[0]} non-manifold vertices (bow-ties)")
        SF, SVI = igl.split_nonmanifold(np.ascontiguousarray(F))
        SF = np.asarray(SF, dtype=np.int64)
        SVI = np.asarray(SVI, dtype=np.int64)
        # vertex copies: input vertex -> first copy
        first_copy = np.full(V.shape[0], -1, dtype=np.int64)
        order = np.arange(SVI.shape[0])[::-1]
        first_copy[SVI[order]] = order
        record("split_nonmanifold_vertices", nm_v.shape[0],
               f"split {nm_v.shape[0]} non-manifold vertices into manifold fans")
        V = V[SVI]
        F = SF
        vmap = _compose(vmap, first_copy)

    # 5. largest component (by area)
    labels = face_components(F)
    ncomp = int(labels.max()) + 1
    if ncomp > 1 and keep_largest_component:
        areas = np.bincount(labels, weights=triangle_areas(V, F), minlength=ncomp)
        best = int(np.argmax(areas))
        keepf = labels == best
        record("keep_largest_component", ncomp - 1,
               f"kept the largest of {ncomp} connected components "
               f"({100 * areas[best] / areas.sum():.1f}% of the area, {int(keepf.sum())} of {F.shape[0]} faces)")
        F, fmap = F[keepf], fmap[keepf]

    # 6. unreferenced vertices
    used = np.zeros(V.shape[0], dtype=bool)
    used[F.ravel()] = True
    if not used.all():
        newidx = np.full(V.shape[0], -1, dtype=np.int64)
        newidx[used] = np.arange(int(used.sum()))
        record("drop_unreferenced_vertices", (~used).sum(), f"dropped {int((~used).sum())} unreferenced vertices")
        V, F = V[used], newidx[F]
        vmap = _compose(vmap, newidx)

    # 7. orientation
    F, flipped = _orient(V, F)
    if flipped:
        record("orient_faces", flipped, f"flipped {flipped} faces to a consistent (outward) orientation")
    return CleanResult(V=V, F=F, vmap=vmap, fmap=fmap, log=log)


def _drop_extra_faces_on_nonmanifold_edges(V, F, record, fmap_holder):
    """Keep at most two faces per edge: greedily drop the smallest extra faces."""
    E, EMAP, counts = unique_edges(F)
    areas = triangle_areas(V, F)
    drop = np.zeros(F.shape[0], dtype=bool)
    bad_edges = np.where(counts > 2)[0]
    # faces per bad edge
    fe = np.repeat(np.arange(F.shape[0]), 3)
    ee = EMAP.ravel()
    sel = np.isin(ee, bad_edges)
    by_edge: dict[int, list[int]] = {}
    for f, e in zip(fe[sel].tolist(), ee[sel].tolist()):
        by_edge.setdefault(e, []).append(f)
    for e, faces in by_edge.items():
        faces = [f for f in faces if not drop[f]]
        if len(faces) > 2:
            faces.sort(key=lambda f: -areas[f])
            drop[faces[2:]] = True
    record("drop_nonmanifold_edge_faces", drop.sum(),
           f"{bad_edges.shape[0]} non-manifold edges: dropped {int(drop.sum())} extra faces")
    fmap_holder[0] = fmap_holder[0][~drop]
    return F[~drop]


def _orient(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, int]:
    """Consistent orientation (BFS), then outward (positive signed volume) if closed."""
    import igl

    FF, C = igl.bfs_orient(np.ascontiguousarray(F))
    FF = np.asarray(FF, dtype=np.int64)
    flipped = int(np.any(FF != F, axis=1).sum())
    # outward: signed volume positive (only meaningful for closed surfaces, harmless otherwise)
    _, _, counts = unique_edges(FF)
    if (counts == 2).all():
        c = V.mean(0)
        a, b, d = V[FF[:, 0]] - c, V[FF[:, 1]] - c, V[FF[:, 2]] - c
        vol = np.einsum("ij,ij->i", a, np.cross(b, d)).sum() / 6.0
        if vol < 0:
            FF = FF[:, [0, 2, 1]]
            flipped = FF.shape[0] - flipped
    return FF, flipped
