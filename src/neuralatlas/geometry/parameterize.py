"""Classical bijective parameterisation of a disk-topology mesh.

Pipeline (:func:`parameterize_disk`):

1. the boundary loop goes to the unit circle by arc length
   (``boundary="circle"``), to the square [−s, s]² with s = √π / 2 (same
   area π as the disk; ``"square"``), or stays free (``"free"``);
2. a harmonic (cotangent-Laplacian) initialisation; if it flips a
   triangle (obtuse meshes), Tutte's uniform-Laplacian embedding, which is
   bijective for any convex boundary (Tutte 1963, Floater 2003);
3. SLIM symmetric-Dirichlet refinement (libigl), boundary held fixed for
   circle/square; an iterate is kept only while it has no flipped triangle.

Bijectivity is verified: no flipped triangle and a simple boundary polygon
that winds once.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import ParameterizationError
from .distortion import flipped_triangles, uv_signed_areas
from .topology import boundary_loops, unique_edges

__all__ = [
    "BOUNDARY_SHAPES",
    "SQUARE_HALF_SIDE",
    "UVResult",
    "boundary_to_circle",
    "boundary_to_square",
    "boundary_to_circle_with_landmarks",
    "harmonic_uv",
    "tutte_uv",
    "slim_refine",
    "boundary_is_injective",
    "parameterize_disk",
]

logger = logging.getLogger(__name__)

BOUNDARY_SHAPES = ("circle", "square", "free")
SQUARE_HALF_SIDE = math.sqrt(math.pi) / 2.0


@dataclass
class UVResult:
    """A bijective parameterisation.

    UV : (#V, 2) float64; boundary : (#B,) int64 ordered loop; log : list of str
    """

    UV: np.ndarray
    boundary: np.ndarray
    init: str
    slim_iterations: int
    log: list = field(default_factory=list)


def _arc_params(V: np.ndarray, bnd: np.ndarray) -> np.ndarray:
    """Cumulative normalised arc length t ∈ [0, 1) of each boundary vertex."""
    seg = np.linalg.norm(V[np.roll(bnd, -1)] - V[bnd], axis=1)
    t = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
    return t / seg.sum()


def boundary_to_circle(V: np.ndarray, bnd: np.ndarray) -> np.ndarray:
    """Boundary loop onto the unit circle, counter-clockwise, by arc length. Returns (#B, 2)."""
    theta = 2.0 * math.pi * _arc_params(V, bnd)
    return np.stack([np.cos(theta), np.sin(theta)], axis=1)


def _ear_tips(F: np.ndarray, bnd: np.ndarray) -> np.ndarray:
    """Positions in ``bnd`` of boundary vertices whose only face has both boundary edges (ears)."""
    nf_per_v = np.bincount(F.ravel(), minlength=int(F.max()) + 1)
    return np.where(nf_per_v[bnd] == 1)[0]


def boundary_to_square(V: np.ndarray, bnd: np.ndarray, *, half_side: float = SQUARE_HALF_SIDE,
                       F: np.ndarray | None = None) -> np.ndarray:
    """Boundary loop onto the square [−s, s]², counter-clockwise.

    The four corners are boundary vertices: the tips of "ears" (triangles
    with two boundary edges, which would be flattened on a straight side)
    when ``F`` is given, otherwise those nearest to the quarters of the arc
    length. Each side is parameterised by arc length. Returns (#B, 2).
    """
    n = bnd.shape[0]
    if n < 4:
        raise ParameterizationError(f"a square boundary needs at least 4 boundary vertices, got {n}")
    t = _arc_params(V, bnd)
    ears = _ear_tips(F, bnd) if F is not None else np.zeros(0, dtype=np.int64)
    if ears.size > 4:
        raise ParameterizationError(f"{ears.size} boundary triangles would be flattened on the square's sides; "
                                    "use --boundary circle")
    chosen = set(ears.tolist())
    for q in (0.0, 0.25, 0.5, 0.75):
        if len(chosen) >= 4:
            break
        order = np.argsort(np.abs(((t - q + 0.5) % 1.0) - 0.5))
        for c in order.tolist():
            if c not in chosen:
                chosen.add(c)
                break
    corners = sorted(chosen)
    # rotate the loop parameters so that the first corner is at index 0
    shift = corners[0]
    idx = (np.arange(n) + shift) % n
    corners = [c - shift for c in corners] + [n]
    s = half_side
    cpos = np.array([[s, -s], [s, s], [-s, s], [-s, -s], [s, -s]])
    seg = np.linalg.norm(V[np.roll(bnd, -1)] - V[bnd], axis=1)[idx]
    out = np.zeros((n, 2))
    for k in range(4):
        a, b = corners[k], corners[k + 1]
        lengths = np.concatenate([[0.0], np.cumsum(seg[a:b])])
        w = lengths[:-1] / lengths[-1]
        out[idx[a:b]] = (1 - w)[:, None] * cpos[k] + w[:, None] * cpos[k + 1]
    return out


def _dirichlet_solve(L: sp.spmatrix, b: np.ndarray, bc: np.ndarray) -> np.ndarray:
    n = L.shape[0]
    free = np.setdiff1d(np.arange(n), b)
    L = L.tocsr()
    A = L[free][:, free].tocsc()
    rhs = -L[free][:, b] @ bc
    X = np.zeros((n, bc.shape[1]))
    X[b] = bc
    if free.size:
        X[free] = spla.splu(A).solve(np.ascontiguousarray(rhs))
    return X


def harmonic_uv(V: np.ndarray, F: np.ndarray, bnd: np.ndarray, bnd_uv: np.ndarray) -> np.ndarray:
    """Harmonic map with the cotangent Laplacian and fixed boundary, (#V, 2)."""
    import igl

    L = igl.cotmatrix(V, F)
    return _dirichlet_solve(-L, bnd, bnd_uv)


def tutte_uv(F: np.ndarray, nv: int, bnd: np.ndarray, bnd_uv: np.ndarray) -> np.ndarray:
    """Tutte embedding (uniform Laplacian) with fixed boundary, (#V, 2)."""
    E, _, _ = unique_edges(F)
    A = sp.coo_matrix((np.ones(2 * E.shape[0]), (np.r_[E[:, 0], E[:, 1]], np.r_[E[:, 1], E[:, 0]])),
                      shape=(nv, nv)).tocsr()
    deg = np.asarray(A.sum(axis=1)).ravel()
    L = sp.diags(deg) - A
    return _dirichlet_solve(L, bnd, bnd_uv)


def boundary_is_injective(UV: np.ndarray, bnd: np.ndarray) -> bool:
    """True if the boundary polygon is simple and winds once counter-clockwise."""
    P = UV[bnd]
    Q = np.roll(P, -1, axis=0)
    n = P.shape[0]
    d = Q - P
    # winding: total turning of the edge directions
    ang = np.arctan2(d[:, 1], d[:, 0])
    turn = np.angle(np.exp(1j * (np.roll(ang, -1) - ang)))
    if abs(turn.sum() - 2 * math.pi) > 1e-6:
        return False
    # pairwise proper intersections of non-adjacent segments (chunked)
    chunk = max(1, 2_000_000 // max(n, 1))
    for s in range(0, n, chunk):
        i = np.arange(s, min(n, s + chunk))[:, None]
        j = np.arange(n)[None, :]
        valid = (j > i + 1) & ~((i == 0) & (j == n - 1))
        if not valid.any():
            continue
        p, r = P[i], d[i]
        q, sd = P[j], d[j]
        rxs = r[..., 0] * sd[..., 1] - r[..., 1] * sd[..., 0]
        qp = q - p
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (qp[..., 0] * sd[..., 1] - qp[..., 1] * sd[..., 0]) / rxs
            u = (qp[..., 0] * r[..., 1] - qp[..., 1] * r[..., 0]) / rxs
        hit = valid & (rxs != 0) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
        if hit.any():
            return False
    return True


def slim_refine(V: np.ndarray, F: np.ndarray, UV: np.ndarray, *, b: np.ndarray | None, bc: np.ndarray | None,
                iterations: int = 20, soft_p: float = 1e10) -> tuple[np.ndarray, int]:
    """SLIM symmetric-Dirichlet iterations (libigl), keeping only flip-free iterates.

    Parameters
    ----------
    V : (#V, 3), F : (#F, 3), UV : (#V, 2) flip-free initialisation
    b : (#B,) int indices of fixed vertices (None or empty = free boundary)
    bc : (#B, 2) their positions

    Returns (UV_refined (#V, 2), iterations_done).
    """
    import igl

    b32 = np.zeros(0, dtype=np.int32) if b is None else np.asarray(b, dtype=np.int32)
    bc64 = np.zeros((0, 2)) if bc is None else np.asfortranarray(bc, dtype=np.float64)
    data = igl.slim_precompute(np.asfortranarray(V, dtype=np.float64), np.asfortranarray(F, dtype=np.int32),
                               np.asfortranarray(UV, dtype=np.float64), igl.SYMMETRIC_DIRICHLET,
                               b32, bc64, soft_p)
    best = UV.copy()
    done = 0
    for k in range(iterations):
        cand = np.asarray(igl.slim_solve(data, 1), dtype=np.float64)[:, :2].copy()
        if b32.size:
            cand[b32] = bc64  # remove the tiny soft-constraint slack
        if not np.isfinite(cand).all() or flipped_triangles(F, cand).size:
            logger.warning("SLIM iteration %d produced flips; keeping iteration %d", k + 1, done)
            break
        best, done = cand, k + 1
    return best, done


def boundary_to_circle_with_landmarks(V: np.ndarray, bnd: np.ndarray, landmarks: np.ndarray,
                                      angles: np.ndarray) -> np.ndarray:
    """Boundary loop onto the unit circle with landmark vertices at given angles.

    ``landmarks``: (L,) increasing positions in ``bnd``; ``angles``: (L,)
    increasing in [0, 2π). Between landmarks, arc-length parameterisation.
    Returns (#B, 2).
    """
    n = bnd.shape[0]
    seg = np.linalg.norm(V[np.roll(bnd, -1)] - V[bnd], axis=1)
    theta = np.zeros(n)
    L = len(landmarks)
    for k in range(L):
        a, b = int(landmarks[k]), int(landmarks[(k + 1) % L])
        ta, tb = float(angles[k]), float(angles[(k + 1) % L]) + (2 * math.pi if k + 1 == L else 0.0)
        idx = (np.arange(a, b if b > a else b + n)) % n
        lengths = np.concatenate([[0.0], np.cumsum(seg[idx])])
        wgt = lengths[:-1] / lengths[-1]
        theta[idx] = ta + wgt * (tb - ta)
    return np.stack([np.cos(theta), np.sin(theta)], axis=1)


def parameterize_disk(V: np.ndarray, F: np.ndarray, *, boundary: str = "circle",
                      slim_iterations: int = 20, boundary_uv: np.ndarray | None = None) -> UVResult:
    """Bijective parameterisation of a disk-topology mesh onto Ω.

    Parameters
    ----------
    V : (#V, 3) float64, F : (#F, 3) int64 with exactly one boundary loop
    boundary : "circle" | "square" | "free"
    slim_iterations : SLIM iterations after the initialisation (0 = none)
    boundary_uv : (#B, 2), optional fixed positions of the boundary loop
        (``boundary_loops(F)[0]`` order), e.g. from :func:`boundary_to_circle_with_landmarks`

    Raises
    ------
    ParameterizationError
        Unknown boundary shape, not a disk, or no flip-free map found.
    """
    if boundary not in BOUNDARY_SHAPES:
        raise ParameterizationError(f"unknown boundary {boundary!r}; choose one of {', '.join(BOUNDARY_SHAPES)}")
    loops = boundary_loops(F)
    if len(loops) != 1:
        raise ParameterizationError(f"expected one boundary loop, found {len(loops)}")
    bnd = loops[0]
    log: list[str] = []
    if boundary_uv is not None:
        bnd_uv = np.asarray(boundary_uv, dtype=np.float64)
    else:
        bnd_uv = boundary_to_square(V, bnd, F=F) if boundary == "square" else boundary_to_circle(V, bnd)
    UV = harmonic_uv(V, F, bnd, bnd_uv)
    init = "harmonic (cotangent)"
    if not np.isfinite(UV).all() or flipped_triangles(F, UV).size:
        nflip = flipped_triangles(F, UV).size if np.isfinite(UV).all() else -1
        log.append(f"cotangent harmonic map flipped {nflip} triangles; using Tutte's uniform Laplacian")
        UV = tutte_uv(F, V.shape[0], bnd, bnd_uv)
        init = "tutte (uniform)"
    nflip = flipped_triangles(F, UV).size
    if nflip:
        # faces oriented against the boundary direction
        if (uv_signed_areas(F, UV) < 0).all():
            raise ParameterizationError("the boundary loop runs against the face orientation")
        raise ParameterizationError(f"Tutte embedding has {nflip} flipped triangles (degenerate mesh?)")
    if boundary == "free":
        UV, done = slim_refine(V, F, UV, b=None, bc=None, iterations=slim_iterations)
        UV = UV - UV.mean(axis=0)
    else:
        UV, done = slim_refine(V, F, UV, b=bnd, bc=bnd_uv, iterations=slim_iterations)
    if flipped_triangles(F, UV).size:
        raise ParameterizationError("parameterisation has flipped triangles")
    if not boundary_is_injective(UV, bnd):
        raise ParameterizationError("parameterisation boundary is not injective")
    log.append(f"{init} initialisation, {done} SLIM iterations, boundary={boundary}")
    return UVResult(UV=UV, boundary=bnd, init=init, slim_iterations=done, log=log)
